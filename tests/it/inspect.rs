//! `canopy::inspect` and `canopy-inspect DATASET`: the rasterizer puts pixels where the
//! projection says, the episode figure lays out raw and canonical panels with their markers,
//! bad episodes / frames are errors naming them, the PNG decodes to the drawn image, and the
//! summary of datasets built from the sample bags has their counts, stats and flags.

use crate::support::{copy_dir, repo, temp_dir};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use arrow::array::{ArrayRef, RecordBatch, UInt8Array};
use canopy::config::Pipeline;
use canopy::dataset::Dataset;
use canopy::dataset::frames::{column, flat_values};
use canopy::inspect::figure::{EpisodeClouds, PANEL_MARGIN, render_figure};
use canopy::inspect::render::{
    AXIS_COLORS, BLACK, Coloring, PANEL_BG, blank_panel, colormap, draw_points, tick_step,
};
use canopy::inspect::{
    ColorMode, FigureOptions, Image, InspectError, Projection, View, episode_figure, summarize,
    write_png_atomic,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Removes the shared sample datasets of earlier test runs (a `static` is never dropped, so
/// each run leaves one behind): those whose process is gone.
fn remove_stale_samples() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.strip_prefix("canopy-it-inspect-sample-") else {
            continue;
        };
        let alive = Path::new("/proc").join(pid).exists();
        if cfg!(target_os = "linux") && !alive {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// The sample bags ingested (clouds) and canonicalized (canonical), once per test run.
fn sample_datasets() -> &'static (PathBuf, PathBuf) {
    static DS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    DS.get_or_init(|| {
        remove_stale_samples();
        let root = temp_dir("inspect", "sample");
        let pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
        let clouds = root.join("clouds");
        crate::support::ingest(&[repo("data_samples/bags")], &pipeline, &clouds);
        let canonical = root.join("canonical");
        crate::support::canonicalize(&clouds, &canonical, &pipeline);
        (clouds, canonical)
    })
}

fn proj(view: View, center: [f64; 3], half: f64, size: u32) -> Projection {
    Projection {
        view,
        center,
        half,
        size,
        margin: 10,
    }
}

const RED: [u8; 3] = [255, 0, 0];

/// The 2 x 2 dot of a point at the box centre covers exactly the four pixels around the image
/// centre; points at the box faces land on the plot area's edges, y and z pointing up.
#[test]
fn points_land_where_the_projection_puts_them() {
    let c = [0.5, -0.2, 0.3];
    for view in [View::Top, View::Side] {
        let p = proj(view, c, 0.25, 240);
        let mut img = Image::new(240, 240, PANEL_BG);
        let colors = [RED];
        draw_points(&mut img, &p, &[[0.5, -0.2, 0.3]], Coloring::Stored(&colors));
        let lit: Vec<(i64, i64)> = (0..240)
            .flat_map(|y| (0..240).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get(x, y) == Some(RED))
            .collect();
        assert_eq!(lit, vec![(119, 119), (120, 119), (119, 120), (120, 120)]);

        // +half along the right axis: the right edge of the plot area (240 - 10 margin).
        assert_eq!(p.to_pixel([0.75, -0.2, 0.3]), (230.0, 120.0));
        assert_eq!(p.scale(), 440.0);
    }
    // Up is +y seen from the top, +z seen from the side.
    let top = proj(View::Top, c, 0.25, 240);
    assert_eq!(top.to_pixel([0.5, 0.05, 0.3]), (120.0, 10.0));
    assert_eq!(top.to_pixel([0.5, -0.2, 9.0]), (120.0, 120.0));
    let side = proj(View::Side, c, 0.25, 240);
    assert_eq!(side.to_pixel([0.5, -0.2, 0.05]), (120.0, 230.0));
    assert_eq!(side.to_pixel([0.5, 9.0, 0.3]), (120.0, 120.0));
}

/// Random points: every dot is at the rounded projected position, and where two points
/// overlap the nearer one (higher z from the top, smaller y from the side) is on top.
#[test]
fn random_points_and_depth_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let c = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        let half = rng.random_range(0.05..2.0);
        let p = proj(View::Top, c, half, 101);
        let q: [f32; 3] = std::array::from_fn(|k| (c[k] + rng.random_range(-half..half)) as f32);
        let mut img = Image::new(101, 101, PANEL_BG);
        let colors = [RED];
        draw_points(&mut img, &p, &[q], Coloring::Stored(&colors));
        let (fx, fy) = p.to_pixel(q.map(f64::from));
        // The dot's pixels have centres within 1 px of the position.
        let x0 = (fx - 1.5).ceil() as i64;
        let y0 = (fy - 1.5).ceil() as i64;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            assert_eq!(
                img.get(x0 + dx, y0 + dy),
                Some(RED),
                "{q:?} at ({fx}, {fy})"
            );
        }
        let lit = (0..101)
            .flat_map(|y| (0..101).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get(x, y) == Some(RED))
            .count();
        assert_eq!(lit, 4);
    }
    let blue = [0, 0, 255];
    // Same x, y; the higher one (blue) shows from the top, whichever comes first.
    let low_high = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]];
    let high_low = [[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]];
    for (pts, cols) in [(low_high, [RED, blue]), (high_low, [blue, RED])] {
        let top = proj(View::Top, [0.0; 3], 1.0, 100);
        let mut img = Image::new(100, 100, PANEL_BG);
        draw_points(&mut img, &top, &pts, Coloring::Stored(&cols));
        assert_eq!(img.get(50, 50), Some(blue));
    }
    let colors = [RED, blue];
    // From the side (viewer at -y) the point with the smaller y is nearer.
    let side = proj(View::Side, [0.0; 3], 1.0, 100);
    let mut img = Image::new(100, 100, PANEL_BG);
    draw_points(
        &mut img,
        &side,
        &[[0.0, -0.5, 0.0], [0.0, 0.5, 0.0]],
        Coloring::Stored(&colors),
    );
    assert_eq!(img.get(50, 50), Some(RED));
}

