//! `d2ah-train`: the D2AH-PPO trainer's command line.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use d2ah_trainer::train::{self, TrainConfig};
use d2ah_trainer::{bench, onnx, policy::Policy, policy::PolicyConfig};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "d2ah-train",
    version,
    about = "D2AH-PPO trainer: policy init, ONNX export, benchmarks"
)]
struct Cli {
    /// Threads for the kernels and candle's own ops (default: RAYON_NUM_THREADS, else
    /// every core).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

/// Flags shared by `ppo` and `d2ah`; every one is a field of the run's `config.json`.
#[derive(clap::Args, Clone)]
struct RunArgs {
    /// A standard scenario by name (basic, defend_the_center, health_gathering...).
    #[arg(long, conflicts_with = "config")]
    scenario: Option<String>,
    /// A scenario .cfg file.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Deathmatch maps WAD[:MAPNN] (repeatable, or a folder of WADs such as maps/train).
    #[arg(long)]
    maps: Vec<String>,
    /// Built-in bots per deathmatch env.
    #[arg(long, default_value_t = 7)]
    bots: usize,
    /// Game minutes per deathmatch episode.
    #[arg(long, default_value_t = 3.0)]
    timelimit: f64,
    /// Engines stepped in parallel.
    #[arg(long, default_value_t = 4)]
    envs: usize,
    /// Frames (game tics) to train for.
    #[arg(long, default_value_t = 1_000_000)]
    frames: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run directory: config, checkpoints, metrics, curves, model.onnx.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Steps per env per rollout.
    #[arg(long, default_value_t = 64)]
    rollout: usize,
    /// Passes over each rollout.
    #[arg(long, default_value_t = 2)]
    epochs: usize,
    /// Minibatches per pass.
    #[arg(long, default_value_t = 2)]
    minibatches: usize,
    /// Adam learning rate (the paper's 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Discount (the paper's 0.99).
    #[arg(long, default_value_t = 0.99)]
    gamma: f32,
    /// GAE lambda (the paper's 0.95).
    #[arg(long, default_value_t = 0.95)]
    gae_lambda: f32,
    /// PPO ratio clip.
    #[arg(long, default_value_t = 0.2)]
    clip: f64,
    #[arg(long, default_value_t = 0.5)]
    vf_coef: f64,
    #[arg(long, default_value_t = 0.01)]
    ent_coef: f64,
    /// Stop an update early when approx_kl passes this.
    #[arg(long)]
    target_kl: Option<f32>,
    #[arg(long, default_value_t = 4.0)]
    max_grad_norm: f64,
    /// Scale of the scenario's own reward.
    #[arg(long, default_value_t = 0.01)]
    reward_scale: f32,
    /// Checkpoint every N updates.
    #[arg(long, default_value_t = 10)]
    checkpoint_every: usize,
    /// Weight of intrinsic rewards next to extrinsic ones.
    #[arg(long, default_value_t = 0.05)]
    intrinsic_coef: f32,
    /// lambda_m: weight of the mask's L1 term (Eq 6).
    #[arg(long, default_value_t = 0.01)]
    lambda_m: f64,
    /// Weight of the mask and projection losses.
    #[arg(long, default_value_t = 0.1)]
    mask_coef: f64,
    /// Updates that train only the projection g (Eq 7) before the mask objective.
    #[arg(long, default_value_t = 5)]
    projection_pretrain_updates: usize,
    /// Weight of the enemy-visible / obstacle-ahead heads' loss.
    #[arg(long, default_value_t = 0.5)]
    aux_coef: f64,
    /// Longest option, in worker steps.
    #[arg(long, default_value_t = 64)]
    option_max_steps: u32,
    /// Start from these weights (e.g. a controller pre-trained by `pretrain`).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Rule-based action masks in a flat `ppo` run.
    #[arg(long)]
    masks: bool,
    /// w/o D2A: no depth-detection augmentation.
    #[arg(long)]
    no_d2a: bool,
    /// w/o IRS: no intrinsic rewards.
    #[arg(long)]
    no_irs: bool,
    /// w/o RBAM: no rule-based action masks.
    #[arg(long)]
    no_rbam: bool,
}

impl RunArgs {
    fn config(&self, hierarchical: bool) -> Result<TrainConfig> {
        let runtime = vizdoom::Runtime::locate()?;
        let scenario = match (&self.scenario, &self.config) {
            (Some(name), _) => Some(runtime.scenario(name)?),
            (None, Some(path)) => {
                anyhow::ensure!(path.exists(), "config {} not found", path.display());
                Some(path.clone())
            }
            (None, None) => None,
        };
        let mut maps = Vec::new();
        for m in &self.maps {
            let path = Path::new(m);
            if path.is_dir() {
                let mut wads: Vec<String> = std::fs::read_dir(path)?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "wad"))
                    .map(|p| p.display().to_string())
                    .collect();
                wads.sort();
                anyhow::ensure!(!wads.is_empty(), "no .wad files in {}", path.display());
                maps.extend(wads);
            } else {
                maps.push(m.clone());
            }
        }
        anyhow::ensure!(
            scenario.is_some() || !maps.is_empty(),
            "give --scenario, --config or --maps"
        );
        anyhow::ensure!(
            self.envs > 0 && self.rollout > 0 && self.epochs > 0 && self.minibatches > 0,
            "--envs, --rollout, --epochs and --minibatches must be at least 1"
        );
        Ok(TrainConfig {
            hierarchical,
            scenario,
            maps,
            bots: self.bots,
            timelimit_minutes: self.timelimit,
            envs: self.envs,
            frames: self.frames,
            seed: self.seed,
            rollout: self.rollout,
            epochs: self.epochs,
            minibatches: self.minibatches,
            lr: self.lr,
            gamma: self.gamma,
            gae_lambda: self.gae_lambda,
            clip: self.clip,
            vf_coef: self.vf_coef,
            ent_coef: self.ent_coef,
            target_kl: self.target_kl,
            max_grad_norm: self.max_grad_norm,
            reward_scale: if scenario_is_some(&self.scenario, &self.config) {
                self.reward_scale
            } else {
                1.0
            },
            checkpoint_every: self.checkpoint_every,
            d2a: hierarchical && !self.no_d2a,
            irs: hierarchical && !self.no_irs,
            rbam: (hierarchical && !self.no_rbam) || (!hierarchical && self.masks),
            intrinsic_coef: self.intrinsic_coef,
            lambda_m: self.lambda_m,
            mask_coef: self.mask_coef,
            projection_pretrain_updates: self.projection_pretrain_updates,
            aux_coef: self.aux_coef,
            option_max_steps: self.option_max_steps,
            init_from: self.init_from.clone(),
            bots_cfg: None,
        })
    }

    fn run_dir(&self, kind: &str) -> PathBuf {
        self.run_dir.clone().unwrap_or_else(|| {
            let what = self.scenario.clone().unwrap_or_else(|| "deathmatch".into());
            let time = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            PathBuf::from("runs").join(format!("{what}__{kind}__{}__{time}", self.seed))
        })
    }
}

