//! `make bench-engine`: steps per second of this binding against the PyPI `vizdoom`
//! package and against ViZDoom's own C++ library (`engine_cpp.cpp`, the ceiling of any
//! binding) on the same workloads in the same run, and of the vector env with 1 and 2
//! engines. Prints a table and writes `target/bench/engine.json`.
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use vizdoom::multiplayer::add_bots;
use vizdoom::{Game, Mode, Result, ScreenFormat, ScreenResolution, VecEnv, VecEnvConfig};

const STEPS: usize = 4000;

fn basic(format: ScreenFormat, privileged: bool) -> Result<Game> {
    let mut game = Game::new()?;
    game.load_scenario("basic")?;
    game.set_mode(Mode::Player)?;
    game.set_screen_resolution(ScreenResolution::Res160x120)?;
    game.set_screen_format(format)?;
    if privileged {
        game.set_depth_buffer_enabled(true)?;
        game.set_labels_buffer_enabled(true)?;
        game.set_automap_buffer_enabled(true)?;
    }
    game.init()?;
    Ok(game)
}

fn cig_bots() -> Result<Game> {
    let mut game = Game::new()?;
    game.load_scenario("cig")?;
    game.set_mode(Mode::Player)?;
    game.set_doom_map("map01")?;
    game.set_screen_resolution(ScreenResolution::Res320x240)?;
    game.set_screen_format(ScreenFormat::Rgb24)?;
    game.add_game_args("-host 1 -deathmatch +timelimit 60 +sv_spawnfarthest 1 +name Bench");
    game.init()?;
    add_bots(&mut game, 7)?;
    Ok(game)
}