/// Height colouring maps lo / hi to the colour map's ends; a blank panel has its frame on
/// the margin's inner edge and ticks every round step.
#[test]
fn height_colours_and_frame() {
    let p = proj(View::Top, [0.0; 3], 0.5, 120);
    let mut img = blank_panel(&p);
    draw_points(
        &mut img,
        &p,
        &[[-0.2, 0.0, 1.0], [0.2, 0.0, 3.0]],
        Coloring::Height { lo: 1.0, hi: 3.0 },
    );
    let (x0, y0) = p.to_pixel([-0.2, 0.0, 1.0]);
    let (x1, y1) = p.to_pixel([0.2, 0.0, 3.0]);
    assert_eq!(img.get(x0 as i64, y0 as i64), Some(colormap(0.0)));
    assert_eq!(img.get(x1 as i64, y1 as i64), Some(colormap(1.0)));
    // Frame lines: column / row 9 and 110 (plot area 10..110).
    let frame = img.get(9, 30).unwrap();
    assert_ne!(frame, PANEL_BG);
    assert_eq!(img.get(110, 30), Some(frame));
    assert_eq!(img.get(30, 9), Some(frame));
    assert_eq!(img.get(30, 110), Some(frame));
    assert_eq!(img.get(8, 30), Some(PANEL_BG));
    // The view key: x (red) to the right, y (green) up from the top; z (blue) from the side.
    let key = (10 + 8, 110 - 8);
    assert_eq!(img.get(key.0 + 10, key.1), Some(AXIS_COLORS[0]));
    assert_eq!(img.get(key.0, key.1 - 10), Some(AXIS_COLORS[1]));
    let side = blank_panel(&proj(View::Side, [0.0; 3], 0.5, 120));
    assert_eq!(side.get(key.0, key.1 - 10), Some(AXIS_COLORS[2]));
    // Ticks every 0.1 m over 1 m: at x = -0.5 ... 0.5 on the bottom edge, 1 px long inward.
    assert_eq!(tick_step(1.0), 0.1);
    let tick_rows = 106..110;
    for k in -4..=4 {
        let (fx, _) = p.to_pixel([f64::from(k) * 0.1, 0.0, 0.0]);
        // A 1 px line is drawn in the pixel whose centre is nearest (ties to the left).
        let x = (fx - 1.0).ceil() as i64;
        for y in tick_rows.clone() {
            assert_eq!(img.get(x, y), Some(frame), "tick {k} at x {x}, y {y}");
        }
    }
}

