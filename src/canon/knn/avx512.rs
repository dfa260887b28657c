//! One kNN query answered whole in AVX-512 registers, when nothing in it is close to call; the
//! general path of [`super::chunks`] answers the rest (and every query where the CPU lacks
//! AVX-512).
//!
//! Per query, with `t'` the previous query's q-th f32 distance:
//! 1. `keep = cut(FIRST · t')`; every point of a chunk whose box is within `keep` has its f32
//!    distance computed (the formula of the general path, lane by lane), and those within
//!    `keep` are packed into a buffer with their indices (AVX-512 compress);
//! 2. fewer than q kept: `keep` is raised (`RAISE`), more than 64: lowered (`SHRINK`), and step
//!    1 repeated, at most `TRIES` times in all;
//! 3. the kept points, as keys `(f32 distance bits, low 6 cleared) | slot`, are sorted by a
//!    bitonic network in blocks of 16, merged into the 16 smallest;
//! 4. the first q are the answer when no two of the first q + 1 lie within a cut of each other
//!    (with the cleared bits allowed for) and `cut(t) <= keep`, `t` the q-th; otherwise `None`.
//!
//! Why that is the definition's answer (the rounding argument is the general path's): clearing
//! the 6 low bits of a non-negative float lowers it and setting them raises it, so with `a` and
//! `b` the keys at sorted places i and i + 1, `b & !63 > cut(a | 63)` gives
//! `d_b > cut(d_a)` for the distances themselves: sorted places 0..=q hold increasing
//! distances, each more than a cut above the one before, and a key after place q is at least
//! place q's, so its distance exceeds `cut(d_(q-1))` too. Hence the first q are the q smallest
//! in f32, and in f64 in the same order (a cut apart). A point not kept has
//! `d > keep >= cut(t) >= cut(d_(q-1))`, so it is farther in f64 too.

use super::chunks::Soa;
#[cfg(target_arch = "x86_64")]
use super::chunks::{CHUNK, CUT_ADD, CUT_SCALE, cut};

/// The first threshold, times the previous query's q-th distance: about a dozen points within.
const FIRST: f32 = 1.2;
/// The threshold's factor when fewer than q points are within it.
const RAISE: f32 = 2.2;
/// The threshold's factor when more than [`MAX_KEPT`] points are within it.
const SHRINK: f32 = 0.5;
/// Gathers per query before the general path takes over.
const TRIES: usize = 4;
/// The most points the sort takes: 4 blocks of 16, slots in 6 bits.
const MAX_KEPT: usize = 64;
/// The sort keys' low bits that hold the slot.
const SLOT_BITS: u32 = 63;

/// The kept points of one query: f32 distances and original indices, packed.
pub(super) struct Buffers {
    d: Vec<f32>,
    i: Vec<u32>,
}

impl Buffers {
    /// Room for `positions` kept points plus one register's overrun, and for the 64 that the
    /// sort reads.
    pub(super) fn new(positions: usize) -> Buffers {
        let len = positions.max(MAX_KEPT) + 16;
        Buffers {
            d: vec![0.0; len],
            i: vec![0; len],
        }
    }
}

