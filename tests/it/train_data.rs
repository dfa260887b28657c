//! The trainer's data (issue 10 "Build" 1, 2): loading canonical datasets and the refusals,
//! the split, windows (padding, mask, gap cut), the re-expression of rows in T_t, the
//! normalizer and the batches, on the sample bags ingested and canonicalized.

use crate::support::{canonicalize, copy_dir, ingest, repo, temp_dir};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use canopy::action::{ActionKind, STATE_DIM};
use canopy::canon::canonicalize::{
    absolute_action_pose, action_to_base, relative_action_pose, state_pose, to_base_point,
};
use canopy::config::{Estimator, ObsFrame, Pipeline, TrainConfig};
use canopy::geometry::Se3;
use canopy::train::batches::{BatchLoader, LoaderInput, make_batch, train_batch_windows};
use canopy::train::data::{TrainData, load};
use canopy::train::normalize::{Affine, Normalizer};
use canopy::train::split::{EpisodeRef, Split, split_episodes, val_count};
use canopy::train::windows::{Window, WindowSpec, segments, stored_frame, window_rows, windows};

struct Sample {
    clouds: PathBuf,
    canonical: PathBuf,
    data: TrainData,
}

fn pipeline() -> Pipeline {
    Pipeline::load(&repo("pipelines/sample.toml")).unwrap()
}

/// The four sample bags (absolute control), ingested and canonicalized once per test run.
fn sample() -> &'static Sample {
    static S: OnceLock<Sample> = OnceLock::new();
    S.get_or_init(|| {
        let root = temp_dir("train-data", "sample");
        let p = pipeline();
        let clouds = root.join("clouds");
        ingest(&[repo("data_samples/bags")], &p, &clouds);
        let canonical = root.join("canonical");
        canonicalize(&clouds, &canonical, &p);
        let data = load(std::slice::from_ref(&canonical)).unwrap();
        Sample {
            clouds,
            canonical,
            data,
        }
    })
}

/// One sample bag with relative control, ingested and canonicalized once per test run.
fn relative() -> &'static (PathBuf, TrainData) {
    static S: OnceLock<(PathBuf, TrainData)> = OnceLock::new();
    S.get_or_init(|| {
        let root = temp_dir("train-data", "relative");
        let mut p = pipeline();
        p.ingest.control = ActionKind::Relative;
        let clouds = root.join("clouds");
        ingest(&[repo("data_samples/bags/episode_001.mcap")], &p, &clouds);
        let canonical = root.join("canonical");
        canonicalize(&clouds, &canonical, &p);
        let data = load(std::slice::from_ref(&canonical)).unwrap();
        (canonical, data)
    })
}

fn spec() -> WindowSpec {
    WindowSpec::of(&TrainConfig::default())
}

fn all_refs(d: &TrainData) -> Vec<EpisodeRef> {
    d.episodes
        .iter()
        .map(|e| EpisodeRef {
            dataset: e.dataset,
            episode: e.episode,
        })
        .collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

fn pose_close(a: &Se3, b: &Se3, tol: f64) -> bool {
    close(&a.translation, &b.translation, tol)
        && close(a.rotation.as_flattened(), b.rotation.as_flattened(), tol)
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|x| f64::from(*x)).collect()
}

