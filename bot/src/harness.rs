//! `d2ah-bot match`: runs matches the way the competition did. The host and every player
//! are separate processes; a player that never joins, crashes or is killed is a forfeit,
//! a watchdog bounds every match, and nothing is left running afterwards.
use crate::host::{HostedMatch, MatchStatus};
use crate::report::{MatchReport, PlayerRow, Report};
use crate::setup::{MapRef, Timing};
use crate::{BotError, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Seconds the host waits on a stalled step before calling the match off.
const HOST_STEP_TIMEOUT_S: u64 = 10;

/// One player of a match.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Entrant {
    /// Our bot with this model.
    Model { model: PathBuf, name: String },
    /// An outside bot: a shell command with `{host}`, `{port}`, `{name}`, `{colorset}`, and
    /// `{wad}`, `{map}` for the host's WAD (which every player must load) and level.
    Command { template: String, name: String },
}

impl Entrant {
    pub fn name(&self) -> &str {
        match self {
            Entrant::Model { name, .. } | Entrant::Command { name, .. } => name,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct MatchPlan {
    pub entrants: Vec<Entrant>,
    pub maps: Vec<MapRef>,
    pub seeds: Vec<u32>,
    pub bots: usize,
    pub timelimit_minutes: f64,
    pub timing: Timing,
    pub record: Option<PathBuf>,
    /// Seconds for all players to join.
    pub join_timeout_s: u32,
    /// First port tried; each match takes a free one from here. `None`: a port the system
    /// picks, so concurrent harnesses never meet on one.
    pub base_port: Option<u16>,
    /// Where each match's JSON goes (`match-<n>.json`).
    pub out_dir: PathBuf,
    /// Extra arguments for our own bots (`--frame-skip 4`...).
    pub bot_args: Vec<String>,
    /// Host with the depth and labels buffers allowed (`host --allow-privileged`).
    pub allow_privileged: bool,
}

/// A child in its own process group, killed with its whole group when dropped.
struct Managed {
    name: String,
    child: Child,
}

impl Managed {
    fn spawn(name: &str, mut command: Command) -> Result<Managed> {
        command.process_group(0).stdin(Stdio::null());
        let child = command
            .spawn()
            .map_err(|e| BotError::Harness(format!("cannot start {name}: {e}")))?;
        Ok(Managed {
            name: name.to_string(),
            child,
        })
    }

    /// SIGKILL to the whole process group, so outside bots' engines die with them.
    fn kill(&mut self) {
        vizdoom::process::kill_group(self.child.id() as i32);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Managed {
    fn drop(&mut self) {
        self.kill();
    }
}

fn free_port(from: Option<u16>) -> u16 {
    match from {
        Some(from) => (from..u16::MAX)
            .find(|p| std::net::UdpSocket::bind(("127.0.0.1", *p)).is_ok())
            .unwrap_or(from),
        None => crate::local_port(),
    }
}

fn fill(template: &str, host: &str, port: u16, name: &str, colorset: u32, map: &MapRef) -> String {
    template
        .replace("{wad}", &map.wad.display().to_string())
        .replace("{map}", &map.map)
        .replace("{host}", host)
        .replace("{port}", &port.to_string())
        .replace("{name}", name)
        .replace("{colorset}", &colorset.to_string())
}

/// Runs every match of the plan; stops early (keeping what was gathered) on Ctrl-C.
pub fn run(plan: &MatchPlan, command_line: &str, interrupted: Arc<AtomicBool>) -> Result<Report> {
    std::fs::create_dir_all(&plan.out_dir)?;
    let exe = std::env::current_exe()?;
    let total = plan.maps.len() * plan.seeds.len();
    let bars = MultiProgress::new();
    let overall = bars.add(ProgressBar::new(total as u64));
    overall.set_style(ProgressStyle::with_template("matches {pos}/{len} {bar:30} {msg}").unwrap());
    let mut matches = Vec::new();
    let mut next_port = plan.base_port;
    'maps: for map in &plan.maps {
        for &seed in &plan.seeds {
            if interrupted.load(Ordering::SeqCst) {
                break 'maps;
            }
            overall.set_message(map.label());
            let game_bar = bars.add(ProgressBar::new(1));
            game_bar.set_style(
                ProgressStyle::with_template("  {msg} game time {pos}/{len} s {bar:30}").unwrap(),
            );
            game_bar.set_message(map.label());
            let port = free_port(next_port);
            let index = matches.len();
            let report = play_match(plan, &exe, map, seed, port, &game_bar, &interrupted)?;
            game_bar.finish_and_clear();
            let path = plan.out_dir.join(format!("match-{index}.json"));
            crate::write_json(&path, &report)?;
            matches.push(report);
            overall.inc(1);
            next_port = next_port.map(|p| p.wrapping_add(1).max(1024));
        }
    }
    overall.finish_and_clear();
    Ok(Report::new(command_line.to_string(), matches))
}

fn play_match(
    plan: &MatchPlan,
    exe: &Path,
    map: &MapRef,
    seed: u32,
    port: u16,
    bar: &ProgressBar,
    interrupted: &AtomicBool,
) -> Result<MatchReport> {
    let started = Instant::now();
    let host_json = plan.out_dir.join(format!("host-{port}.json"));
    let _ = std::fs::remove_file(&host_json);
    let mut host_cmd = Command::new(exe);
    host_cmd
        .arg("host")
        .args(["--map", &map.arg()])
        .args(["--players", &plan.entrants.len().to_string()])
        .args(["--bots", &plan.bots.to_string()])
        .args(["--timelimit", &plan.timelimit_minutes.to_string()])
        .args(["--port", &port.to_string()])
        .args(["--join-timeout", &plan.join_timeout_s.to_string()])
        .args(["--seed", &seed.to_string()])
        .args(["--step-timeout", &HOST_STEP_TIMEOUT_S.to_string()])
        .arg(if plan.timing == Timing::Sync {
            "--sync"
        } else {
            "--async"
        })
        .args(["--json", &host_json.display().to_string()])
        .arg("--progress")
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    if let Some(dir) = &plan.record {
        host_cmd.args(["--record", &dir.display().to_string()]);
    }
    if plan.allow_privileged {
        host_cmd.arg("--allow-privileged");
    }
    let mut host = Managed::spawn("host", host_cmd)?;
    let progress = host.child.stdout.take().expect("piped stdout");

    // Give the host a moment to open its port before the players knock.
    std::thread::sleep(Duration::from_millis(300));
    let mut players = Vec::new();
    for (slot, entrant) in plan.entrants.iter().enumerate() {
        let colorset = slot as u32 % 8;
        let mut command = match entrant {
            Entrant::Model { model, name } => {
                let mut c = Command::new(exe);
                c.arg("play")
                    .args(["--model", &model.display().to_string()])
                    .args(["--join", &format!("127.0.0.1:{port}")])
                    .args(["--map", &map.arg()])
                    .args(["--name", name])
                    .args(["--colorset", &colorset.to_string()])
                    .args(["--join-timeout", &plan.join_timeout_s.to_string()])
                    // Outlast the host's stall watchdog: when a peer dies, the host calls the
                    // match off and reports, and our bots are ended rather than failing.
                    .args(["--step-timeout", &(HOST_STEP_TIMEOUT_S * 3).to_string()])
                    .arg(if plan.timing == Timing::Sync {
                        "--sync"
                    } else {
                        "--async"
                    })
                    .args(&plan.bot_args);
                c
            }
            Entrant::Command { template, name } => {
                let mut c = Command::new("sh");
                c.arg("-c")
                    .arg(fill(template, "127.0.0.1", port, name, colorset, map));
                c
            }
        };
        command.stdout(Stdio::null()).stderr(Stdio::null());
        players.push(Managed::spawn(entrant.name(), command)?);
    }

    // Game time limit in real time, plus joining and slack: async runs at 35 tics/s and
    // sync is never slower on a sane machine.
    let limit = Duration::from_secs_f64(
        plan.timelimit_minutes * 60.0 + f64::from(plan.join_timeout_s) + 60.0,
    );
    bar.set_length((plan.timelimit_minutes * 60.0).round() as u64);
    // The host prints `progress TIC TOTAL` as game time passes.
    let game_time = bar.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(progress).lines().map_while(|l| l.ok()) {
            if let Some(tic) = line
                .strip_prefix("progress ")
                .and_then(|r| r.split(' ').next()?.parse::<u64>().ok())
            {
                game_time.set_position(tic / 35);
            }
        }
    });
    // Players whose process failed, and when the harness saw it.
    let mut exited: Vec<(String, Instant)> = Vec::new();
    let mut timed_out = false;
    loop {
        if let Ok(text) = std::fs::read_to_string(&host_json) {
            if !text.is_empty() {
                break;
            }
        }
        if host.child.try_wait()?.is_some() {
            break;
        }
        for p in &mut players {
            if !exited.iter().any(|(name, _)| *name == p.name)
                && p.child.try_wait()?.is_some_and(|s| !s.success())
            {
                exited.push((p.name.clone(), Instant::now()));
            }
        }
        if started.elapsed() > limit || interrupted.load(Ordering::SeqCst) {
            timed_out = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let called_off = Instant::now();
    // Let the host finish writing, then end everyone.
    let _ = wait_exit(&mut host.child, Duration::from_secs(5));
    drop(players);
    drop(host);

    let hosted: Option<HostedMatch> = std::fs::read_to_string(&host_json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let _ = std::fs::remove_file(&host_json);
    let wall = started.elapsed().as_secs_f64();
    let mut report = match hosted {
        Some(h) => MatchReport::new(h, wall),
        None => MatchReport {
            map: map.label(),
            seed: Some(seed),
            status: MatchStatus::Aborted,
            detail: if interrupted.load(Ordering::SeqCst) {
                "called off: the series was interrupted".into()
            } else if timed_out {
                "the match watchdog fired".into()
            } else {
                "the host died without a report".into()
            },
            tics: 0,
            timelimit_tics: (plan.timelimit_minutes * 2100.0) as u32,
            wall_s: wall,
            players: Vec::new(),
            engine_frags: Default::default(),
            demo: None,
        },
    };
    // Entrants missing from the host's view did not play: they forfeit. A match that never
    // started cannot say who was missing (the engine names players only once all are in),
    // so every entrant of it is listed as forfeit. In a match called off midway, entrants
    // whose process failed while it still ran forfeit. The host calls a match off only
    // after a stall of its step timeout, and its engine goes with it: a player that fails
    // in the last half of that, or after, is one the stall or the abort brought down.
    // After a completed match, how a player's process exits does not matter.
    let in_play = Duration::from_secs(HOST_STEP_TIMEOUT_S) / 2;
    for entrant in &plan.entrants {
        let name = entrant.name();
        let failed = report.status != MatchStatus::Completed
            && exited
                .iter()
                .any(|(e, at)| e == name && called_off.duration_since(*at) > in_play);
        match report.players.iter_mut().find(|r| r.name == name) {
            Some(row) => row.forfeit |= failed,
            None => report.players.push(PlayerRow::absent(name)),
        }
    }
    Ok(report)
}

fn wait_exit(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}
