//! Canon throughput on 256-point clouds, one thread: the `pca` frame + canonical points + kNN
//! (q = 10), and the `vn` estimator (seeded, batched, f64 and f32, its kNN included), beside the
//! numpy + scipy reference (tests/python/canon_reference.py: eigh PCA with the
//! same sign rule, cKDTree kNN) on the same clouds, in the same run, interleaved (ours, theirs,
//! ours, theirs) so that both see the same machine load; best of each.
//!
//! Run: `cargo bench --bench canon` (CARGO_TARGET_DIR=/work/target). The reference needs a Python
//! with numpy and scipy: `$CANON_PYTHON`, default /tmp/canon-venv/bin/python
//! (`python3 -m venv /tmp/canon-venv && /tmp/canon-venv/bin/pip install numpy scipy`).
//!
//! Clouds (seeded ChaCha8): half mixtures of 2-4 anisotropic Gaussian clusters, half tabletop-like
//! scenes (a 0.9 x 0.5 m table top, 1-3 boxes, a gripper), f32 in the robot base frame. Written to
//! a temporary raw f32 file that the script reads. Rates are frames per second of wall time and of
//! CPU time (this thread's / the Python process's), since the machine may be shared. The bench
//! also checks the reference's rotations (non-flagged frames) and neighbour lists (up to swaps of
//! equal distances) against ours.

use std::f64::consts::PI;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use canopy::canon::FrameEstimator;
use canopy::canon::canonicalize::canonical_points_into;
use canopy::canon::knn::{knn, knn_chunks, knn_tree};
use canopy::canon::pca::PcaEstimator;
use canopy::canon::vn::{Precision, VnFrameEstimator};
use canopy::geometry::sample::{random_rotation, uniform};
use canopy::geometry::{Mat3, Vec3, dist2, mat3_mul_vec, rz, vec3_add};
use canopy::model::VnEstimatorConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N: usize = 256;
const Q: usize = 10;
const FRAMES: usize = 2000;
const ROUNDS: usize = 3;
/// Clouds for the `vn` rows (the network is ~100x slower than `pca`; one round).
const VN_FRAMES: usize = 256;
/// Clouds per size of the larger-cloud kNN rows.
const SIZE_CLOUDS: usize = 40;
/// Clouds per `vn` forward pass (`canon::vn::DEFAULT_MAX_BATCH`).
const VN_BATCH: usize = 4;

type Error = Box<dyn std::error::Error>;

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u = 1.0 - rng.random::<f64>();
    let v = rng.random::<f64>();
    (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
}

fn blob(rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
    blob_n(rng, N)
}

fn blob_n(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let k = rng.random_range(2..=4usize);
    let clusters: Vec<(Vec3, Mat3, Vec3)> = (0..k)
        .map(|_| {
            let c = [
                uniform(rng, 0.3, 0.8),
                uniform(rng, -0.25, 0.25),
                uniform(rng, 0.0, 0.3),
            ];
            let s = [0; 3].map(|_| uniform(rng, 0.01, 0.15));
            (c, random_rotation(rng), s)
        })
        .collect();
    (0..n)
        .map(|_| {
            let (c, r, s) = &clusters[rng.random_range(0..k)];
            let g = [gauss(rng) * s[0], gauss(rng) * s[1], gauss(rng) * s[2]];
            vec3_add(c, &mat3_mul_vec(r, &g)).map(|v| v as f32)
        })
        .collect()
}

