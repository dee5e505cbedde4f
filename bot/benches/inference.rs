//! `make bench-bot`: per-decision inference latency of the bot's policy, batch 1, one
//! thread: tract through the bot's own loading and run path (`d2ah_bot::policy::Policy`)
//! against onnxruntime (the project venv's Python package) on the same ONNX file and the
//! same input. Every engine runs in its own worker process (tract probes the CPU once per
//! process, so a variant with other kernels needs a process of its own); the workers are
//! driven in interleaved rounds, rotating who goes first, so machine drift hits all of
//! them alike. Prints a table and writes `target/bench/bot.json`.
//!
//! Workers:
//! - `tract`: the bot as shipped (tract's own kernel choice: `TRACT_CPU_ISA` unset);
//! - `tract-avx2`: the same with `TRACT_CPU_ISA=-avx512f` (tract's AVX2 kernels), which
//!   once measured faster on this machine kind; the table says whether it still is;
//! - `ort`: onnxruntime 1 thread, all graph optimisations (`inference_ort.py`);
//! - `ort-floor`: the Python call overhead alone (an Identity graph with the same inputs
//!   run the same way), which the `ort` times include.
//!
//! Flags: `--runs N` per round (100), `--rounds R` (40), `--warmup W` (300), `--model P`,
//! `--cpu C` (pin every worker to core C with taskset; default: this process's last CPU, so
//! the scheduler cannot move a worker between cores mid-round), `--no-pin` (let it),
//! `--no-avx2`, `--out P`.
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

use d2ah_agent::contract::{HUD_DIM, SCREEN_SHAPE};

const WORKER_ENV: &str = "D2AH_BENCH_WORKER";

/// The input both engines see: a fixed pattern in [0, 1], the same formula in Python.
fn inputs() -> (Vec<f32>, Vec<f32>) {
    let [c, h, w] = SCREEN_SHAPE;
    let screen = (0..c * h * w)
        .map(|i| ((i * 7919) % 256) as f32 / 255.0)
        .collect();
    let hud = (0..HUD_DIM)
        .map(|i| ((i * 37) % 11) as f32 / 10.0)
        .collect();
    (screen, hud)
}

/// Worker mode: `run N` times N runs and answers one line of nanoseconds. `decision` times
/// what the bot does per step: the engine's 160x120 RGB24 screen to the policy input, the
/// tract run, masks from the model's heads, the worker's choices and their buttons.
fn tract_worker(model: &Path, decision: bool) -> Result<(), Box<dyn std::error::Error>> {
    use d2ah_agent::obs::{screen_to_input, Hud};
    let policy = d2ah_bot::policy::Policy::load(model)?;
    let (screen, hud) = inputs();
    let first = policy.run(&screen, &[], &hud)?;
    let (w, h) = (160usize, 120usize);
    let raw: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 256) as u8).collect();
    let hud_state = Hud {
        health: 100,
        selected_weapon: 2,
        selected_weapon_ammo: 50,
        ammo: [50, 0, 0, 0],
        weapons: [1, 1, 0, 0, 0, 0, 0],
        ..Hud::default()
    };
    let mut input = vec![0f32; screen.len()];
    let mut brain = d2ah_bot::brain::Brain::new(policy, d2ah_bot::brain::Sampling::Greedy, true);
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    writeln!(
        out,
        "ready tract values={:?} isa={}",
        first.values,
        std::env::var("TRACT_CPU_ISA").unwrap_or_else(|_| "(unset)".into())
    )?;
    out.flush()?;
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let Some(n) = line.strip_prefix("run ") else {
            break;
        };
        let n: usize = n.trim().parse()?;
        let mut times = Vec::with_capacity(n);
        for _ in 0..n {
            let start = Instant::now();
            if decision {
                screen_to_input(&raw, w, h, vizdoom::ScreenFormat::Rgb24, &mut input)?;
                std::hint::black_box(brain.decide(&input, &[], &hud, hud_state)?);
            } else {
                std::hint::black_box(brain.policy().run(&screen, &[], &hud)?);
            }
            times.push(start.elapsed().as_nanos() as u64);
        }
        let text: Vec<String> = times.iter().map(u64::to_string).collect();
        writeln!(out, "{}", text.join(" "))?;
        out.flush()?;
    }
    Ok(())
}

struct Worker {
    name: &'static str,
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    ready: String,
    times_ns: Vec<u64>,
}

