//! The rotation estimator's graph features (the official `VecPointNet.get_graph_feature` with
//! `cross = True`), on precomputed neighbour indices so that they are deterministic.
//!
//! For point x_i with neighbours x_j (j in kNN(i), the point itself included):
//! 1. the neighbours are centred on their own mean, `c_ij = x_j - mean_j(x_j)`;
//! 2. divided by one scalar per cloud, `std + 1e-5`, the unbiased standard deviation of all
//!    `N * k * 3` values `c_ij` (torch's `std` of the reshaped batch element);
//! 3. three vector channels per edge: `x̂_i × c'_ij`, `c'_ij - x_i`, `x_i` (x̂ = x / max(|x|,
//!    1e-12)), in that order. Note `c'_ij - x_i` mixes the normalized neighbour with the raw
//!    point: that is what the official code computes.
//!
//! The cloud is expected decentred (the estimator's input); nothing here depends on it.

use burn::tensor::{Int, Tensor};

use super::vn::normalize_vectors;

/// Added to the neighbours' standard deviation before dividing (official `vec_pointnet.py` 70,
/// the Python float `1e-5`). An f64 constant: as an f32 constant it was 9.99999974737875e-6 in
/// an f64 pass, which moves the normalized neighbours by ~2.5e-13 / σ relative; on the parity
/// fixture that alone gives 4e-12 (edge features) to 7e-11 (last layer) relative error,
/// outside the 1e-12 of `tests/it/model_vn.rs` (measured with `tests/parity/check_spec.py` so
/// modified). An f32 pass rounds it to the same f32 as before.
pub const STD_EPS: f64 = 1e-5;

/// `points` `[B, N, 3]`, `neighbors` `[B, N, k]` (indices into the same cloud, checked by the
/// caller) -> edge features `[B, N, k, 3, 3]` (channel-last: `[..., xyz, channel]`).
pub fn edge_features(points: Tensor<3>, neighbors: Tensor<3, Int>) -> Tensor<5> {
    let [b, n, _] = points.dims();
    let [_, _, k] = neighbors.dims();
    let nbr = super::tensors::gather_neighbors(points.clone(), neighbors);

    let centred = nbr.clone() - nbr.mean_dim(2);
    let std = cloud_std(centred.clone());
    let nbr = centred / std.add_scalar(STD_EPS).reshape([b, 1, 1, 1]);

    let x = points.unsqueeze_dim::<4>(2); // [B, N, 1, 3]
    let x_dir = normalize_along_last(x.clone()).expand([b, n, k, 3]);
    let cross = x_dir.cross(nbr.clone(), 3);
    let rel = nbr - x.clone();
    let x = x.expand([b, n, k, 3]);
    Tensor::stack::<5>(vec![cross, rel, x], 4)
}

/// Unbiased standard deviation of each batch element's values: `[B, ...]` -> `[B]`.
fn cloud_std(t: Tensor<4>) -> Tensor<1> {
    let [b, n, k, d] = t.dims();
    let m = n * k * d;
    let flat = t.reshape([b, m]);
    let dev = flat.clone() - flat.mean_dim(1);
    // m - 1 >= 1 whenever N * k >= 1 (d = 3).
    dev.square()
        .sum_dim(1)
        .div_scalar((m - 1) as f64)
        .sqrt()
        .reshape([b])
}

/// `[..., 3]` vectors over the last axis, normalized as [`normalize_vectors`] does.
fn normalize_along_last(x: Tensor<4>) -> Tensor<4> {
    // normalize_vectors works on axis D - 2: view [..., 3] as [..., 3, 1].
    let [b, n, one, three] = x.dims();
    normalize_vectors(x.reshape([b, n, one, three, 1])).reshape([b, n, one, three])
}