fn tabletop(rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
    let boxes: Vec<(Vec3, Vec3, f64)> = (0..rng.random_range(1..=3usize))
        .map(|_| {
            let s = [
                uniform(rng, 0.04, 0.2),
                uniform(rng, 0.04, 0.15),
                uniform(rng, 0.03, 0.25),
            ];
            let c = [uniform(rng, 0.3, 0.9), uniform(rng, -0.2, 0.2), 0.0];
            (c, s, uniform(rng, -PI, PI))
        })
        .collect();
    let grip = [uniform(rng, 0.3, 0.8), uniform(rng, -0.2, 0.2), 0.3];
    (0..N)
        .map(|_| {
            let u = rng.random::<f64>();
            let p = if u < 0.5 {
                [
                    uniform(rng, 0.15, 1.05),
                    uniform(rng, -0.25, 0.25),
                    0.002 * gauss(rng),
                ]
            } else if u < 0.9 {
                let (c, s, yaw) = &boxes[rng.random_range(0..boxes.len())];
                let (a, b) = (uniform(rng, -0.5, 0.5), uniform(rng, -0.5, 0.5));
                let local = match rng.random_range(0..3u32) {
                    0 => [a * s[0], b * s[1], s[2]],
                    1 => [0.5 * s[0], a * s[1], (b + 0.5) * s[2]],
                    _ => [a * s[0], -0.5 * s[1], (b + 0.5) * s[2]],
                };
                vec3_add(c, &mat3_mul_vec(&rz(*yaw), &local))
            } else {
                [
                    grip[0] + 0.02 * gauss(rng),
                    grip[1] + 0.01 * gauss(rng),
                    grip[2] + 0.04 * gauss(rng),
                ]
            };
            p.map(|v| v as f32)
        })
        .collect()
}

/// This thread's CPU time (ns), from the scheduler's accounting.
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[derive(Debug, Clone, Copy)]
struct Rate {
    wall: f64,
    cpu: f64,
}

impl Rate {
    fn best(self, o: Rate) -> Rate {
        Rate {
            wall: self.wall.max(o.wall),
            cpu: self.cpu.max(o.cpu),
        }
    }
}

/// Frames per second (wall, CPU) of `f` over all clouds.
fn rate(clouds: &[Vec<[f32; 3]>], mut f: impl FnMut(&[[f32; 3]])) -> Rate {
    let refs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
    rate_batched(&refs, 1, |b| b.iter().for_each(|c| f(c)))
}

