//! A global allocator that keeps freed large blocks for reuse: the training step's tensors.
//!
//! Why: burn's `flex` backend gives every tensor a fresh buffer, and one training step at the
//! official sizes allocates ~11 GB of them (163,840 (point, neighbour) rows × 256–512 channels).
//! glibc serves allocations above its mmap threshold (≤ 32 MiB) with a fresh `mmap` and returns
//! them with `munmap`, so every tensor pays the kernel's page faults and zeroing again: measured
//! on `cargo bench --bench train` (encoder forward + backward), 51.6 s, of which two thirds were
//! system time (README "Training speed"). PyTorch's step does not pay this; its CPU tensors are
//! far fewer. This allocator is the smallest fix that keeps burn unchanged: blocks of at least
//! [`LARGE`] bytes are rounded up to a 2 MiB class, mapped with transparent huge pages, and on
//! free kept in a per-class list (up to [`CACHE_LIMIT`] bytes in all) for the next allocation of
//! the same class. A step's shapes repeat every step, so after the first one nearly every large
//! allocation is a reuse. When the cache is full, a freed block pushes out the blocks of the
//! least recently used other classes: shapes that stopped coming (validation's batches, a
//! bench's earlier rows, a learned run's other phase) must not hold the space the step needs. Smaller blocks, and any alignment above a page, go to the system
//! allocator unchanged.
//!
//! Binaries that train or run the policy declare it (`#[global_allocator]`); the library never
//! installs it by itself.

use std::alloc::{GlobalAlloc, Layout, System};
use std::ptr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Blocks of at least this many bytes are ours; smaller ones the system allocator's.
pub const LARGE: usize = 1 << 20;
/// Size classes: multiples of a transparent huge page.
const CLASS: usize = 2 << 20;
/// At most this many free bytes are kept; beyond it the least recently used classes' blocks are
/// unmapped (or the freed block itself, when no other class holds any).
pub const CACHE_LIMIT: usize = 4 << 30;
/// Distinct size classes tracked at once (a step has a few dozen large shapes).
const SLOTS: usize = 256;
const PAGE: usize = 4096;

/// The free list of one size class, threaded through the blocks' first bytes.
#[derive(Clone, Copy)]
struct Slot {
    class_bytes: usize,
    head: *mut u8,
    /// `Free::tick` when a block of this class was last taken or kept.
    used: u64,
}

struct Free {
    slots: [Slot; SLOTS],
    cached_bytes: usize,
    tick: u64,
}

// The raw pointers are blocks this allocator owns exclusively; the mutex serializes them.
unsafe impl Send for Free {}

static FREE: Mutex<Free> = Mutex::new(Free {
    slots: [Slot {
        class_bytes: 0,
        head: ptr::null_mut(),
        used: 0,
    }; SLOTS],
    cached_bytes: 0,
    tick: 0,
});

/// The allocator; declare it with `#[global_allocator] static A: BlockCache = BlockCache;`.
pub struct BlockCache;

static SYSTEM_ONLY: AtomicBool = AtomicBool::new(false);

/// Sends every allocation to the system allocator from now on, as if no cache were declared:
/// the "before" of a benchmark. Call it first thing in `main`, before any block of [`LARGE`]
/// bytes exists (a block is returned the way it was allocated, decided by its layout and this
/// switch).
pub fn use_system_only() {
    SYSTEM_ONLY.store(true, Ordering::Relaxed);
}

fn is_large(layout: &Layout) -> bool {
    layout.size() >= LARGE && layout.align() <= PAGE && !SYSTEM_ONLY.load(Ordering::Relaxed)
}

fn class_of(size: usize) -> usize {
    size.div_ceil(CLASS) * CLASS
}

/// Free bytes the cache holds now (for tests and benches).
pub fn cached_bytes() -> usize {
    lock().cached_bytes
}

static MAPPED: AtomicUsize = AtomicUsize::new(0);
static UNMAPPED: AtomicUsize = AtomicUsize::new(0);

/// Bytes mapped fresh and bytes returned to the kernel so far (for benches: after the first
/// step, a step that maps nothing new reuses every block).
pub fn traffic() -> (usize, usize) {
    (
        MAPPED.load(Ordering::Relaxed),
        UNMAPPED.load(Ordering::Relaxed),
    )
}

fn lock() -> std::sync::MutexGuard<'static, Free> {
    // No code holding the lock can panic, but a poisoned lock must not abort an allocation.
    FREE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A cached block of `class_bytes`, if one is free.
