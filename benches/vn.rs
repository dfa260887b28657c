//! Frames per second of the `vn` frame estimator (seeded "frozen" network, defaults hidden 48,
//! 4 layers, k = 10) on 256-point clouds, kNN included, batched, on the flex CPU backend.
//!
//! `cargo bench --bench vn` (release). The flex backend is built without its `rayon` feature,
//! so everything runs on one thread. Prints one line per (precision, batch size) and the share
//! of the time spent in the kNN.

use std::time::Instant;

use canopy::canon::FrameEstimator;
use canopy::canon::knn::knn;
use canopy::canon::vn::{Precision, VnFrameEstimator};
use canopy::model::VnEstimatorConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N: usize = 256;
const CLOUDS: usize = 256;

fn cloud(rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
    let c: [f32; 3] = std::array::from_fn(|_| rng.random_range(-0.5..0.5));
    (0..N)
        .map(|i| {
            let s = [0.3f32, 0.2, 0.1 + 0.05 * (i % 3) as f32];
            std::array::from_fn(|a| c[a] + s[a] * rng.random_range(-0.5f32..0.5))
        })
        .collect()
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let clouds: Vec<Vec<[f32; 3]>> = (0..CLOUDS).map(|_| cloud(&mut rng)).collect();
    let refs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();

    let t = Instant::now();
    let mut checksum = 0usize;
    for c in &refs {
        checksum += knn(c, 11).map(|v| v.len()).unwrap_or(0);
    }
    let knn_s = t.elapsed().as_secs_f64();
    println!(
        "kNN alone (k + 1 = 11): {:.0} clouds/s ({checksum} indices)",
        CLOUDS as f64 / knn_s
    );

    for precision in [Precision::F64, Precision::F32] {
        for batch in [1usize, 2, 4, 8, 32] {
            let est = match VnFrameEstimator::seeded(VnEstimatorConfig::default(), 7, precision) {
                Ok(e) => e.with_max_batch(batch),
                Err(e) => {
                    eprintln!("init failed: {e}");
                    return;
                }
            };
            // Warm-up pass (allocator, code paths), then the timed pass over all clouds.
            let warm = refs.len().min(batch);
            if let Err(e) = est.estimate(&refs[..warm]) {
                eprintln!("estimate failed: {e}");
                return;
            }
            let t = Instant::now();
            let frames = match est.estimate(&refs) {
                Ok(f) => f,
                Err(e) => {
                    eprintln!("estimate failed: {e}");
                    return;
                }
            };
            let s = t.elapsed().as_secs_f64();
            let flagged = frames.iter().filter(|f| f.flags != 0).count();
            println!(
                "vn {precision:?} batch {batch:>2}: {:>7.1} frames/s ({CLOUDS} clouds of {N} points in {s:.2} s, kNN {:.1}% of it, {flagged} flagged)",
                CLOUDS as f64 / s,
                100.0 * knn_s / s
            );
        }
    }
}
