//! The training-step benchmark: forward, backward and Adam of a PPO-like loss over every
//! policy output, timed for this crate's kernels and for candle's stock ops on the same
//! weights and batch, interleaved so that machine drift hits both alike.

use std::time::Instant;

use candle_core::{Device, Result, Tensor, D};
use candle_nn::Optimizer;
use d2ah_agent::contract;
use serde::Serialize;

use crate::kernels::{Adam, AdamConfig};
use crate::policy::{Backend, Policy, PolicyConfig, PolicyOutput};
use d2ah_agent::rng::SplitMix64;

/// A random screen batch in [0, 1) `[N, 3, 72, 128]` and HUD batch in [-1, 1) `[N, hud_dim]`.
pub fn sample_inputs(n: usize, hud_dim: usize, seed: u64) -> Result<(Tensor, Tensor)> {
    let mut rng = SplitMix64::new(seed);
    let dims = (
        n,
        contract::SCREEN_CHANNELS,
        contract::SCREEN_HEIGHT,
        contract::SCREEN_WIDTH,
    );
    let len = n * contract::SCREEN_CHANNELS * contract::SCREEN_HEIGHT * contract::SCREEN_WIDTH;
    let screen = Tensor::from_vec((0..len).map(|_| rng.unit()).collect(), dims, &Device::Cpu)?;
    let hud = Tensor::from_vec(
        rng.fill_symmetric(n * hud_dim, 1.0),
        (n, hud_dim),
        &Device::Cpu,
    )?;
    Ok((screen, hud))
}

/// A policy with a column detector and resource columns whose output layers, which start at
/// zero, are drawn in [-0.1, 0.1) from `seed`, so that each branch's logits show (the
/// tests' check that they train, run and export).
pub fn with_live_detectors(config: PolicyConfig, seed: u64) -> Result<Policy> {
    let policy = Policy::new(PolicyConfig {
        column_detector: true,
        resource_columns: true,
        ..config
    })?;
    let mut rng = SplitMix64::new(seed);
    for (name, mix) in policy.named_vars() {
        if name == "detector.mix.weight" || name == "resource_head.out.weight" {
            let n = mix.elem_count();
            mix.set(&Tensor::from_vec(
                rng.fill_symmetric(n, 0.1),
                mix.dims(),
                &Device::Cpu,
            )?)?;
        }
    }
    Ok(policy)
}

/// What a PPO minibatch holds, filled with random values of the right kinds.
pub struct Batch {
    pub screen: Tensor,
    pub hud: Tensor,
    /// Chosen option (worker) per sample, u32 `[N, 1]`.
    pub options: Tensor,
    /// Chosen action of that worker per sample, u32 `[N, 1]` (one categorical over A).
    pub actions: Tensor,
    pub old_logp: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
    /// 0/1 labels `[N, contract::aux_width(config.enemy_columns)]`.
    pub aux_labels: Tensor,
}

impl Batch {
    pub fn random(config: &PolicyConfig, n: usize, seed: u64) -> Result<Self> {
        let (screen, hud) = sample_inputs(n, config.hud_dim, seed)?;
        let mut rng = SplitMix64::new(seed ^ 0x5eed);
        let dev = &Device::Cpu;
        let ints = |rng: &mut SplitMix64, k: usize| -> Result<Tensor> {
            Tensor::from_vec(
                (0..n).map(|_| rng.below(k) as u32).collect::<Vec<_>>(),
                (n, 1),
                dev,
            )
        };
        let options = ints(&mut rng, contract::WORKER_COUNT)?;
        let actions = ints(&mut rng, config.action_total)?;
        let mut floats = |len: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..len).map(|_| lo + (hi - lo) * rng.unit()).collect()
        };
        let old_logp = Tensor::from_vec(floats(n, -4.0, -1.0), n, dev)?;
        let advantages = Tensor::from_vec(floats(n, -1.0, 1.0), n, dev)?;
        let returns = Tensor::from_vec(floats(n, -1.0, 1.0), n, dev)?;
        let aux_width = contract::aux_width(config.enemy_columns);
        let aux: Vec<f32> = floats(n * aux_width, 0.0, 1.0)
            .iter()
            .map(|x| x.round())
            .collect();
        let aux_labels = Tensor::from_vec(aux, (n, aux_width), dev)?;
        Ok(Self {
            screen,
            hud,
            options,
            actions,
            old_logp,
            advantages,
            returns,
            aux_labels,
        })
    }
}