/// Frames per second (wall, CPU) of `f` over all clouds, `batch` clouds per call.
fn rate_batched<'a>(
    clouds: &[&'a [[f32; 3]]],
    batch: usize,
    mut f: impl FnMut(&[&'a [[f32; 3]]]),
) -> Rate {
    let (t, c) = (Instant::now(), thread_cpu_ns());
    for b in clouds.chunks(batch) {
        f(b);
    }
    let wall = t.elapsed().as_secs_f64();
    let cpu = match (c, thread_cpu_ns()) {
        (Some(a), Some(b)) if b > a => (b - a) as f64 * 1e-9,
        _ => wall,
    };
    Rate {
        wall: clouds.len() as f64 / wall,
        cpu: clouds.len() as f64 / cpu,
    }
}

struct Ours {
    rotations: Vec<Mat3>,
    flags: Vec<u8>,
    canonical: Vec<Vec<[f32; 3]>>,
    neighbors: Vec<Vec<u16>>,
}

fn ours(clouds: &[Vec<[f32; 3]>]) -> Result<Ours, Error> {
    let pca = PcaEstimator::default();
    let mut o = Ours {
        rotations: Vec::new(),
        flags: Vec::new(),
        canonical: Vec::new(),
        neighbors: Vec::new(),
    };
    for c in clouds {
        let f = pca.estimate_one(c)?;
        let mut canon = Vec::with_capacity(N);
        canonical_points_into(&f, c, &mut canon);
        o.neighbors.push(knn(&canon, Q)?);
        o.rotations.push(f.rotation);
        o.flags.push(f.flags);
        o.canonical.push(canon);
    }
    Ok(o)
}

struct Reference {
    rate: Rate,
    rotations: Vec<f64>,
    neighbors: Vec<u16>,
}

fn reference(file: &std::path::Path, out: &std::path::Path) -> Result<Reference, Error> {
    let python = std::env::var("CANON_PYTHON").unwrap_or("/tmp/canon-venv/bin/python".into());
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/python/canon_reference.py");
    let o = Command::new(&python)
        .arg(&script)
        .arg(file)
        .args([FRAMES.to_string(), N.to_string(), Q.to_string()])
        .arg(out)
        .env("OMP_NUM_THREADS", "1")
        .env("OPENBLAS_NUM_THREADS", "1")
        .env("MKL_NUM_THREADS", "1")
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !o.status.success() {
        return Err(format!(
            "{python} {script:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        )
        .into());
    }
    let v: serde_json::Value = serde_json::from_slice(&o.stdout)?;
    let num = |k: &str| {
        v[k].as_f64()
            .ok_or_else(|| format!("reference output lacks {k}"))
    };
    let read = |ext: &str| std::fs::read(format!("{}.{ext}", out.display()));
    let rotations = read("rot.f64")?
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap_or_default()))
        .collect();
    let neighbors = read("knn.u16")?
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    Ok(Reference {
        rate: Rate {
            wall: num("frames_per_s")?,
            cpu: num("frames_per_cpu_s")?,
        },
        rotations,
        neighbors,
    })
}

/// Worst rotation difference over non-flagged frames, neighbour entries that differ, and those
/// among them that are not swaps of equal distances (1e-9 relative).
fn compare(o: &Ours, r: &Reference) -> (f64, usize, usize) {
    let mut worst = 0f64;
    let (mut differ, mut bad) = (0, 0);
    for f in 0..FRAMES {
        if o.flags[f] == 0 {
            for i in 0..9 {
                let want = r.rotations.get(f * 9 + i).copied().unwrap_or(f64::NAN);
                worst = worst.max((o.rotations[f][i / 3][i % 3] - want).abs());
            }
        }
        let c = &o.canonical[f];
        for p in 0..N {
            for k in 0..Q {
                let a = o.neighbors[f][p * Q + k];
                let b = r
                    .neighbors
                    .get((f * N + p) * Q + k)
                    .copied()
                    .unwrap_or(u16::MAX);
                if a != b {
                    differ += 1;
                    let d = |j: u16| c.get(usize::from(j)).map_or(f64::NAN, |x| dist2(&c[p], x));
                    let (da, db) = (d(a), d(b));
                    if da.is_nan() || db.is_nan() || (da - db).abs() > 1e-9 * da.max(db) {
                        bad += 1;
                    }
                }
            }
        }
    }
    (worst, differ, bad)
}

fn main() -> Result<(), Error> {
    let mut rng = ChaCha8Rng::seed_from_u64(2025);
    let clouds: Vec<Vec<[f32; 3]>> = (0..FRAMES)
        .map(|i| {
            if i % 2 == 0 {
                blob(&mut rng)
            } else {
                tabletop(&mut rng)
            }
        })
        .collect();
    let dir = std::env::temp_dir().join(format!("canopy-bench-canon-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let file = dir.join("clouds.f32");
    let bytes: Vec<u8> = clouds
        .iter()
        .flatten()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(&file, bytes)?;

    let pca = PcaEstimator::default();
    let mut canon = Vec::with_capacity(N);
    let zero = Rate {
        wall: 0.0,
        cpu: 0.0,
    };
    let (mut full, mut full_tree, mut theirs) = (zero, zero, zero);
    let (mut pca_only, mut knn_only, mut tree_only) = (zero, zero, zero);
    let mut reference_result: Option<Result<Reference, Error>> = None;
    for _ in 0..ROUNDS {
        full = full.best(rate(&clouds, |c| {
            if let Ok(f) = pca.estimate_one(c) {
                canon.clear();
                canonical_points_into(&f, c, &mut canon);
                std::hint::black_box(knn(&canon, Q).ok());
            }
        }));
        full_tree = full_tree.best(rate(&clouds, |c| {
            if let Ok(f) = pca.estimate_one(c) {
                canon.clear();
                canonical_points_into(&f, c, &mut canon);
                std::hint::black_box(knn_tree(&canon, Q).ok());
            }
        }));
        pca_only = pca_only.best(rate(&clouds, |c| {
            std::hint::black_box(pca.estimate_one(c).ok());
        }));
        knn_only = knn_only.best(rate(&clouds, |c| {
            std::hint::black_box(knn(c, Q).ok());
        }));
        tree_only = tree_only.best(rate(&clouds, |c| {
            std::hint::black_box(knn_tree(c, Q).ok());
        }));
        let r = reference(&file, &dir.join("ref"));
        if let Ok(r) = &r {
            theirs = theirs.best(r.rate);
        }
        if !matches!(reference_result, Some(Ok(_))) {
            reference_result = Some(r);
        }
    }

    // The vn estimator: seeded frozen weights (defaults hidden 48, 4 layers, k = 10), batched,
    // kNN (k + 1 deep, for the near-tie flag) included in its estimate.
    let mut vn_rows = Vec::new();
    for precision in [Precision::F64, Precision::F32] {
        let est = VnFrameEstimator::seeded(VnEstimatorConfig::default(), 7, precision)?
            .with_max_batch(VN_BATCH);
        let sub = &clouds[..VN_FRAMES];
        let refs: Vec<&[[f32; 3]]> = sub.iter().map(Vec::as_slice).collect();
        est.estimate(&refs[..VN_BATCH])?; // warm-up
        let mut res = Ok(());
        let r = rate_batched(&refs, VN_BATCH, |b| {
            if let Err(e) = est.estimate(b) {
                res = Err(e);
            }
        });
        res?;
        vn_rows.push((precision, r));
    }

    // kNN alone at larger sizes: chunks against the kd-tree (where CHUNKS_MAX_POINTS comes from).
    let mut size_rows = Vec::new();
    for n in [1024usize, 2048, 4096] {
        let big: Vec<Vec<[f32; 3]>> = (0..SIZE_CLOUDS).map(|_| blob_n(&mut rng, n)).collect();
        let chunks = rate(&big, |c| {
            std::hint::black_box(knn_chunks(c, Q).ok());
        });
        let tree = rate(&big, |c| {
            std::hint::black_box(knn_tree(c, Q).ok());
        });
        size_rows.push((n, chunks, tree));
    }

    println!(
        "canon, {FRAMES} clouds of {N} points, q = {Q}, one thread, best of {ROUNDS} interleaved rounds"
    );
    println!("{:<44} {:>14} {:>14}", "", "frames/s wall", "frames/s CPU");
    let row = |name: &str, r: Rate| println!("{name:<44} {:>14.0} {:>14.0}", r.wall, r.cpu);
    row("canopy pca + canonical points + kNN", full);
    row("  the same with the kiddo kNN path", full_tree);
    row("  pca frame only", pca_only);
    row("  kNN only (chunks)", knn_only);
    row("  kNN only (kiddo tree path, for reference)", tree_only);
    for (n, chunks, tree) in &size_rows {
        row(&format!("  kNN only, {n} points: chunks"), *chunks);
        row(&format!("  kNN only, {n} points: kiddo tree"), *tree);
    }
    for (precision, r) in &vn_rows {
        let name = format!("canopy vn {precision:?} batch {VN_BATCH} + kNN ({VN_FRAMES} clouds)");
        row(&name, *r);
    }
    match reference_result {
        Some(Ok(r)) => {
            row("numpy eigh + scipy cKDTree (reference)", theirs);
            println!(
                "ratio canopy / reference: {:.1}x wall, {:.1}x CPU (target >= 10x)",
                full.wall / theirs.wall,
                full.cpu / theirs.cpu,
            );
            let o = ours(&clouds)?;
            let flagged = o.flags.iter().filter(|f| **f != 0).count();
            let (worst, differ, bad) = compare(&o, &r);
            println!(
                "agreement: rotations max |dR| {worst:.1e} over {} unflagged frames ({flagged} flagged); \
                 {differ} neighbour entries differ, {bad} of them not swaps of equal distances",
                FRAMES - flagged
            );
            if bad > 0 || worst > 1e-9 {
                return Err("canopy and the reference disagree".into());
            }
        }
        Some(Err(e)) => println!("reference skipped: {e}"),
        None => {}
    }
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