#[test]
fn sample_loads_with_its_shapes() {
    let s = sample();
    let d = &s.data;
    assert_eq!(d.action, ActionKind::Absolute);
    assert_eq!((d.n_points, d.q_stored), (256, 10));
    assert_eq!(d.datasets.len(), 1);
    assert_eq!(d.datasets[0].episodes, 4);
    assert_eq!(d.datasets[0].fps, 10.0);
    assert_eq!(d.datasets[0].hash.len(), 64);
    let rows: Vec<usize> = d.episodes.iter().map(|e| e.rows).collect();
    assert_eq!(rows.iter().sum::<usize>(), 122);
    assert_eq!(d.total_rows(), 122);
    for e in &d.episodes {
        let r = e.rows;
        assert_eq!(e.timestamp.len(), r);
        assert_eq!(e.points.len(), r * 256 * 3);
        assert_eq!(e.canonical_points.len(), r * 256 * 3);
        assert_eq!(e.state.len(), r * STATE_DIM);
        assert_eq!(e.canonical_action.len(), r * 10);
        assert_eq!(e.neighbors.len(), r * 256 * 10);
        assert_eq!(e.rotation.len(), r * 9);
        assert_eq!(e.flags.len(), r);
    }
    // The same bytes copied elsewhere hash the same; a dataset given twice loads twice.
    let two = load(&[s.canonical.clone(), s.canonical.clone()]).unwrap();
    assert_eq!(two.episodes.len(), 8);
    assert_eq!(two.datasets[0].hash, two.datasets[1].hash);
    assert_eq!(two.episodes[5].dataset, 1);
    assert_eq!(two.episodes[5].episode, 1);
}

#[test]
fn segments_cut_at_timestamp_gaps() {
    let ts = [0.0, 0.1, 0.2, 0.4, 0.5, 0.6, 0.9];
    assert_eq!(segments(&ts, 10.0), vec![(0, 3), (3, 6), (6, 7)]);
    // 1.4 / fps is not a gap; 1.6 / fps is.
    assert_eq!(segments(&[0.0, 0.14, 0.3], 10.0), vec![(0, 2), (2, 3)]);
    assert_eq!(segments(&[], 10.0), Vec::<(usize, usize)>::new());
}

#[test]
fn windows_per_episode_padding_and_mask() {
    let d = &sample().data;
    let spec = spec();
    let ws = windows(d, &all_refs(d), &spec);
    // Per segment of L rows: starts -(To - 1) ..= L - H + (Ta - 1), i.e. L - 16 + 7 + 1 + 1 = L - 7.
    for (i, e) in d.episodes.iter().enumerate() {
        let segs = segments(&e.timestamp, 10.0);
        let want: usize = segs.iter().map(|(a, b)| (b - a).saturating_sub(7)).sum();
        let got = ws.iter().filter(|w| w.episode == i).count();
        assert_eq!(got, want, "episode {i}: {segs:?}");
    }
    let per_episode: Vec<usize> = (0..4)
        .map(|i| ws.iter().filter(|w| w.episode == i).count())
        .collect();
    let rows: Vec<usize> = d.episodes.iter().map(|e| e.rows).collect();
    // 3 s at 10 Hz, no dropped ticks in the sample: one segment per episode.
    assert_eq!(rows, [31, 30, 31, 30]);
    assert_eq!(per_episode, [24, 23, 24, 23]);

    // The first window of episode 0 starts one row early: row 0 repeated, masked out.
    let first = ws[0];
    assert_eq!((first.episode, first.start), (0, -1));
    let r = window_rows(d, &first, &spec, 10).unwrap();
    let a = 10;
    assert_eq!(r.mask[0], 0.0);
    assert!(r.mask[1..].iter().all(|m| *m == 1.0));
    assert_eq!(r.action[..a], r.action[a..2 * a]);
    let np = 256 * 3;
    assert_eq!(r.points[..np], r.points[np..2 * np]);
    assert_eq!(r.state[..8], r.state[8..16]);
    assert_eq!(r.neighbors[..2560], r.neighbors[2560..]);
    // Frame t is row 0 itself: the window's points are the stored canonical ones.
    assert_eq!(r.points[np..], d.episodes[0].canonical_points[..np]);

    // The last window of episode 0: rows L-9 .. L+6, the last 7 repeat row L-1, masked.
    let l = d.episodes[0].rows;
    let last = *ws.iter().rfind(|w| w.episode == 0).unwrap();
    assert_eq!(last.start, l as isize - 9);
    let r = window_rows(d, &last, &spec, 10).unwrap();
    assert_eq!(r.mask.iter().sum::<f32>(), 9.0);
    assert!(r.mask[..9].iter().all(|m| *m == 1.0));
    for k in 9..16 {
        assert_eq!(last.row(k), (l - 1, false));
        assert_eq!(r.action[k * a..(k + 1) * a], r.action[8 * a..9 * a]);
    }
    assert_eq!(last.frame_row(&spec), l - 8);
}