/// Mean entropy of the categorical distributions along the last axis of `logp`.
fn entropy(logp: &Tensor) -> Result<Tensor> {
    (logp.exp()? * logp)?.sum(D::Minus1)?.neg()?.mean_all()
}

/// The PPO-like objective the benchmark differentiates: clipped surrogate of the joint
/// controller+worker log-probability, value error of the controller's and the chosen
/// worker's values, entropy bonus, aux-head BCE and the mask's L1 (paper Eq 5). The
/// projection g_psi (Eq 4, 7) has its own objective and is not part of this step.
pub fn ppo_like_loss(policy: &Policy, out: &PolicyOutput, batch: &Batch) -> Result<Tensor> {
    let n = batch.options.dim(0)?;
    let a = policy.config().action_total;
    let option_logp = candle_nn::ops::log_softmax(&out.option_logits, D::Minus1)?;
    let worker = batch
        .options
        .unsqueeze(2)?
        .broadcast_as((n, 1, a))?
        .contiguous()?;
    let worker_logits = out.action_logits.gather(&worker, 1)?.squeeze(1)?;
    let action_logp = candle_nn::ops::log_softmax(&worker_logits, D::Minus1)?;
    let logp = (option_logp.gather(&batch.options, 1)? + action_logp.gather(&batch.actions, 1)?)?
        .squeeze(1)?;
    let ratio = (logp - &batch.old_logp)?.exp()?;
    let clipped = ratio.clamp(0.9f32, 1.1f32)?;
    let surrogate = (ratio * &batch.advantages)?.minimum(&(clipped * &batch.advantages)?)?;
    let policy_loss = surrogate.mean_all()?.neg()?;

    let v_ctrl = out.values.narrow(1, 0, 1)?.squeeze(1)?;
    let v_worker = out.values.gather(&(&batch.options + 1.0)?, 1)?.squeeze(1)?;
    let value_loss =
        ((v_ctrl - &batch.returns)?.sqr()? + (v_worker - &batch.returns)?.sqr()?)?.mean_all()?;

    let ent = (entropy(&option_logp)? + entropy(&action_logp)?)?;
    // BCE with logits, in the stable form max(x,0) - x*y + log(1 + exp(-|x|)).
    let x = &out.aux_logits;
    let bce = ((x.relu()? - (x * &batch.aux_labels)?)? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?
        .mean_all()?;
    let mask_l1 = out.mask.mean_all()?;
    policy_loss + (value_loss * 0.5)? - (ent * 0.01)? + bce + (mask_l1 * 0.01)?
}

/// Milliseconds of one step's phases.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StepTiming {
    pub forward_ms: f64,
    pub backward_ms: f64,
    pub optimizer_ms: f64,
    pub total_ms: f64,
}

/// Summary of one backend's steps.
#[derive(Debug, Clone, Serialize)]
pub struct BackendReport {
    pub median_ms: f64,
    pub mean_ms: f64,
    pub min_ms: f64,
    pub steps: Vec<StepTiming>,
    pub final_loss: f32,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub batch: usize,
    pub threads: usize,
    pub iters: usize,
    pub warmup: usize,
    pub action_total: usize,
    /// This crate's kernels and fused Adam.
    pub ours: BackendReport,
    /// candle's stock conv2d/matmul/broadcast ops and candle-nn AdamW (no weight decay);
    /// absent when the baseline was skipped.
    pub stock: Option<BackendReport>,
    /// stock median over ours median.
    pub speedup: Option<f64>,
    /// /proc/loadavg before and after: other work on the machine shows here.
    pub loadavg_before: String,
    pub loadavg_after: String,
}

