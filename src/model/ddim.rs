//! The DDIM noise scheduler the official policy uses (diffusers `DDIMScheduler` with the
//! official config, `train_canonical_diffusion_unet_abs.yaml` 42-53; spec: tests/parity/README.md
//! "DDIM scheduler"), in plain Rust on f32 slices, f32 throughout like torch's (betas computed in
//! f64 and stored as f32, `alphas_cumprod` an f32 cumulative product).
//!
//! Two variants of `step`, which differ only for `prediction_type = "sample"` away from the last
//! step ([`DdimVariant`]): the official results were produced with diffusers 0.11.1 (pinned by
//! the official `conda_environment.yaml`), the default here.

use super::ModelError;

/// diffusers `betas_for_alpha_bar`'s cap.
const MAX_BETA: f64 = 0.999;

/// Which diffusers `DDIMScheduler.step` to reproduce.
///
/// - [`DdimVariant::Pinned0_11`] (default): diffusers 0.11.1 (also 0.12-0.14),
///   `scheduling_ddim.py` 304-307: `x_prev = sqrt(ᾱ_prev) · clip(x̂0) + sqrt(1 − ᾱ_prev) ·
///   model_output`: the direction term is the raw model output whatever the prediction type,
///   so for `Sample` it is the predicted x0 itself, not an ε. The official checkpoints and
///   results come from this version.
/// - [`DdimVariant::Current`]: newer diffusers (0.43.0, lines 455-488): the direction is the ε
///   implied by the **unclipped** x̂0, `ε̂ = (x_t − sqrt(ᾱ_t) x̂0) / sqrt(1 − ᾱ_t)` for `Sample`
///   (the model output for `Epsilon`): textbook DDIM.
///
/// Both give the same `Epsilon` steps and the same last step (`ᾱ_prev = 1`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DdimVariant {
    #[default]
    Pinned0_11,
    Current,
}

/// What the network predicts (`prediction_type`; the official config: `Sample`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Prediction {
    #[default]
    Sample,
    Epsilon,
}

/// The scheduler's config (the official values by default).
#[derive(Debug, Clone, PartialEq)]
pub struct DdimConfig {
    /// 100.
    pub num_train_timesteps: usize,
    /// `clip_sample` (true): x̂0 clamped to `[-1, 1]`.
    pub clip_sample: bool,
    /// `set_alpha_to_one` (true): `ᾱ_prev = 1` before the first training step.
    pub set_alpha_to_one: bool,
    /// `steps_offset` (0).
    pub steps_offset: usize,
    pub prediction: Prediction,
    pub variant: DdimVariant,
}

impl Default for DdimConfig {
    fn default() -> Self {
        Self {
            num_train_timesteps: 100,
            clip_sample: true,
            set_alpha_to_one: true,
            steps_offset: 0,
            prediction: Prediction::Sample,
            variant: DdimVariant::Pinned0_11,
        }
    }
}

/// One `step`'s result.
#[derive(Debug, Clone, PartialEq)]
pub struct DdimStep {
    /// `x_{t - step_ratio}`.
    pub prev_sample: Vec<f32>,
    /// The (clipped, with `clip_sample`) predicted x0.
    pub pred_original_sample: Vec<f32>,
}

/// `DDIMScheduler` with `beta_schedule = "squaredcos_cap_v2"`, `eta = 0`,
/// `use_clipped_model_output = False` (the policy's call, `diffusion_canonical_unet_policy.py`
/// 135-150).
#[derive(Debug, Clone)]
pub struct DdimScheduler {
    config: DdimConfig,
    betas: Vec<f32>,
    alphas_cumprod: Vec<f32>,
    final_alpha_cumprod: f32,
    num_inference_steps: usize,
    timesteps: Vec<usize>,
}

/// `ᾱ(t) = cos²((t + 0.008) / 1.008 · π/2)` (diffusers `betas_for_alpha_bar`, cosine).
fn alpha_bar(t: f64) -> f64 {
    let c = ((t + 0.008) / 1.008 * std::f64::consts::PI / 2.0).cos();
    c * c
}

impl DdimScheduler {
    /// Betas and `alphas_cumprod`; no inference timesteps until [`Self::set_timesteps`].
    pub fn new(config: DdimConfig) -> Result<Self, ModelError> {
        let n = config.num_train_timesteps;
        if n == 0 {
            return Err(ModelError::Config("DDIM num_train_timesteps is 0".into()));
        }
        // β_i = min(1 − ᾱ((i+1)/n) / ᾱ(i/n), 0.999) in f64, stored as f32.
        let betas: Vec<f32> = (0..n)
            .map(|i| {
                let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(MAX_BETA) as f32
            })
            .collect();
        // alphas = 1 − β (f32), cumulative product in f32.
        let mut acc = 1f32;
        let alphas_cumprod = betas
            .iter()
            .enumerate()
            .map(|(i, &b)| {
                let a = 1.0 - b;
                acc = if i == 0 { a } else { acc * a };
                acc
            })
            .collect();
        let final_alpha_cumprod = if config.set_alpha_to_one {
            1.0
        } else {
            // diffusers: alphas_cumprod[0]
            1.0 - betas[0]
        };
        Ok(Self {
            config,
            betas,
            alphas_cumprod,
            final_alpha_cumprod,
            num_inference_steps: 0,
            timesteps: Vec::new(),
        })
    }

