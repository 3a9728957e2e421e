//! Memory the process freed but the allocator keeps.

/// Hands the pages freed so far back to the system. glibc's allocator keeps freed memory in its
/// heaps for reuse (and after a large free raises its threshold for mapping allocations apart),
/// so what the builds of a model's sessions freed stayed resident for the whole run: full fp32
/// model, Zen 4 EPYC, 2.3 GiB after a first open without this against 0.07 GiB with it, 3.3
/// against 2.9 GiB after an open without the cache (`examples/open_time.rs`).
pub fn release_freed() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim takes no pointers; it only returns free pages to the kernel.
    unsafe {
        libc::malloc_trim(0);
    }
}
