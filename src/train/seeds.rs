//! Every random draw of training is a function of (seed, purpose, index): batch order, noise
//! and timesteps of step k, validation noise of window w. There is no RNG state to checkpoint,
//! so `--resume` at step k draws exactly what an uninterrupted run draws.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Purposes (distinct streams from one seed).
pub const TAG_SHUFFLE: u64 = 0x5348_5546; // "SHUF"
pub const TAG_NOISE: u64 = 0x4e4f_4953; // "NOIS"
pub const TAG_TIMESTEP: u64 = 0x5449_4d45; // "TIME"
pub const TAG_VAL: u64 = 0x5641_4c21; // "VAL!"
pub const TAG_SPLIT: u64 = 0x5350_4c54; // "SPLT"
pub const TAG_INIT: u64 = 0x494e_4954; // "INIT"
pub const TAG_SAMPLE: u64 = 0x534d_504c; // "SMPL"
/// `canopy-eval`: the noise index of a window (dataset, episode, frame).
pub const TAG_EVAL_NOISE: u64 = 0x4556_4e53; // "EVNS"
/// `canopy-eval --transform`: the rigid motion of (dataset, episode, repeat).
pub const TAG_EVAL_TRANSFORM: u64 = 0x4556_5446; // "EVTF"
/// `canopy-train --export-vn`: the rigid motions of the exported VN's equivariance check.
pub const TAG_VN_CHECK: u64 = 0x564e_4348; // "VNCH"

/// SplitMix64's finalizer: a bijection of u64 that spreads nearby inputs far apart.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of stream (seed, tag, index).
pub fn stream_seed(seed: u64, tag: u64, index: u64) -> u64 {
    splitmix(splitmix(splitmix(seed) ^ tag) ^ index)
}

/// A ChaCha8 generator for stream (seed, tag, index).
pub fn stream(seed: u64, tag: u64, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(stream_seed(seed, tag, index))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream(7, TAG_NOISE, 3).random();
        let b: u64 = stream(7, TAG_NOISE, 3).random();
        let c: u64 = stream(7, TAG_NOISE, 4).random();
        let d: u64 = stream(7, TAG_SHUFFLE, 3).random();
        let e: u64 = stream(8, TAG_NOISE, 3).random();
        assert_eq!(a, b);
        assert!(a != c && a != d && a != e && c != d);
    }
}