    pub fn config(&self) -> &DdimConfig {
        &self.config
    }

    pub fn betas(&self) -> &[f32] {
        &self.betas
    }

    pub fn alphas_cumprod(&self) -> &[f32] {
        &self.alphas_cumprod
    }

    pub fn final_alpha_cumprod(&self) -> f32 {
        self.final_alpha_cumprod
    }

    /// The inference timesteps, descending (`[90, 80, ..., 0]` for 10 of 100).
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// `set_timesteps(n)`: `step_ratio = N // n`, timesteps `(0..n) · step_ratio` reversed, plus
    /// `steps_offset` (0.11.1 `scheduling_ddim.py` 196-210; newer versions' default "leading"
    /// spacing is the same).
    pub fn set_timesteps(&mut self, num_inference_steps: usize) -> Result<(), ModelError> {
        let n = self.config.num_train_timesteps;
        if num_inference_steps == 0 || num_inference_steps > n {
            return Err(ModelError::Config(format!(
                "DDIM num_inference_steps {num_inference_steps} not in 1..={n}"
            )));
        }
        let ratio = n / num_inference_steps;
        self.num_inference_steps = num_inference_steps;
        self.timesteps = (0..num_inference_steps)
            .rev()
            .map(|i| i * ratio + self.config.steps_offset)
            .collect();
        Ok(())
    }

    fn alpha_at(&self, t: usize, what: &'static str) -> Result<f32, ModelError> {
        self.alphas_cumprod
            .get(t)
            .copied()
            .ok_or_else(|| ModelError::Shape {
                what,
                expected: format!("timestep < {}", self.config.num_train_timesteps),
                got: vec![t],
            })
    }

    /// `add_noise` for a batch: `x0`, `noise` hold `timesteps.len()` equal samples, each noised
    /// at its own step: `sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε` (f32, identical in both versions).
    pub fn add_noise(
        &self,
        x0: &[f32],
        noise: &[f32],
        timesteps: &[usize],
    ) -> Result<Vec<f32>, ModelError> {
        let b = timesteps.len();
        if b == 0 || x0.len() != noise.len() || !x0.len().is_multiple_of(b) {
            return Err(ModelError::Shape {
                what: "DDIM add_noise (x0, noise, timesteps)",
                expected: "x0 and noise of equal length, a multiple of the timestep count".into(),
                got: vec![x0.len(), noise.len(), b],
            });
        }
        let per = x0.len() / b;
        let mut out = Vec::with_capacity(x0.len());
        for (i, &t) in timesteps.iter().enumerate() {
            let a = self.alpha_at(t, "DDIM add_noise timestep")?;
            let (sa, sb) = (a.sqrt(), (1.0 - a).sqrt());
            let r = i * per..(i + 1) * per;
            out.extend(
                x0[r.clone()]
                    .iter()
                    .zip(&noise[r])
                    .map(|(&x, &e)| sa * x + sb * e),
            );
        }
        Ok(out)
    }

    /// One reverse step from `sample` = x_t at timestep `t` (`eta = 0`), with the config's
    /// prediction type and [`DdimVariant`]. Needs [`Self::set_timesteps`] first.
    pub fn step(
        &self,
        model_output: &[f32],
        t: usize,
        sample: &[f32],
    ) -> Result<DdimStep, ModelError> {
        if self.num_inference_steps == 0 {
            return Err(ModelError::Config("DDIM step before set_timesteps".into()));
        }
        if model_output.len() != sample.len() {
            return Err(ModelError::Shape {
                what: "DDIM step model_output (the sample's length)",
                expected: format!("{}", sample.len()),
                got: vec![model_output.len()],
            });
        }
        let a_t = self.alpha_at(t, "DDIM step timestep")?;
        let ratio = self.config.num_train_timesteps / self.num_inference_steps;
        let a_prev = match t.checked_sub(ratio) {
            Some(p) => self.alpha_at(p, "DDIM step previous timestep")?,
            None => self.final_alpha_cumprod,
        };
        let beta_t = 1.0 - a_t;
        let (sa_t, sb_t) = (a_t.sqrt(), beta_t.sqrt());
        let (sa_prev, s_dir) = (a_prev.sqrt(), (1.0 - a_prev).sqrt());
        let clip = |x: f32| {
            if self.config.clip_sample {
                x.clamp(-1.0, 1.0)
            } else {
                x
            }
        };
        let mut prev = Vec::with_capacity(sample.len());
        let mut pred = Vec::with_capacity(sample.len());
        for (&m, &x) in model_output.iter().zip(sample) {
            let x0 = match self.config.prediction {
                Prediction::Sample => m,
                Prediction::Epsilon => (x - sb_t * m) / sa_t,
            };
            let direction = match (self.config.variant, self.config.prediction) {
                (DdimVariant::Pinned0_11, _) | (DdimVariant::Current, Prediction::Epsilon) => m,
                (DdimVariant::Current, Prediction::Sample) => (x - sa_t * x0) / sb_t,
            };
            let x0c = clip(x0);
            prev.push(sa_prev * x0c + s_dir * direction);
            pred.push(x0c);
        }
        Ok(DdimStep {
            prev_sample: prev,
            pred_original_sample: pred,
        })
    }
}
