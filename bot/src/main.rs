//! `d2ah-bot`: play, host, match and replay from the command line.
#![forbid(unsafe_code)]
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use d2ah_bot::brain::{CardPlayArgs, Sampling, StyleChoice};
use d2ah_bot::compare::compare;
use d2ah_bot::harness::{self, Entrant, MatchPlan};
use d2ah_bot::host::{host, HostConfig};
use d2ah_bot::player::{play, Arena, PlayConfig};
use d2ah_bot::replay::{replay, target as replay_target, ReplayConfig};
use d2ah_bot::report::{MatchReport, Report};
use d2ah_bot::setup::{MapRef, TimingArgs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vizdoom::multiplayer::HostSettings;
use vizdoom::multiplayer::JoinSettings;
use vizdoom::Runtime;

/// The D2AH deathmatch bot: plays ViZDoom from pixels with an exported ONNX policy.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Play one game: join a host, or a local deathmatch against built-in bots, or episodes
    /// of a single-player scenario.
    Play(PlayArgs),
    /// Host a competition-style deathmatch (spectator host) and report every player.
    Host(HostArgs),
    /// Run matches: a host, our bots and outside bots as separate processes; prints Table I.
    Match(MatchArgs),
    /// Watch a recorded demo, or turn it into a GIF.
    Replay(ReplayArgs),
    /// Compare two sets of `match --json` reports pair by pair (same map and seed): what a
    /// change of model or play did to one player's frags.
    Compare(CompareArgs),
}

#[derive(Args)]
struct PlayArgs {
    /// The exported policy (.onnx).
    #[arg(long)]
    model: PathBuf,
    /// Join the host at HOST[:PORT] (port 5029 by default).
    #[arg(long)]
    join: Option<String>,
    /// Player name shown to the others.
    #[arg(long, default_value = "D2AH")]
    name: String,
    /// Player colour, 0-7.
    #[arg(long, default_value_t = 0)]
    colorset: u32,
    /// A single-player scenario .cfg (or a standard scenario name such as `basic`) to play
    /// instead of a deathmatch.
    #[arg(long, conflicts_with = "join")]
    config: Option<String>,
    /// Episodes of the scenario to play.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Local deathmatch map, WAD[:MAPNN]; with --join, the WAD the host plays (every
    /// player must load it: the engine sends no maps, and the host picks the level).
    #[arg(long, default_value = "cig.wad:map01")]
    map: String,
    /// Built-in bots in a local deathmatch.
    #[arg(long, default_value_t = 7)]
    bots: usize,
    /// Local deathmatch length in game minutes.
    #[arg(long, default_value_t = 2.0)]
    timelimit: f64,
    /// Seconds a dead player waits before the forced respawn in a local deathmatch (the
    /// competition's 10 by default; the trainer's games use 0).
    #[arg(long, default_value_t = HostSettings::default().respawn_delay_s)]
    respawn_delay: u32,
    #[command(flatten)]
    timing: TimingArgs,
    /// Tics per decision (the model card's by default).
    #[arg(long)]
    frame_skip: Option<u32>,
    /// Engine seed; also seeds sampling with --sample.
    #[arg(long)]
    seed: Option<u32>,
    /// Sample actions from the policy instead of taking the most likely ones.
    #[arg(long)]
    sample: bool,
    /// Play without the rule-based action masks.
    #[arg(long)]
    no_masks: bool,
    /// The logit above which an enemy column counts as an enemy in view (the model
    /// card's by default); lower sees more enemies and more phantoms.
    #[arg(long, allow_hyphen_values = true)]
    enemy_threshold: Option<f32>,
    #[command(flatten)]
    style: StyleArgs,
    /// Seconds to wait for the host.
    #[arg(long, default_value_t = 30)]
    join_timeout: u64,
    /// Seconds a step may stall before the game is given up.
    #[arg(long, default_value_t = 10)]
    step_timeout: u64,
    /// Also write the score as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write one CSV row per decision here: tic, health, the weapon slot in hand and its
    /// ammo, the worker, the aux heads' probabilities, the choice taken in each sub-space,
    /// the stall watch's view change and whether the heads saw an enemy on that decision;
    /// then, for a model with resource columns, where they see a pickup.
    #[arg(long)]
    trace: Option<PathBuf>,
}

