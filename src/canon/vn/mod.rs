//! The `vn` frame estimator of the canon stage: the paper's Vector Neuron rotation estimator
//! (frozen seeded weights or a trainer checkpoint) behind [`FrameEstimator`].
//!
//! Per cloud: mean and decentred points in f64; kNN of the cloud (`canon::knn`: the point
//! itself included, ordered by (f64 distance, index); distances do not depend on the
//! decentring), k + 1 deep to see near-ties; one batched forward pass for the two vectors;
//! Gram–Schmidt and flags on the host in f64 ([`frame`]).
//!
//! Precision: the forward pass runs in f64 by default. The global feature is a mean over the
//! points of equivariant vectors that largely cancel (the decentred cloud's linear part
//! averages to zero; a seeded network's r1, r2 are ~1e-4 of the cloud's size), so an f32 pass
//! adds a relative error of ~1e-5..1e-3. Measured on 1,024 random rigid motions of f32 clouds:
//! |R(Qx+b) - Q R(x)| median 3.6e-5 with an f32 pass, 5.5e-6 with an f64 pass (what remains
//! is the f32 rounding of the clouds themselves). [`Precision::F32`] is there for speed.
//!
//! The network itself (tensors in, tensors out) is `model::vn_net`; this module is what the
//! canon stage needs around it: clouds, kNN, frames and flags.

pub mod check;
pub mod frame;

use std::path::Path;

use burn::tensor::{DType, Device};

use super::estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator};
use super::knn::{KnnError, knn};
use crate::geometry::{Vec3, dist2};
use crate::model::tensors::{neighbors_tensor, points_tensor_f64, read_f64};
use crate::model::weights::{load_file, weights_sha256};
use crate::model::{ModelError, VnEstimator, VnEstimatorConfig};

pub use frame::{VnOutput, frame_of};

/// Clouds per forward pass. On the CPU small batches are fastest (the first layer's
/// activations, `B * N * k * 3 * hidden` floats = 2.9 MB per 256-point cloud in f64, stay in
/// cache); measured: batch 1-8 within 15 %, batch 64 ~35 % slower.
pub const DEFAULT_MAX_BATCH: usize = 4;

/// Float type of the forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    F32,
    F64,
}

impl Precision {
    pub fn dtype(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::F64 => DType::F64,
        }
    }
}

