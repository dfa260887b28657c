//! The official training schedules as pure functions: the EMA decay (`model/diffusion/ema_model.py`
//! 44-88) and the warm-up + cosine learning-rate factor (`train_canonical_workspace.py` 115-125,
//! diffusers `get_cosine_schedule_with_warmup`); spec: tests/parity/README.md "LR schedule", "EMA".

/// The official `ema:` config (`train_canonical_diffusion_unet_abs.yaml`): `update_after_step`
/// 0, `inv_gamma` 1, `power` 0.75, `min_value` 0, `max_value` 0.9999.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmaConfig {
    pub update_after_step: u64,
    pub inv_gamma: f64,
    pub power: f64,
    pub min_value: f64,
    pub max_value: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            update_after_step: 0,
            inv_gamma: 1.0,
            power: 0.75,
            min_value: 0.0,
            max_value: 0.9999,
        }
    }
}

impl EmaConfig {
    /// `get_decay(k)` (44-54): `step = max(0, k − update_after_step − 1)`; 0 if `step ≤ 0`,
    /// else `clamp(1 − (1 + step / inv_gamma)^(−power), min_value, max_value)`.
    ///
    /// `k` is the EMA's `optimization_step`: the official `step()` uses `get_decay(k)` and then
    /// increments `k` (from 0), so the n-th update (n from 0) uses `decay(n)`: the first two
    /// updates use decay 0 (the EMA copies the model).
    pub fn decay(&self, k: u64) -> f64 {
        let step = k.saturating_sub(self.update_after_step).saturating_sub(1);
        if step == 0 {
            return 0.0;
        }
        let value = 1.0 - (1.0 + step as f64 / self.inv_gamma).powf(-self.power);
        value.min(self.max_value).max(self.min_value)
    }
}

/// [`EmaConfig::decay`] with the official config.
pub fn ema_decay(k: u64) -> f64 {
    EmaConfig::default().decay(k)
}

/// One EMA update of a value (`ema_model.py` 56-88: `ema.mul_(decay)`, then
/// `ema.add_(param, alpha = 1 − decay)`).
pub fn ema_update(ema: f64, param: f64, decay: f64) -> f64 {
    ema * decay + (1.0 - decay) * param
}

/// The LR multiplier the k-th `optimizer.step()` (k from 0) runs at: `k / warmup` while
/// `k < warmup` (so the first step runs at lr 0), then
/// `max(0, 0.5 (1 + cos(π · 2 · 0.5 · (k − warmup) / (total − warmup))))`, not clamped past
/// `total` (the cosine rises again there, as in the official run). Denominators are at least 1.
pub fn lr_factor(k: u64, warmup: u64, total: u64) -> f64 {
    if k < warmup {
        return k as f64 / warmup.max(1) as f64;
    }
    let progress = (k - warmup) as f64 / total.saturating_sub(warmup).max(1) as f64;
    let num_cycles = 0.5;
    (0.5 * (1.0 + (std::f64::consts::PI * num_cycles * 2.0 * progress).cos())).max(0.0)
}
