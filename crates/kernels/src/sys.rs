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

/// The system allocator, counting what each thread holds, and refusing any single request above a cap: the fuzz
/// tests install it as their binary's `#[global_allocator]` to assert that a reader's memory per input is bounded,
/// and so that a length field read from a hostile file fails as a refused allocation rather than as the machine
/// running out of memory.
pub struct TrackingAllocator {
    largest: usize,
}

std::thread_local! {
    // Plain `Cell`s without destructors: their thread-locals are static storage that allocates nothing, so the
    // allocator may touch them from inside an allocation.
    static HELD: std::cell::Cell<isize> = const { std::cell::Cell::new(0) };
    static PEAK: std::cell::Cell<isize> = const { std::cell::Cell::new(0) };
}

impl TrackingAllocator {
    /// An allocator that refuses any one request larger than `largest` bytes.
    pub const fn new(largest: usize) -> Self {
        Self { largest }
    }

    fn grew(bytes: usize) {
        // `try_with` because a thread's locals may already be gone while its last destructors free memory.
        let _ = HELD.try_with(|held| {
            let now = held.get().saturating_add(bytes as isize);
            held.set(now);
            let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
        });
    }

    fn shrank(bytes: usize) {
        let _ = HELD.try_with(|held| held.set(held.get().saturating_sub(bytes as isize)));
    }
}

/// Runs `f` and returns its result with the most memory the calling thread held during it beyond what it held at
/// the start, in bytes. Memory that another thread allocates is not counted (readers run on the caller's thread);
/// without a [`TrackingAllocator`] installed the peak reads 0.
pub fn peak_bytes_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let start = HELD.with(|held| held.get());
    PEAK.with(|peak| peak.set(start));
    let result = f();
    let peak = PEAK.with(|peak| peak.get());
    (result, peak.saturating_sub(start).max(0) as usize)
}

// SAFETY: every method forwards to `std::alloc::System` with the caller's own layout and pointer, so the pointers
// returned and freed are exactly the system allocator's; refusing a request returns null, which `GlobalAlloc`
// allows. The bookkeeping touches only destructor-free thread-locals, which never allocate.
unsafe impl std::alloc::GlobalAlloc for TrackingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        if layout.size() > self.largest {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract for `alloc` (a non-zero-size layout) is passed on unchanged.
        let ptr = unsafe { std::alloc::System.alloc(layout) };
        if !ptr.is_null() {
            Self::grew(layout.size());
        }
        ptr
    }

    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        if layout.size() > self.largest {
            return std::ptr::null_mut();
        }
        // SAFETY: as for `alloc`.
        let ptr = unsafe { std::alloc::System.alloc_zeroed(layout) };
        if !ptr.is_null() {
            Self::grew(layout.size());
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        Self::shrank(layout.size());
        // SAFETY: `ptr` came from this allocator, hence from `System`, with this layout (the caller's contract).
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        if new_size > self.largest {
            return std::ptr::null_mut();
        }
        // SAFETY: `ptr` and `layout` are the caller's, from this allocator and so from `System`; `new_size` is
        // the caller's valid size.
        let new = unsafe { std::alloc::System.realloc(ptr, layout, new_size) };
        if !new.is_null() {
            Self::shrank(layout.size());
            Self::grew(new_size);
        }
        new
    }
}