/// A hand-built two-frame episode: the figure has the expected size, the EE cross in the raw
/// top panel at the projected EE position, the canonical origin at the canonical panels'
/// centre, and the raw box shared by both frames.
#[test]
fn figure_layout_and_markers() {
    let n = 4;
    let frame0 = [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 0.5],
    ];
    let frame1 = frame0.map(|p| [p[0] + 1.0, p[1], p[2]]);
    let points: Vec<[f32; 3]> = frame0.iter().chain(&frame1).copied().collect();
    let mean = |f: &[[f32; 3]]| -> [f32; 3] {
        std::array::from_fn(|k| f.iter().map(|p| p[k]).sum::<f32>() / f.len() as f32)
    };
    let (m0, m1) = (mean(&frame0), mean(&frame1));
    let canon_pts: Vec<[f32; 3]> = frame0
        .iter()
        .map(|p| std::array::from_fn(|k| p[k] - m0[k]))
        .chain(frame1.iter().map(|p| std::array::from_fn(|k| p[k] - m1[k])))
        .collect();
    let clouds = EpisodeClouds {
        episode: 3,
        n_points: n,
        points,
        colors: None,
        ee: vec![[0.5, 0.5, 0.25], [1.5, 0.5, 0.25]],
        canonical: Some(canopy::inspect::figure::CanonicalClouds {
            points: canon_pts,
            ee: vec![[0.1, 0.1, 0.0], [0.1, 0.1, 0.0]],
            rotation: vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 2],
            translation: vec![m0, m1],
        }),
    };
    let opts = FigureOptions {
        frames: None,
        color: ColorMode::Auto,
        panel: 200,
    };
    let fig = render_figure(&clouds, &opts).unwrap();
    assert_eq!(fig.frames, vec![0, 1]);
    assert!(fig.canonical);
    assert_eq!(fig.color, ColorMode::Height);
    // Raw box over both frames: x 0..2, y 0..1, z 0..0.5 -> centre (1, 0.5, 0.25), half 1.08.
    assert_eq!(fig.raw_center, [1.0, 0.5, 0.25]);
    assert!((fig.raw_half - 1.08).abs() < 1e-12);
    let (x_last, _) = fig.panel_origin(1, 3);
    let (_, y_last) = fig.panel_origin(1, 3);
    assert_eq!(fig.image.width(), x_last + 200 + 6);
    assert_eq!(fig.image.height(), y_last + 200 + 6);

    for row in 0..2 {
        // The EE cross: black at the projected EE position of the raw top panel.
        let (ox, oy) = fig.panel_origin(row, 0);
        let p = Projection {
            view: View::Top,
            center: fig.raw_center,
            half: fig.raw_half,
            size: 200,
            margin: PANEL_MARGIN,
        };
        let (fx, fy) = p.to_pixel(clouds.ee[row].map(f64::from));
        let at = |dx: f64, dy: f64| {
            fig.image.get(
                i64::from(ox) + (fx + dx).floor() as i64,
                i64::from(oy) + (fy + dy).floor() as i64,
            )
        };
        assert_eq!(at(0.0, 0.0), Some(BLACK), "row {row}");
        assert_eq!(at(5.0, 0.0), Some(BLACK), "row {row}");
        assert_eq!(at(0.0, -5.0), Some(BLACK), "row {row}");
        // The canonical top panel: the origin square at its centre.
        let (cx, cy) = fig.panel_origin(row, 2);
        assert_eq!(
            fig.image.get(i64::from(cx) + 100, i64::from(cy) + 100),
            Some(BLACK)
        );
        // Each raw frame's first point (x = 0 / 1) is drawn: not the background.
        let (px, py) = p.to_pixel(clouds.frame_points(row)[1].map(f64::from));
        let got = fig
            .image
            .get(
                i64::from(ox) + px.floor() as i64,
                i64::from(oy) + py.floor() as i64,
            )
            .unwrap();
        assert_ne!(got, PANEL_BG, "row {row}");
    }
    // Frames out of range and bad options name what is wrong.
    let bad = render_figure(
        &clouds,
        &FigureOptions {
            frames: Some(vec![0, 9]),
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(matches!(
        bad,
        InspectError::NoSuchFrame {
            episode: 3,
            frame: 9,
            length: 2
        }
    ));
    assert!(bad.to_string().contains("frame 9"), "{bad}");
    let bad = render_figure(
        &clouds,
        &FigureOptions {
            color: ColorMode::Stored,
            ..opts.clone()
        },
    )
    .unwrap_err();
    assert!(bad.to_string().contains("observation.colors"), "{bad}");
    let mut short = clouds.clone();
    short.points.pop();
    let bad = render_figure(&short, &opts).unwrap_err();
    assert!(bad.to_string().contains("episode 3"), "{bad}");
}

/// The figure of a real canonical episode: read through the dataset, written atomically,
/// decoded by the png crate to exactly the drawn pixels.
#[test]
fn episode_png_decodes_to_the_drawn_image() {
    let (_, canonical) = sample_datasets();
    let ds = Dataset::open(canonical).unwrap();
    let fig = episode_figure(&ds, 1, &FigureOptions::default()).unwrap();
    let len = ds.episodes()[1].length as usize;
    assert_eq!(fig.frames, vec![0, (len - 1) / 2, len - 1]);
    assert!(fig.canonical);
    assert_eq!(fig.color, ColorMode::Stored);

    let dir = temp_dir("inspect", "png");
    let out = dir.join("episode.png");
    write_png_atomic(&fig.image, &out).unwrap();
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["episode.png".to_string()], "no temporary left");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0u8; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.width, info.height),
        (fig.image.width(), fig.image.height())
    );
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(&buf[..info.buffer_size()], fig.image.to_bytes().as_slice());
    // 4 columns of 280 px panels, 3 rows.
    assert!(fig.image.width() > 4 * 280 && fig.image.height() > 3 * 280);

    // A clouds dataset draws the raw columns only.
    let (clouds, _) = sample_datasets();
    let raw = Dataset::open(clouds).unwrap();
    let fig2 = episode_figure(
        &raw,
        1,
        &FigureOptions {
            frames: Some(vec![2]),
            color: ColorMode::Height,
            panel: 100,
        },
    )
    .unwrap();
    assert!(!fig2.canonical);
    assert_eq!(fig2.frames, vec![2]);
    assert!(fig2.image.width() < 2 * 100 + 80);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A missing episode and an episode without rows are errors naming the episode.
#[test]
fn missing_and_empty_episodes_are_named() {
    let (_, canonical) = sample_datasets();
    let ds = Dataset::open(canonical).unwrap();
    let err = episode_figure(&ds, 99, &FigureOptions::default()).unwrap_err();
    assert!(matches!(
        err,
        InspectError::NoSuchEpisode {
            episode: 99,
            total: 4,
            ..
        }
    ));
    let text = err.to_string();
    assert!(
        text.contains("no episode 99") && text.contains("has 4"),
        "{text}"
    );

    let batch = ds.read_episode(2).unwrap();
    let empty = batch.slice(0, 0);
    let err = EpisodeClouds::from_batch(&empty, 2, ds.root()).unwrap_err();
    assert!(matches!(err, InspectError::EmptyEpisode { episode: 2, .. }));
    assert!(err.to_string().contains("episode 2 has no frames"), "{err}");

    // A batch without the cloud column says which column.
    let no_points = batch.project(&[0, 1, 2]).unwrap();
    let err = EpisodeClouds::from_batch(&no_points, 2, ds.root()).unwrap_err();
    assert!(err.to_string().contains("observation.points"), "{err}");
    // The decoded episode has the dataset's rows.
    let clouds = EpisodeClouds::from_batch(&batch, 2, ds.root()).unwrap();
    assert_eq!(clouds.len() as u64, ds.episodes()[2].length);
    assert_eq!(clouds.n_points, 256);
}