/// The play-time options ([`StyleChoice`]): the aim, fire and run settings are the model
/// card's unless given, the handovers off unless asked for.
#[derive(Args)]
struct StyleArgs {
    /// The aim, when to fire, running or walking (the model card's by default).
    #[command(flatten)]
    card_play: CardPlayArgs,
    /// Hand the play to the Attacker whenever the heads see an enemy, cutting short any
    /// other worker's option, as the demonstrator's labeller does.
    #[arg(long)]
    attack_on_sight: bool,
    /// Hand the play to the Resources Collector whenever the heads see a pickup and no
    /// enemy, cutting short a Navigator's option (a model with resource columns).
    #[arg(long)]
    collect_on_sight: bool,
}

impl StyleArgs {
    fn style(&self) -> StyleChoice {
        StyleChoice {
            aim: self.card_play.aim(),
            fire_after: self.card_play.fire_after,
            run: self.card_play.run(),
            attack_on_sight: self.attack_on_sight,
            collect_on_sight: self.collect_on_sight,
        }
    }
}

#[derive(Args)]
struct HostArgs {
    /// WAD[:MAPNN]: a file or a standard scenario WAD such as cig.wad.
    #[arg(long)]
    map: String,
    /// Players that will join.
    #[arg(long)]
    players: u32,
    /// Built-in bots to add.
    #[arg(long, default_value_t = 0)]
    bots: usize,
    /// Match length in game minutes.
    #[arg(long, default_value_t = 10.0)]
    timelimit: f64,
    #[arg(long, default_value_t = vizdoom::multiplayer::DEFAULT_PORT)]
    port: u16,
    #[command(flatten)]
    timing: TimingArgs,
    /// Seconds to wait for all players.
    #[arg(long, default_value_t = 60)]
    join_timeout: u32,
    /// Seconds a step may stall (a dead peer) before the match is called off.
    #[arg(long, default_value_t = 10)]
    step_timeout: u64,
    /// Record a demo of the match into this folder.
    #[arg(long)]
    record: Option<PathBuf>,
    #[arg(long)]
    seed: Option<u32>,
    /// Write the result as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Print `progress TIC TOTAL` lines as game time passes.
    #[arg(long)]
    progress: bool,
    /// Let players turn on the depth and labels buffers (`viz_nocheat 0`), as the
    /// trainer's demonstrator needs; competition hosts forbid them.
    #[arg(long)]
    allow_privileged: bool,
}

#[derive(Args)]
struct MatchArgs {
    /// Our bot's policy; give it several times for several models.
    #[arg(long)]
    model: Vec<PathBuf>,
    /// Copies of our bot per model.
    #[arg(long, default_value_t = 1)]
    copies: usize,
    /// An outside bot as a shell command with {host} {port} {name} {colorset}, and {wad}
    /// {map} for the WAD it must load and the level; its name is given before a '='
    /// (NAME=COMMAND) or taken as agentN.
    #[arg(long)]
    agent: Vec<String>,
    /// WAD[:MAPNN], repeatable.
    #[arg(long, required = true)]
    map: Vec<String>,
    /// Seeds per map, repeatable.
    #[arg(long, default_values_t = [1u32])]
    seed: Vec<u32>,
    #[arg(long, default_value_t = 7)]
    bots: usize,
    #[arg(long, default_value_t = 10.0)]
    timelimit: f64,
    #[command(flatten)]
    timing: TimingArgs,
    #[arg(long, default_value_t = 60)]
    join_timeout: u32,
    /// First host port to try (default: one the system picks per match).
    #[arg(long)]
    port: Option<u16>,
    /// Record demos of every match into this folder.
    #[arg(long)]
    record: Option<PathBuf>,
    /// The report as JSON (per-match files go beside it).
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Name of our bot (numbered when there are several).
    #[arg(long, default_value = "D2AH")]
    name: String,
    /// An argument passed on to every one of our bots' `play`, repeatable: e.g.
    /// `--play-arg=--fine-aim`, or `--play-arg=--fire-after=2`.
    #[arg(long, allow_hyphen_values = true)]
    play_arg: Vec<String>,
    /// Host with the depth and labels buffers allowed (`host --allow-privileged`), for an
    /// outside player that sees through them: `d2ah-train demonstrator`.
    #[arg(long)]
    allow_privileged: bool,
}

