//! Process-wide allocator tuning, here because it needs `unsafe` and this crate is the
//! only one allowed to hold it.

/// Keeps freed memory in the heap instead of handing it back to the system: large
/// buffers freed and allocated again every training step otherwise come from fresh mmaps
/// each time, and their page faults (and TLB shootdowns on unmap) cost a tenth or more of
/// a step. Call it once, early in `main`, before any thread starts. Does nothing outside
/// glibc.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub fn keep_freed_memory() {
    use std::os::raw::c_int;
    // glibc's <malloc.h>.
    const M_TRIM_THRESHOLD: c_int = -1;
    const M_MMAP_THRESHOLD: c_int = -3;
    extern "C" {
        fn mallopt(param: c_int, value: c_int) -> c_int;
    }
    // SAFETY: mallopt only changes glibc's allocation thresholds; no allocation is live
    // across the call in a way these settings could invalidate.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Keeps freed memory in the heap; a no-op outside glibc.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}