/// The summary of the ingest dataset: counts from the episodes, stats computed by polars, the
/// schema; the text has the counts; the binary prints the same as text and JSON.
#[test]
fn summary_of_an_ingest_dataset() {
    let (clouds, _) = sample_datasets();
    let ds = Dataset::open(clouds).unwrap();
    let s = summarize(&ds).unwrap();
    let frames: u64 = ds.episodes().iter().map(|e| e.length).sum();
    assert_eq!(s.episodes, 4);
    assert_eq!(s.frames, frames);
    assert!((120..=124).contains(&frames), "{frames}");
    assert_eq!(s.stage.as_deref(), Some("ingest"));
    assert_eq!(s.fps, 10.0);
    assert_eq!(s.tasks.len(), 1);
    assert!(s.canon.is_none());
    assert_eq!(s.data_files.len(), 1);
    let on_disk = std::fs::metadata(clouds.join(&s.data_files[0].path))
        .unwrap()
        .len();
    assert_eq!(s.data_files[0].bytes, on_disk);
    let names: Vec<&str> = s.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "index",
            "episode_index",
            "frame_index",
            "timestamp",
            "task_index",
            "timestamp_ns",
            "observation.points",
            "observation.colors",
            "observation.state",
            "action"
        ]
    );
    // Stats agree with a pass over the data.
    let pts = s
        .columns
        .iter()
        .find(|c| c.name == "observation.points")
        .unwrap();
    assert_eq!(
        pts.dtype,
        "fixed_size_list<fixed_size_list<float32, 3>, 256>"
    );
    assert_eq!(pts.shape, vec![256, 3]);
    let st = pts.stats.as_ref().unwrap();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for e in 0..4 {
        let b = ds.read_episode(e).unwrap();
        let v = f32_values(&b, "observation.points", &[256, 3]);
        for p in v.chunks_exact(3) {
            for k in 0..3 {
                lo[k] = lo[k].min(f64::from(p[k]));
                hi[k] = hi[k].max(f64::from(p[k]));
            }
        }
    }
    for k in 0..3 {
        // serde_json (without `float_roundtrip`) may parse the f64 text 1 ulp off; the f32
        // value it came from is exact.
        assert_eq!(st.min[k].as_f64().unwrap() as f32, lo[k] as f32);
        assert_eq!(st.max[k].as_f64().unwrap() as f32, hi[k] as f32);
        let m = st.mean[k].as_f64().unwrap();
        assert!(lo[k] < m && m < hi[k]);
    }
    let idx = s.columns.iter().find(|c| c.name == "index").unwrap();
    let ist = idx.stats.as_ref().unwrap();
    assert_eq!(ist.max[0].as_u64(), Some(frames - 1));

    let text = s.to_string();
    assert!(text.contains("Episodes:          4\n"), "{text}");
    assert!(
        text.contains(&format!("Frames:            {frames}\n")),
        "{text}"
    );
    assert!(text.contains("Stage:             ingest"), "{text}");
    for e in ds.episodes() {
        assert!(
            text.contains(&format!(
                "{:>5}  {:>6}        -  {}",
                e.episode_index, e.length, e.source.path
            )),
            "{text}"
        );
    }

    let exe = env!("CARGO_BIN_EXE_canopy-inspect");
    let out = std::process::Command::new(exe)
        .arg(clouds)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8(out.stdout).unwrap(), text);
    let out = std::process::Command::new(exe)
        .arg(clouds)
        .arg("--json")
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 4);
    assert_eq!(v["frames"], frames);
    assert_eq!(v["columns"][6]["name"], "observation.points");
    assert_eq!(v["columns"][6]["type"], pts.dtype);
}

