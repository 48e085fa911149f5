//! A process's memory figures from Linux's `/proc/<pid>/status`: the
//! resident set (`VmRSS`) and its high-water mark (`VmHWM`), for the bench,
//! the soak and the memory tests. One parser, pure, for all of them.

/// Resident set size now.
pub const RESIDENT: &str = "VmRSS";
/// Highest resident set size so far.
pub const PEAK_RESIDENT: &str = "VmHWM";

/// The value of `field` (`VmRSS`, `VmHWM`, ...) in the text of a
/// `/proc/<pid>/status` file, KiB.
pub fn status_kib(status: &str, field: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|line| line.strip_prefix(field)?.strip_prefix(':'))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// `field` of process `pid` (`None`: this process), KiB; `None` when the
/// process is gone or the system has no such file (not Linux).
pub fn process_kib(pid: Option<u32>, field: &str) -> Option<u64> {
    let path = match pid {
        Some(pid) => format!("/proc/{pid}/status"),
        None => "/proc/self/status".to_string(),
    };
    status_kib(&std::fs::read_to_string(path).ok()?, field)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_read_by_exact_name_in_kib() {
        let status = "Name:\tperception-serv\nVmPeak:\t 2000000 kB\nVmHWM:\t  715000 kB\n\
                      VmRSS:\t  228000 kB\nVmRSSx:\t1 kB\n";
        assert_eq!(status_kib(status, RESIDENT), Some(228_000));
        assert_eq!(status_kib(status, PEAK_RESIDENT), Some(715_000));
        assert_eq!(status_kib(status, "VmSwap"), None);
        assert_eq!(status_kib("VmRSS:\tlots kB\n", RESIDENT), None);
        assert_eq!(status_kib("", RESIDENT), None);
    }

    #[test]
    fn this_process_has_a_resident_set_below_its_peak() {
        let now = process_kib(None, RESIDENT).expect("Linux /proc");
        let peak = process_kib(None, PEAK_RESIDENT).expect("Linux /proc");
        assert!(now > 0 && now <= peak, "{now} > {peak}");
        assert_eq!(process_kib(Some(u32::MAX), RESIDENT), None);
    }
}