impl Worker {
    fn start(name: &'static str, mut command: Command) -> Result<Worker, String> {
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("starting worker {name}: {e}"))?;
        let stdin = child.stdin.take().unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut ready = String::new();
        stdout
            .read_line(&mut ready)
            .map_err(|e| format!("worker {name}: {e}"))?;
        if !ready.starts_with("ready") {
            let _ = child.kill();
            return Err(format!("worker {name} did not start: {ready:?}"));
        }
        Ok(Worker {
            name,
            child,
            stdin,
            stdout,
            ready: ready.trim().to_string(),
            times_ns: Vec::new(),
        })
    }

    fn round(&mut self, n: usize, keep: bool) -> Result<(), String> {
        writeln!(self.stdin, "run {n}").map_err(|e| format!("worker {}: {e}", self.name))?;
        self.stdin.flush().map_err(|e| e.to_string())?;
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .map_err(|e| format!("worker {}: {e}", self.name))?;
        let times: Vec<u64> = line
            .split_whitespace()
            .map(str::parse::<u64>)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("worker {} answered {line:?}: {e}", self.name))?;
        if times.len() != n {
            return Err(format!(
                "worker {} gave {} times for {n} runs",
                self.name,
                times.len()
            ));
        }
        if keep {
            self.times_ns.extend(times);
        }
        Ok(())
    }

    fn stop(mut self) -> Stats {
        let _ = writeln!(self.stdin, "quit");
        let _ = self.stdin.flush();
        let _ = self.child.wait();
        Stats::of(&self.times_ns)
    }
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    runs: usize,
    p50_ms: f64,
    p90_ms: f64,
    p99_ms: f64,
    mean_ms: f64,
    min_ms: f64,
}

impl Stats {
    fn of(times_ns: &[u64]) -> Stats {
        let mut sorted = times_ns.to_vec();
        sorted.sort_unstable();
        // Nearest rank.
        let q = |p: f64| {
            let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
            sorted[rank - 1] as f64 / 1e6
        };
        Stats {
            runs: sorted.len(),
            p50_ms: q(0.50),
            p90_ms: q(0.90),
            p99_ms: q(0.99),
            mean_ms: sorted.iter().sum::<u64>() as f64 / sorted.len() as f64 / 1e6,
            min_ms: sorted[0] as f64 / 1e6,
        }
    }
}

struct Options {
    runs: usize,
    rounds: usize,
    warmup: usize,
    model: PathBuf,
    cpu: Option<usize>,
    avx2: bool,
    out: PathBuf,
}

