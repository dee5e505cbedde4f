//! The training loop: flat PPO (`ppo`) and D2AH-PPO (`d2ah`), in CleanRL's shape:
//! storage allocated up front, rollout, GAE, minibatch epochs, metrics, checkpoints.
//!
//! D2AH adds the controller (options over a semi-MDP, Eq 2 pre-training optional), the
//! depth-detection augmentation (Eq 4-7), intrinsic rewards (Eq 8-11) and rule-based
//! action masks; each is a switch, for the paper's ablations.
use crate::envs::{deathmatch_arena, vector_env, Arena, Extra, ObsLayout};
use crate::kernels::{Adam, AdamConfig};
use crate::metrics::Metrics;
use crate::policy::{Policy, PolicyConfig};
use crate::ppo;
use crate::write_atomically;
use anyhow::{bail, ensure, Context, Result};
use candle_core::{DType, Device, Tensor};
use d2ah_agent::actions::{masked_sample, ActionSpace};
use d2ah_agent::contract::{
    describe_rows, ModelCard, ScreenSource, TrainingRun, AUX_COUNT, HUD_DIM, WORKER_COUNT,
};
use d2ah_agent::masks::{action_mask, MaskInfo, MASKED_LOGIT};
use d2ah_agent::obs::SCREEN_LEN;
use d2ah_agent::options::{Situation, Termination, Worker};
use d2ah_agent::perception::{aim_class, aux_targets};
use d2ah_agent::rewards::{extrinsic, intrinsic_reward, ExtrinsicRewards, ToolUse};
use d2ah_agent::rng::SplitMix64;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use vizdoom::multiplayer::scale_bot_skills;

/// Every setting of a run; written to `config.json` in the run directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// `ppo` (one worker, flat) or `d2ah` (controller over four workers).
    pub hierarchical: bool,
    /// Scenario `.cfg` (flat runs on standard scenarios).
    pub scenario: Option<PathBuf>,
    /// Deathmatch maps, `WAD[:MAPNN]` (env i plays map i mod count).
    pub maps: Vec<String>,
    pub bots: usize,
    /// Game minutes per deathmatch episode.
    pub timelimit_minutes: f64,
    pub envs: usize,
    /// Total agent frames (tics) to train for.
    pub frames: u64,
    pub seed: u64,
    /// Steps per env per rollout.
    pub rollout: usize,
    pub epochs: usize,
    pub minibatches: usize,
    pub lr: f64,
    pub gamma: f32,
    pub gae_lambda: f32,
    pub clip: f64,
    pub vf_coef: f64,
    pub ent_coef: f64,
    /// Stop an update's epochs early when approx_kl exceeds this.
    pub target_kl: Option<f32>,
    pub max_grad_norm: f64,
    /// Multiplies the scenario's own reward (basic's are in the hundreds).
    pub reward_scale: f32,
    /// Checkpoint every this many updates.
    pub checkpoint_every: usize,
    /// Depth-detection augmentation (Eq 4-7); off is the w/o D2A ablation.
    pub d2a: bool,
    /// Intrinsic rewards (Eq 8-11); off is the w/o IRS ablation.
    pub irs: bool,
    /// Rule-based action masks; off is the w/o RBAM ablation.
    pub rbam: bool,
    /// Weight of the intrinsic rewards next to the extrinsic ones.
    pub intrinsic_coef: f32,
    /// lambda_m of Eq 6: the weight of the mask's L1 term.
    pub lambda_m: f64,
    /// Weight of the mask and projection losses in the total loss.
    pub mask_coef: f64,
    /// Updates during which only g is trained (Eq 7) before the mask objective joins.
    pub projection_pretrain_updates: usize,
    /// Weight of the pixel-derived heads' loss (enemy visible, obstacle ahead).
    pub aux_coef: f64,
    /// Longest option in worker steps.
    pub option_max_steps: u32,
    /// Controller checkpoint pre-trained on demonstrations (Eq 2) to start from.
    pub init_from: Option<PathBuf>,
    /// Built-in bots' definitions (the curriculum writes weaker ones).
    pub bots_cfg: Option<PathBuf>,
    /// Bot skill curriculum: skill factors (e.g. 0.25, 0.5, 1.0), each used for an equal
    /// share of the frames, in order; empty trains against the bots as defined.
    #[serde(default)]
    pub curriculum: Vec<f64>,
    /// The band of source rows the policy sees (`ScreenSource::rows`); none: the whole
    /// screen. An exported model to start from must see the same band.
    #[serde(default)]
    pub rows: Option<[u32; 2]>,
    /// Whether the engine draws the player's weapon (`ScreenSource::weapon`). An exported
    /// model to start from must have seen it so too.
    #[serde(default = "d2ah_agent::contract::yes")]
    pub weapon: bool,
}

impl TrainConfig {
    /// Extrinsic rewards come from the scenario, or from the deathmatch table.
    fn deathmatch(&self) -> bool {
        self.scenario.is_none()
    }

    /// Depth and labels are needed for D(s), intrinsic rewards, masks and aux targets.
    fn privileged(&self) -> bool {
        self.d2a || self.irs || self.rbam || self.hierarchical
    }
}

/// Adam's moments, beside the checkpoint in a run directory.
const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// What `state.json` keeps between runs of the same directory.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct RunState {
    update: usize,
    frames: u64,
    episodes: u64,
    restarts: usize,
}

