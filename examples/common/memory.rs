//! This process's memory from `/proc/self/status` (Linux), for the examples that report it;
//! included by path, like the noise of `tests/it/common/noise.rs`.

/// VmHWM (peak resident) and VmRSS (resident now) of this process in KiB; 0 where unknown.
pub fn memory_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

/// Resets VmHWM to the current RSS (`5` to clear_refs); false where the kernel does not allow it.
#[allow(dead_code)] // not every example that includes this file resets the peak
pub fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}