/// The canonical dataset's summary counts flagged frames over the data: with flags set by hand
/// on every 7th row the count, the per-episode split and the DEGENERATE count follow, and a SQL
/// query over `canonical.flags` gives the same numbers.
#[test]
fn summary_counts_canonical_flags() {
    let (_, canonical) = sample_datasets();
    let ds = Dataset::open(canonical).unwrap();
    let s = summarize(&ds).unwrap();
    let c = s.canon.as_ref().unwrap();
    assert_eq!(s.stage.as_deref(), Some("canon"));
    assert_eq!(c.estimator.as_deref(), Some("pca"));
    assert_eq!(c.group.as_deref(), Some("so3"));
    assert_eq!(c.knn, Some(10));
    // Independently: every episode's flags column.
    let mut per_episode = Vec::new();
    for e in 0..ds.episodes().len() {
        let b = ds.read_episode(e).unwrap();
        let f = flat_values::<arrow::datatypes::UInt8Type>(
            column(&b, "canonical.flags", "t").unwrap(),
            "f",
            &[],
            "t",
        )
        .unwrap();
        per_episode.push(f.iter().filter(|v| **v != 0).count() as u64);
    }
    assert_eq!(c.flagged_per_episode, per_episode);

    // A copy with flags 1 (degenerate) on rows 0, 7, 14, ... and 2 (another bit) on row 3.
    let copy = temp_dir("inspect", "flags");
    copy_dir(canonical, &copy);
    let ds2 = Dataset::open(&copy).unwrap();
    let file = ds2.data_files().unwrap().remove(0);
    let batch = canopy::dataset::pq::read_batch(&file, None).unwrap();
    let rows = batch.num_rows();
    let flags: Vec<u8> = (0..rows)
        .map(|r| {
            if r % 7 == 0 {
                1
            } else if r == 3 {
                2
            } else {
                0
            }
        })
        .collect();
    let i = batch.schema().index_of("canonical.flags").unwrap();
    let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
    cols[i] = Arc::new(UInt8Array::from(flags.clone()));
    let edited = RecordBatch::try_new(batch.schema(), cols).unwrap();
    write_parquet(&file, &edited);

    let s2 = summarize(&Dataset::open(&copy).unwrap()).unwrap();
    let c2 = s2.canon.clone().unwrap();
    let expect_total = (0..rows).filter(|r| r % 7 == 0 || *r == 3).count() as u64;
    assert_eq!(c2.flagged_frames, expect_total);
    assert_eq!(
        c2.degenerate_frames,
        (0..rows).filter(|r| r % 7 == 0).count() as u64
    );
    let mut expect = vec![0u64; 4];
    for e in ds2.episodes() {
        for r in e.dataset_from_index..e.dataset_to_index {
            if flags[r as usize] != 0 {
                expect[e.episode_index as usize] += 1;
            }
        }
    }
    assert_eq!(c2.flagged_per_episode, expect);
    assert!(
        s2.to_string().contains(&format!(
            "Flagged frames:    {expect_total} of {rows} ({} degenerate)",
            c2.degenerate_frames
        )),
        "{s2}"
    );
    // SQL over `canonical.flags` agrees with the summary, in total and per episode.
    let ds3 = Dataset::open(&copy).unwrap();
    for (d, c) in [(&ds, s.canon.as_ref().unwrap()), (&ds3, &c2)] {
        let n = sql_rows(
            d,
            "SELECT COUNT(*) AS n FROM frames WHERE \"canonical.flags\" <> 0",
        );
        assert_eq!(n[0]["n"].as_u64(), Some(c.flagged_frames));
        let per: Vec<u64> = sql_rows(
            d,
            "SELECT episode_index, SUM(CASE WHEN \"canonical.flags\" <> 0 THEN 1 ELSE 0 END) \
             AS flagged FROM frames GROUP BY episode_index ORDER BY episode_index",
        )
        .iter()
        .map(|r| r["flagged"].as_u64().unwrap())
        .collect();
        assert_eq!(per, c.flagged_per_episode);
    }
    std::fs::remove_dir_all(&copy).unwrap();
}