/// Whether this CPU runs [`query`].
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The neighbours of the point at position `at` into `row` (q = `row.len()`) and its q-th f32
/// distance, or `None` (row untouched) when the general path must answer.
/// Only where [`available`].
pub(super) fn query(
    s: &Soa,
    at: usize,
    prev_t: f32,
    buf: &mut Buffers,
    row: &mut [u16],
) -> Option<f32> {
    #[cfg(target_arch = "x86_64")]
    {
        debug_assert!(available());
        // SAFETY: the caller checked `available()`, the features this function needs.
        unsafe { query_x86(s, at, prev_t, buf, row) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (s, at, prev_t, buf, row);
        None
    }
}

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,popcnt")]
fn query_x86(s: &Soa, at: usize, prev_t: f32, buf: &mut Buffers, row: &mut [u16]) -> Option<f32> {
    let q = row.len();
    if q > 15 {
        // Places 0..=q must fit one register.
        return None;
    }
    let mut keep = cut(prev_t * FIRST);
    let mut tries = 0;
    let m = loop {
        if !keep.is_finite() {
            return None;
        }
        let m = gather(s, at, keep, buf);
        if (q..=MAX_KEPT).contains(&m) {
            break m;
        }
        tries += 1;
        if tries == TRIES {
            return None;
        }
        keep = if m < q {
            cut(keep * RAISE)
        } else {
            keep * SHRINK
        };
    };
    let none = _mm512_set1_epi32(-1);
    let slot_mask = _mm512_set1_epi32(SLOT_BITS as i32);
    let reverse = _mm512_setr_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
    let mut v = sort16(block_keys(buf, m, 0));
    for b in 1..m.div_ceil(16) {
        // The 16 smallest of two sorted blocks, as a bitonic sequence, then sorted.
        let w = _mm512_permutexvar_epi32(reverse, sort16(block_keys(buf, m, b)));
        v = merge16(_mm512_min_epu32(v, w));
    }
    // Near-ties among places 0..=q: key b at place i + 1 against cut(key a | 63) at place i.
    // `a | 63` is raised to the least normal float: a subnormal input to the multiply would
    // cost a microcode assist (the point itself, at distance 0, is one in every query).
    let next = _mm512_alignr_epi32::<1>(none, v);
    let a_high = _mm512_max_ps(
        _mm512_castsi512_ps(_mm512_or_si512(v, slot_mask)),
        _mm512_set1_ps(f32::MIN_POSITIVE),
    );
    // `cut` lane by lane: the same two f32 roundings.
    let a_cut = _mm512_add_ps(
        _mm512_mul_ps(a_high, _mm512_set1_ps(CUT_SCALE)),
        _mm512_set1_ps(CUT_ADD),
    );
    let b_low = _mm512_castsi512_ps(_mm512_andnot_si512(slot_mask, next));
    let pairs = ((1u32 << q.min(m - 1)) - 1) as u16;
    let close = _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(pairs, b_low, a_cut);
    let mut keys = [0u32; 16];
    // SAFETY: 16 u32.
    unsafe { _mm512_storeu_si512(keys.as_mut_ptr().cast(), v) };
    let t = f32::from_bits(keys[q - 1] | SLOT_BITS);
    if close != 0 || cut(t) > keep {
        return None;
    }
    let slots = _mm512_and_si512(v, slot_mask);
    // SAFETY: `buf.i` holds at least 64 values (`Buffers::new`). (No closure: closures do not
    // inherit the target features, and each call would pass the register through memory.)
    let (i0, i1, i2, i3) = unsafe {
        let i = buf.i.as_ptr();
        (
            _mm512_loadu_si512(i.cast()),
            _mm512_loadu_si512(i.add(16).cast()),
            _mm512_loadu_si512(i.add(32).cast()),
            _mm512_loadu_si512(i.add(48).cast()),
        )
    };
    let high = _mm512_test_epi32_mask(slots, _mm512_set1_epi32(32));
    let index = _mm512_mask_blend_epi32(
        high,
        _mm512_permutex2var_epi32(i0, slots, i1),
        _mm512_permutex2var_epi32(i2, slots, i3),
    );
    // SAFETY: `row` holds q <= 15 u16, the lanes the mask stores.
    unsafe {
        _mm256_mask_storeu_epi16(
            row.as_mut_ptr().cast(),
            ((1u32 << q) - 1) as u16,
            _mm512_cvtepi32_epi16(index),
        )
    };
    Some(t)
}

/// The sort keys of kept points `16 b .. 16 b + 16` (of `m`): distance bits with the low 6
/// cleared, or-ed with the slot; lanes past `m` are u32::MAX, above every key.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn block_keys(buf: &Buffers, m: usize, b: usize) -> __m512i {
    let valid = if m >= 16 * b + 16 {
        u16::MAX
    } else {
        ((1u32 << (m - 16 * b)) - 1) as u16
    };
    // SAFETY: `buf.d` holds at least 64 + 16 values (`Buffers::new`), b < 4.
    let d = unsafe { _mm512_maskz_loadu_epi32(valid, buf.d.as_ptr().add(16 * b).cast()) };
    let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let slot = _mm512_add_epi32(lane, _mm512_set1_epi32(16 * b as i32));
    let slot_mask = _mm512_set1_epi32(SLOT_BITS as i32);
    let key = _mm512_or_si512(_mm512_andnot_si512(slot_mask, d), slot);
    _mm512_mask_mov_epi32(_mm512_set1_epi32(-1), valid, key)
}