#[test]
fn a_dropped_row_cuts_the_episode_in_two() {
    let mut d = sample().data.clone();
    let e = &mut d.episodes[0];
    let l = e.rows;
    let drop_row = |v: &mut Vec<f32>, w: usize| {
        v.drain(10 * w..11 * w);
    };
    drop_row(&mut e.timestamp, 1);
    drop_row(&mut e.rotation, 9);
    drop_row(&mut e.translation, 3);
    drop_row(&mut e.points, 768);
    drop_row(&mut e.canonical_points, 768);
    drop_row(&mut e.state, 8);
    drop_row(&mut e.canonical_state, 8);
    drop_row(&mut e.action, 10);
    drop_row(&mut e.canonical_action, 10);
    e.neighbors.drain(10 * 2560..11 * 2560);
    e.flags.remove(10);
    e.rows -= 1;
    assert_eq!(segments(&e.timestamp, 10.0), vec![(0, 10), (10, l - 1)]);
    let spec = spec();
    let ws = windows(&d, &all_refs(&d), &spec);
    let ep0: Vec<&Window> = ws.iter().filter(|w| w.episode == 0).collect();
    assert_eq!(ep0.len(), (10 - 7) + (l - 1 - 10 - 7));
    // No window reads across the gap.
    for w in ep0 {
        let rows: Vec<usize> = (0..16).map(|k| w.row(k).0).collect();
        assert!(
            rows.iter().all(|r| *r < 10) || rows.iter().all(|r| *r >= 10),
            "{w:?}: {rows:?}"
        );
    }
}

#[test]
fn absolute_actions_are_re_expressed_in_frame_t() {
    let d = &sample().data;
    let spec = spec();
    let ws = windows(d, &all_refs(d), &spec);
    let mut checked = 0;
    for w in ws.iter().step_by(5) {
        let e = &d.episodes[w.episode];
        let r = window_rows(d, w, &spec, 10).unwrap();
        let t = w.frame_row(&spec);
        let ft = stored_frame(e, t).unwrap();
        for k in 0..16 {
            let (s, _) = w.row(k);
            let row = &r.action[k * 10..(k + 1) * 10];
            // Back to base with T_t gives the raw action.
            let back = action_to_base(&ft, ActionKind::Absolute, row).unwrap();
            assert!(
                close(&f64s(&back), &f64s(&e.action[s * 10..(s + 1) * 10]), 1e-6),
                "{w:?} row {k}"
            );
            // X · A_cn,s with X = T_t^-1 T_s (the stored canonical action of row s).
            let fs = stored_frame(e, s).unwrap();
            let x = ft.se3().inverse().compose(&fs.se3());
            let want =
                x.compose(&absolute_action_pose(&e.canonical_action[s * 10..][..10]).unwrap());
            assert!(pose_close(&absolute_action_pose(row).unwrap(), &want, 1e-6));
            if s == t {
                assert!(close(
                    &f64s(row),
                    &f64s(&e.canonical_action[t * 10..(t + 1) * 10]),
                    1e-6
                ));
            }
            checked += 1;
        }
    }
    assert!(checked >= 16 * 18, "{checked}");
}