/// The Python workload's loop: cycle one button per step, read the screen each step.
fn run(mut game: Game, frame_skip: u32, steps: usize) -> Result<f64> {
    let buttons = game.available_buttons()?.len();
    let mut screen = Vec::new();
    game.new_episode()?;
    let start = Instant::now();
    for i in 0..steps {
        if game.is_episode_finished()? {
            game.new_episode()?;
        }
        if game.is_player_dead()? {
            game.respawn_player()?;
        }
        let mut action = vec![0.0; buttons];
        action[i % buttons] = 1.0;
        game.make_action(&action, frame_skip)?;
        if let Some(state) = game.state()? {
            screen.clear();
            screen.extend_from_slice(state.screen);
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Tics per step in the vector workloads, the trainer's frame skip.
const VECTOR_FRAME_SKIP: u32 = 4;

/// Env `i`'s button values in the vector workloads (basic: move left, move right, attack).
fn vector_action(i: usize) -> Vec<f64> {
    vec![(i % 2) as f64, 0.0, 1.0]
}

/// What the machine itself gives `n` engines: the vector workload on `n` basic engines,
/// each stepped by a thread of its own pinned with its engine to its own CPU, with nothing
/// between them (total steps per second). The vector env cannot beat this.
fn independent(n: usize, steps: usize) -> Result<f64> {
    let cpus = vizdoom::process::allowed_cpus();
    let start_line = Arc::new(std::sync::Barrier::new(n + 1));
    let threads: Vec<_> = (0..n)
        .map(|i| {
            let start_line = Arc::clone(&start_line);
            let cpu = cpus[i % cpus.len()];
            std::thread::spawn(move || -> Result<()> {
                let ready = basic(ScreenFormat::Gray8, false).and_then(|mut game| {
                    game.pin_to_cpu(cpu)?;
                    game.new_episode()?;
                    Ok(game)
                });
                // Every thread reaches the line, ready or not, so none waits forever.
                start_line.wait();
                let mut game = ready?;
                let action = vector_action(i);
                for _ in 0..steps {
                    game.make_action(&action, VECTOR_FRAME_SKIP)?;
                    if game.is_episode_finished()? {
                        game.new_episode()?;
                    }
                    if let Some(state) = game.state()? {
                        std::hint::black_box(state.screen[0]);
                    }
                }
                Ok(())
            })
        })
        .collect();
    start_line.wait();
    let start = Instant::now();
    for thread in threads {
        thread.join().expect("a benchmark thread panicked")?;
    }
    Ok((n * steps) as f64 / start.elapsed().as_secs_f64())
}

/// Total env-steps per second of `envs` basic engines at frame skip 4.
fn vector(envs: usize, steps: usize, pin_cpus: bool) -> Result<f64> {
    let factory: Arc<vizdoom::GameFactory> = Arc::new(|_, _| basic(ScreenFormat::Gray8, false));
    let observer: Arc<vizdoom::Observer<()>> = Arc::new(|state, out| {
        out[0] = state.screen[0] as f32;
    });
    let config = VecEnvConfig {
        envs,
        frame_skip: VECTOR_FRAME_SKIP,
        obs_len: 1,
        restart_attempts: 1,
        pin_cpus,
        engine_per_episode: false,
    };
    let mut env = VecEnv::new(config, factory, observer)?;
    let actions: Vec<Vec<f64>> = (0..envs).map(vector_action).collect();
    let start = Instant::now();
    for _ in 0..steps {
        env.step(&actions)?;
    }
    Ok((steps * envs) as f64 / start.elapsed().as_secs_f64())
}

/// One Python run of `workload`; `pinned` first pins the interpreter (and so the engine it
/// starts) to one CPU, as our binding's `pin_to_cpu` does.
fn python_run(root: &Path, workload: &str, pinned: bool) -> std::result::Result<f64, String> {
    let python = root.join(".deps/venv-py/bin/python");
    if !python.exists() {
        return Err(format!("{} missing: run `make setup`", python.display()));
    }
    let mut command = std::process::Command::new(&python);
    command
        .arg(root.join("vizdoom/benches/engine_py.py"))
        .arg(STEPS.to_string())
        .arg(workload);
    baseline_run(command, workload, pinned, "python")
}

/// Compiles `engine_cpp.cpp` against the ViZDoom tree `make setup` built (the one
/// vizdoom-sys links, `VIZDOOM_SRC_DIR` overriding it as there) into `out`.
fn build_cpp(root: &Path, out: &Path) -> std::result::Result<PathBuf, String> {
    let src = std::env::var_os("VIZDOOM_SRC_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".deps/vizdoom-1.3.2"));
    let lib = src.join("build/bin");
    let program = out.join("engine_cpp");
    let compiler = std::env::var("CXX").unwrap_or_else(|_| "c++".into());
    let mut command = std::process::Command::new(&compiler);
    command
        .args(["-O2", "-std=c++14", "-o"])
        .arg(&program)
        .arg(root.join("vizdoom/benches/engine_cpp.cpp"))
        .arg("-I")
        .arg(src.join("include"))
        // The shared build of the library vizdoom-sys links statically: it names its own
        // boost libraries.
        .arg(format!("-L{}", lib.display()))
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-lvizdoom");
    succeeded(
        command,
        &format!("compiling the C++ baseline with {compiler}"),
    )?;
    Ok(program)
}

/// Runs `command` to its end: its output, or an error naming `what` and, when it failed,
/// what it printed on stderr.
fn succeeded(
    mut command: std::process::Command,
    what: &str,
) -> std::result::Result<std::process::Output, String> {
    let out = command.output().map_err(|e| format!("{what}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{what} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(out)
}

/// One run of `workload` on the C++ library (`build_cpp`'s program); `pinned` as for
/// Python.
fn cpp_run(
    program: &Path,
    runtime: &Path,
    workload: &str,
    pinned: bool,
) -> std::result::Result<f64, String> {
    let mut command = std::process::Command::new(program);
    command.arg(runtime).arg(STEPS.to_string()).arg(workload);
    baseline_run(command, workload, pinned, "C++")
}

/// Runs a baseline's `command` (with `--pin` when `pinned`) and reads `workload`'s steps
/// per second from the JSON object it prints last.
fn baseline_run(
    mut command: std::process::Command,
    workload: &str,
    pinned: bool,
    side: &str,
) -> std::result::Result<f64, String> {
    if pinned {
        command.arg("--pin");
    }
    let out = succeeded(command, &format!("the {side} benchmark"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .ok_or(format!("no JSON from the {side} benchmark"))?;
    let value: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    value[workload]
        .as_f64()
        .ok_or(format!("{side} result {workload} missing"))
}

const WORKLOADS: [&str; 4] = ["basic_fs1", "basic_fs4", "cig_bots_fs1", "privileged_fs1"];
/// Rounds of each workload. Within a round the six runs of a workload (Rust, Python and
/// C++, pinned and not) come one right after the other, in an order that flips every
/// round, and the ratios are taken within the round: this machine's speed drifts by up to 2x within
/// a minute (one Python workload ran 3,300 then 6,200 steps/s in back-to-back runs), which
/// a ratio of two sides measured a minute apart turns into noise.
const ROUNDS: usize = 7;
/// The vector env's runs are short and its x1/x2 ratio swings with them (1.40 and 1.97 in
/// two 2000-step runs in a row on a quiet machine), so it gets more rounds of more steps.
const VECTOR_ROUNDS: usize = 5;
const VECTOR_STEPS: usize = 2 * STEPS;

/// One Rust run of `workload`, its game pinned to `cpu` (`Game::pin_to_cpu`) or, with
/// `None`, left where the scheduler puts it.
fn rust_run(workload: &str, cpu: Option<usize>) -> Result<f64> {
    let (mut game, frame_skip, steps) = match workload {
        "basic_fs1" => (basic(ScreenFormat::Gray8, false)?, 1, STEPS),
        "basic_fs4" => (basic(ScreenFormat::Gray8, false)?, 4, STEPS),
        "cig_bots_fs1" => (cig_bots()?, 1, STEPS / 4),
        "privileged_fs1" => (basic(ScreenFormat::Gray8, true)?, 1, STEPS),
        other => unreachable!("no workload {other}"),
    };
    if let Some(cpu) = cpu {
        game.pin_to_cpu(cpu)?;
    }
    run(game, frame_skip, steps)
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    // The vector env first, from a thread not yet pinned, as the trainer drives it; pinned
    // (the trainer's setting) and not, in alternating rounds.
    // The same rounds measure the engines stepped on their own, the ceiling.
    let mut vec_runs = vec![Vec::new(); 6];
    // Per round: x2 / x1 pinned, unpinned, engines alone; vector x2 / engines alone x2;
    // pinned / unpinned at x1 and x2.
    let mut vec_ratios = vec![Vec::new(); 6];
    for _ in 0..VECTOR_ROUNDS {
        for (k, (envs, pin)) in [(1, true), (2, true), (1, false), (2, false)]
            .into_iter()
            .enumerate()
        {
            vec_runs[k].push(vector(envs, VECTOR_STEPS, pin)?);
        }
        vec_runs[4].push(independent(1, VECTOR_STEPS)?);
        vec_runs[5].push(independent(2, VECTOR_STEPS)?);
        let last = |k: usize| *vec_runs[k].last().expect("this round's run");
        vec_ratios[0].push(last(1) / last(0));
        vec_ratios[1].push(last(3) / last(2));
        vec_ratios[2].push(last(5) / last(4));
        vec_ratios[3].push(last(1) / last(5));
        vec_ratios[4].push(last(0) / last(2));
        vec_ratios[5].push(last(1) / last(3));
    }
    let [vec1, vec2, vec1_free, vec2_free, solo1, solo2] =
        [0, 1, 2, 3, 4, 5].map(|k| median(vec_runs[k].clone()));
    let [vec_x2_x1, vec_free_x2_x1, solo_x2_x1, vec_share, vec1_pin_gain, vec2_pin_gain] =
        [0, 1, 2, 3, 4, 5].map(|k| median(vec_ratios[k].clone()));
    let cpu = vizdoom::process::allowed_cpus()[0];
    let out = root.join("target/bench");
    std::fs::create_dir_all(&out)?;
    let cpp = build_cpp(&root, &out)?;
    let runtime = vizdoom::Runtime::locate()?;
    // [workload][side] -> one value per round; sides: rust pinned, rust unpinned, python,
    // python pinned, C++ pinned, C++ unpinned. [workload][kind] -> one ratio per round;
    // kinds: Rust / Python best, both pinned, both unpinned; Rust / C++ best; C++ / Python
    // best.
    let mut runs = vec![vec![Vec::new(); 6]; WORKLOADS.len()];
    let mut ratios = vec![vec![Vec::new(); 5]; WORKLOADS.len()];
    for round in 0..ROUNDS {
        for (w, name) in WORKLOADS.iter().enumerate() {
            let mut side = [0.0; 6];
            let order = if round % 2 == 0 {
                [0, 1, 2, 3, 4, 5]
            } else {
                [5, 4, 3, 2, 1, 0]
            };
            for k in order {
                side[k] = match k {
                    0 => rust_run(name, Some(cpu))?,
                    1 => rust_run(name, None)?,
                    2 => python_run(&root, name, false)?,
                    3 => python_run(&root, name, true)?,
                    4 => cpp_run(&cpp, runtime.dir(), name, true)?,
                    _ => cpp_run(&cpp, runtime.dir(), name, false)?,
                };
                runs[w][k].push(side[k]);
            }
            let [rust, rust_free, py, py_pinned, cpp_pinned, cpp_free] = side;
            // Each side in its faster placement: pinning wins when the engine's tic is
            // short (basic), leaving the engine its own core when the tic is long (cig
            // with bots).
            let (rust_best, py_best) = (rust.max(rust_free), py.max(py_pinned));
            let cpp_best = cpp_pinned.max(cpp_free);
            ratios[w][0].push(rust_best / py_best);
            ratios[w][1].push(rust / py_pinned);
            ratios[w][2].push(rust_free / py);
            ratios[w][3].push(rust_best / cpp_best);
            ratios[w][4].push(cpp_best / py_best);
        }
        eprintln!("round {} of {ROUNDS} done", round + 1);
    }

    let mut json = serde_json::Map::new();
    println!(
        "{:<15} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7} {:>7} {:>8} {:>7}",
        "step/s",
        "rust pin",
        "rust free",
        "py pin",
        "py free",
        "c++ pin",
        "c++ free",
        "rust/py",
        "pinned",
        "free",
        "rust/c++",
        "c++/py"
    );
    for (w, name) in WORKLOADS.iter().enumerate() {
        let [rust, rust_free, py, py_pinned, cpp_pinned, cpp_free] =
            [0, 1, 2, 3, 4, 5].map(|k| median(runs[w][k].clone()));
        let [best, both_pinned, both_free, over_cpp, cpp_over_py] =
            [0, 1, 2, 3, 4].map(|k| median(ratios[w][k].clone()));
        println!(
            "{name:<15} {rust:>9.0} {rust_free:>9.0} {py_pinned:>9.0} {py:>9.0} \
             {cpp_pinned:>9.0} {cpp_free:>9.0} {best:>7.2} {both_pinned:>7.2} {both_free:>7.2} \
             {over_cpp:>8.2} {cpp_over_py:>7.2}"
        );
        json.insert(format!("rust_{name}_steps_per_s"), rust.into());
        json.insert(
            format!("rust_unpinned_{name}_steps_per_s"),
            rust_free.into(),
        );
        json.insert(format!("python_{name}_steps_per_s"), py.into());
        json.insert(
            format!("python_pinned_{name}_steps_per_s"),
            py_pinned.into(),
        );
        json.insert(format!("cpp_{name}_steps_per_s"), cpp_pinned.into());
        json.insert(format!("cpp_unpinned_{name}_steps_per_s"), cpp_free.into());
        json.insert(format!("ratio_{name}"), best.into());
        json.insert(format!("ratio_{name}_both_pinned"), both_pinned.into());
        json.insert(format!("ratio_{name}_both_unpinned"), both_free.into());
        json.insert(format!("ratio_{name}_rounds"), ratios[w][0].clone().into());
        json.insert(format!("rust_over_cpp_{name}"), over_cpp.into());
        json.insert(format!("cpp_over_python_{name}"), cpp_over_py.into());
        json.insert(
            format!("cpp_over_python_{name}_rounds"),
            ratios[w][4].clone().into(),
        );
    }
    println!(
        "{:<16} {:>12} {:>12} {:>8}",
        "vector env", "pinned", "unpinned", "pinned/unpinned"
    );
    println!(
        "{:<16} {vec1:>12.0} {vec1_free:>12.0} {:>8.2}",
        "x1", vec1_pin_gain
    );
    println!(
        "{:<16} {vec2:>12.0} {vec2_free:>12.0} {:>8.2}",
        "x2", vec2_pin_gain
    );
    println!(
        "{:<16} {:>12.2} {:>12.2}",
        "x2 / x1", vec_x2_x1, vec_free_x2_x1
    );
    println!(
        "{:<16} {solo1:>12.0} {solo2:>12.0} {:>8.2}   (x1, x2, x2 / x1; vector env x2 at {:.0}% of it)",
        "engines alone",
        solo_x2_x1,
        100.0 * vec_share
    );
    json.insert("rounds".into(), ROUNDS.into());
    json.insert("vector_rounds".into(), VECTOR_ROUNDS.into());
    json.insert("vector_steps".into(), VECTOR_STEPS.into());
    json.insert("vec1_steps_per_s".into(), vec1.into());
    json.insert("vec2_steps_per_s".into(), vec2.into());
    json.insert("vec2_over_vec1".into(), vec_x2_x1.into());
    json.insert("vec2_over_vec1_rounds".into(), vec_ratios[0].clone().into());
    json.insert("unpinned_vec1_steps_per_s".into(), vec1_free.into());
    json.insert("unpinned_vec2_steps_per_s".into(), vec2_free.into());
    json.insert("unpinned_vec2_over_vec1".into(), vec_free_x2_x1.into());
    json.insert("independent1_steps_per_s".into(), solo1.into());
    json.insert("independent2_steps_per_s".into(), solo2.into());
    json.insert("independent2_over_independent1".into(), solo_x2_x1.into());
    json.insert("vec2_over_independent2".into(), vec_share.into());
    json.insert("vec2_pinned_over_unpinned".into(), vec2_pin_gain.into());
    json.insert(
        "workloads".into(),
        "steps/s: medians over rounds; ratios: medians of the ratios taken within each round, where the runs compared come one right after the other (ratio_<workload>_rounds, vec2_over_vec1_rounds: each round's); rust: Game::pin_to_cpu (engine and stepping thread on one CPU) and unpinned, vec env pinned per env (the trainer's setting) and, beside it, unpinned; python: the PyPI package as it comes, and pinned with os.sched_setaffinity; cpp: the same loops on ViZDoom's C++ library (benches/engine_cpp.cpp, linked to the libvizdoom this binding links), as it comes and pinned with sched_setaffinity, the ceiling of any binding; rust_over_cpp_<workload>, cpp_over_python_<workload>: each side in its faster placement; ratio_<workload>: each side in its faster placement, ratio_<workload>_both_pinned / _both_unpinned: like for like; basic: 160x120 GRAY8; cig: map01, 7 bots, 320x240 RGB24; privileged: basic with depth+labels+automap; vec: basic GRAY8 frame skip 4; independent<n>: the vec workload on n engines, each stepped by its own thread pinned with it to its own CPU, no vector env (what the machine gives n engines)".into(),
    );
    std::fs::write(
        out.join("engine.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    println!("wrote {}", out.join("engine.json").display());
    Ok(())
}
