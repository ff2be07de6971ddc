//! Shared test helpers: the bundled Panda, a deterministic PRNG, random states.
#![allow(dead_code)]

pub mod books_oracle;
pub mod hand_panda;

use nsb_core::model::{Model, VecN, DOF};

/// The Panda shipped in `assets/panda`.
pub fn panda() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    nsb_core::urdf::model_from_urdf_file(path, "panda_hand_tcp").expect("bundled Panda loads")
}

/// splitmix64: small, deterministic, good enough for test states.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    /// A configuration inside the joint limits (with a margin of 5% of each range).
    pub fn configuration(&mut self, model: &Model) -> VecN {
        VecN::from_fn(|i, _| {
            let (lo, hi) = (model.joints[i].lower, model.joints[i].upper);
            let margin = 0.05 * (hi - lo);
            self.range(lo + margin, hi - margin)
        })
    }
    pub fn vector(&mut self, scale: f64) -> VecN {
        VecN::from_fn(|_, _| self.range(-scale, scale))
    }
}

pub const N: usize = DOF;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Wraps the system allocator and counts `alloc`, `alloc_zeroed` and `realloc` calls, per
/// thread: a test counts what its own thread allocates, so libtest's other threads (its
/// timing and output machinery, busy on a loaded machine) never show up in the count. A test
/// binary installs it with `#[global_allocator] static GLOBAL: common::Counting = common::Counting;`.
pub struct Counting;

thread_local! {
    // `const` initialised and without a destructor: reading it never allocates (which would
    // recurse into the allocator) and works during thread teardown.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// Every thread's allocation calls together (for a test binary without libtest's threads,
/// `harness = false`, where the pool threads of the code under test must be counted too).
static ALL_THREADS: AtomicUsize = AtomicUsize::new(0);

fn count_one() {
    let _ = ALLOCATIONS.try_with(|count| count.set(count.get() + 1));
    ALL_THREADS.fetch_add(1, Ordering::Relaxed);
}

/// The number of allocation calls all threads of the process have made so far.
pub fn allocations_all_threads() -> usize {
    ALL_THREADS.load(Ordering::SeqCst)
}

/// The number of allocation calls this thread has made so far.
pub fn allocations() -> usize {
    ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_one();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}