/// One option the controller chose: where it started and what it earned.
struct OpenOption {
    worker: Worker,
    steps: u32,
    /// Row of the rollout storage holding its start observation.
    row: usize,
    log_prob: f32,
    value: f32,
    reward: f32,
}

/// A finished controller decision (semi-MDP transition).
struct ControllerSample {
    row: usize,
    option: u32,
    log_prob: f32,
    value: f32,
    reward: f32,
    /// gamma^k for an option of k steps.
    discount: f32,
    done: bool,
    /// V_c of the state where the next option started.
    next_value: f32,
}

/// The rollout storage, one row per (step, env), allocated once.
struct Storage {
    screen: Vec<f32>,
    hud: Vec<f32>,
    dscreen: Vec<f32>,
    worker: Vec<u32>,
    joint: Vec<u32>,
    mask_bias: Vec<f32>,
    log_prob: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    /// Aux targets, `aux_width` per row.
    aux: Vec<f32>,
    aux_width: usize,
}

impl Storage {
    fn new(
        rows: usize,
        sub_spaces: usize,
        total: usize,
        privileged: bool,
        enemy_columns: bool,
    ) -> Storage {
        let aux_width = d2ah_agent::contract::aux_width(enemy_columns);
        Storage {
            screen: vec![0.0; rows * SCREEN_LEN],
            hud: vec![0.0; rows * HUD_DIM],
            dscreen: if privileged {
                vec![0.0; rows * SCREEN_LEN]
            } else {
                Vec::new()
            },
            worker: vec![0; rows],
            joint: vec![0; rows * sub_spaces],
            mask_bias: vec![0.0; rows * total],
            log_prob: vec![0.0; rows],
            values: vec![0.0; rows * (1 + WORKER_COUNT)],
            rewards: vec![0.0; rows],
            dones: vec![false; rows],
            aux: vec![0.0; rows * aux_width],
            aux_width,
        }
    }
}

/// Log-probability of `index` under a masked softmax, computed as candle does in the
/// update (logits plus the mask bias), so old and new log-probs agree.
fn masked_log_prob(logits: &[f32], allowed: &[bool], index: usize) -> f32 {
    let biased: Vec<f32> = logits
        .iter()
        .zip(allowed)
        .map(|(l, a)| if *a { *l } else { l + MASKED_LOGIT })
        .collect();
    let max = biased.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let log_sum = biased.iter().map(|v| (v - max).exp()).sum::<f32>().ln() + max;
    biased[index] - log_sum
}

/// Gathers rows of a row-major buffer into a contiguous one.
fn gather(buffer: &[f32], width: usize, rows: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for &r in rows {
        out.extend_from_slice(&buffer[r * width..(r + 1) * width]);
    }
    out
}

fn tensor(data: Vec<f32>, shape: &[usize]) -> candle_core::Result<Tensor> {
    Tensor::from_vec(data, shape, &Device::Cpu)
}

/// The action space of a run: the deathmatch space, or the scenario's own buttons.
pub fn action_space(config: &TrainConfig) -> Result<ActionSpace> {
    match &config.scenario {
        None => Ok(ActionSpace::deathmatch()),
        Some(cfg) => {
            let mut game = vizdoom::Game::new()?;
            game.load_config(cfg)?;
            Ok(ActionSpace::for_buttons(&game.available_buttons()?)?)
        }
    }
}

/// What a run trained on, for its model card.
fn trained_on(config: &TrainConfig) -> Vec<String> {
    match &config.scenario {
        Some(cfg) => vec![cfg.display().to_string()],
        None => config.maps.clone(),
    }
}

/// The engine screen, width and height, that training resizes to the policy's input.
pub const TRAINING_SCREEN: [u32; 2] = [160, 120];

/// The model card of an exported policy: [`TRAINING_SCREEN`] RGB24 screens, frame skip 4.
pub fn model_card(
    space: ActionSpace,
    maps: Vec<String>,
    seed: u64,
    command: &str,
    frames: u64,
) -> ModelCard {
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    let created = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| format!("unix:{}", d.as_secs()))
        .unwrap_or_default();
    ModelCard::new(
        space,
        ScreenSource {
            width: TRAINING_SCREEN[0],
            height: TRAINING_SCREEN[1],
            format: "RGB24".into(),
            rows: None,
            fine: None,
            weapon: true,
        },
        4,
        TrainingRun {
            command: command.to_string(),
            frames,
            seed,
            maps,
            commit,
            created,
        },
    )
}

/// The curriculum stage at `frames` of `total`: equal shares of the frames per stage.
pub fn curriculum_stage(stages: usize, frames: u64, total: u64) -> usize {
    if stages == 0 || total == 0 {
        return 0;
    }
    ((frames as u128 * stages as u128 / total as u128) as usize).min(stages - 1)
}

/// The arena of a run; in curriculum stage `stage`, bots from `run_dir/bots-stageK.cfg`
/// (the base bots.cfg with skills scaled by the stage's factor).
fn arena(config: &TrainConfig, run_dir: &Path, stage: usize) -> Result<Arena> {
    match &config.scenario {
        Some(cfg) => Ok(Arena::Scenario(cfg.clone())),
        None => {
            let bots_cfg = match config.curriculum.get(stage) {
                None => config.bots_cfg.clone(),
                Some(&factor) => {
                    let base = match &config.bots_cfg {
                        Some(path) => path.clone(),
                        None => vizdoom::Runtime::locate()?.bots_cfg(),
                    };
                    let text = std::fs::read_to_string(&base)
                        .with_context(|| format!("reading bots {}", base.display()))?;
                    let path = run_dir.join(format!("bots-stage{}.cfg", stage + 1));
                    std::fs::write(&path, scale_bot_skills(&text, factor))
                        .with_context(|| format!("writing {}", path.display()))?;
                    Some(std::fs::canonicalize(&path)?)
                }
            };
            deathmatch_arena(
                &config.maps,
                config.bots,
                config.timelimit_minutes,
                bots_cfg,
            )
        }
    }
}

