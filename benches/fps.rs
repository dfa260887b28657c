//! FPS time for 256 of 50k, 150k and 300k points: canopy's fast exact FPS beside the textbook
//! reference, in the same process on the same clouds, plus the count of point updates.
//!
//! Run: `cargo bench --bench fps` (CARGO_TARGET_DIR=/work/target). Clouds are real-looking: the
//! Redwood living-room depth frame 00000 (data_samples/real/rgbd/redwood_livingroom1) upsampled 2x
//! nearest-neighbour to 1280x960 (intrinsics fx, fy x2, cx, cy x2 + 0.5), deprojected with canopy's
//! fixed f32 arithmetic (0..10 m), then every k-th point of the row-major list (k = total / K), first
//! K. tests/python/fps_reference.py --bench builds the same clouds and times Open3D on them.

use std::path::Path;
use std::time::Instant;

use canopy::cloud::{
    Deprojector, Depth, DepthRange, Intrinsics, fps_reference_with_stats, fps_with_stats,
};

const N: usize = 256;
const SIZES: [usize; 3] = [50_000, 150_000, 300_000];

fn read_png16(path: &Path) -> Result<(u32, u32, Vec<u16>), Box<dyn std::error::Error>> {
    let file = std::io::BufReader::new(std::fs::File::open(path)?);
    let mut reader = png::Decoder::new(file).read_info()?;
    let mut buf = vec![0u8; reader.output_buffer_size().ok_or("png: no buffer size")?];
    let info = reader.next_frame(&mut buf)?;
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        return Err(format!("{path:?}: not a 16-bit greyscale PNG").into());
    }
    let data = buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok((info.width, info.height, data))
}

/// The dense cloud: the frame upsampled 2x and deprojected (about 1.07 M points).
fn dense_cloud() -> Result<Vec<[f32; 3]>, Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (w, h, depth) =
        read_png16(&root.join("data_samples/real/rgbd/redwood_livingroom1/depth/00000.png"))?;
    let (w2, h2) = (2 * w, 2 * h);
    let mut up = vec![0u16; (w2 * h2) as usize];
    for v in 0..h2 as usize {
        for u in 0..w2 as usize {
            up[v * w2 as usize + u] = depth[(v / 2) * w as usize + u / 2];
        }
    }
    // Redwood intrinsics (525, 525, 319.5, 239.5), scaled to the 2x image.
    let k = Intrinsics::new(w2, h2, 1050.0, 1050.0, 639.5, 479.5)?;
    let d = Deprojector::new(k, DepthRange::new(0.0, 10.0)?)?;
    Ok(d.deproject(Depth::U16 {
        data: &up,
        depth_scale: 1000.0,
    })?
    .xyz)
}

fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..runs {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.expect("runs >= 1"))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dense = dense_cloud()?;
    println!("FPS {N} points, best of runs, one process (reference = textbook O(N n) loop)");
    println!(
        "{:>8} {:>12} {:>10} {:>9} {:>8} {:>14} {:>12} {:>9} {:>12} {:>12}",
        "points",
        "reference ms",
        "fast ms",
        "build ms",
        "speedup",
        "ref updates",
        "fast updates",
        "fewer x",
        "nodes seen",
        "nodes skip"
    );
    for k in SIZES {
        let stride = dense.len() / k;
        if stride == 0 {
            return Err(format!("dense cloud has {} points < {k}", dense.len()).into());
        }
        let cloud: Vec<[f32; 3]> = dense.iter().step_by(stride).take(k).copied().collect();
        let (t_ref, reference) = best_of(5, || fps_reference_with_stats(&cloud, N, 0));
        let (t_fast, fast) = best_of(21, || fps_with_stats(&cloud, N, 0));
        // n = 1 makes no step: the time to check the cloud and build the tree.
        let (t_build, _) = best_of(21, || fps_with_stats(&cloud, 1, 0));
        let ((ref_picks, ref_stats), (fast_picks, fast_stats)) = (reference?, fast?);
        if ref_picks != fast_picks {
            return Err(format!("{k} points: fast picks differ from the reference").into());
        }
        println!(
            "{:>8} {:>12.2} {:>10.2} {:>9.2} {:>7.1}x {:>14} {:>12} {:>8.1}x {:>12} {:>12}",
            cloud.len(),
            t_ref * 1e3,
            t_fast * 1e3,
            t_build * 1e3,
            t_ref / t_fast,
            ref_stats.point_updates,
            fast_stats.point_updates,
            ref_stats.point_updates as f64 / fast_stats.point_updates.max(1) as f64,
            fast_stats.nodes_visited,
            fast_stats.nodes_skipped,
        );
    }
    Ok(())
}