/// The name of a forward pass's float type in the estimator's description.
fn dtype_name(dtype: DType) -> String {
    match dtype {
        DType::F64 => "f64".into(),
        DType::F32 => "f32".into(),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// The `vn` estimator on one device (the flex CPU backend by default).
pub struct VnFrameEstimator {
    model: VnEstimator,
    device: Device,
    dtype: DType,
    sha256: String,
    max_batch: usize,
}

impl VnFrameEstimator {
    /// Wraps `model`, whose tensors live on `device`; the forward pass runs in the dtype of the
    /// model's parameters.
    pub fn new(model: VnEstimator, device: Device) -> Result<Self, ModelError> {
        let sha256 = weights_sha256(&model)?;
        let dtype = model.encoder.conv_in.lin.weight.val().dtype();
        Ok(Self {
            model,
            device,
            dtype,
            sha256,
            max_batch: DEFAULT_MAX_BATCH,
        })
    }

    /// The seeded random ("frozen") estimator on the flex CPU backend.
    pub fn seeded(
        config: VnEstimatorConfig,
        seed: u64,
        precision: Precision,
    ) -> Result<Self, ModelError> {
        let device = Device::flex();
        let model = config.init_with_dtype(&device, seed, precision.dtype())?;
        Self::new(model, device)
    }

    /// The estimator with the weights of a burnpack file (a trainer checkpoint's estimator
    /// record) on the flex CPU backend.
    pub fn from_file(
        config: VnEstimatorConfig,
        path: &Path,
        precision: Precision,
    ) -> Result<Self, ModelError> {
        let device = Device::flex();
        let model = load_file(config.init_with_dtype(&device, 0, precision.dtype())?, path)?;
        Self::new(model, device)
    }

    /// Clouds per forward pass (at least 1).
    pub fn with_max_batch(mut self, max_batch: usize) -> Self {
        self.max_batch = max_batch.max(1);
        self
    }

    /// Hex SHA-256 of the weights ([`crate::model::weights::weights_sha256`]).
    pub fn weights_sha256(&self) -> &str {
        &self.sha256
    }

    pub fn model(&self) -> &VnEstimator {
        &self.model
    }

    pub fn config(&self) -> VnEstimatorConfig {
        self.model.config()
    }

    /// Means, network vectors and kNN gaps of a batch of clouds (any sizes; runs of equally
    /// sized clouds share a forward pass).
    pub fn outputs(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<VnOutput>, EstimateError> {
        let k = self.model.k;
        self.forward_runs(clouds.iter().map(|c| c.len()), |i| {
            let (mean, decentred) = decentre(clouds[i])?;
            let (nn, gap) = neighbors_and_gap(clouds[i], k)?;
            Ok((mean, decentred, nn, gap))
        })
    }

    /// [`Self::outputs`] of clouds given in f64 (the network sees them unrounded; the kNN, which
    /// the definition computes on f32 points, is taken of their f32 rounding). For checks of
    /// the network's equivariance free of input rounding: the canon stage's clouds are f32.
    pub fn outputs_f64(&self, clouds: &[&[[f64; 3]]]) -> Result<Vec<VnOutput>, EstimateError> {
        let k = self.model.k;
        self.forward_runs(clouds.iter().map(|c| c.len()), |i| {
            let rounded: Vec<[f32; 3]> = clouds[i].iter().map(|p| p.map(|v| v as f32)).collect();
            let (mean, decentred) = decentre_f64(clouds[i])?;
            let (nn, gap) = neighbors_and_gap(&rounded, k)?;
            Ok((mean, decentred, nn, gap))
        })
    }

    /// The frames of [`Self::outputs_f64`].
    pub fn estimate_f64(
        &self,
        clouds: &[&[[f64; 3]]],
    ) -> Result<Vec<CanonicalFrame>, EstimateError> {
        Ok(self.outputs_f64(clouds)?.iter().map(frame_of).collect())
    }

    /// Clouds of the given sizes, prepared by `prepare(i)` and run through the network in runs
    /// of equal size, at most `max_batch` per pass.
    fn forward_runs(
        &self,
        sizes: impl Iterator<Item = usize>,
        mut prepare: impl FnMut(usize) -> Result<Prepared, EstimateError>,
    ) -> Result<Vec<VnOutput>, EstimateError> {
        let sizes: Vec<usize> = sizes.collect();
        let mut out = Vec::with_capacity(sizes.len());
        let mut start = 0;
        while let Some(&n) = sizes.get(start) {
            let mut end = start + 1;
            while end - start < self.max_batch && sizes.get(end) == Some(&n) {
                end += 1;
            }
            let prepared = (start..end)
                .map(&mut prepare)
                .collect::<Result<Vec<_>, _>>()?;
            out.extend(self.forward(prepared)?);
            start = end;
        }
        Ok(out)
    }

    /// The network on prepared clouds of one size: (mean, decentred points, kNN, kNN gap).
    fn forward(&self, prepared: Vec<Prepared>) -> Result<Vec<VnOutput>, EstimateError> {
        let k = self.model.k;
        let count = prepared.len();
        let n = prepared.first().map_or(0, |p| p.1.len());
        let model_err = |e: ModelError| EstimateError::Model(format!("vn: {e}"));
        let pts: Vec<&[[f64; 3]]> = prepared.iter().map(|p| p.1.as_slice()).collect();
        let nns: Vec<&[u16]> = prepared.iter().map(|p| p.2.as_slice()).collect();
        let points = points_tensor_f64(&pts, &self.device, self.dtype).map_err(model_err)?;
        let nbrs = neighbors_tensor(&nns, n, k, &self.device).map_err(model_err)?;
        let vectors = self.model.vectors(points, nbrs).map_err(model_err)?;
        let values = read_f64(vectors).map_err(model_err)?;
        if values.len() != count * 6 {
            return Err(model_err(ModelError::Shape {
                what: "vn output",
                expected: format!("[{count}, 2, 3]"),
                got: vec![values.len()],
            }));
        }
        Ok(prepared
            .into_iter()
            .zip(values.chunks_exact(6))
            .map(|((mean, _, _, knn_gap), v)| VnOutput {
                mean,
                vectors: [[v[0], v[1], v[2]], [v[3], v[4], v[5]]],
                knn_gap,
            })
            .collect())
    }
}

/// A cloud ready for the network: mean, decentred points, kNN (N * k), kNN gap.
type Prepared = (Vec3, Vec<[f64; 3]>, Vec<u16>, f64);

/// The mean and the decentred cloud of an f64 cloud.
fn decentre_f64(cloud: &[[f64; 3]]) -> Result<(Vec3, Vec<[f64; 3]>), EstimateError> {
    if cloud.is_empty() {
        return Err(EstimateError::Empty);
    }
    if let Some(i) = cloud.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(EstimateError::NonFinite(i));
    }
    let n = cloud.len() as f64;
    let mut sum = [0f64; 3];
    for p in cloud {
        for (s, &v) in sum.iter_mut().zip(p) {
            *s += v;
        }
    }
    let mean = sum.map(|s| s / n);
    let d = cloud
        .iter()
        .map(|p| std::array::from_fn(|a| p[a] - mean[a]))
        .collect();
    Ok((mean, d))
}

/// The f64 mean and the decentred cloud (f64) of an f32 cloud: [`decentre_f64`] of its
/// (exact) widening.
fn decentre(cloud: &[[f32; 3]]) -> Result<(Vec3, Vec<[f64; 3]>), EstimateError> {
    let wide: Vec<[f64; 3]> = cloud.iter().map(|p| p.map(f64::from)).collect();
    decentre_f64(&wide)
}

/// The k nearest neighbours of every point (`N * k`) and the smallest gap between a point's
/// (k+1)-th and k-th neighbour distance (infinite when there is no (k+1)-th point).
fn neighbors_and_gap(cloud: &[[f32; 3]], k: usize) -> Result<(Vec<u16>, f64), EstimateError> {
    let knn_err = |e: KnnError| match e {
        KnnError::NonFinite(i) => EstimateError::NonFinite(i),
        other => EstimateError::Model(format!("vn kNN (k = {k}): {other}")),
    };
    if cloud.len() <= k {
        return Ok((knn(cloud, k).map_err(knn_err)?, f64::INFINITY));
    }
    let deep = knn(cloud, k + 1).map_err(knn_err)?;
    let mut nn = Vec::with_capacity(cloud.len() * k);
    let mut gap = f64::INFINITY;
    for (p, row) in cloud.iter().zip(deep.chunks_exact(k + 1)) {
        let (kth, next) = (row[k - 1], row[k]);
        let d = |j: u16| {
            cloud
                .get(usize::from(j))
                .map_or(f64::NAN, |b| dist2(p, b).sqrt())
        };
        gap = gap.min(d(next) - d(kth));
        nn.extend_from_slice(&row[..k]);
    }
    Ok((nn, gap))
}

impl FrameEstimator for VnFrameEstimator {
    fn name(&self) -> &str {
        "vn"
    }

    /// The weights' hash, the architecture (`hidden`, `layers`, `k`) and the forward pass's
    /// float type. Not the batch size: runs of clouds are computed independently (each cloud's
    /// output is bit for bit the same in any batch, `tests/it/vn.rs`), and not the seed or the
    /// checkpoint's path, which only choose the weights the hash already names.
    fn describe(&self) -> Description {
        let c = self.config();
        Description::new(self.name())
            .with_weights(&self.sha256)
            .with("hidden", c.hidden)
            .with("layers", c.layers)
            .with("k", c.k)
            .with("dtype", dtype_name(self.dtype))
    }

    fn estimate(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<CanonicalFrame>, EstimateError> {
        Ok(self.outputs(clouds)?.iter().map(frame_of).collect())
    }

    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError> {
        let mut frames = self.estimate(&[cloud])?;
        frames
            .pop()
            .ok_or_else(|| EstimateError::Model("vn: no output for one cloud".into()))
    }
}
