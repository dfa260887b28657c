//! Vector-neuron layers (Deng et al., "Vector Neurons"), in the form the official Canonical
//! Policy code uses them (`VecLinear`, `VecActivation`, `VecLinNormAct` of its `vec_layers.py`,
//! SO(3) mode, no normalization layer, no bias).
//!
//! Layout: channel-last, `[..., 3, C]`: axis `D - 2` holds the 3 spatial components of each of
//! the C vector channels. A linear layer mixes channels only (one `[rows, C_in] x [C_in, C_out]`
//! matrix product), so `f(x Q^T) = f(x) Q^T` for every rotation Q: equivariant by construction.

use burn::module::{Module, Param};
use burn::tensor::{DType, Device, Tensor, TensorData};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// `F.normalize`'s epsilon: a vector shorter than this is divided by it instead of its norm.
/// An f64 constant: torch adds the Python float `1e-12` in the tensor's dtype, so an f64 pass
/// must see 1e-12 itself, not its f32 rounding (burn converts the scalar to the tensor's dtype).
pub const NORM_EPS: f64 = 1e-12;

/// A vector-neuron linear map `[..., 3, C_in] -> [..., 3, C_out]`, no bias (a bias would break
/// equivariance).
#[derive(Module, Debug)]
pub struct VnLinear {
    /// `[C_in, C_out]` (the transpose of PyTorch's `[out, in]` `VecLinear.weight`).
    pub weight: Param<Tensor<2>>,
}

impl VnLinear {
    /// Uniform in `±1 / sqrt(C_in)`: PyTorch's `kaiming_uniform_(a = sqrt(5))`, which the
    /// official `VecLinear.reset_parameters` uses. Draws `C_in * C_out` numbers from `rng`,
    /// rounds them to f32 (so the weights are the same in every float dtype), stores them as
    /// `dtype`.
    pub fn init(
        c_in: usize,
        c_out: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
        dtype: DType,
    ) -> Self {
        let bound = 1.0 / (c_in.max(1) as f64).sqrt();
        let values: Vec<f32> = (0..c_in * c_out)
            .map(|_| (bound * (2.0 * rng.random::<f64>() - 1.0)) as f32)
            .collect();
        let data = TensorData::new(values, [c_in, c_out]);
        Self {
            weight: Param::from_tensor(Tensor::from_data(data, (device, dtype))),
        }
    }

    /// `[C_in, C_out]`.
    pub fn dims(&self) -> [usize; 2] {
        let s = self.weight.lazy_shape();
        [s[0], s[1]]
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        mix_channels(x, self.weight.val())
    }
}

/// `x · w` over the last axis: `[..., C_in] x [C_in, C_out] -> [..., C_out]`, as one 2-D matrix
/// product. The caller guarantees `x`'s last axis is `C_in`.
pub fn mix_channels<const D: usize>(x: Tensor<D>, w: Tensor<2>) -> Tensor<D> {
    let dims = x.dims();
    let [c_in, c_out] = w.dims();
    let rows = dims[..D - 1].iter().product::<usize>();
    let mut out = dims;
    out[D - 1] = c_out;
    x.reshape([rows, c_in]).matmul(w).reshape(out)
}

/// Each vector channel divided by `max(|v|, NORM_EPS)` (`F.normalize(x, dim = 2)` of the
/// official code). Written as `sqrt(max(|v|², eps²))`, the same value, so that the gradient at
/// a zero vector is 0 rather than NaN.
pub fn normalize_vectors<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let norm = sum_components(x.clone().square())
        .clamp_min(NORM_EPS * NORM_EPS)
        .sqrt();
    x / norm
}

/// Dot product of matching vector channels: `[..., 3, C] x [..., 3, C] -> [..., 1, C]`.
pub fn vector_dot<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
    sum_components(a * b)
}