fn options(root: &Path) -> Result<Options, String> {
    let mut o = Options {
        runs: 100,
        rounds: 40,
        warmup: 300,
        model: root.join("models/d2ah_deathmatch.onnx"),
        cpu: vizdoom::process::allowed_cpus().last().copied(),
        avx2: true,
        out: root.join("target/bench/bot.json"),
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().ok_or(format!("{name} needs a value"));
        let number = |text: String| text.parse::<usize>().map_err(|e| format!("{text}: {e}"));
        match arg.as_str() {
            "--runs" => o.runs = number(value("--runs")?)?,
            "--rounds" => o.rounds = number(value("--rounds")?)?,
            "--warmup" => o.warmup = number(value("--warmup")?)?,
            "--model" => o.model = PathBuf::from(value("--model")?),
            "--cpu" => o.cpu = Some(number(value("--cpu")?)?),
            "--no-pin" => o.cpu = None,
            "--out" => o.out = PathBuf::from(value("--out")?),
            "--no-avx2" => o.avx2 = false,
            // What `cargo bench` passes to every bench binary.
            "--bench" => {}
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if o.runs == 0 || o.rounds == 0 {
        return Err("--runs and --rounds must be positive".into());
    }
    Ok(o)
}

/// A command, under `taskset -c CPU` when pinned.
fn command(program: &Path, cpu: Option<usize>) -> Command {
    match cpu {
        Some(cpu) => {
            let mut c = Command::new("taskset");
            c.arg("-c").arg(cpu.to_string()).arg(program);
            c
        }
        None => Command::new(program),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    if let Ok(kind) = std::env::var(WORKER_ENV) {
        let model = PathBuf::from(std::env::var("D2AH_BENCH_MODEL")?);
        return match kind.as_str() {
            "tract" => tract_worker(&model, false),
            "decision" => tract_worker(&model, true),
            other => Err(format!("unknown worker {other}").into()),
        };
    }
    let o = options(&root)?;
    if !o.model.exists() {
        return Err(format!("no model at {}", o.model.display()).into());
    }
    let python = root.join(".deps/venv-py/bin/python");
    if !python.exists() {
        return Err(format!("{} is missing: run `make setup`", python.display()).into());
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/inference_ort.py");
    let exe = std::env::current_exe()?;

    let tract_kind = |kind: &str, isa: Option<&str>| {
        let mut c = command(&exe, o.cpu);
        c.env(WORKER_ENV, kind).env("D2AH_BENCH_MODEL", &o.model);
        match isa {
            Some(isa) => c.env("TRACT_CPU_ISA", isa),
            None => c.env_remove("TRACT_CPU_ISA"),
        };
        c
    };
    let ort = |floor: bool| {
        let mut c = command(&python, o.cpu);
        c.arg(&script).arg(&o.model);
        if floor {
            c.arg("--floor");
        }
        c
    };
    let mut workers = vec![
        Worker::start("tract", tract_kind("tract", None))?,
        Worker::start("tract-decision", tract_kind("decision", None))?,
        Worker::start("ort", ort(false))?,
        Worker::start("ort-floor", ort(true))?,
    ];
    if o.avx2 {
        workers.push(Worker::start(
            "tract-avx2",
            tract_kind("tract", Some("-avx512f")),
        )?);
    }
    for w in &workers {
        println!("{:>13}: {}", w.name, w.ready);
    }
    for w in &mut workers {
        w.round(o.warmup, false)?;
    }
    let started = Instant::now();
    for round in 0..o.rounds {
        let k = workers.len();
        for i in 0..k {
            workers[(round + i) % k].round(o.runs, true)?;
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let stats: Vec<(&'static str, Stats)> =
        workers.into_iter().map(|w| (w.name, w.stop())).collect();
    let get = |name: &str| stats.iter().find(|(n, _)| *n == name).map(|(_, s)| *s);
    let tract_s = get("tract").unwrap();
    let ort_s = get("ort").unwrap();
    let floor_s = get("ort-floor").unwrap();
    let decision_s = get("tract-decision").unwrap();

    println!(
        "\nper-decision latency, batch 1, one thread, {} rounds x {} runs interleaved ({wall:.1} s){}",
        o.rounds,
        o.runs,
        o.cpu
            .map(|c| format!(", pinned to cpu {c}"))
            .unwrap_or_default()
    );
    println!(
        "{:<14} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "engine", "runs", "p50 ms", "p90 ms", "p99 ms", "mean ms", "min ms"
    );
    for (name, s) in &stats {
        println!(
            "{:<14} {:>6} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}",
            name, s.runs, s.p50_ms, s.p90_ms, s.p99_ms, s.mean_ms, s.min_ms
        );
    }
    let ratio_p50 = tract_s.p50_ms / ort_s.p50_ms;
    let ratio_p99 = tract_s.p99_ms / ort_s.p99_ms;
    println!(
        "tract/onnxruntime: p50 {ratio_p50:.2}x (target <= 1.5), p99 {ratio_p99:.2}x; whole decision p50 {:.3} ms (target <= 1 ms)",
        decision_s.p50_ms
    );
    println!(
        "(the onnxruntime times include about {:.3} ms of Python call overhead: ort-floor's p50)",
        floor_s.p50_ms
    );

    let mut json = serde_json::json!({
        "model": o.model.display().to_string(),
        "batch": 1,
        "threads": 1,
        "rounds": o.rounds,
        "runs_per_round": o.runs,
        "warmup": o.warmup,
        "pinned_cpu": o.cpu,
        // The whole decision: screen preprocessing, tract run, masks, choices, buttons.
        "tract_decision_ms_p50": decision_s.p50_ms,
        "tract_decision_ms_p99": decision_s.p99_ms,
        // The network alone, on both engines: the like-for-like comparison.
        "tract_p50_ms": tract_s.p50_ms,
        "tract_p99_ms": tract_s.p99_ms,
        "onnxruntime_ms_p50": ort_s.p50_ms,
        "onnxruntime_ms_p99": ort_s.p99_ms,
        "ratio_tract_over_ort": ratio_p50,
        "ratio_tract_over_ort_p99": ratio_p99,
        "ratio_decision_over_ort": decision_s.p50_ms / ort_s.p50_ms,
        "ort_python_floor_p50_ms": floor_s.p50_ms,
        "targets_met": ratio_p50 <= 1.5 && decision_s.p50_ms <= 1.0,
    });
    if let Some(avx2) = get("tract-avx2") {
        json["tract_avx2_p50_ms"] = avx2.p50_ms.into();
        json["tract_avx2_p99_ms"] = avx2.p99_ms.into();
        json["tract_avx2_over_tract_p50"] = (avx2.p50_ms / tract_s.p50_ms).into();
        println!(
            "tract with TRACT_CPU_ISA=-avx512f / as shipped: p50 {:.2}x (below 1: the AVX2 kernels are faster here)",
            avx2.p50_ms / tract_s.p50_ms
        );
    }
    if let Some(dir) = o.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&o.out, serde_json::to_string_pretty(&json)?)?;
    println!("wrote {}", o.out.display());
    Ok(())
}
