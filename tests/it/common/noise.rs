//! Deterministic pseudo-random inputs, for benches, soaks and tests that need data of the right
//! shape without image files. Not part of the library: the benches and the soak example
//! include this file by path.

/// `n` values in [-1, 1) from a 64-bit LCG seeded by `seed`; the same seed gives the same values
/// on every platform.
pub fn noise(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}
