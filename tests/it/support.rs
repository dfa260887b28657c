//! Helpers shared by the test modules.

use std::path::{Path, PathBuf};

/// A path inside the repository (tests use only what the repository ships).
pub fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A fresh, empty scratch directory unique to this test process, area and name.
pub fn temp_dir(area: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("canopy-it-{area}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Relative path -> bytes of every file under `data/` and `meta/` of a dataset.
pub type Tree = std::collections::BTreeMap<PathBuf, Vec<u8>>;

pub fn tree(out: &Path) -> Tree {
    let mut t = Tree::new();
    let mut stack: Vec<PathBuf> = ["data", "meta"].iter().map(|d| out.join(d)).collect();
    while let Some(dir) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(out).unwrap().to_path_buf();
                t.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    t
}

/// Copies the folder `from` (recursively) to `to`.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

/// Runs the ingest stage on `inputs` (bags or folders) into `out`; every bag must convert.
pub fn ingest(
    inputs: &[PathBuf],
    pipeline: &canopy::config::Pipeline,
    out: &Path,
) -> canopy::ingest::IngestSummary {
    use canopy::ingest::{IngestOptions, NoProgress, discover_inputs, run_ingest};
    let bags = discover_inputs(inputs).unwrap();
    let opts = IngestOptions {
        jobs: 2,
        ..IngestOptions::default()
    };
    let s = run_ingest(&bags, pipeline, out, &opts, &NoProgress).unwrap();
    assert_eq!(s.failed(), 0, "{:?}", s.outcomes);
    s
}

/// Runs the canon stage (estimator from the pipeline) on the clouds dataset `clouds`.
pub fn canonicalize(
    clouds: &Path,
    canonical: &Path,
    pipeline: &canopy::config::Pipeline,
) -> canopy::canon::stage::CanonSummary {
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset};
    canonicalize_dataset(
        clouds,
        canonical,
        &pipeline.canon,
        &pipeline.resolved_toml().unwrap(),
        &CanonOptions::default(),
        &mut |_| {},
    )
    .unwrap()
}

/// Visits a module's float parameters and records, per parameter path, the largest |gradient|
/// and whether every gradient is finite (a parameter without a gradient records (0, false)).
pub struct GradCheck<'a> {
    pub grads: &'a burn::tensor::Gradients,
    pub path: Vec<String>,
    pub seen: Vec<(String, f32, bool)>,
}

impl<'a> GradCheck<'a> {
    pub fn new(grads: &'a burn::tensor::Gradients) -> Self {
        GradCheck {
            grads,
            path: Vec::new(),
            seen: Vec::new(),
        }
    }
}

impl burn::module::ModuleVisitor for GradCheck<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(
        &mut self,
        param: &burn::module::Param<burn::tensor::Tensor<D>>,
    ) {
        let path = self.path.join(".");
        let g = param
            .val()
            .grad(self.grads)
            .map(|g| canopy::model::tensors::read_f32(g).unwrap());
        let (max_abs, finite) = g.map_or((0.0, false), |g| {
            (
                g.iter().fold(0f32, |m, v| m.max(v.abs())),
                g.iter().all(|v| v.is_finite()),
            )
        });
        self.seen.push((path, max_abs, finite));
    }
}