fn scenario_is_some(scenario: &Option<String>, config: &Option<PathBuf>) -> bool {
    scenario.is_some() || config.is_some()
}

fn run_training(args: &RunArgs, hierarchical: bool) -> Result<()> {
    let config = args.config(hierarchical)?;
    let run_dir = args.run_dir(if hierarchical { "d2ah" } else { "ppo" });
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    // Ctrl-C: finish the step, checkpoint and exit.
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let model = train::train(&config, &run_dir, args.resume, &command, Arc::clone(&stop))?;
    if stop.load(Ordering::SeqCst) {
        println!(
            "interrupted: checkpoint in {}; continue with --resume --run-dir {}",
            run_dir.display(),
            run_dir.display()
        );
    }
    println!("wrote {}", model.display());
    Ok(())
}

#[derive(Subcommand)]
enum Command {
    /// Flat PPO on a standard scenario or deathmatch (one worker, factorized actions).
    Ppo(RunArgs),
    /// D2AH-PPO: controller over four workers, D2A, intrinsic rewards, action masks.
    D2ah(RunArgs),
    /// Mean and spread of a model's return on a scenario, through the bot's inference path.
    Eval {
        #[arg(long)]
        model: PathBuf,
        /// Standard scenario name or .cfg path.
        #[arg(long)]
        scenario: String,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        #[arg(long)]
        seed: Option<u32>,
        /// Sample actions instead of taking the most likely ones.
        #[arg(long)]
        sample: bool,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Write the default deathmatch model card (JSON).
    Card {
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a seeded random policy as an ONNX model.
    Init {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sum of the action sub-space sizes (24 for the deathmatch space).
        #[arg(long, default_value_t = 24)]
        action_total: usize,
        /// Model card JSON to embed (default: a minimal card).
        #[arg(long)]
        card: Option<PathBuf>,
    },
    /// Export a safetensors checkpoint as an ONNX model.
    Export {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Model card JSON to embed (default: a minimal card).
        #[arg(long)]
        card: Option<PathBuf>,
    },
    /// Time training steps of our kernels against candle's stock ops.
    BenchStep {
        #[arg(long, default_value_t = 256)]
        batch: usize,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        #[arg(long, default_value_t = 24)]
        action_total: usize,
        #[arg(long, default_value = "target/bench/trainer-step.json")]
        out: PathBuf,
        /// Time only our kernels (the stock baseline takes about 10x longer).
        #[arg(long)]
        no_stock: bool,
    },
}

/// Sizes rayon's global pool and tells candle (which reads RAYON_NUM_THREADS) the same.
fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        anyhow::ensure!(n > 0, "--threads must be at least 1");
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("sizing the thread pool")?;
    }
    Ok(())
}