enum Opt {
    Ours(Adam),
    Stock(candle_nn::AdamW),
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn step(policy: &Policy, opt: &mut Opt, batch: &Batch) -> Result<(StepTiming, f32)> {
    let t0 = Instant::now();
    let out = policy.forward(&batch.screen, &batch.hud)?;
    let loss = ppo_like_loss(policy, &out, batch)?;
    let forward_ms = ms(t0);
    let t1 = Instant::now();
    let grads = loss.backward()?;
    let backward_ms = ms(t1);
    let t2 = Instant::now();
    match opt {
        Opt::Ours(adam) => {
            adam.step(&grads)?;
        }
        Opt::Stock(adamw) => adamw.step(&grads)?,
    }
    let optimizer_ms = ms(t2);
    let timing = StepTiming {
        forward_ms,
        backward_ms,
        optimizer_ms,
        total_ms: ms(t0),
    };
    Ok((timing, loss.to_scalar::<f32>()?))
}

fn summarize(steps: Vec<StepTiming>, final_loss: f32) -> BackendReport {
    let mut totals: Vec<f64> = steps.iter().map(|s| s.total_ms).collect();
    totals.sort_by(f64::total_cmp);
    let median = if totals.is_empty() {
        f64::NAN
    } else if totals.len() % 2 == 1 {
        totals[totals.len() / 2]
    } else {
        (totals[totals.len() / 2 - 1] + totals[totals.len() / 2]) / 2.0
    };
    BackendReport {
        median_ms: median,
        mean_ms: totals.iter().sum::<f64>() / totals.len() as f64,
        min_ms: totals.first().copied().unwrap_or(f64::NAN),
        steps,
        final_loss,
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map_or_else(|_| "unknown".into(), |s| s.trim().to_string())
}

/// Times `iters` training steps (after `warmup` untimed ones) of both backends, from the
/// same initial weights, on the same batch (only ours unless `with_stock`); `threads` is
/// recorded (the caller sizes the rayon pool).
pub fn run(
    batch_size: usize,
    iters: usize,
    warmup: usize,
    action_total: usize,
    threads: usize,
    with_stock: bool,
) -> Result<BenchReport> {
    let config = PolicyConfig::new(action_total, 1);
    let batch = Batch::random(&config, batch_size, 2)?;
    let ours_policy = Policy::new(config.clone())?;
    let mut stock_policy = Policy::new(config)?;
    stock_policy.set_backend(Backend::Stock);
    let adam = AdamConfig::default();
    let mut ours_opt = Opt::Ours(Adam::new(ours_policy.vars(), adam)?);
    let params = candle_nn::ParamsAdamW {
        lr: adam.lr,
        beta1: adam.beta1,
        beta2: adam.beta2,
        eps: adam.eps,
        weight_decay: 0.0,
    };
    let mut stock_opt = Opt::Stock(candle_nn::AdamW::new(stock_policy.vars(), params)?);
    let loadavg_before = loadavg();
    let (mut ours, mut stock) = (Vec::new(), Vec::new());
    let (mut ours_loss, mut stock_loss) = (f32::NAN, f32::NAN);
    for i in 0..warmup + iters {
        let (t, l) = step(&ours_policy, &mut ours_opt, &batch)?;
        ours_loss = l;
        if i >= warmup {
            ours.push(t);
        }
        if with_stock {
            let (s, l) = step(&stock_policy, &mut stock_opt, &batch)?;
            stock_loss = l;
            if i >= warmup {
                stock.push(s);
            }
        }
    }
    let ours = summarize(ours, ours_loss);
    let stock = with_stock.then(|| summarize(stock, stock_loss));
    Ok(BenchReport {
        batch: batch_size,
        threads,
        iters,
        warmup,
        action_total,
        speedup: stock.as_ref().map(|s| s.median_ms / ours.median_ms),
        ours,
        stock,
        loadavg_before,
        loadavg_after: loadavg(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both backends give the same loss and, after identical steps, the same weights: the
    /// benchmark compares like with like.
    #[test]
    fn backends_train_alike() {
        let report = run(3, 2, 1, 6, rayon::current_num_threads(), true).unwrap();
        assert_eq!(report.ours.steps.len(), 2);
        let stock = report.stock.unwrap();
        assert_eq!(stock.steps.len(), 2);
        let (a, b) = (report.ours.final_loss, stock.final_loss);
        assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
        assert!(report.speedup.unwrap().is_finite());
    }
}
