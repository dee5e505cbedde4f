//! Saliency pictures in the manner of the paper's Fig. 4: for frames of a deathmatch game,
//! the screen, the depth buffer, the learned mask m(s) and |grad_s sum m(s)| side by side,
//! so a person can see whether the mask looks where the depth-detection map D(s) would.
//! The scripted demonstrator plays (with privileged perception) so that the frames show
//! enemies and items; the policy only looks.
use crate::envs::{deathmatch_arena, vector_env};
use crate::policy::Policy;
use anyhow::{ensure, Context, Result};
use candle_core::{Device, Tensor, Var};
use d2ah_agent::actions::ActionSpace;
use d2ah_agent::contract::{
    screen_shape, MASK_HEIGHT, MASK_WIDTH, SCREEN_CHANNELS, SCREEN_HEIGHT, SCREEN_WIDTH,
};
use d2ah_agent::obs::{ScreenStack, SCREEN_LEN};
use d2ah_agent::options::label_option;
use d2ah_agent::perception::nearest_source;
use d2ah_agent::rng::SplitMix64;
use d2ah_agent::scripted::{scripted_action, Route};
use image::{Rgb, RgbImage};
use std::path::PathBuf;

/// Each panel is the policy's 128x72 input drawn at this scale.
const SCALE: u32 = 2;
/// Grey gap between panels.
const GAP: u32 = 4;
const PANELS: u32 = 4;

#[derive(Debug, Clone)]
pub struct SaliencyConfig {
    pub checkpoint: PathBuf,
    pub frames: usize,
    pub out: PathBuf,
    pub map: String,
    pub bots: usize,
    pub seed: u64,
    /// Steps between pictured frames.
    pub every: usize,
    /// Picture only frames with an enemy in view (as the paper's Fig. 4 does).
    pub enemies_only: bool,
}

/// Plays, and writes `out/frame_NNNN.png` for `frames` frames; returns the paths.
pub fn write_saliency(config: &SaliencyConfig) -> Result<Vec<PathBuf>> {
    ensure!(config.frames > 0, "--frames must be at least 1");
    let (policy, exported) = crate::onnx::load_policy(&config.checkpoint)
        .with_context(|| format!("loading {}", config.checkpoint.display()))?;
    let space = ActionSpace::deathmatch();
    ensure!(
        policy.config().action_total == space.total(),
        "{} was trained on another action space ({} choices, deathmatch has {})",
        config.checkpoint.display(),
        policy.config().action_total,
        space.total()
    );
    std::fs::create_dir_all(&config.out)
        .with_context(|| format!("creating {}", config.out.display()))?;
    let mut card = crate::train::model_card(space.clone(), vec![config.map.clone()], 0, "", 0);
    // An exported model is shown the band of rows its card says it sees.
    card.inputs.screen_source.rows = exported.and_then(|c| c.inputs.screen_source.rows);
    let arena = deathmatch_arena(std::slice::from_ref(&config.map), config.bots, 10.0, None)?;
    let mut env = vector_env(&card, &arena, 1, true, true, config.seed as u32)?;
    let mut rng = SplitMix64::new(config.seed);
    let mut written = Vec::new();
    let mut step = 0usize;
    // A model of two frames sees each pictured frame with the step's before it.
    let mut stack = ScreenStack::new(policy.config().screen_frames);
    while written.len() < config.frames {
        let input = stack.push(&env.obs()[..SCREEN_LEN])?;
        let enemy_in_view = env.extras()[0]
            .frame
            .as_ref()
            .is_some_and(|f| f.enemy_visible());
        if step.is_multiple_of(config.every.max(1)) && (enemy_in_view || !config.enemies_only) {
            // The stack holds this decision's frame first.
            let screen = &input[..SCREEN_LEN];
            let extra = &env.extras()[0];
            let depth = extra
                .depth
                .clone()
                .context("the engine gave no depth buffer")?;
            let (mask, grad) = mask_and_gradient(&policy, input)?;
            let path = config
                .out
                .join(format!("frame_{:04}.png", written.len() + 1));
            panels(screen, &depth, &mask, &grad)
                .save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            written.push(path);
        }
        let extra = env.extras()[0].clone();
        let frame = extra.frame.unwrap_or_default();
        let worker = label_option(&frame, &extra.hud);
        // The wandering demonstrator chose every committed picture's frames, so that models
        // are pictured on the same frames.
        let route = Route::Wander;
        let joint = scripted_action(&space, worker, &frame, &extra.hud, rng.unit(), route);
        env.step(&[space.decode(&joint)?])?;
        step += 1;
    }
    Ok(written)
}