/// Trains in `run_dir` (resuming from its checkpoint when `resume`), exports
/// `run_dir/model.onnx`, and returns its path.
pub fn train(
    config: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    command: &str,
    stop: Arc<AtomicBool>,
) -> Result<PathBuf> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let config_path = run_dir.join("config.json");
    let checkpoint = run_dir.join("checkpoint.safetensors");
    let state_path = run_dir.join("state.json");
    let mut state = RunState::default();
    if resume {
        let saved: TrainConfig =
            serde_json::from_str(&std::fs::read_to_string(&config_path).with_context(|| {
                format!(
                    "--resume: no {} (was this directory a run?)",
                    config_path.display()
                )
            })?)?;
        let differences = resume_differences(&saved, config)?;
        if !differences.is_empty() {
            bail!(
                "--resume: the flags differ from {}: {}; resume with the same settings \
                 (only --frames may change, to train longer)",
                config_path.display(),
                differences.join(", ")
            );
        }
        state = serde_json::from_str(
            &std::fs::read_to_string(&state_path).context("--resume: no state.json")?,
        )?;
    } else if checkpoint.exists() {
        bail!(
            "{} already holds a run: pass --resume to continue it or pick another --run-dir",
            run_dir.display()
        );
    }
    std::fs::write(&config_path, serde_json::to_string_pretty(config)?)?;

    let space = action_space(config)?;
    let total = space.total();
    let offsets = space.offsets();
    let sub_spaces = space.sub_spaces.len();
    let mut card = model_card(
        space.clone(),
        trained_on(config),
        config.seed,
        command,
        state.frames,
    );
    card.inputs.screen_source.rows = config.rows;
    card.inputs.screen_source.weapon = config.weapon;
    card.validate().context("--rows")?;
    let policy = if resume && checkpoint.exists() {
        Policy::load(&checkpoint)?
    } else {
        let mut shape = PolicyConfig::new(total, config.seed);
        let given = match &config.init_from {
            Some(init) => {
                let (given, given_card) = crate::onnx::load_policy(init)
                    .with_context(|| format!("reading pre-trained weights {}", init.display()))?;
                // A checkpoint has no card to say its band; an exported model must see this
                // run's.
                if let Some(source) = given_card.map(|c| c.inputs.screen_source) {
                    ensure!(
                        source.rows == config.rows,
                        "--init-from {} sees {}, this run {}: give it the same --rows",
                        init.display(),
                        describe_rows(source.rows),
                        describe_rows(config.rows)
                    );
                    ensure!(
                        source.weapon == config.weapon,
                        "--init-from {} saw screens {} the weapon drawn, this run {}: a run \
                         takes --no-weapon exactly when its --init-from model saw no weapon",
                        init.display(),
                        if source.weapon { "with" } else { "without" },
                        if config.weapon { "with" } else { "without" }
                    );
                }
                ensure!(
                    given.config().screen_frames == 1,
                    "--init-from {} sees {} frames at once; ppo and d2ah runs train policies of \
                     one frame, as their rollouts keep no frame before (`pretrain` fits the others)",
                    init.display(),
                    given.config().screen_frames
                );
                ensure!(
                    given.config().fine.is_none(),
                    "--init-from {} reads a fine screen; ppo and d2ah runs train policies of the \
                     screen alone, as their rollouts keep no fine screen (`pretrain` fits them)",
                    init.display()
                );
                // A model given a column detector goes on with it.
                shape.column_detector = given.config().column_detector;
                Some((init, given))
            }
            None => None,
        };
        let p = Policy::new(shape)?;
        if let Some((init, given)) = &given {
            p.copy_weights_from(&init.display().to_string(), given)
                .with_context(|| format!("loading pre-trained weights {}", init.display()))?;
        }
        p
    };
    let mut adam = Adam::new(
        policy.vars(),
        AdamConfig {
            lr: config.lr,
            max_grad_norm: Some(config.max_grad_norm),
            ..AdamConfig::default()
        },
    )?;
    let optimizer = run_dir.join(OPTIMIZER_FILE);
    if resume && optimizer.exists() {
        adam.load(&optimizer)
            .with_context(|| format!("--resume: loading {}", optimizer.display()))?;
    }
    let mut metrics = Metrics::create(run_dir, resume)?;
    let privileged = config.privileged();
    let layout = ObsLayout::of(&card, privileged);
    ensure!(
        config.curriculum.iter().all(|f| *f > 0.0 && f.is_finite()),
        "--curriculum: skill factors must be positive"
    );
    let stages = config.curriculum.len();
    let mut stage = curriculum_stage(stages, state.frames, config.frames);
    // Engines for a curriculum stage, seeded by the update they start at.
    let start_envs = |stage: usize, update: usize| -> Result<vizdoom::VecEnv<Extra>> {
        let arena = arena(config, run_dir, stage)?;
        let seed = config.seed as u32 + update as u32;
        Ok(vector_env(
            &card,
            &arena,
            config.envs,
            privileged,
            false,
            seed,
        )?)
    };
    let mut env = start_envs(stage, state.update)?;
    let n = config.envs;
    let t_max = config.rollout;
    let rows = n * t_max;
    let mut store = Storage::new(
        rows,
        sub_spaces,
        total,
        privileged,
        policy.config().enemy_columns,
    );
    let mut rng = SplitMix64::new(config.seed ^ (state.update as u64).wrapping_mul(0x9E37));
    let termination = Termination {
        max_steps: config.option_max_steps,
        ..Termination::default()
    };
    let table = ExtrinsicRewards::default();
    let frames_per_step = u64::from(card.inputs.frame_skip) * n as u64;
    let updates = (config.frames / (frames_per_step * t_max as u64)).max(1) as usize;

    let bar = ProgressBar::new(config.frames);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} frames  {msg}").unwrap());
    bar.set_position(state.frames);
    let mut options: Vec<Option<OpenOption>> = (0..n).map(|_| None).collect();
    let mut previous: Vec<Extra> = env.extras().to_vec();
    let mut episode_reward = vec![0f32; n];
    let mut recent_returns: Vec<f32> = Vec::new();
    let mut recent_frags: Vec<f32> = Vec::new();
    let started = Instant::now();
    let start_frames = state.frames;

    while state.update < updates && !stop.load(Ordering::SeqCst) {
        let mut controller: Vec<Vec<ControllerSample>> = (0..n).map(|_| Vec::new()).collect();
        // --- rollout ---
        for t in 0..t_max {
            let obs = env.obs().to_vec();
            let (screen, hud) = obs_tensors(&obs, layout, n)?;
            let out = policy.forward(&screen, &hud)?;
            let option_logits = out.option_logits.to_vec2::<f32>()?;
            let action_logits = out.action_logits.flatten_from(1)?.to_vec2::<f32>()?;
            let values = out.values.to_vec2::<f32>()?;
            let extras = env.extras().to_vec();
            let mut actions = Vec::with_capacity(n);
            for i in 0..n {
                let row = t * n + i;
                let base = i * layout.per_env();
                store.screen[row * SCREEN_LEN..(row + 1) * SCREEN_LEN]
                    .copy_from_slice(&obs[base..base + SCREEN_LEN]);
                store.hud[row * HUD_DIM..(row + 1) * HUD_DIM]
                    .copy_from_slice(&obs[base + ObsLayout::HUD..base + ObsLayout::HUD + HUD_DIM]);
                if privileged {
                    store.dscreen[row * SCREEN_LEN..(row + 1) * SCREEN_LEN].copy_from_slice(
                        &obs[base + ObsLayout::DSCREEN..base + ObsLayout::DSCREEN + SCREEN_LEN],
                    );
                }
                store.values[row * 5..row * 5 + 5].copy_from_slice(&values[i]);
                let frame = extras[i].frame.clone().unwrap_or_default();
                let w = store.aux_width;
                store.aux[row * w..(row + 1) * w]
                    .copy_from_slice(&aux_targets(&frame, policy.config().enemy_columns));

                // The controller picks a worker when the running option ends.
                let worker = if config.hierarchical {
                    let before_frame = previous[i].frame.clone().unwrap_or_default();
                    let ends = match &options[i] {
                        None => true,
                        Some(o) => termination.option_ends(
                            o.worker,
                            o.steps,
                            Situation {
                                frame: &before_frame,
                                hud: &previous[i].hud,
                            },
                            Situation {
                                frame: &frame,
                                hud: &extras[i].hud,
                            },
                        ),
                    };
                    if ends {
                        if let Some(o) = options[i].take() {
                            controller[i].push(close_option(o, values[i][0], false, config.gamma));
                        }
                        let all = [true; WORKER_COUNT];
                        let pick = masked_sample(&option_logits[i], &all, rng.unit());
                        options[i] = Some(OpenOption {
                            worker: Worker::from_index(pick).expect("worker index"),
                            steps: 0,
                            row,
                            log_prob: masked_log_prob(&option_logits[i], &all, pick),
                            value: values[i][0],
                            reward: 0.0,
                        });
                    }
                    let o = options[i].as_mut().expect("an option runs");
                    o.steps += 1;
                    o.worker
                } else {
                    Worker::Attacker
                };
                store.worker[row] = worker.index() as u32;

                let logits =
                    &action_logits[i][worker.index() * total..(worker.index() + 1) * total];
                let allowed = if config.rbam {
                    action_mask(&space, worker, &MaskInfo::privileged(&frame, extras[i].hud))
                } else {
                    vec![true; total]
                };
                let mut joint = Vec::with_capacity(sub_spaces);
                let mut log_prob = 0f32;
                for (s, &start) in offsets.iter().enumerate() {
                    let end = start + space.sub_spaces[s].choices.len();
                    let pick = masked_sample(&logits[start..end], &allowed[start..end], rng.unit());
                    log_prob += masked_log_prob(&logits[start..end], &allowed[start..end], pick);
                    joint.push(pick);
                    store.joint[row * sub_spaces + s] = pick as u32;
                }
                for (a, bias) in allowed
                    .iter()
                    .zip(&mut store.mask_bias[row * total..(row + 1) * total])
                {
                    *bias = if *a { 0.0 } else { MASKED_LOGIT };
                }
                store.log_prob[row] = log_prob;
                actions.push(space.decode(&joint)?);
            }

            let steps = env.step(&actions)?;
            let after = env.extras().to_vec();
            for (i, step) in steps.iter().enumerate() {
                let row = t * n + i;
                let extrinsic_reward = if config.deathmatch() {
                    if step.done {
                        0.0
                    } else {
                        extrinsic(&extras[i].extrinsic, &after[i].extrinsic, &table)?
                    }
                } else {
                    step.reward as f32 * config.reward_scale
                };
                let worker = Worker::from_index(store.worker[row] as usize).expect("worker index");
                let intrinsic = if config.irs && !step.done {
                    let before = extras[i].frame.clone().unwrap_or_default();
                    let now = after[i].frame.clone().unwrap_or_default();
                    intrinsic_reward(
                        worker,
                        &before,
                        &now,
                        ToolUse::between(&extras[i].hud, &after[i].hud),
                    )
                } else {
                    0.0
                };
                store.rewards[row] = extrinsic_reward + config.intrinsic_coef * intrinsic;
                store.dones[row] = step.done;
                episode_reward[i] += extrinsic_reward;
                if let Some(o) = options[i].as_mut() {
                    o.reward += extrinsic_reward;
                }
                if step.done {
                    if config.hierarchical {
                        if let Some(o) = options[i].take() {
                            controller[i].push(close_option(o, 0.0, true, config.gamma));
                        }
                    }
                    let reported = match step.episode {
                        Some((ret, _)) if !config.deathmatch() => ret as f32,
                        _ => episode_reward[i],
                    };
                    if !step.restarted {
                        recent_returns.push(reported);
                        if config.deathmatch() {
                            recent_frags.push(extras[i].hud.frags as f32);
                        }
                        state.episodes += 1;
                    }
                    episode_reward[i] = 0.0;
                }
            }
            previous = extras;
            state.frames += frames_per_step;
            bar.set_position(state.frames);
        }
        state.restarts = env.restarts();

        // --- bootstrap and advantages ---
        let (screen, hud) = obs_tensors(env.obs(), layout, n)?;
        let last_values = policy.forward(&screen, &hud)?.values.to_vec2::<f32>()?;
        let mut advantages = vec![0f32; rows];
        let mut returns = vec![0f32; rows];
        for i in 0..n {
            let idx: Vec<usize> = (0..t_max).map(|t| t * n + i).collect();
            let w = |r: usize| 1 + store.worker[r] as usize;
            let rewards: Vec<f32> = idx.iter().map(|&r| store.rewards[r]).collect();
            let values: Vec<f32> = idx.iter().map(|&r| store.values[r * 5 + w(r)]).collect();
            // V_w(s_{t+1}) under the head of the worker that acted at t.
            let next: Vec<f32> = idx
                .iter()
                .enumerate()
                .map(|(k, &r)| {
                    if k + 1 < t_max {
                        store.values[idx[k + 1] * 5 + w(r)]
                    } else {
                        last_values[i][w(r)]
                    }
                })
                .collect();
            let dones: Vec<bool> = idx.iter().map(|&r| store.dones[r]).collect();
            let (adv, ret) = ppo::gae(
                &rewards,
                &values,
                &next,
                &dones,
                &vec![config.gamma; t_max],
                config.gae_lambda,
            );
            for (k, &r) in idx.iter().enumerate() {
                advantages[r] = adv[k];
                returns[r] = ret[k];
            }
            // Options still running are cut at the rollout's end and bootstrapped.
            if let Some(o) = options[i].take() {
                controller[i].push(close_option(o, last_values[i][0], false, config.gamma));
            }
        }
        let (mut c_adv, mut c_ret) = (Vec::new(), Vec::new());
        for chain in &controller {
            let (a, r) = controller_advantages(chain, config.gae_lambda);
            c_adv.extend(a);
            c_ret.extend(r);
        }
        let controller_samples: Vec<ControllerSample> = controller.into_iter().flatten().collect();

        // --- update ---
        let mut stats = UpdateStats::default();
        let mb_size = (rows / config.minibatches.max(1)).max(1);
        let c_mb = (controller_samples.len() / config.minibatches.max(1)).max(1);
        'epochs: for _ in 0..config.epochs {
            let mut order: Vec<usize> = (0..rows).collect();
            rng.shuffle(&mut order);
            let mut c_order: Vec<usize> = (0..controller_samples.len()).collect();
            rng.shuffle(&mut c_order);
            for (k, batch) in order.chunks(mb_size).enumerate() {
                let c_batch = c_order.chunks(c_mb).nth(k).unwrap_or(&[]);
                let loss = minibatch_loss(
                    &policy,
                    config,
                    &store,
                    batch,
                    &advantages,
                    &returns,
                    &offsets,
                    total,
                    sub_spaces,
                    (&controller_samples, c_batch, &c_adv, &c_ret),
                    state.update,
                    &mut stats,
                )?;
                let grads = loss.backward()?;
                stats.grad_norm = adam.step(&grads)?;
                if config.target_kl.is_some_and(|kl| stats.approx_kl > kl) {
                    break 'epochs;
                }
            }
        }
        state.update += 1;

        // --- metrics, checkpoint ---
        let sps = (state.frames - start_frames) as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let value_preds: Vec<f32> = (0..rows)
            .map(|r| store.values[r * 5 + 1 + store.worker[r] as usize])
            .collect();
        let mut scalars = vec![
            ("losses/policy_loss", f64::from(stats.policy_loss)),
            ("losses/value_loss", f64::from(stats.value_loss)),
            ("losses/entropy", f64::from(stats.entropy)),
            ("losses/approx_kl", f64::from(stats.approx_kl)),
            ("losses/clipfrac", f64::from(stats.clipfrac)),
            (
                "losses/explained_variance",
                f64::from(ppo::explained_variance(&value_preds, &returns)),
            ),
            ("losses/grad_norm", stats.grad_norm),
            ("charts/SPS", sps),
            ("charts/engine_restarts", state.restarts as f64),
            (
                "charts/mean_reward",
                f64::from(store.rewards.iter().sum::<f32>() / rows as f32),
            ),
        ];
        if privileged {
            scalars.push(("losses/aux_loss", f64::from(stats.aux_loss)));
        }
        if config.d2a {
            scalars.push(("losses/mask_loss", f64::from(stats.mask_loss)));
            scalars.push(("losses/projection_loss", f64::from(stats.projection_loss)));
            scalars.push(("charts/mask_mean", f64::from(stats.mask_mean)));
        }
        if config.hierarchical {
            scalars.push(("losses/controller_loss", f64::from(stats.controller_loss)));
            scalars.push((
                "charts/options_per_rollout",
                controller_samples.len() as f64,
            ));
        }
        if !recent_returns.is_empty() {
            let mean = recent_returns.iter().sum::<f32>() / recent_returns.len() as f32;
            scalars.push(("charts/episodic_return", f64::from(mean)));
            bar.set_message(format!(
                "{sps:.0} fps, return {mean:.2}, episodes {}",
                state.episodes
            ));
            recent_returns.clear();
        } else {
            bar.set_message(format!("{sps:.0} fps"));
        }
        if !recent_frags.is_empty() {
            scalars.push((
                "charts/episodic_frags",
                f64::from(recent_frags.iter().sum::<f32>() / recent_frags.len() as f32),
            ));
            recent_frags.clear();
        }
        if let Some(&factor) = config.curriculum.get(stage) {
            scalars.push(("charts/bot_skill", factor));
        }
        metrics.log(state.frames, &scalars)?;
        // Next curriculum stage: engines restart against the new bots.
        let next = curriculum_stage(stages, state.frames, config.frames);
        if next != stage && state.update < updates {
            stage = next;
            crate::announce(
                &bar,
                format!(
                    "curriculum stage {}: bot skill x{}",
                    stage + 1,
                    config.curriculum[stage]
                ),
            );
            drop(env);
            env = start_envs(stage, state.update)?;
            previous = env.extras().to_vec();
            options.iter_mut().for_each(|o| *o = None);
            episode_reward.iter_mut().for_each(|r| *r = 0.0);
        }
        if state.update % config.checkpoint_every.max(1) == 0
            || state.update == updates
            || stop.load(Ordering::SeqCst)
        {
            save_checkpoint(&policy, &adam, &checkpoint, &state_path, &state)?;
        }
    }
    save_checkpoint(&policy, &adam, &checkpoint, &state_path, &state)?;
    bar.finish_and_clear();
    let mut card = model_card(
        space,
        trained_on(config),
        config.seed,
        command,
        state.frames,
    );
    card.controller = config.hierarchical;
    card.action_masks = config.rbam;
    card.inputs.screen_source.rows = config.rows;
    card.inputs.screen_source.weapon = config.weapon;
    let model = run_dir.join("model.onnx");
    crate::onnx::write_model(&policy, &card.to_json()?, &model)?;
    // Only the curves this kind of run logs.
    let mut curves = vec!["charts/episodic_return"];
    if config.deathmatch() {
        curves.push("charts/episodic_frags");
    }
    curves.extend(["losses/value_loss", "losses/entropy"]);
    if config.d2a {
        curves.extend(["losses/mask_loss", "losses/projection_loss"]);
    }
    curves.push("charts/SPS");
    crate::metrics::plot_curves(run_dir, &run_dir.join("curves.png"), &curves)?;
    Ok(model)
}

