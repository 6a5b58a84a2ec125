//! The two C library calls moldy makes beyond the standard library, behind safe functions, so that its `unsafe`
//! stays in this crate.

/// Sets glibc malloc's thresholds: blocks below `mmap_threshold` bytes come from its heaps, and freed heap tops
/// are trimmed only past `trim_threshold`. Nothing happens off glibc.
pub fn malloc_thresholds(mmap_threshold: i32, trim_threshold: i32) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's malloc.h parameter numbers.
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: mallopt only changes the allocator's thresholds; any value is valid for these two.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, mmap_threshold);
            mallopt(M_TRIM_THRESHOLD, trim_threshold);
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = (mmap_threshold, trim_threshold);
}

/// Ends the process at once with `code`, running no destructors and no `atexit` handlers (C's `_exit`): for a
/// second Ctrl-C while other threads are still inside a library whose static destructors must not run under them.
pub fn exit_now(code: i32) -> ! {
    #[cfg(unix)]
    {
        extern "C" {
            fn _exit(code: i32) -> !;
        }
        // SAFETY: `_exit` takes no pointers and never returns.
        unsafe { _exit(code) }
    }
    #[cfg(not(unix))]
    std::process::exit(code)
}
