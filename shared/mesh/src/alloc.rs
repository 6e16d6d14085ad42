//! A global allocator that counts: the control processes install it, their heartbeats carry
//! the count, and a scenario assertion (`no_allocations_between`) checks that a steady loop
//! makes no heap allocation (an allocation can take a lock or a page fault: unbounded time).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static TRANSPORT: AtomicU64 = AtomicU64::new(0);

std::thread_local! {
    /// Set while this thread is inside iceoryx2's send or receive (const: no lazy set-up,
    /// no destructor, so reading it from the allocator allocates nothing).
    static IN_TRANSPORT: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if IN_TRANSPORT.with(|t| t.get()) {
        TRANSPORT.fetch_add(1, Ordering::Relaxed);
    } else {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

/// Runs `f` (a call into iceoryx2) with its allocations counted apart: iceoryx2 0.10 makes one
/// per loaned sample (the `Rc` of its `ChunkMutSharedState`), which is not ours to remove.
pub fn transport<R>(f: impl FnOnce() -> R) -> R {
    /// Puts the flag back as it was, however `f` ends (a panic included).
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            let was = self.0;
            IN_TRANSPORT.with(|t| t.set(was));
        }
    }
    let _restore = Restore(IN_TRANSPORT.with(|t| t.replace(true)));
    f()
}

/// Allocations made inside iceoryx2 since start.
pub fn transport_allocations() -> u64 {
    TRANSPORT.load(Ordering::Relaxed)
}

/// The system allocator, counting every allocation and reallocation.
pub struct CountingAlloc;

// SAFETY: every call is passed unchanged to the system allocator, which upholds the
// GlobalAlloc contract; the counter is a relaxed atomic and allocates nothing.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's layout is passed on as it came.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: ptr and layout come from this allocator (the System one underneath).
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations so far outside iceoryx2, or 0 if this process does not count them.
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Installs the counting allocator in the binary that invokes it (once, at top level).
#[macro_export]
macro_rules! count_allocations {
    () => {
        #[global_allocator]
        static QOLO_COUNTING_ALLOC: $crate::alloc::CountingAlloc = $crate::alloc::CountingAlloc;
    };
}