/// The policy inputs of every env's observation: screens `[n, 3, 72, 128]` and HUDs.
fn obs_tensors(obs: &[f32], layout: ObsLayout, n: usize) -> candle_core::Result<(Tensor, Tensor)> {
    let screen = tensor(
        gather_field(obs, layout, ObsLayout::SCREEN, SCREEN_LEN, n),
        &[n, 3, 72, 128],
    )?;
    let hud = tensor(
        gather_field(obs, layout, ObsLayout::HUD, HUD_DIM, n),
        &[n, HUD_DIM],
    )?;
    Ok((screen, hud))
}

fn gather_field(obs: &[f32], layout: ObsLayout, offset: usize, width: usize, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * width);
    for i in 0..n {
        let base = i * layout.per_env() + offset;
        out.extend_from_slice(&obs[base..base + width]);
    }
    out
}

fn close_option(o: OpenOption, next_value: f32, done: bool, gamma: f32) -> ControllerSample {
    ControllerSample {
        row: o.row,
        option: o.worker.index() as u32,
        log_prob: o.log_prob,
        value: o.value,
        reward: o.reward,
        discount: gamma.powi(o.steps as i32),
        done,
        next_value,
    }
}

/// Semi-MDP GAE over one env's controller samples, in order: gamma^k per option, each
/// bootstrapped from the value where the next option began (or its cut-off state).
fn controller_advantages(samples: &[ControllerSample], lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let rewards: Vec<f32> = samples.iter().map(|s| s.reward).collect();
    let values: Vec<f32> = samples.iter().map(|s| s.value).collect();
    let next: Vec<f32> = samples.iter().map(|s| s.next_value).collect();
    let dones: Vec<bool> = samples.iter().map(|s| s.done).collect();
    let discounts: Vec<f32> = samples.iter().map(|s| s.discount).collect();
    ppo::gae(&rewards, &values, &next, &dones, &discounts, lambda)
}

