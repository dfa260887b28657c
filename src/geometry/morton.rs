//! Point order along a Morton (Z-order) curve over the points' bounding box: nearby points get
//! nearby positions, so that runs of consecutive points make compact boxes (the FPS tree's
//! leaves, the kNN's chunks) and consecutive queries are close to each other.

/// Bits per axis of the Morton code: a 2^8 grid over the bounding box, cells much smaller than
/// the spacing of a few hundred points.
const MORTON_BITS: u32 = 8;
/// Radix digits of the sort: 12 bits (2 passes) for large clouds, 8 bits (3 passes, a 256-entry
/// count table) below `SMALL_DIGITS_BELOW` points, where clearing a 4,096-entry table would cost
/// more than the points. Both give the same (stable) order.
const DIGIT_BITS_LARGE: u32 = 12;
const DIGIT_BITS_SMALL: u32 = 8;
const SMALL_DIGITS_BELOW: usize = 16_384;

/// `SPREAD[v]` = the 8 bits of v moved to every third bit.
const SPREAD: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut v = 0;
    while v < 256 {
        let mut b = 0;
        while b < 8 {
            t[v] |= ((v as u32 >> b) & 1) << (3 * b);
            b += 1;
        }
        v += 1;
    }
    t
};

/// Per-axis bounds of the points, in f32 (lane-wise over the flat array so that it vectorizes).
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let flat = points.as_flattened();
    let mut lo = [f32::INFINITY; 12];
    let mut hi = [f32::NEG_INFINITY; 12];
    let chunks = flat.chunks_exact(12);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..12 {
            lo[l] = if c[l] < lo[l] { c[l] } else { lo[l] };
            hi[l] = if c[l] > hi[l] { c[l] } else { hi[l] };
        }
    }
    for (l, &v) in rest.iter().enumerate() {
        lo[l] = lo[l].min(v);
        hi[l] = hi[l].max(v);
    }
    let mut out = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for l in 0..12 {
        out.0[l % 3] = out.0[l % 3].min(lo[l]);
        out.1[l % 3] = out.1[l % 3].max(hi[l]);
    }
    out
}

/// Per-axis scale from a coordinate to its cell number on a grid of `cells + 1` cells per axis
/// over the box `lo..hi` (0 on an axis with no extent: every point in cell 0).
fn grid_scale(lo: [f32; 3], hi: [f32; 3], cells: f32) -> [f32; 3] {
    // f32 is plenty for a cell number; extents are finite differences of finite values.
    [0, 1, 2].map(|a| {
        let ext = hi[a] - lo[a];
        if ext > 0.0 && ext.is_finite() {
            cells / ext
        } else {
            0.0
        }
    })
}

/// Point order by Morton code of the points quantized over their bounding box; equal codes keep
/// index order (stable LSD radix sort). Any order is correct; this one makes leaves compact.
pub(crate) fn morton_order(points: &[[f32; 3]]) -> Vec<u32> {
    let (lo, hi) = bounds(points);
    let scale = grid_scale(lo, hi, ((1u32 << MORTON_BITS) - 1) as f32);
    let (mut keys, mut tmp, mut count) = (Vec::new(), Vec::new(), Vec::new());
    // (code << 32) | index: sorting by the code digits only keeps equal codes in index order.
    keys.clear();
    keys.extend(points.iter().enumerate().map(|(i, p)| {
        // `as u8` saturates (NaN -> 0): any value gives a valid cell, rounding is harmless.
        // Spelled out per axis: `[0, 1, 2].map(..)` here was not inlined (4% of an ingest run,
        // issue 13); the same cells either way.
        let cell = |a: usize| SPREAD[((p[a] - lo[a]) * scale[a]) as u8 as usize];
        let code = cell(0) | (cell(1) << 1) | (cell(2) << 2);
        (u64::from(code) << 32) | i as u64
    }));
    tmp.clear();
    tmp.resize(keys.len(), 0);
    let digit_bits = if keys.len() < SMALL_DIGITS_BELOW {
        DIGIT_BITS_SMALL
    } else {
        DIGIT_BITS_LARGE
    };
    let buckets = 1usize << digit_bits;
    count.clear();
    count.resize(buckets + 1, 0);
    for pass in 0..(3 * MORTON_BITS).div_ceil(digit_bits) {
        let shift = 32 + pass * digit_bits;
        let digit = |k: u64| ((k >> shift) as usize) & (buckets - 1);
        count.fill(0);
        for &k in keys.iter() {
            count[digit(k) + 1] += 1;
        }
        for b in 0..buckets {
            count[b + 1] += count[b];
        }
        for &k in keys.iter() {
            let d = digit(k);
            tmp[count[d]] = k;
            count[d] += 1;
        }
        std::mem::swap(&mut keys, &mut tmp);
    }
    keys.iter().map(|&k| k as u32).collect()
}

/// The buffers of [`cell_order_soa`], kept by a caller that orders many clouds.
#[derive(Debug, Default)]
pub(crate) struct CellScratch {
    codes: Vec<u32>,
    count: Vec<u32>,
}

/// The points in Morton order of a coarse grid, written as structure of arrays: `idx` the
/// original indices, `xs`, `ys`, `zs` the coordinates in that order (all cleared first). One
/// counting-sort pass over cells of `bits` per axis (the FPS tree picks them so that a cell holds
/// a few points: its leaves are runs of whole cells, and the order inside a cell, index order,
/// does not change a leaf's box); equal cells keep index order. Any order is correct for the FPS
/// tree; this one is cheaper than [`morton_order`]'s two 12-bit passes over 24-bit codes and
/// the gather after them (issue 13: the tree's build was 40% of an FPS of 256 of 150k points).
pub(crate) fn cell_order_soa(
    points: &[[f32; 3]],
    bits: u32,
    scratch: &mut CellScratch,
    idx: &mut Vec<u32>,
    xyz: [&mut Vec<f32>; 3],
) {
    let bits = bits.clamp(1, MORTON_BITS);
    let (lo, hi) = bounds(points);
    let top = (1u32 << bits) - 1;
    let scale = grid_scale(lo, hi, top as f32);
    let CellScratch { codes, count } = scratch;
    codes.clear();
    codes.extend(points.iter().map(|p| {
        // `as u32` saturates (NaN -> 0) and `min` keeps rounding inside the grid.
        let cell = |a: usize| SPREAD[(((p[a] - lo[a]) * scale[a]) as u32).min(top) as usize];
        cell(0) | (cell(1) << 1) | (cell(2) << 2)
    }));
    count.clear();
    count.resize((1usize << (3 * bits)) + 1, 0);
    for &c in codes.iter() {
        count[c as usize + 1] += 1;
    }
    for b in 1..count.len() {
        count[b] += count[b - 1];
    }
    let n = points.len();
    idx.clear();
    idx.resize(n, 0);
    let [xs, ys, zs] = xyz;
    for v in [&mut *xs, &mut *ys, &mut *zs] {
        v.clear();
        v.resize(n, 0.0);
    }
    for (i, (&c, p)) in codes.iter().zip(points).enumerate() {
        let slot = &mut count[c as usize];
        let k = *slot as usize;
        *slot += 1;
        idx[k] = i as u32;
        xs[k] = p[0];
        ys[k] = p[1];
        zs[k] = p[2];
    }
}
