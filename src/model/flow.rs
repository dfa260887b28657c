//! The flow-matching head (issue 10, "heads"; the paper's ablation, no official code to match):
//! the linear path from noise at τ = 0 to data at τ = 1,
//!
//! `x_τ = (1 − τ) · ε + τ · x0`, velocity `dx_τ/dτ = x0 − ε`,
//!
//! trained by regressing the velocity, sampled by Euler steps from τ = 0 to 1. The U-Net's
//! timestep input is `τ · num_train_timesteps`, so the step embedding sees the same range as in
//! the diffusion head.

use burn::tensor::{DType, Tensor, TensorData};

use super::ModelError;

/// `x_τ = (1 − τ) ε + τ x0` for `x0`, `noise` `[B, H, A]` and one τ per sample (`tau.len() == B`).
pub fn interpolate(x0: Tensor<3>, noise: Tensor<3>, tau: &[f32]) -> Tensor<3> {
    let t = per_sample(&x0, tau);
    let one_minus = t.clone().neg().add_scalar(1.0);
    noise * one_minus + x0 * t
}

/// The velocity target of the linear path: `x0 − ε`.
pub fn velocity_target(x0: Tensor<3>, noise: Tensor<3>) -> Tensor<3> {
    x0 - noise
}

/// `τ_i = i / steps`, i = 0..steps: the left ends of the Euler steps.
pub fn euler_times(steps: usize) -> Vec<f32> {
    (0..steps).map(|i| i as f32 / steps as f32).collect()
}

/// Euler integration of `dx/dτ = v(x, τ)` from τ = 0 (`x` = the noise) to τ = 1 in `steps`
/// equal steps: `x ← x + v(x, τ_i) / steps` with `τ_i = i / steps` ([`euler_times`]).
pub fn euler<F>(mut x: Tensor<3>, steps: usize, mut velocity: F) -> Result<Tensor<3>, ModelError>
where
    F: FnMut(Tensor<3>, f32) -> Result<Tensor<3>, ModelError>,
{
    if steps == 0 {
        return Err(ModelError::Config(
            "flow matching: at least one Euler step".into(),
        ));
    }
    let dt = 1.0 / steps as f32;
    for tau in euler_times(steps) {
        let v = velocity(x.clone(), tau)?;
        x = x + v.mul_scalar(dt);
    }
    Ok(x)
}

/// `[B]` values as a `[B, 1, 1]` tensor on `like`'s device, f32.
pub(crate) fn per_sample(like: &Tensor<3>, values: &[f32]) -> Tensor<3> {
    let b = values.len();
    Tensor::from_data(
        TensorData::new(values.to_vec(), [b, 1, 1]),
        (&like.device(), DType::F32),
    )
}