#[derive(Args)]
struct ReplayArgs {
    /// The demo (.lmp).
    demo: PathBuf,
    /// The map it was recorded on, WAD[:MAPNN] (default: what the demo's DEMO.json says,
    /// else cig.wad:map01).
    #[arg(long)]
    map: Option<String>,
    /// Write an animated GIF instead of opening a window.
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Whose eyes to watch through: the engine's player number, 1 being the spectating
    /// host of a `host --record` demo (default: the first player who is not the host).
    #[arg(long)]
    player: Option<u32>,
    /// One GIF frame every N tics.
    #[arg(long, default_value_t = 4)]
    every: u32,
    /// Stop after this many seconds of game time.
    #[arg(long)]
    seconds: Option<f64>,
    /// Start the GIF this many seconds into the demo (the demo still plays from its start).
    #[arg(long, default_value_t = 0.0)]
    from: f64,
}

#[derive(Args)]
struct CompareArgs {
    /// The base side's `match --json` report; repeatable (matches are pooled).
    #[arg(long, required = true)]
    base: Vec<PathBuf>,
    /// The probe side's reports, the same maps and seeds played with the change.
    #[arg(long, required = true)]
    probe: Vec<PathBuf>,
    /// The player compared.
    #[arg(long, default_value = "D2AH")]
    player: String,
    /// Also write the comparison as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn scenario_path(runtime: &Runtime, config: &str) -> Result<PathBuf> {
    let direct = PathBuf::from(config);
    if direct.exists() {
        return Ok(direct);
    }
    Ok(runtime.scenario(config)?)
}