/// Per axis, the gap from `v` to the interval `[lo, hi]` (0 inside).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn gap(lo: __m512, hi: __m512, v: __m512) -> __m512 {
    _mm512_max_ps(
        _mm512_max_ps(_mm512_sub_ps(lo, v), _mm512_sub_ps(v, hi)),
        _mm512_setzero_ps(),
    )
}

/// Step 1: the points within `keep` of position `at` into `buf`, packed; returns how many.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,popcnt")]
fn gather(s: &Soa, at: usize, keep: f32, buf: &mut Buffers) -> usize {
    const _: () = assert!(CHUNK == 16, "one chunk per register");
    let k = _mm512_set1_ps(keep);
    let (px, py, pz) = (
        _mm512_set1_ps(s.x[at]),
        _mm512_set1_ps(s.y[at]),
        _mm512_set1_ps(s.z[at]),
    );
    let [lx, ly, lz, hx, hy, hz] = &s.boxes;
    let mut m = 0usize;
    for g in (0..lx.len()).step_by(16) {
        // SAFETY: the box arrays are padded to a multiple of 16.
        let (gx, gy, gz) = unsafe {
            (
                gap(_mm512_loadu_ps(&lx[g]), _mm512_loadu_ps(&hx[g]), px),
                gap(_mm512_loadu_ps(&ly[g]), _mm512_loadu_ps(&hy[g]), py),
                gap(_mm512_loadu_ps(&lz[g]), _mm512_loadu_ps(&hz[g]), pz),
            )
        };
        // `box_dist` of the general path, lane by lane; padding boxes are at +inf > keep.
        let gxy = _mm512_add_ps(_mm512_mul_ps(gx, gx), _mm512_mul_ps(gy, gy));
        let bd = _mm512_add_ps(gxy, _mm512_mul_ps(gz, gz));
        let mut near = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(bd, k) as u32;
        while near != 0 {
            let o = (g + near.trailing_zeros() as usize) * CHUNK;
            near &= near - 1;
            // SAFETY: positions are padded to whole chunks; `buf` has room for every position
            // plus 16 (m <= the positions before this chunk).
            unsafe {
                let (dx, dy, dz) = (
                    _mm512_sub_ps(_mm512_loadu_ps(s.x.as_ptr().add(o)), px),
                    _mm512_sub_ps(_mm512_loadu_ps(s.y.as_ptr().add(o)), py),
                    _mm512_sub_ps(_mm512_loadu_ps(s.z.as_ptr().add(o)), pz),
                );
                let dxy = _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy));
                let d = _mm512_add_ps(dxy, _mm512_mul_ps(dz, dz));
                // NaN padding compares false.
                let kept = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(d, k);
                let index =
                    _mm512_cvtepu16_epi32(_mm256_loadu_si256(s.index.as_ptr().add(o).cast()));
                _mm512_storeu_ps(buf.d.as_mut_ptr().add(m), _mm512_maskz_compress_ps(kept, d));
                _mm512_storeu_si512(
                    buf.i.as_mut_ptr().add(m).cast(),
                    _mm512_maskz_compress_epi32(kept, index),
                );
                m += kept.count_ones() as usize;
            }
        }
    }
    m
}

