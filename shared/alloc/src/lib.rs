//! The allocator of the project's processes: the system allocator, asking the kernel
//! for transparent huge pages (2 MiB) on the blocks of [`HUGE_BLOCK`] bytes or more.
//!
//! **Why.** The mapping pipeline works on whole images: a 2048x2048 pair to a DEM
//! allocates about 300 MB of fresh buffers (disparities, refinement fields, points, the
//! raster's sort), and with 4 KiB pages the kernel takes about 93,000 page faults to
//! back them, a tenth of the pipeline's processor time. Linux backs anonymous memory
//! with 2 MiB pages only where a process asks (`/sys/kernel/mm/transparent_hugepage/enabled`
//! is `madvise` on most distributions, this project's machines among them), and glibc's
//! `malloc` asks only when started with `GLIBC_TUNABLES=glibc.malloc.hugetlb=1`. With the
//! advice the same run takes about 30,000 faults, and `vap map dem` on the default pair
//! is 0.1-0.2 s faster on two cores (docs/mapping.md has the figures).
//!
//! **What it does.** Every call is the system allocator's (`std::alloc::System`); after
//! an allocation or a reallocation of [`HUGE_BLOCK`] bytes or more, the whole 2 MiB pages
//! inside the block are advised `MADV_HUGEPAGE` ([`huge_range`]). The advice never
//! changes a block's contents or its size, and the kernel is free to ignore it (`never`
//! in the setting, no free huge page); a failed `madvise` is ignored likewise. Small
//! blocks, the most of them, are not touched. On other systems than Linux it is the
//! system allocator alone.
//!
//! A binary opts in with
//!
//! ```text
//! #[global_allocator]
//! static ALLOCATOR: vap_alloc::HugePages = vap_alloc::HugePages;
//! ```

use std::alloc::{GlobalAlloc, Layout, System};

/// The size of a transparent huge page on x86-64 and most aarch64 kernels.
pub const HUGE_PAGE: usize = 2 << 20;

/// Blocks of this size or more are advised: two huge pages, so at least one whole page
/// lies inside the block whatever its alignment.
pub const HUGE_BLOCK: usize = 2 * HUGE_PAGE;

/// The system allocator with huge pages advised on large blocks (module documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct HugePages;

/// The whole huge pages inside the block `[start, start + size)`, as `(first, len)` in
/// bytes; `None` when the block is smaller than [`HUGE_BLOCK`] or holds no whole page.
pub fn huge_range(start: usize, size: usize) -> Option<(usize, usize)> {
    if size < HUGE_BLOCK {
        return None;
    }
    let first = start.checked_next_multiple_of(HUGE_PAGE)?;
    let end = start.checked_add(size)? / HUGE_PAGE * HUGE_PAGE;
    (end > first).then(|| (first, end - first))
}

fn advise(block: *mut u8, size: usize) {
    if block.is_null() {
        return;
    }
    #[cfg(target_os = "linux")]
    if let Some((first, len)) = huge_range(block as usize, size) {
        // SAFETY: `[first, first + len)` lies inside the block just allocated, which this
        // process owns; `MADV_HUGEPAGE` is advice and never changes the memory's contents.
        // Its result is ignored: the kernel may refuse, and the block is as good without.
        let _ = unsafe { libc::madvise(first as *mut libc::c_void, len, libc::MADV_HUGEPAGE) };
    }
    #[cfg(not(target_os = "linux"))]
    let _ = size;
}

// SAFETY: every allocation, deallocation and reallocation is the system allocator's with
// the caller's own arguments; `advise` only adds a hint on the block it returned.
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc` is the system allocator's.
        let block = unsafe { System.alloc(layout) };
        advise(block, layout.size());
        block
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let block = unsafe { System.alloc_zeroed(layout) };
        advise(block, layout.size());
        block
    }

    unsafe fn dealloc(&self, block: *mut u8, layout: Layout) {
        // SAFETY: `block` came from this allocator, that is from `System`, with `layout`.
        unsafe { System.dealloc(block, layout) }
    }

    unsafe fn realloc(&self, block: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `dealloc`, and the caller's contract for `realloc`.
        let moved = unsafe { System.realloc(block, layout, new_size) };
        advise(moved, new_size);
        moved
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MB: usize = 1 << 20;

    #[test]
    fn the_whole_huge_pages_inside_a_block() {
        // A block from 1 MiB to 9 MiB holds the pages at 2, 4 and 6 MiB (8 MiB ends at 10).
        assert_eq!(huge_range(MB, 8 * MB), Some((2 * MB, 6 * MB)));
        // Aligned on a page: all four of its pages.
        assert_eq!(huge_range(4 * MB, 8 * MB), Some((4 * MB, 8 * MB)));
        // Just under two pages is not advised, even when aligned.
        assert_eq!(huge_range(4 * MB, HUGE_BLOCK - 1), None);
        // Two pages' worth, unaligned: the one whole page inside.
        assert_eq!(huge_range(MB + 16, HUGE_BLOCK), Some((2 * MB, 2 * MB)));
        // At the top of the address space: the page below the top, and no overflow for a
        // block that would end past it.
        assert_eq!(huge_range(usize::MAX - HUGE_BLOCK, HUGE_BLOCK), Some((usize::MAX - HUGE_BLOCK + 1, HUGE_PAGE)));
        assert_eq!(huge_range(usize::MAX - HUGE_PAGE, HUGE_BLOCK), None);
    }

    #[test]
    fn blocks_are_the_system_allocators_with_their_contents_kept() {
        let a = HugePages;
        for size in [16, HUGE_BLOCK - 1, HUGE_BLOCK, 3 * HUGE_BLOCK + 5] {
            let layout = Layout::from_size_align(size, 64).unwrap();
            // SAFETY: a non-zero size; every block is freed with its layout below.
            unsafe {
                let zeroed = a.alloc_zeroed(layout);
                assert!(!zeroed.is_null());
                assert_eq!(zeroed as usize % 64, 0, "alignment kept");
                assert!(std::slice::from_raw_parts(zeroed, size).iter().all(|&b| b == 0));
                a.dealloc(zeroed, layout);

                let p = a.alloc(layout);
                assert!(!p.is_null());
                for i in (0..size).step_by(4093) {
                    *p.add(i) = (i % 251) as u8;
                }
                let q = a.realloc(p, layout, 2 * size);
                assert!(!q.is_null());
                for i in (0..size).step_by(4093) {
                    assert_eq!(*q.add(i), (i % 251) as u8, "byte {i} of {size} kept by realloc");
                }
                a.dealloc(q, Layout::from_size_align(2 * size, 64).unwrap());
            }
        }
    }
}