/// m(s) `[MASK_HEIGHT * MASK_WIDTH]` and |grad_s sum m(s)| reduced over the colour
/// channels of this decision's frame by the maximum `[SCREEN_HEIGHT * SCREEN_WIDTH]`, for
/// one screen input in the policy's layout (its frames stacked, this one's first).
pub fn mask_and_gradient(policy: &Policy, screen: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
    let shape = screen_shape(policy.config().screen_frames);
    let input = Var::from_tensor(&Tensor::from_slice(
        screen,
        [1].into_iter().chain(shape).collect::<Vec<_>>(),
        &Device::Cpu,
    )?)?;
    let mask = policy.mask(&policy.features(input.as_tensor())?)?;
    let grads = mask.sum_all()?.backward()?;
    let grad = grads
        .get(input.as_tensor())
        .context("the mask does not depend on the screen")?
        .narrow(1, 0, SCREEN_CHANNELS)?
        .abs()?
        .squeeze(0)?
        .max(0)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok((mask.flatten_all()?.to_vec1()?, grad))
}

/// Screen | depth | m(s) | |grad m|, each 128x72 at [`SCALE`].
fn panels(screen: &[f32], depth: &[u8], mask: &[f32], grad: &[f32]) -> RgbImage {
    let (w, h) = (SCREEN_WIDTH as u32 * SCALE, SCREEN_HEIGHT as u32 * SCALE);
    let mut img = RgbImage::from_pixel(PANELS * w + (PANELS - 1) * GAP, h, Rgb([128, 128, 128]));
    let plane = SCREEN_HEIGHT * SCREEN_WIDTH;
    // Saliency is scaled by its 99th percentile, so one hot pixel does not blacken the rest.
    let mut sorted = grad.to_vec();
    sorted.sort_by(f32::total_cmp);
    let top = sorted[(sorted.len() * 99 / 100).min(sorted.len() - 1)].max(1e-12);
    for y in 0..h {
        for x in 0..w {
            let (sy, sx) = ((y / SCALE) as usize, (x / SCALE) as usize);
            let at = sy * SCREEN_WIDTH + sx;
            let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            let rgb = Rgb([
                byte(screen[at]),
                byte(screen[plane + at]),
                byte(screen[2 * plane + at]),
            ]);
            img.put_pixel(x, y, rgb);
            // Depth x4: what matters lies under 64 (see DETECTION_RANGE); near is dark.
            let d = depth[at].saturating_mul(4);
            img.put_pixel(w + GAP + x, y, Rgb([d, d, d]));
            let my = nearest_source(sy, SCREEN_HEIGHT, MASK_HEIGHT);
            let mx = nearest_source(sx, SCREEN_WIDTH, MASK_WIDTH);
            img.put_pixel(2 * (w + GAP) + x, y, heat(mask[my * MASK_WIDTH + mx]));
            img.put_pixel(3 * (w + GAP) + x, y, heat(grad[at] / top));
        }
    }
    img
}

/// Black through red and yellow to white.
fn heat(v: f32) -> Rgb<u8> {
    let v = v.clamp(0.0, 1.0) * 3.0;
    let ch = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    Rgb([ch(v), ch(v - 1.0), ch(v - 2.0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyConfig;

    #[test]
    fn heat_runs_from_black_to_white() {
        assert_eq!(heat(0.0), Rgb([0, 0, 0]));
        assert_eq!(heat(1.0 / 3.0), Rgb([255, 0, 0]));
        assert_eq!(heat(1.0), Rgb([255, 255, 255]));
    }

    #[test]
    fn the_mask_gradient_covers_the_screen_and_is_not_zero() {
        let policy = Policy::new(PolicyConfig::new(24, 3)).unwrap();
        let mut rng = SplitMix64::new(5);
        let screen: Vec<f32> = (0..SCREEN_LEN).map(|_| rng.unit()).collect();
        let (mask, grad) = mask_and_gradient(&policy, &screen).unwrap();
        assert_eq!(mask.len(), MASK_HEIGHT * MASK_WIDTH);
        assert!(mask.iter().all(|m| (0.0..=1.0).contains(m)));
        assert_eq!(grad.len(), SCREEN_HEIGHT * SCREEN_WIDTH);
        assert!(grad.iter().all(|g| g.is_finite() && *g >= 0.0));
        assert!(grad.iter().filter(|g| **g > 0.0).count() > grad.len() / 2);
        // A model of two frames is read from both, and pictured on this decision's.
        let two = policy.with_screen_frames(2).unwrap();
        let stacked = [screen.clone(), screen.iter().map(|v| 1.0 - v).collect()].concat();
        let (mask2, grad2) = mask_and_gradient(&two, &stacked).unwrap();
        assert_eq!((mask2.len(), grad2.len()), (mask.len(), grad.len()));
        assert!(mask_and_gradient(&two, &screen).is_err());
        let img = panels(&screen, &vec![7u8; grad.len()], &mask, &grad);
        assert_eq!(img.height(), SCREEN_HEIGHT as u32 * SCALE);
        assert_eq!(
            img.get_pixel(SCREEN_WIDTH as u32 * SCALE + GAP, 0),
            &Rgb([28, 28, 28])
        );
    }
}