#[derive(Debug, Default)]
struct UpdateStats {
    policy_loss: f32,
    value_loss: f32,
    entropy: f32,
    approx_kl: f32,
    clipfrac: f32,
    grad_norm: f64,
    aux_loss: f32,
    mask_loss: f32,
    projection_loss: f32,
    mask_mean: f32,
    controller_loss: f32,
}

type ControllerBatch<'a> = (&'a [ControllerSample], &'a [usize], &'a [f32], &'a [f32]);

#[allow(clippy::too_many_arguments)]
fn minibatch_loss(
    policy: &Policy,
    config: &TrainConfig,
    store: &Storage,
    batch: &[usize],
    advantages: &[f32],
    returns: &[f32],
    offsets: &[usize],
    total: usize,
    sub_spaces: usize,
    controller: ControllerBatch,
    update: usize,
    stats: &mut UpdateStats,
) -> Result<Tensor> {
    let b = batch.len();
    let screen = tensor(gather(&store.screen, SCREEN_LEN, batch), &[b, 3, 72, 128])?;
    let hud = tensor(gather(&store.hud, HUD_DIM, batch), &[b, HUD_DIM])?;
    let out = policy.forward(&screen, &hud)?;
    let workers: Vec<u32> = batch.iter().map(|&r| store.worker[r]).collect();
    let pick = Tensor::from_vec(
        workers
            .iter()
            .flat_map(|w| std::iter::repeat_n(*w, total))
            .collect::<Vec<u32>>(),
        (b, 1, total),
        &Device::Cpu,
    )?;
    let logits = out.action_logits.gather(&pick, 1)?.squeeze(1)?;
    let bias = tensor(gather(&store.mask_bias, total, batch), &[b, total])?;
    let joint: Vec<u32> = batch
        .iter()
        .flat_map(|&r| store.joint[r * sub_spaces..(r + 1) * sub_spaces].to_vec())
        .collect();
    let joint = Tensor::from_vec(joint, (b, sub_spaces), &Device::Cpu)?;
    let (log_prob, entropy) = ppo::factorized_log_prob(&logits, &bias, &joint, offsets, total)?;
    let old = tensor(batch.iter().map(|&r| store.log_prob[r]).collect(), &[b])?;
    let mut adv: Vec<f32> = batch.iter().map(|&r| advantages[r]).collect();
    ppo::normalize(&mut adv);
    let (pg, kl, clipfrac) =
        ppo::clipped_surrogate(&log_prob, &old, &tensor(adv, &[b])?, config.clip)?;
    let value_pick = Tensor::from_vec(
        workers.iter().map(|w| w + 1).collect::<Vec<u32>>(),
        (b, 1),
        &Device::Cpu,
    )?;
    let value = out.values.gather(&value_pick, 1)?.squeeze(1)?;
    let vl = ppo::value_loss(
        &value,
        &tensor(batch.iter().map(|&r| returns[r]).collect(), &[b])?,
    )?;
    let ent = entropy.mean_all()?;
    let mut loss = ((&pg + (&vl * config.vf_coef)?)? - (&ent * config.ent_coef)?)?;
    stats.policy_loss = pg.to_scalar()?;
    stats.value_loss = vl.to_scalar()?;
    stats.entropy = ent.to_scalar()?;
    stats.approx_kl = kl;
    stats.clipfrac = clipfrac;

    if config.privileged() {
        let w = store.aux_width;
        let targets = tensor(gather(&store.aux, w, batch), &[b, w])?;
        let aim = if policy.config().enemy_columns {
            let classes: Vec<u32> = batch
                .iter()
                .map(|&r| aim_class(&store.aux[r * w + AUX_COUNT..(r + 1) * w]))
                .collect();
            Some(Tensor::from_vec(
                classes,
                (b, 1),
                &candle_core::Device::Cpu,
            )?)
        } else {
            None
        };
        let aux = ppo::aux_loss_each(&out.aux_logits, &targets, aim.as_ref())?.mean_all()?;
        stats.aux_loss = aux.to_scalar()?;
        loss = (loss + (aux * config.aux_coef)?)?;
    }
    if config.d2a {
        // Eq 4-7 train the mask net and g; the encoder is only read here.
        let dscreen = tensor(gather(&store.dscreen, SCREEN_LEN, batch), &[b, 3, 72, 128])?;
        let target = policy.features(&dscreen)?.detach();
        let f = out.features.detach();
        let projection = ppo::projection_loss(&policy.project(&f)?, &target)?;
        stats.projection_loss = projection.to_scalar()?;
        let mut d2a = projection;
        if update >= config.projection_pretrain_updates {
            let m = policy.mask(&f)?;
            let masked = f.broadcast_mul(&m)?;
            let mask = ppo::mask_loss(
                &policy.project(&masked)?,
                &target,
                &m.squeeze(1)?,
                config.lambda_m,
            )?;
            stats.mask_loss = mask.to_scalar()?;
            stats.mask_mean = m.mean_all()?.to_scalar()?;
            d2a = (d2a + mask)?;
        }
        loss = (loss + (d2a * config.mask_coef)?)?;
    }
    let (samples, c_batch, c_adv, c_ret) = controller;
    if config.hierarchical && !c_batch.is_empty() {
        let cb = c_batch.len();
        let rows: Vec<usize> = c_batch.iter().map(|&k| samples[k].row).collect();
        let screen = tensor(gather(&store.screen, SCREEN_LEN, &rows), &[cb, 3, 72, 128])?;
        let hud = tensor(gather(&store.hud, HUD_DIM, &rows), &[cb, HUD_DIM])?;
        let out = policy.forward(&screen, &hud)?;
        let chosen = Tensor::from_vec(
            c_batch
                .iter()
                .map(|&k| samples[k].option)
                .collect::<Vec<u32>>(),
            (cb, 1),
            &Device::Cpu,
        )?;
        let no_mask = Tensor::zeros((cb, WORKER_COUNT), DType::F32, &Device::Cpu)?;
        let (lp, ent) =
            ppo::factorized_log_prob(&out.option_logits, &no_mask, &chosen, &[0], WORKER_COUNT)?;
        let old = tensor(
            c_batch.iter().map(|&k| samples[k].log_prob).collect(),
            &[cb],
        )?;
        let mut adv: Vec<f32> = c_batch.iter().map(|&k| c_adv[k]).collect();
        ppo::normalize(&mut adv);
        let (cpg, _, _) = ppo::clipped_surrogate(&lp, &old, &tensor(adv, &[cb])?, config.clip)?;
        let cv = out.values.narrow(1, 0, 1)?.squeeze(1)?;
        let cvl = ppo::value_loss(
            &cv,
            &tensor(c_batch.iter().map(|&k| c_ret[k]).collect(), &[cb])?,
        )?;
        let c_loss = ((cpg + (cvl * config.vf_coef)?)? - (ent.mean_all()? * config.ent_coef)?)?;
        stats.controller_loss = c_loss.to_scalar()?;
        loss = (loss + c_loss)?;
    }
    Ok(loss)
}

