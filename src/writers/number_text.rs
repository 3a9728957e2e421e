//! Numbers as text for the large text outputs (COLMAP's points3D.txt and images.txt), pushed
//! onto a byte buffer: the same bytes as `Display` (the shortest digits that read back to the
//! same value, never an exponent, `-0` for negative zero, `NaN`, `inf`), without `core::fmt`,
//! whose argument machinery cost as much as the digits themselves. The digits come from Ryū
//! (`ryu`, already beside serde_json), which finds the same shortest, closest digits as the
//! standard library but for one case: a value exactly halfway between two shortest candidates,
//! which Ryū rounds to the even digit and the standard library up. That case is found exactly
//! (integer arithmetic) and rounded up here, and the digits laid out as `Display` lays them out.

/// A float's text as `Display` writes it.
pub(crate) fn push_f32(out: &mut Vec<u8>, v: f32) {
    if !v.is_finite() {
        return push_non_finite(out, v.is_nan(), v.is_sign_negative());
    }
    let b = v.to_bits();
    let binary = magnitude(u64::from(b >> 23 & 0xff), u64::from(b & 0x7f_ffff), 23, 127);
    lay_out(out, ryu::Buffer::new().format_finite(v), binary);
}

/// A float's text as `Display` writes it.
pub(crate) fn push_f64(out: &mut Vec<u8>, v: f64) {
    if !v.is_finite() {
        return push_non_finite(out, v.is_nan(), v.is_sign_negative());
    }
    let b = v.to_bits();
    let binary = magnitude(b >> 52 & 0x7ff, b & 0xf_ffff_ffff_ffff, 52, 1023);
    lay_out(out, ryu::Buffer::new().format_finite(v), binary);
}

/// (m, k) with a finite IEEE binary's magnitude m × 2^k, from its exponent field and fraction.
fn magnitude(field: u64, fraction: u64, fraction_bits: i32, bias: i32) -> (u64, i32) {
    match field {
        0 => (fraction, 1 - bias - fraction_bits),
        _ => (
            fraction | 1 << fraction_bits,
            field as i32 - bias - fraction_bits,
        ),
    }
}

/// An integer's decimal text.
pub(crate) fn push_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
}

fn push_non_finite(out: &mut Vec<u8>, nan: bool, negative: bool) {
    out.extend_from_slice(match (nan, negative) {
        (true, _) => b"NaN",
        (false, false) => b"inf",
        (false, true) => b"-inf",
    });
}

/// Ryū's text of a finite value (`-1.5e-7`, `123.0`, `0.001`) laid out without an exponent
/// and without a fraction of zeros, as `Display` does; `(m, k)`: its magnitude is m × 2^k.
fn lay_out(out: &mut Vec<u8>, text: &str, (m, k): (u64, i32)) {
    let text = text.as_bytes();
    if !may_be_midpoint(m, k) && !text.contains(&b'e') {
        // Ryū's decimal form is `Display`'s but for an integer's ".0": most values.
        out.extend_from_slice(text.strip_suffix(b".0").unwrap_or(text));
        return;
    }
    let (negative, text) = match text.split_first() {
        Some((b'-', rest)) => (true, rest),
        _ => (false, text),
    };
    let (mantissa, exponent) = match text.iter().position(|&c| c == b'e') {
        Some(at) => (&text[..at], parse_exponent(&text[at + 1..])),
        None => (text, 0),
    };
    // The significant digits, and where the decimal point falls among them: the value is
    // 0.DIGITS × 10^point.
    let mut digits = [0u8; 32];
    let (mut n, mut point, mut before_point) = (0usize, exponent, true);
    for &c in mantissa {
        match c {
            b'.' => before_point = false,
            b'0' if n == 0 => {
                // A leading zero: after the point it moves the point one place left.
                if !before_point {
                    point -= 1;
                }
            }
            _ => {
                digits[n] = c;
                n += 1;
                if before_point {
                    point += 1;
                }
            }
        }
    }
    while n > 0 && digits[n - 1] == b'0' {
        n -= 1;
    }
    // Ryū took the lower of two candidates exactly as near: the standard library takes the
    // upper (the last digit plus one, carried).
    let value = digits[..n]
        .iter()
        .fold(0u64, |d, &c| d * 10 + u64::from(c - b'0'));
    if n > 0 && equals_decimal(m, k, value * 10 + 5, point - n as i32 - 1) {
        let mut at = n;
        loop {
            if at == 0 {
                digits.copy_within(0..n, 1);
                digits[0] = b'1';
                n += 1;
                point += 1;
                break;
            }
            at -= 1;
            if digits[at] == b'9' {
                digits[at] = b'0';
            } else {
                digits[at] += 1;
                break;
            }
        }
        while digits[n - 1] == b'0' {
            n -= 1;
        }
    }
    if negative {
        out.push(b'-');
    }
    if n == 0 {
        out.push(b'0');
        return;
    }
    let digits = &digits[..n];
    if point <= 0 {
        out.extend_from_slice(b"0.");
        out.extend(std::iter::repeat_n(b'0', point.unsigned_abs() as usize));
        out.extend_from_slice(digits);
    } else if (point as usize) < n {
        let (int, frac) = digits.split_at(point as usize);
        out.extend_from_slice(int);
        out.push(b'.');
        out.extend_from_slice(frac);
    } else {
        out.extend_from_slice(digits);
        out.extend(std::iter::repeat_n(b'0', point as usize - n));
    }
}