fn take(class_bytes: usize) -> Option<*mut u8> {
    let mut free = lock();
    let slot = free
        .slots
        .iter_mut()
        .find(|s| s.class_bytes == class_bytes && !s.head.is_null())?;
    let block = slot.head;
    // SAFETY: a listed block is ours, at least CLASS bytes, its first word the next pointer.
    slot.head = unsafe { block.cast::<*mut u8>().read() };
    free.tick += 1;
    let tick = free.tick;
    if let Some(slot) = free.slots.iter_mut().find(|s| s.class_bytes == class_bytes) {
        slot.used = tick;
    }
    free.cached_bytes -= class_bytes;
    Some(block)
}

/// Unmaps the cached blocks of the least recently used classes other than `class_bytes` until
/// `class_bytes` more fit under the limit; false if they cannot.
fn make_room(free: &mut Free, class_bytes: usize) -> bool {
    while free.cached_bytes + class_bytes > CACHE_LIMIT {
        let Some(victim) = free
            .slots
            .iter_mut()
            .filter(|s| !s.head.is_null() && s.class_bytes != class_bytes)
            .min_by_key(|s| s.used)
        else {
            return false;
        };
        let block = victim.head;
        let bytes = victim.class_bytes;
        // SAFETY: a listed block is ours, its first word the next pointer.
        victim.head = unsafe { block.cast::<*mut u8>().read() };
        free.cached_bytes -= bytes;
        unmap(block, bytes);
    }
    true
}

/// Keeps `block` for reuse; false when it cannot be kept (the caller unmaps it).
fn keep(block: *mut u8, class_bytes: usize) -> bool {
    let mut free = lock();
    if class_bytes > CACHE_LIMIT || !make_room(&mut free, class_bytes) {
        return false;
    }
    free.tick += 1;
    let tick = free.tick;
    let Some(slot) = free
        .slots
        .iter()
        .position(|s| s.class_bytes == class_bytes)
        .or_else(|| free.slots.iter().position(|s| s.head.is_null()))
    else {
        return false;
    };
    let slot = &mut free.slots[slot];
    slot.class_bytes = class_bytes;
    slot.used = tick;
    // SAFETY: the block is ours and unused; its first word now links the list.
    unsafe { block.cast::<*mut u8>().write(slot.head) };
    slot.head = block;
    free.cached_bytes += class_bytes;
    true
}

fn map(class_bytes: usize) -> *mut u8 {
    // SAFETY: an anonymous private mapping; no file, no existing memory is touched.
    let p = unsafe {
        libc::mmap(
            ptr::null_mut(),
            class_bytes,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        )
    };
    if p == libc::MAP_FAILED {
        return ptr::null_mut();
    }
    MAPPED.fetch_add(class_bytes, Ordering::Relaxed);
    // Huge pages: 512x fewer faults on first touch. Advice only; a refusal changes nothing.
    // SAFETY: the range is the mapping just made.
    unsafe { libc::madvise(p, class_bytes, libc::MADV_HUGEPAGE) };
    p.cast()
}

fn unmap(block: *mut u8, class_bytes: usize) {
    // SAFETY: `block` is a mapping of `class_bytes` made by `map` and no longer used.
    unsafe { libc::munmap(block.cast(), class_bytes) };
    UNMAPPED.fetch_add(class_bytes, Ordering::Relaxed);
}