/// Sum over the 3 spatial components (axis `D - 2`), keeping the axis: `[..., 3, C] -> [..., 1,
/// C]`. Written as three slices added: the CPU backend's element-wise adds beat its axis
/// reduction, a scalar strided loop for f64 (measured: ~10 % of an f64 forward pass).
pub fn sum_components<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let a = D - 2;
    x.clone().narrow(a, 0, 1) + x.clone().narrow(a, 1, 1) + x.narrow(a, 2, 1)
}

/// The official `VecActivation` (SO(3), `act_mode = "vec"`, not shared): a learned direction
/// `k = W_dir q` per channel; the component of `q` along `k` goes through a leaky ReLU, the
/// orthogonal part passes: `q + (act(<q, k̂>) - <q, k̂>) k̂ = q - (1 - slope) min(<q, k̂>, 0) k̂`.
#[derive(Module, Debug)]
pub struct VnActivation {
    /// `[C, C]`: the direction is a linear map of the activation's own input.
    pub dir: VnLinear,
    pub negative_slope: f64,
}

impl VnActivation {
    pub fn init(
        c: usize,
        negative_slope: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
        dtype: DType,
    ) -> Self {
        Self {
            dir: VnLinear::init(c, c, rng, device, dtype),
            negative_slope,
        }
    }

    pub fn forward<const D: usize>(&self, q: Tensor<D>) -> Tensor<D> {
        let k = self.dir.forward(q.clone());
        self.apply(q, k)
    }

    /// The activation of `q` with its direction `k = W_dir q` already computed.
    fn apply<const D: usize>(&self, q: Tensor<D>, k: Tensor<D>) -> Tensor<D> {
        let k_dir = normalize_vectors(k);
        let parallel = vector_dot(q.clone(), k_dir.clone());
        let removed = parallel
            .clamp_max(0.0)
            .mul_scalar(1.0 - self.negative_slope);
        q - k_dir * removed
    }
}

/// The official `VecLinNormAct` (no normalization): [`VnLinear`] then [`VnActivation`].
#[derive(Module, Debug)]
pub struct VnLinearAct {
    pub lin: VnLinear,
    pub act: VnActivation,
}

impl VnLinearAct {
    /// Draws the linear weights, then the direction weights.
    pub fn init(
        c_in: usize,
        c_out: usize,
        negative_slope: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
        dtype: DType,
    ) -> Self {
        let lin = VnLinear::init(c_in, c_out, rng, device, dtype);
        let act = VnActivation::init(c_out, negative_slope, rng, device, dtype);
        Self { lin, act }
    }

    /// `act(W x)`. When the layer widens (`C_in < C_out`, the encoder's first layer on 3 edge
    /// channels), the direction `W_dir (W x)` is computed as `(W W_dir) x`: the same linear
    /// map at a fraction of the cost on the N * k edges.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let [c_in, c_out] = self.lin.dims();
        if c_in < c_out {
            let w = self.lin.weight.val();
            let w_dir = w.clone().matmul(self.act.dir.weight.val());
            let q = mix_channels(x.clone(), w);
            let k = mix_channels(x, w_dir);
            self.act.apply(q, k)
        } else {
            self.act.forward(self.lin.forward(x))
        }
    }

    /// The layer applied to the channel concatenation `[y, g]` where `g` (`[B, 1, 3, C]`) is the
    /// same for every point of `y` (`[B, N, 3, C]`), as the official encoder's global layers
    /// do with `cat([y, mean(y)])`. Computed as `y W_top + g W_bottom` (broadcast over N),
    /// which is the same linear map without materializing the concatenation.
    pub fn forward_with_global(&self, y: Tensor<4>, g: Tensor<4>) -> Tensor<4> {
        let w = self.lin.weight.val();
        let [c_in, c_out] = w.dims();
        let c = c_in / 2;
        let top = w.clone().slice([0..c, 0..c_out]);
        let bottom = w.slice([c..c_in, 0..c_out]);
        self.act
            .forward(mix_channels(y, top) + mix_channels(g, bottom))
    }
}
