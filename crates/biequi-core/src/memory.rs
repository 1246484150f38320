//! What a long-running process keeps resident between registrations, and the one setting that bounds it.
//!
//! On glibc the buffers a registration frees stay in malloc's per-thread arenas. Under glibc's defaults
//! 115–150 MB stay resident between calls and drift up as the arenas add heaps (`soak` example, 1,000
//! calls: +26.5 %), while the memory in use stays at 11 MB (`mallinfo2`). glibc raises its trim threshold
//! with its dynamic mmap threshold, to up to 64 MB, so a per-thread heap (64 MB at most) never shrinks.
//! [`limit_retained_memory`] fixes both thresholds: 53 MB stay resident, flat over the soak (−0.8 %), for
//! about 3 % more CPU time (page faults; an mmap threshold of 1 MB alone keeps 48 MB for about 18 %).
//! `biequi eval` calls it; a single `register` gains nothing from it. A library cannot choose for its host,
//! so embedders call it themselves or set the same values in the environment, which also serves Python:
//! `MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1048576`.

/// Allocations at least this large (bytes) are mapped on their own and unmapped when freed.
pub const MMAP_THRESHOLD: usize = 32 << 20;

/// Free memory at the top of a heap beyond this (bytes) goes back to the system.
pub const TRIM_THRESHOLD: usize = 1 << 20;

/// Fix glibc's mmap and trim thresholds at [`MMAP_THRESHOLD`] and [`TRIM_THRESHOLD`] for the whole process
/// (the module docs say why), unless the environment already sets either (`MALLOC_MMAP_THRESHOLD_`,
/// `MALLOC_TRIM_THRESHOLD_`, which then stay as they are). Call once at start-up. Returns whether the
/// thresholds were set: false with other C libraries or allocators, where nothing is changed.
pub fn limit_retained_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_some() || std::env::var_os("MALLOC_TRIM_THRESHOLD_").is_some()
        {
            return false;
        }
        // SAFETY: mallopt only changes glibc's allocation parameters; it takes the arena lock itself.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD as libc::c_int) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn sets_the_thresholds_on_glibc() {
        // Set unless the environment running the tests already sets a threshold.
        assert_eq!(
            super::limit_retained_memory(),
            std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_none()
                && std::env::var_os("MALLOC_TRIM_THRESHOLD_").is_none()
        );
    }
}