unsafe impl GlobalAlloc for BlockCache {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !is_large(&layout) {
            // SAFETY: forwarded unchanged.
            return unsafe { System.alloc(layout) };
        }
        let class_bytes = class_of(layout.size());
        take(class_bytes).unwrap_or_else(|| map(class_bytes))
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !is_large(&layout) {
            // SAFETY: forwarded unchanged.
            return unsafe { System.alloc_zeroed(layout) };
        }
        let class_bytes = class_of(layout.size());
        match take(class_bytes) {
            Some(block) => {
                // SAFETY: the block holds at least `layout.size()` bytes.
                unsafe { ptr::write_bytes(block, 0, layout.size()) };
                block
            }
            None => map(class_bytes), // fresh anonymous pages are zero
        }
    }

    unsafe fn dealloc(&self, block: *mut u8, layout: Layout) {
        if !is_large(&layout) {
            // SAFETY: allocated by System with this layout (`alloc` routes by layout alone).
            return unsafe { System.dealloc(block, layout) };
        }
        let class_bytes = class_of(layout.size());
        if !keep(block, class_bytes) {
            unmap(block, class_bytes);
        }
    }

    unsafe fn realloc(&self, block: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller guarantees a valid size and alignment for the new layout.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        match (is_large(&layout), is_large(&new_layout)) {
            // SAFETY: forwarded unchanged.
            (false, false) => unsafe { System.realloc(block, layout, new_size) },
            (true, true) if class_of(layout.size()) == class_of(new_size) => block,
            _ => {
                // SAFETY: a fresh block of the new layout; the old one is valid for its size.
                unsafe {
                    let moved = self.alloc(new_layout);
                    if !moved.is_null() {
                        ptr::copy_nonoverlapping(block, moved, layout.size().min(new_size));
                        self.dealloc(block, layout);
                    }
                    moved
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The tests call the allocator directly (the test binary keeps the system allocator), each
    // with its own size classes, one at a time (eviction reaches every class).
    static SERIAL: Mutex<()> = Mutex::new(());

    fn serial() -> std::sync::MutexGuard<'static, ()> {
        SERIAL.lock().unwrap_or_else(|e| e.into_inner())
    }

    #[test]
    fn a_freed_block_is_reused_for_the_same_class_and_zeroed_on_request() {
        let _one = serial();
        let a = BlockCache;
        let layout = Layout::from_size_align(3 * CLASS + 5, 64).unwrap();
        unsafe {
            let p = a.alloc(layout);
            assert!(!p.is_null() && (p as usize).is_multiple_of(PAGE));
            ptr::write_bytes(p, 0xAB, layout.size());
            a.dealloc(p, layout);
            // Another size in the same 2 MiB class gets the same block back.
            let same = Layout::from_size_align(3 * CLASS + 1000, 8).unwrap();
            let q = a.alloc_zeroed(same);
            assert_eq!(q, p);
            let bytes = std::slice::from_raw_parts(q, same.size());
            assert!(bytes.iter().all(|&b| b == 0));
            a.dealloc(q, same);
        }
    }

    #[test]
    fn realloc_keeps_the_contents_across_classes_and_small_blocks() {
        let _one = serial();
        let a = BlockCache;
        unsafe {
            let small = Layout::from_size_align(1000, 8).unwrap();
            let p = a.alloc(small);
            for i in 0..1000 {
                *p.add(i) = i as u8;
            }
            // small -> large (5 MiB class) -> larger (7 MiB) -> small again
            let p = a.realloc(p, small, 5 * CLASS - 7);
            let l5 = Layout::from_size_align(5 * CLASS - 7, 8).unwrap();
            let p = a.realloc(p, l5, 7 * CLASS - 9);
            let l7 = Layout::from_size_align(7 * CLASS - 9, 8).unwrap();
            let p = a.realloc(p, l7, 500);
            for i in 0..500 {
                assert_eq!(*p.add(i), i as u8);
            }
            a.dealloc(p, Layout::from_size_align(500, 8).unwrap());
        }
    }

    #[test]
    fn blocks_beyond_the_cache_limit_are_unmapped_not_kept() {
        let _one = serial();
        let a = BlockCache;
        // Each block is its own class; freeing them all can keep at most CACHE_LIMIT bytes.
        let layout = Layout::from_size_align(CACHE_LIMIT / 2 + CLASS * 11, 8).unwrap();
        unsafe {
            let p = a.alloc(layout);
            let q = a.alloc(layout);
            assert!(!p.is_null() && !q.is_null() && p != q);
            a.dealloc(p, layout);
            a.dealloc(q, layout); // beyond the limit: unmapped
            assert!(cached_bytes() <= CACHE_LIMIT);
            let r = a.alloc(layout);
            assert_eq!(r, p, "the kept block is reused");
            a.dealloc(r, layout);
        }
    }

    #[test]
    fn a_full_cache_gives_way_to_the_most_recent_class() {
        let _one = serial();
        let a = BlockCache;
        let old = Layout::from_size_align(CACHE_LIMIT / 2 + CLASS * 13, 8).unwrap();
        let new = Layout::from_size_align(CACHE_LIMIT / 2 + CLASS * 17, 8).unwrap();
        unsafe {
            let p = a.alloc(old);
            let q = a.alloc(new);
            assert!(!p.is_null() && !q.is_null());
            a.dealloc(p, old);
            let (_, unmapped0) = traffic();
            // Both do not fit: the older class's block goes, the newly freed one stays.
            a.dealloc(q, new);
            let (_, unmapped) = traffic();
            assert!(unmapped - unmapped0 >= class_of(old.size()));
            assert!(cached_bytes() <= CACHE_LIMIT);
            let r = a.alloc(new);
            assert_eq!(r, q, "the most recent class is kept");
            a.dealloc(r, new);
        }
    }
}