/// Keeps freed memory in the heap: the kernels' large per-step buffers otherwise come from
/// fresh mmaps every step, and their page faults (and TLB shootdowns on unmap) cost a
/// tenth or more of a training step.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn tune_allocator() {
    // SAFETY: mallopt only changes glibc's allocation thresholds; no allocation is live
    // across the call in a way these settings could invalidate.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn tune_allocator() {}

/// The card to embed: a given file, or the deathmatch card (whatever the policy's own
/// action total: a mismatch is how tests make a model the bot must refuse).
fn card_json(card: Option<&Path>, seed: u64) -> Result<String> {
    match card {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("reading card {}", path.display())),
        None => {
            let command = std::env::args().collect::<Vec<_>>().join(" ");
            let card = train::model_card(
                d2ah_agent::actions::ActionSpace::deathmatch(),
                Vec::new(),
                seed,
                &command,
                0,
            );
            Ok(card.to_json()?)
        }
    }
}

fn main() -> Result<()> {
    tune_allocator();
    let cli = Cli::parse();
    set_threads(cli.threads)?;
    match cli.command {
        Command::Ppo(args) => run_training(&args, false)?,
        Command::D2ah(args) => run_training(&args, true)?,
        Command::Eval {
            model,
            scenario,
            episodes,
            seed,
            sample,
            json,
        } => {
            let runtime = vizdoom::Runtime::locate()?;
            let config = if Path::new(&scenario).exists() {
                PathBuf::from(&scenario)
            } else {
                runtime.scenario(&scenario)?
            };
            let play = d2ah_bot::player::PlayConfig {
                model,
                arena: d2ah_bot::player::Arena::Scenario { config, episodes },
                name: "D2AH".into(),
                colorset: 0,
                timing: d2ah_bot::setup::Timing::Sync,
                frame_skip: None,
                sampling: if sample {
                    d2ah_bot::brain::Sampling::Stochastic {
                        seed: u64::from(seed.unwrap_or(0)),
                    }
                } else {
                    d2ah_bot::brain::Sampling::Greedy
                },
                seed,
                join_timeout_s: 30,
                step_timeout_s: 10,
                masks: true,
            };
            let score = d2ah_bot::player::play(&play)?;
            let (mean, std) = (
                score.mean_return().unwrap_or(f64::NAN),
                score.std_return().unwrap_or(f64::NAN),
            );
            println!("{scenario}: {episodes} episodes, mean return {mean:.2}, std {std:.2}");
            if let Some(path) = json {
                let value = serde_json::json!({
                    "scenario": scenario,
                    "mean_return": mean,
                    "std_return": std,
                    "episodes": score.episode_returns.len(),
                    "returns": score.episode_returns,
                });
                std::fs::write(&path, serde_json::to_string_pretty(&value)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Command::Card { out } => {
            let card = train::model_card(
                d2ah_agent::actions::ActionSpace::deathmatch(),
                Vec::new(),
                0,
                "d2ah-train card",
                0,
            );
            std::fs::write(&out, card.to_json()?)
                .with_context(|| format!("writing {}", out.display()))?;
        }
        Command::Init {
            out,
            seed,
            action_total,
            card,
        } => {
            let policy = Policy::new(PolicyConfig::new(action_total, seed))?;
            let card = card_json(card.as_deref(), seed)?;
            onnx::write_model(&policy, &card, &out)?;
            println!(
                "wrote {} (seed {seed}, action total {action_total})",
                out.display()
            );
        }
        Command::Export {
            checkpoint,
            out,
            card,
        } => {
            let policy = Policy::load(&checkpoint)?;
            let card = card_json(card.as_deref(), policy.config().seed)?;
            onnx::write_model(&policy, &card, &out)?;
            println!("wrote {} from {}", out.display(), checkpoint.display());
        }
        Command::BenchStep {
            batch,
            iters,
            warmup,
            action_total,
            out,
            no_stock,
        } => {
            anyhow::ensure!(
                batch > 0 && iters > 0,
                "--batch and --iters must be at least 1"
            );
            let threads = rayon::current_num_threads();
            let report = bench::run(batch, iters, warmup, action_total, threads, !no_stock)?;
            let ours = &report.ours;
            println!(
                "training step, batch {batch}, {threads} threads, median of {iters}: ours {:.1} ms \
                 (forward {:.1}, backward {:.1}, adam {:.1})",
                ours.median_ms,
                median(ours.steps.iter().map(|s| s.forward_ms)),
                median(ours.steps.iter().map(|s| s.backward_ms)),
                median(ours.steps.iter().map(|s| s.optimizer_ms)),
            );
            if let (Some(stock), Some(speedup)) = (&report.stock, report.speedup) {
                println!(
                    "stock candle {:.1} ms: ours is {speedup:.2}x faster",
                    stock.median_ms
                );
            }
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            std::fs::write(&out, serde_json::to_string_pretty(&report)?)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

fn median(xs: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = xs.collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}