fn run_play(args: PlayArgs) -> Result<()> {
    let runtime = Runtime::locate()?;
    let arena = match (&args.join, &args.config) {
        (Some(address), _) => {
            let (host, port) = JoinSettings::parse_address(address)?;
            Arena::Join {
                host,
                port,
                map: MapRef::parse(&args.map, &runtime)?,
            }
        }
        (None, Some(config)) => Arena::Scenario {
            config: scenario_path(&runtime, config)?,
            episodes: args.episodes,
        },
        (None, None) => Arena::Deathmatch {
            map: MapRef::parse(&args.map, &runtime)?,
            bots: args.bots,
            timelimit_minutes: args.timelimit,
            respawn_delay_s: args.respawn_delay,
        },
    };
    let sampling = if args.sample {
        Sampling::Stochastic {
            seed: u64::from(args.seed.unwrap_or(0)),
        }
    } else {
        Sampling::Greedy
    };
    let config = PlayConfig {
        model: args.model,
        arena,
        name: args.name,
        colorset: args.colorset,
        timing: args.timing.timing(),
        frame_skip: args.frame_skip,
        enemy_threshold: args.enemy_threshold,
        sampling,
        seed: args.seed,
        join_timeout_s: args.join_timeout,
        step_timeout_s: args.step_timeout,
        masks: !args.no_masks,
        style: args.style.style(),
        trace: args.trace,
    };
    let score = play(&config)?;
    match (score.mean_return(), score.std_return()) {
        (Some(mean), Some(std)) => println!(
            "{}: {} episodes, mean return {mean:.2} (std {std:.2})",
            score.name,
            score.episode_returns.len()
        ),
        _ => println!("{}", score.tally()),
    }
    if let Some(path) = args.json {
        let mut json = serde_json::to_value(&score)?;
        if let (Some(mean), Some(std)) = (score.mean_return(), score.std_return()) {
            json["mean_return"] = mean.into();
            json["std_return"] = std.into();
            json["episodes"] = score.episode_returns.len().into();
        }
        d2ah_bot::write_json(&path, &json)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn run_host(args: HostArgs) -> Result<()> {
    let runtime = Runtime::locate()?;
    let config = HostConfig {
        map: MapRef::parse(&args.map, &runtime)?,
        players: args.players,
        bots: args.bots,
        timelimit_minutes: args.timelimit,
        port: args.port,
        timing: args.timing.timing(),
        join_timeout_s: args.join_timeout,
        step_timeout_s: args.step_timeout,
        record: args.record,
        seed: args.seed,
        allow_privileged: args.allow_privileged,
    };
    let show = args.progress;
    let result = host(&config, |tic, total| {
        if show {
            println!("progress {tic} {total}");
        }
    })?;
    let report = d2ah_bot::report::Report::new(
        std::env::args().collect::<Vec<_>>().join(" "),
        vec![d2ah_bot::report::MatchReport::new(result.clone(), 0.0)],
    );
    if !show {
        println!("{:?}: {}", result.status, result.detail);
        print!("{}", report.table());
    }
    if let Some(path) = args.json {
        d2ah_bot::write_json(&path, &result)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn run_match(args: MatchArgs) -> Result<()> {
    let runtime = Runtime::locate()?;
    let mut entrants = Vec::new();
    let ours = args.model.len() * args.copies;
    for model in &args.model {
        if !model.exists() {
            bail!("model {} not found", model.display());
        }
        for _ in 0..args.copies {
            let name = if ours == 1 {
                args.name.clone()
            } else {
                format!("{}{}", args.name, entrants.len() + 1)
            };
            entrants.push(Entrant::Model {
                model: model.clone(),
                name,
            });
        }
    }
    for (i, agent) in args.agent.iter().enumerate() {
        let (name, template) = match agent.split_once('=') {
            Some((name, template)) if !name.contains(' ') && !name.is_empty() => {
                (name.to_string(), template.to_string())
            }
            _ => (format!("agent{}", i + 1), agent.clone()),
        };
        entrants.push(Entrant::Command { template, name });
    }
    if entrants.is_empty() {
        bail!("no players: give --model and/or --agent");
    }
    let maps = args
        .map
        .iter()
        .map(|m| MapRef::parse(m, &runtime))
        .collect::<Result<Vec<_>, _>>()?;
    let out_dir = match &args.json {
        Some(path) => path.with_extension("matches"),
        None => std::env::temp_dir().join(format!("d2ah-match-{}", std::process::id())),
    };
    let plan = MatchPlan {
        entrants,
        maps,
        seeds: args.seed.clone(),
        bots: args.bots,
        timelimit_minutes: args.timelimit,
        timing: args.timing.timing(),
        record: args.record.clone(),
        join_timeout_s: args.join_timeout,
        base_port: args.port,
        out_dir,
        bot_args: args.play_arg.clone(),
        allow_privileged: args.allow_privileged,
    };
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&interrupted);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let command_line = std::env::args().collect::<Vec<_>>().join(" ");
    let report = harness::run(&plan, &command_line, interrupted.clone())?;
    print!("{}", report.table());
    if interrupted.load(Ordering::SeqCst) {
        println!(
            "interrupted: {} of {} matches played",
            report.matches.len(),
            plan.maps.len() * plan.seeds.len()
        );
    }
    if let Some(path) = &args.json {
        d2ah_bot::write_json(path, &report)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.csv {
        std::fs::write(path, report.csv())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn run_replay(args: ReplayArgs) -> Result<()> {
    let runtime = Runtime::locate()?;
    let target = replay_target(&args.demo, args.map.as_deref(), args.player, &runtime)?;
    let config = ReplayConfig {
        player: target.player,
        every: args.every,
        first_tic: (args.from.max(0.0) * 35.0) as u32,
        max_tics: args.seconds.map(|s| (s * 35.0) as u32),
        window: args.gif.is_none(),
    };
    let tics = replay(&args.demo, &target.map, args.gif.as_deref(), &config)?;
    println!(
        "replayed {tics} tics ({:.1} s of game time) of {} on {} as player {}{}",
        f64::from(tics) / 35.0,
        args.demo.display(),
        target.map.label(),
        target.player,
        target.name.map(|n| format!(" ({n})")).unwrap_or_default()
    );
    if let Some(gif) = &args.gif {
        println!("wrote {}", gif.display());
    }
    Ok(())
}

/// Every match of the reports at `paths`, in order.
fn pooled_matches(paths: &[PathBuf]) -> Result<Vec<MatchReport>> {
    let mut matches = Vec::new();
    for path in paths {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let report: Report = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a `match --json` report", path.display()))?;
        matches.extend(report.matches);
    }
    Ok(matches)
}

fn run_compare(args: CompareArgs) -> Result<()> {
    let base = pooled_matches(&args.base)?;
    let probe = pooled_matches(&args.probe)?;
    let comparison = compare(&base, &probe, &args.player)?;
    print!("{}", comparison.table());
    if let Some(path) = &args.json {
        d2ah_bot::write_json(path, &comparison)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Play(args) => run_play(args),
        Command::Host(args) => run_host(args),
        Command::Match(args) => run_match(args),
        Command::Replay(args) => run_replay(args),
        Command::Compare(args) => run_compare(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line naming the cause, no backtrace: bad input is not a crash.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
