//! `d2ah-train`: the D2AH-PPO trainer's command line.
#![forbid(unsafe_code)]
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use d2ah_agent::scripted::Route;
use d2ah_trainer::train::{self, TrainConfig};
use d2ah_trainer::{
    bench, demonstrator, demos, onnx, perception, policy::Policy, policy::PolicyConfig, saliency,
};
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
    /// Continue the run in --run-dir from its last checkpoint, with the same flags; a
    /// larger --frames trains it longer.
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
    /// Weight of the aux heads' loss (enemy-visible and obstacle-ahead flags, enemy columns).
    #[arg(long, default_value_t = 0.5)]
    aux_coef: f64,
    /// Longest option, in worker steps.
    #[arg(long, default_value_t = 64)]
    option_max_steps: u32,
    /// Start from these weights: a checkpoint (e.g. a controller pre-trained by `pretrain`)
    /// or an exported model (`.onnx`; its training-only projection starts fresh).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Built-in bots' definitions (a bots.cfg) instead of the engine's own.
    #[arg(long)]
    bots_cfg: Option<PathBuf>,
    /// Bot skill curriculum: comma-separated skill factors (e.g. 0.25,0.5,1), each for an
    /// equal share of the frames; the bots' aiming, perfection, reaction and isp are scaled.
    #[arg(long, value_delimiter = ',')]
    curriculum: Vec<f64>,
    /// See only the band of source rows TOP:BOTTOM (`demos --rows`), written into the
    /// exported card; an `--init-from` model must see the same band.
    #[arg(long, value_parser = screen_rows)]
    rows: Option<[u32; 2]>,
    /// The engine draws no weapon (`demos --no-weapon`), written into the exported card;
    /// an `--init-from` model must have been trained so too.
    #[arg(long)]
    no_weapon: bool,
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
        let maps = expand_maps(&self.maps)?;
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
            bots_cfg: match &self.bots_cfg {
                Some(path) => Some(
                    std::fs::canonicalize(path)
                        .with_context(|| format!("--bots-cfg {}", path.display()))?,
                ),
                None => None,
            },
            curriculum: self.curriculum.clone(),
            rows: self.rows,
            weapon: !self.no_weapon,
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

/// `WIDTHxHEIGHT`, one of the engine's screen resolutions.
fn screen_size(text: &str) -> Result<[u32; 2], String> {
    let size = text
        .split_once('x')
        .and_then(|(w, h)| Some([w.parse().ok()?, h.parse().ok()?]))
        .ok_or_else(|| format!("`{text}` is not WIDTHxHEIGHT, e.g. 320x240"))?;
    match vizdoom::ScreenResolution::from_size(size[0], size[1]) {
        Some(_) => Ok(size),
        None => Err(format!("the engine has no {text} screen resolution")),
    }
}

/// `TOP:BOTTOM`, a band of screen rows (top inclusive, bottom exclusive).
fn screen_rows(text: &str) -> Result<[u32; 2], String> {
    let rows = text
        .split_once(':')
        .and_then(|(t, b)| Some([t.parse().ok()?, b.parse().ok()?]))
        .ok_or_else(|| format!("`{text}` is not TOP:BOTTOM, e.g. 24:96"))?;
    if rows[0] < rows[1] {
        Ok(rows)
    } else {
        Err(format!("rows {text}: the top must lie above the bottom"))
    }
}