#[test]
fn obs_frame_last_puts_observations_in_frame_t() {
    let d = &sample().data;
    let mut spec = spec();
    spec.obs_frame = ObsFrame::Last;
    let ws = windows(d, &all_refs(d), &spec);
    let own = WindowSpec {
        obs_frame: ObsFrame::Own,
        ..spec
    };
    for w in ws.iter().step_by(7) {
        let e = &d.episodes[w.episode];
        let r = window_rows(d, w, &spec, 10).unwrap();
        let ro = window_rows(d, w, &own, 10).unwrap();
        assert_eq!(r.action, ro.action);
        let t = w.frame_row(&spec);
        let ft = stored_frame(e, t).unwrap();
        // Row t: the stored canonical cloud and state up to rounding.
        let np = 768;
        assert!(close(
            &f64s(&r.points[np..]),
            &f64s(&e.canonical_points[t * np..(t + 1) * np]),
            1e-6
        ));
        assert!(close(
            &f64s(&r.state[8..]),
            &f64s(&e.canonical_state[t * 8..(t + 1) * 8]),
            1e-6
        ));
        // Row 0 mapped back with T_t is the raw base-frame cloud.
        let (s, _) = w.row(0);
        for (p, raw) in r.points[..np]
            .chunks_exact(3)
            .zip(e.points[s * np..(s + 1) * np].chunks_exact(3))
        {
            let b = to_base_point(&ft, &f64s(p).try_into().unwrap());
            assert!(close(&b, &f64s(raw), 1e-6), "{b:?} {raw:?}");
        }
    }
}