fn save_checkpoint(
    policy: &Policy,
    adam: &Adam,
    checkpoint: &Path,
    state_path: &Path,
    state: &RunState,
) -> Result<()> {
    // Each file is replaced atomically; the state goes last, so it never names an update
    // whose weights were not written.
    write_atomically(checkpoint, |tmp| Ok(policy.save(tmp)?))?;
    write_atomically(&checkpoint.with_file_name(OPTIMIZER_FILE), |tmp| {
        Ok(adam.save(tmp)?)
    })?;
    d2ah_bot::write_json(state_path, state)?;
    Ok(())
}

/// The settings of `now` that differ from the run's `saved` ones, as `name: saved -> now`.
/// The frame budget is left out: resuming with a larger `--frames` trains the run longer
/// (a curriculum's stages stretch with it).
fn resume_differences(saved: &TrainConfig, now: &TrainConfig) -> Result<Vec<String>> {
    let fields = |config: &TrainConfig| match serde_json::to_value(config) {
        Ok(serde_json::Value::Object(map)) => Ok(map),
        Ok(_) => bail!("a run's config serializes to a JSON object"),
        Err(e) => Err(e.into()),
    };
    let (saved, now) = (fields(saved)?, fields(now)?);
    Ok(saved
        .iter()
        .filter(|(name, _)| name.as_str() != "frames")
        .filter_map(|(name, before)| {
            let after = now.get(name).unwrap_or(&serde_json::Value::Null);
            (after != before).then(|| format!("{name}: {before} -> {after}"))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_may_only_change_the_frame_budget() {
        let saved: TrainConfig = serde_json::from_str(
            r#"{"hierarchical": true, "scenario": null, "maps": ["maps/train/train01.wad"],
                "bots": 7, "timelimit_minutes": 3.0, "envs": 2, "frames": 500000, "seed": 11,
                "rollout": 32, "epochs": 2, "minibatches": 2, "lr": 0.00003, "gamma": 0.99,
                "gae_lambda": 0.95, "clip": 0.2, "vf_coef": 0.5, "ent_coef": 0.003,
                "target_kl": 0.02, "max_grad_norm": 4.0, "reward_scale": 1.0,
                "checkpoint_every": 5, "d2a": true, "irs": true, "rbam": true,
                "intrinsic_coef": 0.05, "lambda_m": 0.01, "mask_coef": 0.1,
                "projection_pretrain_updates": 5, "aux_coef": 2.0, "option_max_steps": 64,
                "init_from": null, "bots_cfg": null, "curriculum": []}"#,
        )
        .unwrap();
        let longer = TrainConfig {
            frames: saved.frames * 3,
            ..saved.clone()
        };
        assert!(resume_differences(&saved, &longer).unwrap().is_empty());
        let changed = TrainConfig {
            lr: saved.lr * 2.0,
            seed: saved.seed + 1,
            ..longer
        };
        let differences = resume_differences(&saved, &changed).unwrap();
        assert_eq!(differences.len(), 2, "{differences:?}");
        assert!(differences.iter().any(|d| d.starts_with("lr: ")));
        assert!(differences.iter().any(|d| d.starts_with("seed: ")));
    }

    #[test]
    fn curriculum_stages_split_the_frames_equally() {
        assert_eq!(curriculum_stage(0, 500, 1000), 0);
        let stages: Vec<usize> = [0, 332, 334, 666, 667, 999, 1000, 5000]
            .iter()
            .map(|&f| curriculum_stage(3, f, 1000))
            .collect();
        assert_eq!(stages, [0, 0, 1, 1, 2, 2, 2, 2]);
    }
}