/// `WAD[:MAPNN]` arguments, each folder among them replaced by its `.wad` files (sorted).
fn expand_maps(args: &[String]) -> Result<Vec<String>> {
    let mut maps = Vec::new();
    for m in args {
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
    Ok(maps)
}

/// A flag that Ctrl-C sets: long commands finish their step, save, and exit.
fn stop_on_ctrl_c() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn scenario_is_some(scenario: &Option<String>, config: &Option<PathBuf>) -> bool {
    scenario.is_some() || config.is_some()
}

fn run_training(args: &RunArgs, hierarchical: bool) -> Result<()> {
    let config = args.config(hierarchical)?;
    let run_dir = args.run_dir(if hierarchical { "d2ah" } else { "ppo" });
    let stop = stop_on_ctrl_c()?;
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
    /// Set an exported model's play-time settings in its card: the enemy threshold (the
    /// logit above which the bot takes an enemy to be in view), the aim, when to fire, running;
    /// the network is unchanged. Writes OUT, which may be MODEL itself.
    #[command(group(clap::ArgGroup::new("setting").required(true).multiple(true)
        .args(["enemy_threshold", "fine_aim", "coarse_aim", "fire_after", "run", "walk"])))]
    Retune {
        #[arg(long)]
        model: PathBuf,
        #[arg(long, allow_hyphen_values = true)]
        enemy_threshold: Option<f32>,
        /// How the bot aims, when it fires and whether it runs with the model by default.
        #[command(flatten)]
        card_play: d2ah_bot::brain::CardPlayArgs,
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
        /// With resource columns (the optional `resource_logits` output), at "none".
        #[arg(long)]
        resource_columns: bool,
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
        /// The band of source rows, TOP:BOTTOM, the model was trained to see (the
        /// recordings' `demos --rows`): written into the card.
        #[arg(long, value_parser = screen_rows)]
        rows: Option<[u32; 2]>,
        /// The model was trained on screens without the weapon drawn (the recordings'
        /// `demos --no-weapon`): written into the card, so the bot's engine draws none.
        #[arg(long)]
        no_weapon: bool,
    },
    /// Record state-option demonstrations: the scripted demonstrator plays deathmatch and
    /// the scripted labeller tags each state with its sub-task (Eq 2's data).
    Demos {
        /// Deathmatch maps WAD[:MAPNN] (repeatable, or a folder such as maps/train).
        #[arg(long, required = true)]
        maps: Vec<String>,
        #[arg(long, default_value_t = 7)]
        bots: usize,
        /// Game minutes per episode.
        #[arg(long, default_value_t = 3.0)]
        timelimit: f64,
        #[arg(long, default_value_t = 2)]
        envs: usize,
        /// Steps (state-option pairs) to record.
        #[arg(long, default_value_t = 20_000)]
        samples: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Chance per sub-space of executing a random allowed choice instead of the
        /// demonstrator's (the recorded label stays the demonstrator's).
        #[arg(long, default_value_t = 0.1)]
        explore: f32,
        /// Output folder (demos.safetensors, demos.json).
        #[arg(long)]
        out: PathBuf,
        /// DAgger: an ONNX policy that plays (as the bot does: pixels, greedy) on
        /// --student-share of the steps; the labels stay the demonstrator's.
        #[arg(long)]
        student: Option<PathBuf>,
        /// Share of steps on which the student's choices are executed.
        #[arg(long, default_value_t = 0.5, requires = "student")]
        student_share: f32,
        /// A probe of what the student's perception costs: the demonstrator acts on the
        /// student's pixel reading of these (comma-separated) instead of its labels; with
        /// --student-share 0 the demonstrator drives, and its frags per episode are the
        /// measure.
        #[arg(long, value_delimiter = ',', requires = "student")]
        student_perception: Vec<demos::Percept>,
        /// A probe of what better eyes are worth to the student's policy: the driving
        /// student (--student-share 1) sees enemies with the labels' help, its rules and
        /// choices its own; its frags per episode are the measure.
        #[arg(long, value_enum, requires = "student")]
        student_eyes: Option<demos::StudentEyes>,
        /// The demonstrator's Navigator roams along the way the depth buffer shows open
        /// farthest, and walls are turned off toward the open side (without: it wanders,
        /// and a coin picks the side, as in the shipped models' recordings).
        #[arg(long)]
        roam: bool,
        /// The student aims between its enemy columns (`play --fine-aim`), whatever its card
        /// says.
        #[arg(long, requires = "student")]
        student_fine_aim: bool,
        /// The student fires only at an enemy seen on this many decisions in a row (`play
        /// --fire-after`; its card's by default).
        #[arg(long, requires = "student", value_parser = clap::value_parser!(u32).range(1..))]
        student_fire_after: Option<u32>,
        /// The student hands the play to its Attacker whenever it sees an enemy (`play
        /// --attack-on-sight`), as the demonstrator's labeller does.
        #[arg(long, requires = "student")]
        student_attack_on_sight: bool,
        /// The engine's screen, WIDTHxHEIGHT, that recorded screens are resized from (a
        /// resolution the engine has; the model card's 160x120 by default).
        #[arg(long, default_value = "160x120", value_parser = screen_size)]
        screen: [u32; 2],
        /// Show only the band of source rows TOP:BOTTOM, resized to the input (24:96 of
        /// 120: the 72 rows about the horizon, each enemy 5/3 as tall as in the whole
        /// screen); the whole screen by default. Labels and D(s) see the same band.
        #[arg(long, value_parser = screen_rows)]
        rows: Option<[u32; 2]>,
        /// Record a fine screen beside the screen: the source rows TOP:BOTTOM at
        /// --fine-scale times the resolution (38:82: the rows about the horizon where far
        /// enemies stand). The engine then renders that much finer, and the screens,
        /// labels and D(s) are of every --fine-scale-th pixel of it.
        #[arg(long, value_parser = screen_rows)]
        fine: Option<[u32; 2]>,
        /// How much finer the fine screen is than the source (2: 320x240 for 160x120).
        #[arg(long, default_value_t = 2, requires = "fine")]
        fine_scale: u32,
        /// A probe of what a head of N columns costs the aim: the demonstrator sees each
        /// enemy at the centre of the column of N its bearing falls in (the recorded
        /// targets stay the labels'; the enemy columns are 12).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        bearing_columns: Option<u32>,
        /// Write only demos.json, no tensors: for probes that are measured by their frags
        /// (a 40,000-step recording with a fine screen holds 4.5 GB).
        #[arg(long)]
        summary_only: bool,
        /// The engine draws no weapon (nor its muzzle flash) on the recorded screens.
        #[arg(long)]
        no_weapon: bool,
    },
    /// Play the scripted demonstrator in a match, joined to a host (`d2ah-bot match
    /// --agent` fields it), to the match's end: what the imitation rounds' teacher scores
    /// under the match's own conditions. It sees through the depth and labels buffers,
    /// which the bot never turns on.
    Demonstrator {
        /// The host, HOST[:PORT] (port 5029 by default).
        #[arg(long)]
        join: String,
        /// The host's WAD[:MAPNN], which every player must load.
        #[arg(long)]
        map: String,
        /// Player name shown to the others.
        #[arg(long, default_value = "Demonstrator")]
        name: String,
        /// Player colour, 0-7.
        #[arg(long, default_value_t = 0)]
        colorset: u32,
        #[command(flatten)]
        timing: d2ah_bot::setup::TimingArgs,
        /// The Navigator roams along the open way (`demos --roam`).
        #[arg(long)]
        roam: bool,
        /// Play with the engine's always-run (`cl_run`), as the built-in bots move (every
        /// recording walked).
        #[arg(long)]
        run: bool,
        /// Chance per sub-space of a random allowed choice (`demos --explore`).
        #[arg(long, default_value_t = 0.0)]
        explore: f32,
        /// Seeds the Navigator's random turns and the exploration.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Seconds to wait for the host.
        #[arg(long, default_value_t = 30)]
        join_timeout: u64,
        /// Seconds a step may stall before the game is given up (longer than a `match`
        /// host waits on a stalled peer, so that the host calls a broken match off first).
        #[arg(long, default_value_t = 30)]
        step_timeout: u64,
        /// Also write the score as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// An exported policy whose pixel reading the demonstrator acts on, for the
        /// percepts of --student-perception (the student never drives).
        #[arg(long, requires = "student_perception")]
        student: Option<PathBuf>,
        /// What the demonstrator sees through the student's heads instead of its labels
        /// (comma-separated): what that perception costs in a match.
        #[arg(long, value_delimiter = ',', requires = "student")]
        student_perception: Vec<demos::Percept>,
        /// Leave unseen the enemies covering fewer pixels of the 160x120 source than this
        /// (the labels count from 20): what the small, far enemies are worth in a match.
        #[arg(long, default_value_t = 0)]
        min_enemy_pixels: usize,
    },
    /// Pre-train the controller on demonstrations by negative log-likelihood (Eq 2),
    /// reporting held-out accuracy; the result is a checkpoint for `d2ah --init-from`.
    Pretrain {
        /// A demos folder (or its demos.safetensors); repeat to pool several (DAgger rounds).
        #[arg(long, required = true)]
        demos: Vec<PathBuf>,
        /// Checkpoint to write (.safetensors; the report goes beside it as .json).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        config: demos::PretrainConfig,
    },
    /// How well an exported model's pixel heads see enemies, their columns and walls on a
    /// recording (`demos`), against its privileged labels; record one on the held-out maps
    /// to measure what the bot will see there.
    Perception {
        /// The exported policy (.onnx).
        #[arg(long)]
        model: PathBuf,
        /// A `demos` recording (its folder or its .safetensors file).
        #[arg(long)]
        demos: PathBuf,
        /// The logit above which an enemy column counts as an enemy (the model card's by
        /// default), as the bot's `play --enemy-threshold`.
        #[arg(long, allow_hyphen_values = true)]
        enemy_threshold: Option<f32>,
        /// Also write the counts as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also write pictures of what the heads made of the enemies to this folder:
        /// `missed.png`, `seen.png`, `false_alarms.png`, each a grid of screens with the
        /// labelled enemy columns in red above and the columns the heads lit in green.
        #[arg(long)]
        pictures: Option<PathBuf>,
        /// Screens per picture, spread evenly over the steps of its kind.
        #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u64).range(1..))]
        pictures_per_kind: u64,
        /// Also draw the enemy recall by enemy size as a PNG here (recordings since session
        /// 26 keep the sizes).
        #[arg(long)]
        size_chart: Option<PathBuf>,
    },
    /// Fig. 4: screen | depth | m(s) | |grad_s m(s)| as PNGs, from a trainer checkpoint or
    /// an exported model.
    Saliency {
        /// A trainer checkpoint (.safetensors) or an exported model (.onnx).
        #[arg(long)]
        model: PathBuf,
        #[arg(long, default_value_t = 8)]
        frames: usize,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "maps/test/test01.wad")]
        map: String,
        #[arg(long, default_value_t = 7)]
        bots: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Steps between pictured frames.
        #[arg(long, default_value_t = 10)]
        every: usize,
        /// Picture only frames with an enemy in view (as the paper's Fig. 4).
        #[arg(long)]
        enemies_only: bool,
    },
    /// Fig. 3: mean and spread over seeds of runs grouped by variant, as a PNG and a JSON
    /// summary (`make ablation` calls it on runs/ablation).
    AblationReport {
        /// Folder whose sub-folders are runs named `<variant>__seed<N>`.
        #[arg(long)]
        runs: PathBuf,
        /// The metric drawn and summarised.
        #[arg(long, default_value = "charts/episodic_return")]
        metric: String,
        #[arg(long)]
        png: PathBuf,
        #[arg(long)]
        json: PathBuf,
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
    // The kernels' large per-step buffers would otherwise come from fresh mmaps each step.
    vizdoom::keep_freed_memory();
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
                enemy_threshold: None,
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
                style: d2ah_bot::brain::StyleChoice::default(),
                trace: None,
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
        Command::Retune {
            model,
            enemy_threshold,
            card_play,
            out,
        } => {
            let retune = onnx::Retune {
                enemy_threshold,
                fine_aim: card_play.aim().map(|aim| aim == d2ah_bot::brain::Aim::Fine),
                fire_after: card_play.fire_after,
                run: card_play.run(),
            };
            let bytes = onnx::retuned_bytes(&model, retune)?;
            d2ah_trainer::write_atomically(&out, |tmp| {
                std::fs::write(tmp, &bytes).with_context(|| format!("writing {}", tmp.display()))
            })?;
            println!(
                "{}: {retune:?} in the card of {}",
                out.display(),
                model.display()
            );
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
            resource_columns,
        } => {
            let policy = Policy::new(PolicyConfig {
                resource_columns,
                ..PolicyConfig::new(action_total, seed)
            })?;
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
            rows,
            no_weapon,
        } => {
            let policy = Policy::load(&checkpoint)?;
            let mut card = card_json(card.as_deref(), policy.config().seed)?;
            if rows.is_some() || no_weapon {
                let mut parsed = d2ah_agent::contract::ModelCard::from_json(&card)
                    .context("reading the card")?;
                if let Some(rows) = rows {
                    parsed.inputs.screen_source.rows = Some(rows);
                }
                if no_weapon {
                    parsed.inputs.screen_source.weapon = false;
                }
                parsed
                    .validate()
                    .context("the card with --rows and --no-weapon")?;
                card = parsed.to_json()?;
            }
            onnx::write_model(&policy, &card, &out)?;
            println!("wrote {} from {}", out.display(), checkpoint.display());
        }
        Command::Demonstrator {
            join,
            map,
            name,
            colorset,
            timing,
            roam,
            run,
            explore,
            seed,
            join_timeout,
            step_timeout,
            json,
            student,
            student_perception,
            min_enemy_pixels,
        } => {
            let (host, port) = vizdoom::multiplayer::JoinSettings::parse_address(&join)?;
            let runtime = vizdoom::Runtime::locate()?;
            let config = demonstrator::DemonstratorConfig {
                join: vizdoom::multiplayer::JoinSettings {
                    host,
                    port,
                    name,
                    colorset,
                },
                map: d2ah_bot::setup::MapRef::parse(&map, &runtime)?,
                timing: timing.timing(),
                run,
                route: if roam { Route::Roam } else { Route::Wander },
                explore,
                seed,
                join_timeout_s: join_timeout,
                step_timeout_s: step_timeout,
                student,
                percepts: student_perception,
                min_enemy_pixels,
            };
            let score = demonstrator::play(&config)?;
            println!("{}", score.tally());
            if let Some(path) = json {
                d2ah_bot::write_json(&path, &score)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Command::Demos {
            maps,
            bots,
            timelimit,
            envs,
            samples,
            seed,
            explore,
            out,
            student,
            student_share,
            student_perception,
            student_eyes,
            roam,
            student_fine_aim,
            student_fire_after,
            student_attack_on_sight,
            screen,
            rows,
            fine,
            fine_scale,
            bearing_columns,
            summary_only,
            no_weapon,
        } => {
            let config = demos::DemoConfig {
                maps: expand_maps(&maps)?,
                bots,
                timelimit_minutes: timelimit,
                envs,
                samples,
                seed,
                explore,
                bots_cfg: None,
                student,
                student_share,
                student_perception,
                student_eyes,
                roam,
                student_fine_aim,
                student_fire_after,
                student_attack_on_sight,
                screen,
                rows,
                fine: fine.map(|rows| d2ah_agent::contract::FineScreen {
                    scale: fine_scale,
                    rows,
                }),
                bearing_columns,
                summary_only,
                weapon: !no_weapon,
            };
            let summary = demos::record(&config, &out, stop_on_ctrl_c()?)?;
            let counts: Vec<String> = summary
                .option_counts
                .iter()
                .enumerate()
                .map(|(w, c)| format!("{} {c}", demos::option_name(w)))
                .collect();
            let student = if summary.config.student.is_some() {
                format!(
                    ", {} driven by the student; its aim {:.2} degrees off at the median, {:.0}% within 2, over {} steps; it fired on {} steps, {} with no enemy in view",
                    summary.student_steps,
                    summary.student_aim.median_degrees,
                    100.0 * summary.student_aim.within_2_degrees,
                    summary.student_aim.steps,
                    summary.student_fire.steps,
                    summary.student_fire.at_no_enemy,
                )
            } else {
                String::new()
            };
            println!(
                "recorded {} steps ({} frames{student}) in {}: {}; frags per episode {:?}",
                summary.samples,
                summary.frames,
                out.display(),
                counts.join(", "),
                summary.episode_frags
            );
        }
        Command::Pretrain {
            demos: paths,
            out,
            config,
        } => {
            let mut data = demos::Demos::load(&paths[0])?;
            for path in &paths[1..] {
                data.extend(demos::Demos::load(path)?)?;
            }
            let report = demos::pretrain(&data, &config, &out, stop_on_ctrl_c()?)?;
            if let Some(last) = report.epochs.last() {
                println!(
                    "controller held-out accuracy {:.3} over {} samples (majority baseline {:.3}); wrote {} and {}",
                    last.heldout_accuracy,
                    report.heldout_samples,
                    report.majority_baseline_accuracy,
                    out.display(),
                    out.with_extension("json").display()
                );
            }
        }
        Command::Perception {
            model,
            demos,
            enemy_threshold,
            json,
            pictures,
            pictures_per_kind,
            size_chart,
        } => {
            let pictures = pictures.as_deref().map(|dir| perception::Pictures {
                dir,
                per_kind: pictures_per_kind as usize,
            });
            let (report, written) = perception::measure(&model, &demos, enemy_threshold, pictures)?;
            println!("{}", report.summary());
            for path in written {
                println!("wrote {}", path.display());
            }
            if let Some(path) = json {
                d2ah_bot::write_json(&path, &report)?;
            }
            if let Some(path) = size_chart {
                perception::size_chart(&report, &path)?;
                println!("wrote {}", path.display());
            }
        }
        Command::Saliency {
            model,
            frames,
            out,
            map,
            bots,
            seed,
            every,
            enemies_only,
        } => {
            let written = saliency::write_saliency(&saliency::SaliencyConfig {
                checkpoint: model,
                frames,
                out: out.clone(),
                map,
                bots,
                seed,
                every,
                enemies_only,
            })?;
            println!(
                "wrote {} pictures (screen | depth | m(s) | |grad m|) to {}",
                written.len(),
                out.display()
            );
        }
        Command::AblationReport {
            runs,
            metric,
            png,
            json,
        } => {
            let groups = ablation_groups(&runs)?;
            d2ah_trainer::metrics::plot_runs(&groups, &metric, &png)?;
            let summary = d2ah_trainer::metrics::summarize_runs(&groups, &metric)?;
            std::fs::write(&json, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing {}", json.display()))?;
            for g in summary["groups"].as_array().into_iter().flatten() {
                println!(
                    "{:<10} seeds {}  final {:.3} ± {:.3}",
                    g["group"].as_str().unwrap_or("?"),
                    g["seeds"],
                    g["final_mean"].as_f64().unwrap_or(f64::NAN),
                    g["final_std"].as_f64().unwrap_or(f64::NAN)
                );
            }
            println!("wrote {} and {}", png.display(), json.display());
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

/// Run folders `<variant>__seed<N>` under `dir`, grouped by variant in the paper's order
/// (full, w/o D2A, w/o IRS, w/o RBAM), then any others by name.
fn ablation_groups(dir: &Path) -> Result<Vec<(String, Vec<PathBuf>)>> {
    let mut groups: Vec<(String, Vec<PathBuf>)> = Vec::new();
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("reading runs in {}", dir.display()))?;
    let mut runs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    runs.sort();
    for run in runs {
        let name = run
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let Some((variant, _)) = name.split_once("__seed") else {
            continue;
        };
        match groups.iter_mut().find(|(g, _)| g == variant) {
            Some((_, dirs)) => dirs.push(run),
            None => groups.push((variant.to_string(), vec![run])),
        }
    }
    anyhow::ensure!(
        !groups.is_empty(),
        "no runs named <variant>__seed<N> in {}",
        dir.display()
    );
    const ORDER: [&str; 4] = ["full", "no-d2a", "no-irs", "no-rbam"];
    groups.sort_by_key(|(g, _)| {
        (
            ORDER.iter().position(|o| o == g).unwrap_or(ORDER.len()),
            g.clone(),
        )
    });
    Ok(groups)
}

fn median(xs: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = xs.collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}
