//! Data-parallel training steps on one machine: a batch cut into `[train] threads` contiguous
//! shards of windows, each shard's forward and backward on its own thread, the gradients summed
//! in shard order (README "Training speed").
//!
//! burn-flex runs each op on the calling thread (its `rayon` feature parallelizes only some
//! kernels, README "Training speed"), so one step uses one core unless the batch is split. Every
//! loss in the networks is a mean over windows with no statistic across them (LayerNorm and
//! GroupNorm are per window), so the shards' losses, each weighted by its share of the batch's
//! valid rows, add up to the whole batch's loss, and their gradients to its gradient.
//!
//! Each shard thread differentiates a replica of the model whose parameters are fresh autodiff
//! leaves: burn-autodiff keeps graphs that share a node under one mutex (`GraphMutexClient`), so
//! shards on the model's own parameters would serialize their backward passes. The replica
//! shares the parameter buffers; only the leaf ids are new. The result is a function of the
//! shard count (the float sums are ordered by it), never of thread timing: a run stores its
//! count, and `--resume` uses it.

use std::collections::HashMap;
use std::ops::Range;

use burn::module::Module;
use burn::tensor::Tensor;

use super::TrainError;
use super::adamw::{map_by_path, take_grads};

/// `b` windows cut into at most `shards` contiguous ranges, as equal as possible (the first
/// `b % shards` one window longer); fewer when `b < shards`, none when `b == 0`.
pub fn shard_ranges(b: usize, shards: usize) -> Vec<Range<usize>> {
    let s = shards.clamp(1, b.max(1)).min(b);
    let (base, extra) = (b / s.max(1), b % s.max(1));
    let mut start = 0;
    (0..s)
        .map(|i| {
            let len = base + usize::from(i < extra);
            let r = start..start + len;
            start += len;
            r
        })
        .collect()
}

/// The loss value and the summed gradients (by module path, flat, without autodiff) of one step.
pub struct ShardedGrads {
    /// The sum of the shards' (weighted) losses: the whole batch's loss.
    pub loss: f64,
    pub grads: HashMap<String, Tensor<1>>,
}

/// Runs `shard_loss(model, s)` for `s` in `0..shards`, each on its own thread (one shard: on
/// this thread, on `model` itself), differentiates each returned loss and sums the gradients in
/// shard order. `shard_loss` returns shard `s`'s contribution to the batch loss (its mean
/// weighted by its share of the batch) and must build its inputs itself: tensors cannot cross
/// into another shard's graph.
pub fn sharded_grads<M, F>(
    model: &M,
    shards: usize,
    shard_loss: F,
) -> Result<ShardedGrads, TrainError>
where
    M: Module + Sync,
    F: Fn(&M, usize) -> Result<Tensor<1>, TrainError> + Sync,
{
    type Part = Result<(f64, HashMap<String, Tensor<1>>), TrainError>;
    let one = |replica: &M, s: usize| -> Part {
        let loss = shard_loss(replica, s)?;
        let value = loss_value(&loss)?;
        let mut grads = loss.backward();
        Ok((value, take_grads(replica, &mut grads)))
    };
    let parts: Vec<Part> = if shards <= 1 {
        vec![one(model, 0)]
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..shards)
                .map(|s| {
                    let one = &one;
                    std::thread::Builder::new()
                        .name(format!("canopy-shard-{s}"))
                        .spawn_scoped(scope, move || one(&fresh_leaves(model), s))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| match h {
                    Ok(h) => h.join().unwrap_or_else(|_| {
                        Err(TrainError::Refused(
                            "a training shard thread panicked".into(),
                        ))
                    }),
                    Err(source) => Err(TrainError::Io {
                        path: "training shard thread".into(),
                        source,
                    }),
                })
                .collect()
        })
    };
    let mut loss = 0.0;
    let mut grads: HashMap<String, Tensor<1>> = HashMap::new();
    for part in parts {
        let (value, shard) = part?;
        loss += value;
        for (path, g) in shard {
            let sum = match grads.remove(&path) {
                Some(acc) => acc + g,
                None => g,
            };
            grads.insert(path, sum);
        }
    }
    Ok(ShardedGrads { loss, grads })
}

/// `model` with every autodiff parameter a new leaf (same values, ids and gradient settings).
fn fresh_leaves<M: Module>(model: &M) -> M {
    map_by_path(model.clone(), |_, value| Some(value))
}

fn loss_value(loss: &Tensor<1>) -> Result<f64, TrainError> {
    let v = crate::model::tensors::read_f32(loss.clone())?;
    v.first()
        .map(|&x| f64::from(x))
        .ok_or_else(|| TrainError::Refused("the loss tensor is empty".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_cover_the_batch_in_order_as_equal_as_possible() {
        assert_eq!(shard_ranges(32, 2), vec![0..16, 16..32]);
        assert_eq!(shard_ranges(7, 3), vec![0..3, 3..5, 5..7]);
        assert_eq!(shard_ranges(2, 4), vec![0..1, 1..2]);
        assert_eq!(shard_ranges(5, 1), vec![0..5]);
        assert_eq!(shard_ranges(5, 0), vec![0..5]);
        assert!(shard_ranges(0, 2).is_empty());
    }
}
