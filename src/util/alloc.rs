//! Allocator tuning for the command-line tools.
//!
//! The eigensolver allocates and frees tall temporaries (n × 8 … n × 40 doubles, tens of MB).
//! glibc serves blocks that large with fresh `mmap`s, so every one is page-faulted and zeroed by
//! the kernel again: about 15% of the eigensolve time at 139k vertices. Turning `mmap`
//! allocation off keeps freed memory in the heap for reuse. The library never calls this; the
//! binaries do, at startup.

/// Serve all allocations from the heap so freed memory is reused (glibc only; a no-op elsewhere).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_MAX: i32 = -4;
        // SAFETY: mallopt only changes allocator parameters; called before any threads start.
        unsafe {
            mallopt(M_MMAP_MAX, 0);
            mallopt(M_TRIM_THRESHOLD, i32::MAX);
        }
    }
}

/// The process's peak resident memory in MiB (`VmHWM` of `/proc/self/status`; `None` where
/// that does not exist).
pub fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// Minor page faults of the process so far (`minflt` of `/proc/self/stat`; `None` where that
/// does not exist): each is a first touch of a fresh page, zeroed by the kernel.
pub fn minor_faults() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesized command name: state is the 3rd field, minflt the 10th.
    let rest = &s[s.rfind(')')? + 2..];
    rest.split_whitespace().nth(7)?.parse().ok()
}