/// `canopy-inspect DATASET --png` writes the figure; a bad episode fails naming it; a bag
/// given `--png` is refused.
#[test]
fn binary_draws_and_refuses() {
    let (_, canonical) = sample_datasets();
    let exe = env!("CARGO_BIN_EXE_canopy-inspect");
    let dir = temp_dir("inspect", "bin");
    let out = dir.join("e0.png");
    let r = std::process::Command::new(exe)
        .arg(canonical)
        .args(["--episode", "0", "--frames", "0,5,10", "--png"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let stdout = String::from_utf8(r.stdout).unwrap();
    assert!(stdout.contains("frames 0, 5, 10"), "{stdout}");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
    let reader = decoder.read_info().unwrap();
    assert_eq!(reader.info().height, 12 + 3 * (280 + 6));

    let r = std::process::Command::new(exe)
        .arg(canonical)
        .args(["--episode", "7", "--png"])
        .arg(dir.join("no.png"))
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("no episode 7"));
    assert!(!dir.join("no.png").exists());

    let r = std::process::Command::new(exe)
        .arg(repo("data_samples/bags/episode_001.mcap"))
        .arg("--png")
        .arg(dir.join("bag.png"))
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("needs a dataset"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Values per last-axis dimension in one frame: the product of the other axes.
fn per_frame(shape: &[usize]) -> u64 {
    shape
        .split_last()
        .map_or(1, |(_, rest)| rest.iter().product::<usize>() as u64)
}

/// polars' column statistics equal `meta/stats.json`, which the arrow writer computed
/// independently (exact integer sums, f64 deviations, episodes merged by Chan's formula):
/// every column of both sample datasets and every dimension; integers exactly, float min / max
/// as the same f32, means within 1e-6 relative; counts are frames x the other axes.
#[test]
fn polars_stats_equal_stats_json() {
    let (clouds, canonical) = sample_datasets();
    let mut worst_mean = 0.0f64;
    let mut checked = 0usize;
    for root in [clouds, canonical] {
        let ds = Dataset::open(root).unwrap();
        let json = ds.stats_json().unwrap();
        let pl = canopy::inspect::query::column_stats(&ds).unwrap();
        let mut pl_names: Vec<&str> = pl.iter().map(|c| c.name.as_str()).collect();
        let mut json_names: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        pl_names.sort_unstable();
        json_names.sort_unstable();
        assert_eq!(pl_names, json_names, "{}", root.display());
        let schema = ds.schema().unwrap();
        for c in &pl {
            let j = &json[&c.name];
            let field = schema.field_with_name(&c.name).unwrap();
            let (_, shape) = canopy::dataset::schema::leaf_and_shape(field.data_type()).unwrap();
            let dims = j["min"].as_array().unwrap().len();
            assert_eq!(c.min.len(), dims, "{}", c.name);
            assert_eq!(c.mean.len(), dims, "{}", c.name);
            assert_eq!(c.max.len(), dims, "{}", c.name);
            let frames = j["count"][0].as_u64().unwrap();
            assert_eq!(frames, ds.info().total_frames);
            for d in 0..dims {
                assert_eq!(c.count[d], frames * per_frame(&shape), "{} [{d}]", c.name);
                for (stat, got) in [("min", &c.min[d]), ("max", &c.max[d])] {
                    let want = &j[stat][d];
                    if want.is_i64() || want.is_u64() {
                        assert_eq!(Some(got), want.as_number(), "{} {stat}[{d}]", c.name);
                        assert!(got.is_i64() || got.is_u64(), "{} stays an integer", c.name);
                    } else {
                        // The f32 value both came from (serde_json may read the text 1 ulp
                        // off in f64).
                        let (g, w) = (got.as_f64().unwrap(), want.as_f64().unwrap());
                        assert_eq!(g as f32, w as f32, "{} {stat}[{d}]", c.name);
                        assert!((g - w).abs() <= 1e-12 * w.abs(), "{} {stat}[{d}]", c.name);
                    }
                }
                let (g, w) = (c.mean[d], j["mean"][d].as_f64().unwrap());
                let rel = (g - w).abs() / g.abs().max(w.abs()).max(f64::MIN_POSITIVE);
                assert!(rel <= 1e-6, "{} mean[{d}]: {g} vs {w} ({rel:e})", c.name);
                worst_mean = worst_mean.max(rel);
                checked += 1;
            }
        }
    }
    eprintln!(
        "polars vs stats.json: {checked} dimensions, worst mean relative difference {worst_mean:e}"
    );
    assert!(checked > 60, "{checked}");
}

/// Every SQL result as JSON rows (through the same writer the binary uses).
fn sql_rows(ds: &Dataset, query: &str) -> Vec<serde_json::Value> {
    let df = canopy::inspect::sql(ds, query).unwrap();
    let text = canopy::inspect::rows_json(&df).unwrap();
    serde_json::from_str::<serde_json::Value>(&text)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

/// SQL over `frames`: frames per episode are the episodes' lengths, a cell of a vector column
/// is the row's stored vector, a join with `episodes` and with `tasks` lines up.
#[test]
fn sql_over_frames_episodes_and_tasks() {
    let (_, canonical) = sample_datasets();
    let ds = Dataset::open(canonical).unwrap();
    let rows = sql_rows(
        &ds,
        "SELECT episode_index, COUNT(*) AS n FROM frames GROUP BY episode_index ORDER BY \
         episode_index",
    );
    let lengths: Vec<(u64, u64)> = ds
        .episodes()
        .iter()
        .map(|e| (e.episode_index, e.length))
        .collect();
    let got: Vec<(u64, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["episode_index"].as_u64().unwrap(),
                r["n"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(got, lengths);

    // Row 5 of episode 1: its state vector, its 256 x 3 canonical cloud.
    let rows = sql_rows(
        &ds,
        "SELECT \"index\", \"observation.state\", \"canonical.points\" FROM frames \
         WHERE episode_index = 1 AND frame_index = 5",
    );
    assert_eq!(rows.len(), 1);
    let b = ds.read_episode(1).unwrap();
    let state = f32_values(&b, "observation.state", &[8]);
    let got: Vec<f32> = rows[0]["observation.state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(got, state[5 * 8..6 * 8]);
    let pts = f32_values(&b, "canonical.points", &[256, 3]);
    let cloud = rows[0]["canonical.points"].as_array().unwrap();
    assert_eq!(cloud.len(), 256);
    for (i, p) in cloud.iter().enumerate() {
        let p: Vec<f32> = p
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(
            p,
            pts[(5 * 256 + i) * 3..(5 * 256 + i + 1) * 3],
            "point {i}"
        );
    }
    let first = ds.episodes()[1].dataset_from_index;
    assert_eq!(rows[0]["index"].as_u64(), Some(first + 5));
    // Fixed-size arrays are lists in SQL: 1-based subscripts and ARRAY_LENGTH work.
    let rows = sql_rows(
        &ds,
        "SELECT \"observation.state\"[1] AS x, \"observation.state\"[8] AS g, \
         \"canonical.points\"[2] AS p1, ARRAY_LENGTH(\"canonical.points\") AS n FROM frames \
         WHERE episode_index = 1 AND frame_index = 5",
    );
    assert_eq!(rows[0]["x"].as_f64().map(|v| v as f32), Some(state[5 * 8]));
    assert_eq!(
        rows[0]["g"].as_f64().map(|v| v as f32),
        Some(state[5 * 8 + 7])
    );
    let p1: Vec<f32> = rows[0]["p1"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(p1, pts[(5 * 256 + 1) * 3..(5 * 256 + 2) * 3]);
    assert_eq!(rows[0]["n"].as_u64(), Some(256));

    // A join with the episodes table: every frame finds its episode, counts match lengths.
    let rows = sql_rows(
        &ds,
        "SELECT f.episode_index, COUNT(*) AS n, MIN(e.length) AS len, \
         MIN(e.\"canopy/source_path\") AS source \
         FROM frames f JOIN episodes e ON f.episode_index = e.episode_index \
         GROUP BY f.episode_index ORDER BY f.episode_index",
    );
    assert_eq!(rows.len(), 4);
    for (r, e) in rows.iter().zip(ds.episodes()) {
        assert_eq!(r["n"].as_u64(), Some(e.length));
        assert_eq!(r["len"].as_u64(), Some(e.length));
        assert_eq!(r["source"].as_str(), Some(e.source.path.as_str()));
    }
    // And with the tasks table.
    let rows = sql_rows(
        &ds,
        "SELECT t.task, COUNT(*) AS n FROM frames f JOIN tasks t ON f.task_index = t.task_index \
         GROUP BY t.task",
    );
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["task"].as_str(), Some(ds.tasks()[0].as_str()));
    assert_eq!(rows[0]["n"].as_u64(), Some(ds.info().total_frames));
}

/// A query polars cannot parse and one on a missing column are errors that name the query
/// and the dataset; so is any query over a truncated data file (no panic).
#[test]
fn bad_queries_and_damaged_files_are_errors() {
    let (clouds, _) = sample_datasets();
    let ds = Dataset::open(clouds).unwrap();
    for query in [
        "SELEC episode_index FROM frames",
        "SELECT \"no.such.column\" FROM frames",
        "SELECT * FROM no_such_table",
    ] {
        let err = canopy::inspect::sql(&ds, query).unwrap_err();
        assert!(
            matches!(&err, InspectError::Sql { query: q, .. } if q == query),
            "{err}"
        );
        let text = err.to_string();
        assert!(text.contains(query), "{text}");
        assert!(text.contains(&clouds.display().to_string()), "{text}");
    }
    let err = canopy::inspect::sql(&ds, "SELECT \"no.such.column\" FROM frames").unwrap_err();
    assert!(err.to_string().contains("no.such.column"), "{err}");

    // The data file cut in half: the summary and a query fail, naming the dataset.
    let copy = temp_dir("inspect", "damaged");
    copy_dir(clouds, &copy);
    let ds2 = Dataset::open(&copy).unwrap();
    let file = ds2.data_files().unwrap().remove(0);
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
    let err = summarize(&ds2).unwrap_err();
    assert!(
        err.to_string().contains(&copy.display().to_string()),
        "{err}"
    );
    let err = canopy::inspect::sql(&ds2, "SELECT COUNT(*) FROM frames").unwrap_err();
    assert!(matches!(err, InspectError::Sql { .. }), "{err}");
    assert!(err.to_string().contains("table `frames`"), "{err}");
    // Garbage of the right size at the file's head.
    let mut junk = bytes.clone();
    for b in junk.iter_mut().take(4096) {
        *b = 0x5a;
    }
    std::fs::write(&file, &junk).unwrap();
    let err = canopy::inspect::sql(&ds2, "SELECT MAX(\"index\") AS m FROM frames").unwrap_err();
    assert!(err.to_string().contains("SELECT MAX"), "{err}");
    std::fs::remove_dir_all(&copy).unwrap();
}

/// `canopy-inspect DATASET --sql`: the text table has the counts and says how many rows it
/// left out; `--json` rows parse to the episodes' lengths; a bad query exits 1 naming it.
#[test]
fn binary_runs_sql() {
    let (clouds, _) = sample_datasets();
    let ds = Dataset::open(clouds).unwrap();
    let exe = env!("CARGO_BIN_EXE_canopy-inspect");
    let q = "SELECT episode_index, COUNT(*) AS n FROM frames GROUP BY episode_index ORDER BY \
             episode_index";
    let out = std::process::Command::new(exe)
        .arg(clouds)
        .args(["--sql", q])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3 + 4 + 1, "{text}");
    assert_eq!(
        lines[0].split_whitespace().collect::<Vec<_>>(),
        ["episode_index", "n"]
    );
    for (line, e) in lines[3..7].iter().zip(ds.episodes()) {
        let cells: Vec<u64> = line
            .split_whitespace()
            .map(|c| c.parse().unwrap())
            .collect();
        assert_eq!(cells, [e.episode_index, e.length], "{text}");
    }
    assert_eq!(lines[7], "(4 rows, 2 columns)");

    let out = std::process::Command::new(exe)
        .arg(clouds)
        .args(["--sql", q, "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let got: Vec<(u64, u64)> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["episode_index"].as_u64().unwrap(),
                r["n"].as_u64().unwrap(),
            )
        })
        .collect();
    let want: Vec<(u64, u64)> = ds
        .episodes()
        .iter()
        .map(|e| (e.episode_index, e.length))
        .collect();
    assert_eq!(got, want);

    // Every frame's index, 5 rows printed: the table says how many were left out.
    let out = std::process::Command::new(exe)
        .arg(clouds)
        .args(["--sql", "SELECT \"index\" FROM frames", "--max-rows", "5"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let frames = ds.info().total_frames;
    assert!(
        text.contains(&format!(
            "({frames} rows, 1 column; showing the first 5, {} left out)",
            frames - 5
        )),
        "{text}"
    );
    let values: Vec<&str> = text.lines().skip(3).take(5).map(str::trim).collect();
    assert_eq!(values, ["0", "1", "2", "3", "4"], "{text}");

    let out = std::process::Command::new(exe)
        .arg(clouds)
        .args(["--sql", "SELECT nope FROM frames"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("SELECT nope FROM frames"), "{err}");
}

/// A NaN in a float column (which canopy's writer refuses, so only a foreign or edited file
/// has one) makes the summary an error naming the column and dimension, not a silent number.
#[test]
fn a_nan_in_the_data_is_named() {
    let (clouds, _) = sample_datasets();
    let copy = temp_dir("inspect", "nan");
    copy_dir(clouds, &copy);
    let ds = Dataset::open(&copy).unwrap();
    let file = ds.data_files().unwrap().remove(0);
    let batch = canopy::dataset::pq::read_batch(&file, None).unwrap();
    let i = batch.schema().index_of("timestamp").unwrap();
    let mut ts: Vec<f32> = batch
        .column(i)
        .as_any()
        .downcast_ref::<arrow::array::Float32Array>()
        .unwrap()
        .values()
        .to_vec();
    ts[3] = f32::NAN;
    let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
    cols[i] = Arc::new(arrow::array::Float32Array::from(ts));
    let edited = RecordBatch::try_new(batch.schema(), cols).unwrap();
    write_parquet(&file, &edited);
    let err = summarize(&Dataset::open(&copy).unwrap()).unwrap_err();
    assert!(
        matches!(&err, InspectError::Stats { column, dim: 0, .. } if column == "timestamp"),
        "{err}"
    );
    assert!(err.to_string().contains("not a finite number"), "{err}");
    // SQL still reads it: the NaN is a value like any other.
    let rows = sql_rows(
        &Dataset::open(&copy).unwrap(),
        "SELECT \"timestamp\" FROM frames WHERE \"index\" = 3",
    );
    assert!(rows[0]["timestamp"].is_null(), "NaN prints as null in JSON");
    std::fs::remove_dir_all(&copy).unwrap();
}

/// Writes `batch` as the whole parquet file `path` (tests that edit a column of a data file).
fn write_parquet(path: &Path, batch: &RecordBatch) {
    let mut w = parquet::arrow::ArrowWriter::try_new(
        std::fs::File::create(path).unwrap(),
        batch.schema(),
        None,
    )
    .unwrap();
    w.write(batch).unwrap();
    w.close().unwrap();
}

/// The flat f32 values of column `name` of a batch, its fixed-size-list shape `dims`.
fn f32_values<'a>(b: &'a RecordBatch, name: &str, dims: &[usize]) -> &'a [f32] {
    flat_values::<arrow::datatypes::Float32Type>(column(b, name, "t").unwrap(), name, dims, "t")
        .unwrap()
}

/// A dataset whose episodes table spans several `meta/episodes` files (and its data several
/// data files): the summary, the `episodes` SQL table and its join with `frames` see every
/// episode and frame, and the binary lists the files.
#[test]
fn every_episodes_file_is_read() {
    use canopy::dataset::{ActionKind, FinalizeOptions, IngestShape, Provenance};
    let dir = temp_dir("inspect", "split");
    let out = dir.join("ds");
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let shape = IngestShape {
        n_points: 24,
        colors: true,
        action: ActionKind::Absolute,
    };
    let eps: Vec<_> = (0..7)
        .map(|i| crate::dataset::episode(&mut rng, &shape, 4 + i, &format!("s/{i}"), "t"))
        .collect();
    let prov = Provenance::new("ingest", "[ingest]\n# split\n".to_string());
    let mut opts = FinalizeOptions::new(prov, 10.0);
    // About two episodes rows a file.
    opts.file_size_limit_bytes = Some(6000);
    crate::dataset::build_with(&out, &shape, &eps, opts);
    let ds = Dataset::open(&out).unwrap();
    let n_files = ds.episodes_files().len();
    assert!(n_files >= 3, "{:?}", ds.episodes_files());
    let frames: u64 = eps.iter().map(|e| e.frames.len() as u64).sum();
    let s = summarize(&ds).unwrap();
    assert_eq!((s.episodes, s.frames), (7, frames));
    assert_eq!(s.episode_list.len(), 7);
    assert_eq!(s.episodes_files.len(), n_files);
    assert_eq!(
        s.episodes_files[1],
        "meta/episodes/chunk-000/file-001.parquet"
    );
    assert!(s.data_files.len() >= 2);
    let rows = sql_rows(
        &ds,
        "SELECT COUNT(*) AS n, SUM(length) AS frames, MAX(episode_index) AS last FROM episodes",
    );
    assert_eq!(rows[0]["n"].as_u64(), Some(7));
    assert_eq!(rows[0]["frames"].as_u64(), Some(frames));
    assert_eq!(rows[0]["last"].as_u64(), Some(6));
    let joined = sql_rows(
        &ds,
        "SELECT COUNT(*) AS n FROM frames JOIN episodes \
         ON frames.episode_index = episodes.episode_index",
    );
    assert_eq!(joined[0]["n"].as_u64(), Some(frames));
    let text = s.to_string();
    assert!(
        text.contains(&format!("Episodes table:    {n_files} files\n")),
        "{text}"
    );
    let exe = env!("CARGO_BIN_EXE_canopy-inspect");
    let r = std::process::Command::new(exe).arg(&out).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(String::from_utf8(r.stdout).unwrap(), text);
    std::fs::remove_dir_all(&dir).unwrap();
}