/// Whether m × 2^k can be the midpoint of two decimals of at most 18 digits: its odd part
/// t = m' × 5^-K (K = k + trailing zeros of m, when negative) must fit in a u64, so K > -28.
fn may_be_midpoint(m: u64, k: i32) -> bool {
    m != 0 && k + m.trailing_zeros() as i32 > -28
}

/// Whether m × 2^k is exactly t × 10^s, for an odd t (a decimal that ends in 5).
fn equals_decimal(m: u64, k: i32, t: u64, s: i32) -> bool {
    if m == 0 {
        return false;
    }
    // t × 2^s × 5^s with t and 5^s odd: the powers of two must be the same, then the odd parts.
    let zeros = m.trailing_zeros();
    if k + zeros as i32 != s {
        return false;
    }
    let odd = u128::from(m >> zeros);
    let fives = |e: i32| 5u128.checked_pow(e.unsigned_abs());
    if s >= 0 {
        fives(s).and_then(|p| p.checked_mul(u128::from(t))) == Some(odd)
    } else {
        fives(s).and_then(|p| p.checked_mul(odd)) == Some(u128::from(t))
    }
}

/// The exponent after Ryū's `e`: an optional `-` and decimal digits.
fn parse_exponent(text: &[u8]) -> i32 {
    let (sign, digits) = match text.split_first() {
        Some((b'-', rest)) => (-1, rest),
        _ => (1, text),
    };
    sign * digits
        .iter()
        .fold(0i32, |e, &d| e * 10 + i32::from(d - b'0'))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f32_text(v: f32) -> String {
        let mut out = Vec::new();
        push_f32(&mut out, v);
        String::from_utf8(out).unwrap()
    }

    fn f64_text(v: f64) -> String {
        let mut out = Vec::new();
        push_f64(&mut out, v);
        String::from_utf8(out).unwrap()
    }

    /// xorshift64*: the same values on every run.
    fn bits(seed: u64) -> impl Iterator<Item = u64> {
        let mut s = seed;
        std::iter::from_fn(move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            Some(s.wrapping_mul(0x2545_f491_4f6c_dd1d))
        })
    }

    #[test]
    fn edge_values_read_as_display_writes_them() {
        let f32s = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            0.5,
            10.0,
            1e-7,
            -1.5e-7,
            123_456_790.0,
            1e20,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            f32::EPSILON,
            f32::from_bits(1),
            f32::from_bits(0x8000_0001),
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for v in f32s {
            assert_eq!(f32_text(v), format!("{v}"), "bits {:#010x}", v.to_bits());
        }
        let f64s = [
            0.0,
            -0.0,
            2.5,
            1e-300,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            0.1 + 0.2,
            f64::NAN,
            f64::NEG_INFINITY,
        ];
        for v in f64s {
            assert_eq!(f64_text(v), format!("{v}"), "bits {:#018x}", v.to_bits());
        }
        for e in -45..=38 {
            for m in [1.0f32, 1.25, 9.999_999] {
                let v = m * 10f32.powi(e);
                assert_eq!(f32_text(v), format!("{v}"), "bits {:#010x}", v.to_bits());
            }
        }
    }

    #[test]
    fn random_bit_patterns_read_as_display_writes_them() {
        for b in bits(0x9e37_79b9_7f4a_7c15).take(300_000) {
            let v = f32::from_bits(b as u32);
            assert_eq!(f32_text(v), format!("{v}"), "bits {:#010x}", v.to_bits());
            let v = f64::from_bits(b);
            assert_eq!(f64_text(v), format!("{v}"), "bits {:#018x}", v.to_bits());
        }
    }

    #[test]
    fn every_f32_of_a_stride_across_the_range_reads_as_display_writes_it() {
        // Every exponent and sign, 2^32 / 4099 ≈ 1.05 M patterns.
        for b in (0..=u32::MAX).step_by(4099) {
            let v = f32::from_bits(b);
            assert_eq!(f32_text(v), format!("{v}"), "bits {b:#010x}");
        }
    }

    #[test]
    fn coordinates_of_a_scene_read_as_display_writes_them() {
        // The values points3D.txt holds most: a few units with 7 significant digits.
        for b in bits(7).take(300_000) {
            let v = (b >> 40) as f32 / (1u64 << 20) as f32 - 8.0;
            assert_eq!(f32_text(v), format!("{v}"));
        }
    }

    #[test]
    fn integers_read_as_display_writes_them() {
        for v in [0, 1, 9, 10, 99, 100, 1_000_000, u64::MAX] {
            let mut out = Vec::new();
            push_u64(&mut out, v);
            assert_eq!(String::from_utf8(out).unwrap(), v.to_string());
        }
    }
}