/// `XOR[j]`: lane i's partner `i ^ j` in a compare-exchange layer (j = 1, 2, 4, 8).
#[cfg(target_arch = "x86_64")]
const XOR: [[i32; 16]; 9] = {
    let mut t = [[0; 16]; 9];
    let mut j = 1;
    while j <= 8 {
        let mut i = 0;
        while i < 16 {
            t[j][i] = (i ^ j) as i32;
            i += 1;
        }
        j *= 2;
    }
    t
};

/// The lanes that keep the smaller value in layer (k, j) of an ascending bitonic sort of 16
/// (k = 16: the final merge): the lower lane of a pair in an ascending run, the upper in a
/// descending one.
#[cfg(target_arch = "x86_64")]
const fn min_lanes(k: usize, j: usize) -> u16 {
    let mut m = 0u16;
    let mut i = 0;
    while i < 16 {
        if (i & k == 0) == (i & j == 0) {
            m |= 1 << i;
        }
        i += 1;
    }
    m
}

/// One compare-exchange layer on unsigned keys.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn layer<const J: usize>(v: __m512i, keep_min: u16) -> __m512i {
    // SAFETY: 16 i32.
    let partner = unsafe { _mm512_loadu_si512(XOR[J].as_ptr().cast()) };
    let w = _mm512_permutexvar_epi32(partner, v);
    _mm512_mask_blend_epi32(keep_min, _mm512_max_epu32(v, w), _mm512_min_epu32(v, w))
}

/// The 16 keys ascending (a bitonic sorting network: 10 layers).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn sort16(v: __m512i) -> __m512i {
    let v = layer::<1>(v, const { min_lanes(2, 1) });
    let v = layer::<2>(v, const { min_lanes(4, 2) });
    let v = layer::<1>(v, const { min_lanes(4, 1) });
    let v = layer::<4>(v, const { min_lanes(8, 4) });
    let v = layer::<2>(v, const { min_lanes(8, 2) });
    let v = layer::<1>(v, const { min_lanes(8, 1) });
    merge16(v)
}

/// A bitonic sequence of 16 keys ascending (the last 4 layers).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn merge16(v: __m512i) -> __m512i {
    let v = layer::<8>(v, const { min_lanes(16, 8) });
    let v = layer::<4>(v, const { min_lanes(16, 4) });
    let v = layer::<2>(v, const { min_lanes(16, 2) });
    layer::<1>(v, const { min_lanes(16, 1) })
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    /// The network sorts: every 0-1 input of 16 (the 0-1 principle), and merge16 every
    /// bitonic 0-1 input.
    #[test]
    fn bitonic_network_sorts() {
        if !available() {
            return;
        }
        let run = |f: unsafe fn(__m512i) -> __m512i, v: [u32; 16]| {
            let mut out = [0u32; 16];
            // SAFETY: AVX-512F is available (checked above); 16 u32 in and out.
            unsafe {
                let r = f(_mm512_loadu_si512(v.as_ptr().cast()));
                _mm512_storeu_si512(out.as_mut_ptr().cast(), r);
            }
            out
        };
        for bits in 0..1u32 << 16 {
            let v: [u32; 16] = std::array::from_fn(|i| (bits >> i) & 1);
            let mut want = v;
            want.sort_unstable();
            assert_eq!(run(sort16, v), want, "{bits:016b}");
        }
        for ones in 0..=16 {
            for start in 0..16 {
                // A run of ones, rotated: every bitonic 0-1 sequence.
                let v: [u32; 16] = std::array::from_fn(|i| u32::from((i + 16 - start) % 16 < ones));
                let mut want = v;
                want.sort_unstable();
                assert_eq!(run(merge16, v), want, "{ones} ones from {start}");
            }
        }
    }
}
