//! The PPO pieces as plain functions: GAE (per step and over semi-MDP options), the
//! factorized log-probabilities under rule-based masks, and the losses (Eq 1, 3, 4-7).
use candle_core::{DType, Result, Tensor, D};
use d2ah_agent::contract::AUX_COUNT;

/// Generalized advantage estimation over one env's rollout.
///
/// `discounts[t]` is the discount applied from step t to t+1: `gamma` for plain steps,
/// `gamma^k` for a controller option that lasted k steps (the semi-MDP). `dones[t]` marks
/// that the episode ended after step t (no bootstrap across it). `next_values[t]` is
/// V(s_{t+1}), so each step may be valued by its own head. Returns (advantages, returns).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    dones: &[bool],
    discounts: &[f32],
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    assert!(
        values.len() == n && next_values.len() == n && dones.len() == n && discounts.len() == n,
        "gae inputs must have one entry per step"
    );
    let mut advantages = vec![0f32; n];
    let mut next_advantage = 0f32;
    for t in (0..n).rev() {
        let live = if dones[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + discounts[t] * next_values[t] * live - values[t];
        next_advantage = delta + discounts[t] * lambda * live * next_advantage;
        advantages[t] = next_advantage;
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// Normalises advantages to zero mean and unit spread (per minibatch, as CleanRL does).
pub fn normalize(values: &mut [f32]) {
    let n = values.len().max(1) as f32;
    let mean = values.iter().sum::<f32>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n;
    let std = var.sqrt() + 1e-8;
    for v in values {
        *v = (*v - mean) / std;
    }
}

/// Log-probabilities and entropies of a factorized policy.
///
/// `logits` `[B, A]` hold the sub-spaces side by side (`offsets` are their starts, `A` the
/// end of the last); `mask_bias` `[B, A]` is 0 for allowed choices and a large negative for
/// ruled-out ones; `chosen` `[B, M]` (u32) the choice in each sub-space. Returns
/// (sum over sub-spaces of log pi(a_i|s) `[B]`, sum of the sub-space entropies `[B]`): the
/// product of the per-sub-space ratios of Eq 3 is `exp` of a difference of the first.
pub fn factorized_log_prob(
    logits: &Tensor,
    mask_bias: &Tensor,
    chosen: &Tensor,
    offsets: &[usize],
    total: usize,
) -> Result<(Tensor, Tensor)> {
    let masked = (logits + mask_bias)?;
    let mut log_probs = Vec::with_capacity(offsets.len());
    let mut entropies = Vec::with_capacity(offsets.len());
    for (i, &start) in offsets.iter().enumerate() {
        let end = offsets.get(i + 1).copied().unwrap_or(total);
        let part = masked.narrow(1, start, end - start)?;
        let log_p = candle_nn::ops::log_softmax(&part, D::Minus1)?;
        let pick = chosen.narrow(1, i, 1)?.contiguous()?;
        log_probs.push(log_p.gather(&pick, 1)?.squeeze(1)?);
        // Ruled-out choices have p = 0 exactly; their log_p is huge but finite.
        entropies.push((log_p.exp()? * &log_p)?.sum(1)?.neg()?);
    }
    let sum = |parts: Vec<Tensor>| -> Result<Tensor> { Tensor::stack(&parts, 1)?.sum(1) };
    Ok((sum(log_probs)?, sum(entropies)?))
}

/// The clipped PPO surrogate (Eq 1 with the factorized ratio of Eq 3), to minimise, plus
/// the diagnostics CleanRL reports: (loss, approx_kl, clip fraction).
pub fn clipped_surrogate(
    new_log_prob: &Tensor,
    old_log_prob: &Tensor,
    advantages: &Tensor,
    clip: f64,
) -> Result<(Tensor, f32, f32)> {
    let log_ratio = (new_log_prob - old_log_prob)?;
    let ratio = log_ratio.exp()?;
    let unclipped = (&ratio * advantages)?;
    let clipped = (ratio.clamp(1.0 - clip, 1.0 + clip)? * advantages)?;
    let loss = unclipped.minimum(&clipped)?.mean_all()?.neg()?;
    // approx_kl as in CleanRL: mean((ratio - 1) - log ratio).
    let kl = ((&ratio - 1.0)? - &log_ratio)?
        .mean_all()?
        .to_scalar::<f32>()?;
    let clipfrac = (&ratio - 1.0)?
        .abs()?
        .gt(clip)?
        .to_dtype(DType::F32)?
        .mean_all()?
        .to_scalar::<f32>()?;
    Ok((loss, kl, clipfrac))
}

/// Half the mean squared error of values against returns.
pub fn value_loss(values: &Tensor, returns: &Tensor) -> Result<Tensor> {
    (values - returns)?.sqr()?.mean_all()? * 0.5
}

/// Eq 4 and 6 (to minimise): `||g(m ⊙ f) - f(D(s)·s)||_2 + lambda_m ||m||_1`, per sample
/// and averaged. `masked_projection` is g(m ⊙ f), `target` f(D(s)·s) (no gradient), `mask`
/// m `[B, H, W]`.
pub fn mask_loss(
    masked_projection: &Tensor,
    target: &Tensor,
    mask: &Tensor,
    lambda_m: f64,
) -> Result<Tensor> {
    let fit = l2_per_sample(masked_projection, target)?;
    let sparsity = mask.abs()?.flatten_from(1)?.sum(1)?.mean_all()?;
    fit + (sparsity * lambda_m)?
}

/// Eq 7: `||g(f(s)) - f(D(s)·s)||_2`, per sample and averaged.
pub fn projection_loss(projection: &Tensor, target: &Tensor) -> Result<Tensor> {
    l2_per_sample(projection, target)
}

fn l2_per_sample(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    // sqrt of a sum of squares has an infinite gradient at 0: keep it off zero.
    ((a - b)?.sqr()?.flatten_from(1)?.sum(1)? + 1e-8)?
        .sqrt()?
        .mean_all()
}

/// Binary cross-entropy with logits, averaged: trains the pixel-derived heads from the
/// labels and depth the trainer sees.
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    bce_with_logits_each(logits, targets)?.mean_all()
}

/// Binary cross-entropy of each logit against its target, in the logits' shape.
pub fn bce_with_logits_each(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    // max(x, 0) - x*y + log(1 + exp(-|x|)), the stable form.
    let relu = logits.relu()?;
    let soft = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    (relu - (logits * targets)?)? + soft
}

/// Per-sample loss of the aux heads `[B]`: binary cross-entropy averaged over the
/// `AUX_COUNT` flags (against `targets`' first columns), plus, for a model with enemy
/// columns, the cross-entropy of the column to aim at, a class of `aim` (u32 `[B, 1]`:
/// 0 for none, `1 + c` for column `c`) under a softmax over the column logits and a fixed
/// logit 0 for "none". A column whose logit is above 0 is thus more likely than none.
pub fn aux_loss_each(logits: &Tensor, targets: &Tensor, aim: Option<&Tensor>) -> Result<Tensor> {
    let flags = AUX_COUNT;
    let flag_loss =
        bce_with_logits_each(&logits.narrow(1, 0, flags)?, &targets.narrow(1, 0, flags)?)?
            .mean(1)?;
    let Some(aim) = aim else {
        return Ok(flag_loss);
    };
    let width = logits.dim(1)?;
    flag_loss + column_nll_each(&logits.narrow(1, flags, width - flags)?, aim)?
}

/// Per-sample cross-entropy `[B]` of a column class (u32 `[B, 1]`: 0 for none, `1 + c` for
/// column `c`) under a softmax over the column logits `[B, C]` and a fixed logit 0 for
/// "none": the loss of the enemy columns' aim and of the resource columns.
pub fn column_nll_each(column_logits: &Tensor, class: &Tensor) -> Result<Tensor> {
    let b = column_logits.dim(0)?;
    let none = Tensor::zeros((b, 1), column_logits.dtype(), column_logits.device())?;
    let classes = Tensor::cat(&[&none, column_logits], 1)?;
    let log_p = candle_nn::ops::log_softmax(&classes, D::Minus1)?;
    log_p.gather(class, 1)?.squeeze(1)?.neg()
}

/// Fraction of the returns' variance the values explain (1 is perfect, <= 0 useless).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f32 {
    let n = returns.len().max(1) as f32;
    let mean = |x: &[f32]| x.iter().sum::<f32>() / n;
    let var = |x: &[f32]| {
        let m = mean(x);
        x.iter().map(|v| (v - m).powi(2)).sum::<f32>() / n
    };
    let residual: Vec<f32> = returns.iter().zip(values).map(|(r, v)| r - v).collect();
    let total = var(returns);
    if total == 0.0 {
        f32::NAN
    } else {
        1.0 - var(&residual) / total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn gae_matches_a_hand_computed_case() {
        // gamma 0.9, lambda 0.5, three steps, the episode ends after the last.
        let r = [1.0, 0.0, 2.0];
        let v = [0.5, 0.4, 0.3];
        let next = [0.4, 0.3, 9.9];
        let (adv, ret) = gae(&r, &v, &next, &[false, false, true], &[0.9; 3], 0.5);
        // delta2 = 2 - 0.3 = 1.7 (no bootstrap); A2 = 1.7
        // delta1 = 0 + 0.9*0.3 - 0.4 = -0.13; A1 = -0.13 + 0.45*1.7 = 0.635
        // delta0 = 1 + 0.9*0.4 - 0.5 = 0.86; A0 = 0.86 + 0.45*0.635 = 1.14575
        assert!(
            close(adv[2], 1.7) && close(adv[1], 0.635) && close(adv[0], 1.14575),
            "{adv:?}"
        );
        assert!(close(ret[0], 1.64575) && close(ret[2], 2.0));
    }

    #[test]
    fn semi_mdp_gae_discounts_by_option_length() {
        // Two controller options of 3 and 2 steps with gamma 0.9: discounts 0.729 and 0.81.
        let (adv, _) = gae(
            &[3.0, 1.0],
            &[1.0, 2.0],
            &[2.0, 5.0],
            &[false, false],
            &[0.729, 0.81],
            1.0,
        );
        // A1 = 1 + 0.81*5 - 2 = 3.05; A0 = 3 + 0.729*2 - 1 + 0.729*3.05 = 5.68145
        assert!(close(adv[1], 3.05) && close(adv[0], 5.68145), "{adv:?}");
    }

    #[test]
    fn factorized_ratio_is_the_product_of_sub_space_ratios() -> Result<()> {
        let dev = Device::Cpu;
        // Two sub-spaces of sizes 2 and 3, one sample.
        let old = Tensor::new(&[[0.0f32, 1.0, 0.5, -0.5, 0.0]], &dev)?;
        let new = Tensor::new(&[[0.3f32, 0.8, 0.2, 0.1, -0.4]], &dev)?;
        let bias = Tensor::zeros((1, 5), DType::F32, &dev)?;
        let chosen = Tensor::new(&[[1u32, 2]], &dev)?;
        let (lp_old, _) = factorized_log_prob(&old, &bias, &chosen, &[0, 2], 5)?;
        let (lp_new, _) = factorized_log_prob(&new, &bias, &chosen, &[0, 2], 5)?;
        let ratio = (lp_new - lp_old)?.exp()?.to_vec1::<f32>()?[0];
        let softmax = |x: &[f32], i: usize| x[i].exp() / x.iter().map(|v| v.exp()).sum::<f32>();
        let by_hand = (softmax(&[0.3, 0.8], 1) / softmax(&[0.0, 1.0], 1))
            * (softmax(&[0.2, 0.1, -0.4], 2) / softmax(&[0.5, -0.5, 0.0], 2));
        assert!(close(ratio, by_hand), "{ratio} vs {by_hand}");
        Ok(())
    }

    #[test]
    fn masked_choices_get_no_probability_and_no_entropy() -> Result<()> {
        let dev = Device::Cpu;
        let logits = Tensor::new(&[[5.0f32, 0.0, 0.0]], &dev)?;
        // The first (most likely) choice is ruled out.
        let bias = Tensor::new(&[[-1e9f32, 0.0, 0.0]], &dev)?;
        let (lp, ent) =
            factorized_log_prob(&logits, &bias, &Tensor::new(&[[1u32]], &dev)?, &[0], 3)?;
        assert!(close(lp.to_vec1::<f32>()?[0], 0.5f32.ln()));
        assert!(
            close(ent.to_vec1::<f32>()?[0], 2f32.ln()),
            "two equal choices left"
        );
        Ok(())
    }

    #[test]
    fn clipping_caps_the_gain_of_a_large_ratio() -> Result<()> {
        let dev = Device::Cpu;
        let new = Tensor::new(&[0.5f32.ln(), 2f32.ln()], &dev)?;
        let old = Tensor::zeros(2, DType::F32, &dev)?;
        let adv = Tensor::new(&[1.0f32, 1.0], &dev)?;
        let (loss, _, clipfrac) = clipped_surrogate(&new, &old, &adv, 0.2)?;
        // min(0.5, 0.8)=0.5 and min(2, 1.2)=1.2: mean 0.85, negated.
        assert!(close(loss.to_scalar::<f32>()?, -0.85));
        assert!(close(clipfrac, 1.0));
        Ok(())
    }

    #[test]
    fn losses_and_diagnostics_on_small_cases() -> Result<()> {
        let dev = Device::Cpu;
        let a = Tensor::new(&[[[3.0f32, 0.0]]], &dev)?;
        let b = Tensor::new(&[[[0.0f32, 4.0]]], &dev)?;
        assert!(close(projection_loss(&a, &b)?.to_scalar::<f32>()?, 5.0));
        let m = Tensor::new(&[[[0.5f32, 0.25]]], &dev)?;
        assert!(close(mask_loss(&a, &b, &m, 2.0)?.to_scalar::<f32>()?, 6.5));
        let bce = bce_with_logits(
            &Tensor::new(&[0.0f32], &dev)?,
            &Tensor::new(&[1.0f32], &dev)?,
        )?;
        assert!(close(bce.to_scalar::<f32>()?, 2f32.ln()));
        assert!(close(
            explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]),
            1.0
        ));
        // Aux: flags at logit 0 cost ln 2 each; columns [ln 2, 0] beside "none" at 0 give
        // the first column 2/4 and none 1/4.
        let ln2 = 2f32.ln();
        let logits = Tensor::new(&[[0.0f32, 0.0, ln2, 0.0], [0.0, 0.0, ln2, 0.0]], &dev)?;
        let targets = Tensor::new(&[[1.0f32, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0]], &dev)?;
        let aim = Tensor::new(&[[1u32], [0]], &dev)?;
        let each = aux_loss_each(&logits, &targets, Some(&aim))?.to_vec1::<f32>()?;
        assert!(
            close(each[0], 2.0 * ln2) && close(each[1], 3.0 * ln2),
            "{each:?}"
        );
        let flags = aux_loss_each(&logits, &targets, None)?.to_vec1::<f32>()?;
        assert!(flags.iter().all(|&l| close(l, ln2)), "{flags:?}");
        let mut x = [1.0, 2.0, 3.0];
        normalize(&mut x);
        assert!(close(x[0] + x[2], 0.0) && x[1].abs() < 1e-6);
        Ok(())
    }
}