#[test]
fn relative_actions_are_conjugated_into_frame_t() {
    let (_, d) = relative();
    assert_eq!(d.action, ActionKind::Relative);
    let spec = spec();
    let ws = windows(d, &all_refs(d), &spec);
    assert_eq!(ws.len(), d.episodes[0].rows - 7);
    let e = &d.episodes[0];
    let mut checked = 0;
    for w in &ws {
        let r = window_rows(d, w, &spec, 10).unwrap();
        let ft = stored_frame(e, w.frame_row(&spec)).unwrap();
        let tinv = ft.se3().inverse();
        for k in 0..15 {
            let ((s, real), (s1, real1)) = (w.row(k), w.row(k + 1));
            if !(real && real1) {
                continue;
            }
            // ΔA' S'_s = S'_{s+1} with S' = T_t^-1 S: the next state, in T_t.
            let da = relative_action_pose(&r.action[k * 7..(k + 1) * 7]).unwrap();
            let st = tinv.compose(&state_pose(&e.state[s * 8..(s + 1) * 8]).unwrap());
            let st1 = tinv.compose(&state_pose(&e.state[s1 * 8..(s1 + 1) * 8]).unwrap());
            assert!(pose_close(&da.compose(&st), &st1, 1e-6), "{w:?} row {k}");
            // X ΔA_cn,s X^-1 with X = T_t^-1 T_s.
            let fs = stored_frame(e, s).unwrap();
            let x = tinv.compose(&fs.se3());
            let cn = relative_action_pose(&e.canonical_action[s * 7..(s + 1) * 7]).unwrap();
            let conj = x.compose(&cn).compose(&x.inverse());
            assert!(pose_close(&da, &conj, 1e-6));
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked}");
}

#[test]
fn normalizer_maps_the_train_rows_onto_minus_one_one() {
    let d = &sample().data;
    let spec = spec();
    let split = split_episodes(d, 0.25, 0);
    let ws = windows(d, &split.train, &spec);
    let norm = Normalizer::fit(d, &ws, &spec).unwrap();
    let mut lo = [
        vec![f32::INFINITY; 3],
        vec![f32::INFINITY; 8],
        vec![f32::INFINITY; 10],
    ];
    let mut hi = [
        vec![f32::NEG_INFINITY; 3],
        vec![f32::NEG_INFINITY; 8],
        vec![f32::NEG_INFINITY; 10],
    ];
    let b = make_batch(d, &ws, &spec, &norm, 10).unwrap();
    let mut track = |f: usize, v: &[f32], dim: usize| {
        for row in v.chunks_exact(dim) {
            for (j, x) in row.iter().enumerate() {
                lo[f][j] = lo[f][j].min(*x);
                hi[f][j] = hi[f][j].max(*x);
            }
        }
    };
    track(0, &b.points, 3);
    track(1, &b.state, 8);
    let valid: Vec<f32> = b
        .action
        .chunks_exact(10)
        .zip(&b.mask)
        .filter(|(_, m)| **m > 0.0)
        .flat_map(|(r, _)| r.to_vec())
        .collect();
    track(2, &valid, 10);
    for (f, aff) in [&norm.points, &norm.state, &norm.action].iter().enumerate() {
        for j in 0..aff.dims() {
            if f64::from(aff.max[j]) - f64::from(aff.min[j]) < 1e-4 {
                assert_eq!(aff.scale[j], 1.0);
                assert!(lo[f][j].abs() <= 1e-6 && hi[f][j] <= 1e-4, "{f} {j}");
            } else {
                assert!(
                    (lo[f][j] + 1.0).abs() <= 1e-6,
                    "field {f} dim {j}: {}",
                    lo[f][j]
                );
                assert!(
                    (hi[f][j] - 1.0).abs() <= 1e-6,
                    "field {f} dim {j}: {}",
                    hi[f][j]
                );
            }
        }
    }
    // Masked rows are outside the action fit; the round trip of one row.
    let mut x = b.action[..10].to_vec();
    norm.action.unapply(&mut x);
    norm.action.apply(&mut x);
    assert!(close(&f64s(&x), &f64s(&b.action[..10]), 1e-6));
    // stats.json round trip, with its mode.
    let dir = temp_dir("train-data", "stats");
    let p = dir.join("stats.json");
    norm.save(&p).unwrap();
    assert!(std::fs::read_to_string(&p).unwrap().contains("\"per_dim\""));
    assert_eq!(Normalizer::load(&p).unwrap(), norm);
}

#[test]
fn affine_by_hand_and_the_range_eps_rule() {
    // Diffusion Policy's limits rule: a constant dimension is shifted to 0, not scaled.
    let a = Affine::from_limits(&[0.0, 5.0, -2.0], &[2.0, 5.00001, 6.0]);
    assert_eq!(a.scale, vec![1.0, 1.0, 0.25]);
    assert_eq!(a.offset, vec![-1.0, -5.0, -0.5]);
    let mut x = vec![0.0, 5.0, -2.0, 2.0, 5.00001, 6.0, 1.0, 5.0, 2.0];
    a.apply(&mut x);
    assert!(close(
        &f64s(&x),
        &[-1.0, 0.0, -1.0, 1.0, 1e-5, 1.0, 0.0, 0.0, 0.0],
        1e-6
    ));
}

#[test]
fn split_is_seeded_by_episode_and_checked_on_resume() {
    assert_eq!(val_count(4, 0.25), 1);
    assert_eq!(val_count(10, 0.25), 3);
    assert_eq!(val_count(2, 0.1), 1);
    assert_eq!(val_count(3, 0.99), 2);
    assert_eq!(val_count(1, 0.5), 0);
    assert_eq!(val_count(10, 0.0), 0);
    let d = &sample().data;
    let a = split_episodes(d, 0.25, 7);
    assert_eq!(a, split_episodes(d, 0.25, 7));
    assert_eq!((a.train.len(), a.val.len()), (3, 1));
    let mut all = [a.train.clone(), a.val.clone()].concat();
    all.sort();
    assert_eq!(all, all_refs(d));
    // Different seeds pick different validation episodes over a few seeds.
    let picks: std::collections::BTreeSet<EpisodeRef> =
        (0..16).map(|s| split_episodes(d, 0.25, s).val[0]).collect();
    assert!(picks.len() >= 3, "{picks:?}");

    let dir = temp_dir("train-data", "split");
    let p = dir.join("split.json");
    a.save(&p).unwrap();
    let b = Split::load(&p).unwrap();
    assert_eq!(a, b);
    b.check(d).unwrap();
    let mut other = d.clone();
    other.datasets[0].hash = "0".repeat(64);
    let e = b.check(&other).unwrap_err().to_string();
    assert!(
        e.contains(&d.datasets[0].hash) && e.contains(&"0".repeat(64)),
        "{e}"
    );
}

fn loader(d: &Arc<TrainData>, ws: &[Window], norm: &Normalizer, first: u64) -> BatchLoader {
    let input = LoaderInput {
        data: Arc::clone(d),
        windows: ws.to_vec(),
        spec: spec(),
        normalizer: norm.clone(),
        q: 4,
        seed: 3,
        batch: 16,
        shards: 1,
    };
    BatchLoader::spawn(input, first, 8, 2).unwrap()
}

#[test]
fn batches_are_a_function_of_seed_and_step() {
    // Every epoch of 10 windows is a permutation; step 2 of batch 4 crosses into epoch 1.
    let steps: Vec<Vec<usize>> = (0..5).map(|k| train_batch_windows(10, 4, 9, k)).collect();
    let flat: Vec<usize> = steps.concat();
    for epoch in flat.chunks(10) {
        let mut e = epoch.to_vec();
        e.sort();
        assert_eq!(e, (0..10).collect::<Vec<_>>());
    }
    assert_ne!(flat[..10], flat[10..20]);
    assert_eq!(train_batch_windows(10, 4, 9, 2), steps[2]);
    assert_ne!(train_batch_windows(10, 4, 10, 2), steps[2]);
    assert!(train_batch_windows(0, 4, 9, 2).is_empty());

    let s = sample();
    let d = Arc::new(s.data.clone());
    let spec = spec();
    let split = split_episodes(&d, 0.25, 0);
    let ws = windows(&d, &split.train, &spec);
    let norm = Normalizer::fit(&d, &ws, &spec).unwrap();
    let a: Vec<(u64, _)> = loader(&d, &ws, &norm, 0).map(Result::unwrap).collect();
    let b: Vec<(u64, _)> = loader(&d, &ws, &norm, 0).map(Result::unwrap).collect();
    let resumed: Vec<(u64, _)> = loader(&d, &ws, &norm, 5).map(Result::unwrap).collect();
    assert_eq!(
        a.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
        (0..8).collect::<Vec<_>>()
    );
    assert_eq!(a, b);
    assert_eq!(resumed[..], a[5..]);
    let (k, shards) = &a[6];
    let batch = &shards[0];
    let idx = train_batch_windows(ws.len(), 16, 3, *k);
    let chosen: Vec<Window> = idx.iter().map(|i| ws[*i]).collect();
    assert_eq!(*batch, make_batch(&d, &chosen, &spec, &norm, 4).unwrap());
    assert_eq!(batch.size, 16);
    assert_eq!(batch.points.len(), 16 * 2 * 256 * 3);
    assert_eq!(batch.neighbors.len(), 16 * 2 * 256 * 4);
    assert_eq!(batch.state.len(), 16 * 2 * 8);
    assert_eq!(batch.action.len(), 16 * 16 * 10);
    assert_eq!(batch.mask.len(), 16 * 16);
    assert_eq!(
        (batch.frame_rotation.len(), batch.frame_translation.len()),
        (144, 48)
    );
    // The first q of the Q stored neighbours.
    let e = &d.episodes[chosen[0].episode];
    let (r0, _) = chosen[0].row(0);
    let stored: Vec<i64> = e.neighbors[r0 * 2560..r0 * 2560 + 10]
        .iter()
        .map(|j| i64::from(*j))
        .collect();
    assert_eq!(batch.neighbors[..4], stored[..4]);
    // A loader dropped early stops its thread (the drop joins it).
    let mut l = loader(&d, &ws, &norm, 0);
    assert!(l.next().is_some());
    drop(l);
    assert!(make_batch(&d, &chosen, &spec, &norm, 11).is_err());
    // A failing batch is returned once, then the loader ends.
    let input = LoaderInput {
        data: Arc::clone(&d),
        windows: ws.clone(),
        spec,
        normalizer: norm.clone(),
        q: 11,
        seed: 3,
        batch: 16,
        shards: 1,
    };
    let mut bad = BatchLoader::spawn(input, 0, 8, 2).unwrap();
    let e = bad.next().unwrap().unwrap_err().to_string();
    assert!(e.contains("q = 11") && e.contains("store 10"), "{e}");
    assert!(bad.next().is_none());
}

fn refusal(paths: &[PathBuf]) -> String {
    match load(paths) {
        Ok(_) => panic!("{paths:?} loaded"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn mismatched_datasets_are_refused() {
    let s = sample();
    let root = temp_dir("train-data", "refusals");
    let canonical = &s.canonical;
    // Not canonical: the clouds dataset.
    let e = refusal(std::slice::from_ref(&s.clouds));
    assert!(
        e.contains("not a canonical dataset") && e.contains("canonical.rotation"),
        "{e}"
    );

    let name = |p: &Path| p.display().to_string();
    let both = |e: &str, other: &Path| e.contains(&name(canonical)) && e.contains(&name(other));

    // Control mode.
    let (rel, _) = relative();
    let e = refusal(&[canonical.clone(), rel.clone()]);
    assert!(
        both(&e, rel) && e.contains("control mode") && e.contains("`absolute` against `relative`"),
        "{e}"
    );

    // q.
    let mut p = pipeline();
    p.canon.knn = 8;
    let knn8 = root.join("knn8");
    canonicalize(&s.clouds, &knn8, &p);
    let e = refusal(&[canonical.clone(), knn8.clone()]);
    assert!(
        both(&e, &knn8) && e.contains("(q)") && e.contains("`10` against `8`"),
        "{e}"
    );

    // Point count (one bag at 128 points).
    let mut p = pipeline();
    p.ingest.n_points = 128;
    let clouds128 = root.join("clouds128");
    ingest(
        &[repo("data_samples/bags/episode_003.mcap")],
        &p,
        &clouds128,
    );
    let n128 = root.join("n128");
    canonicalize(&clouds128, &n128, &p);
    let e = refusal(&[canonical.clone(), n128.clone()]);
    assert!(
        both(&e, &n128) && e.contains("point count") && e.contains("`256` against `128`"),
        "{e}"
    );

    // Group.
    let mut p = pipeline();
    p.canon.group = canopy::config::Group::So2;
    let so2 = root.join("so2");
    canonicalize(&s.clouds, &so2, &p);
    let e = refusal(&[canonical.clone(), so2.clone()]);
    assert!(
        both(&e, &so2) && e.contains("group") && e.contains("`so3` against `so2`"),
        "{e}"
    );

    // Estimator.
    let mut p = pipeline();
    p.canon.estimator = Estimator::Translation;
    let tr = root.join("translation");
    canonicalize(&s.clouds, &tr, &p);
    let e = refusal(&[canonical.clone(), tr.clone()]);
    assert!(
        both(&e, &tr) && e.contains("estimator") && e.contains("translation"),
        "{e}"
    );

    // Task: a copy whose tasks table names another task.
    let task = root.join("task");
    copy_dir(canonical, &task);
    canopy::dataset::tables::write_tasks(
        &task.join("meta/tasks.parquet"),
        &["stack the blocks".to_string()],
    )
    .unwrap();
    let e = refusal(&[canonical.clone(), task.clone()]);
    assert!(
        both(&e, &task) && e.contains("task") && e.contains("stack the blocks"),
        "{e}"
    );
    // A copy with the same bytes is the same data.
    let same = root.join("same");
    copy_dir(canonical, &same);
    let d = load(&[canonical.clone(), same]).unwrap();
    assert_eq!(d.datasets[0].hash, d.datasets[1].hash);
}
