//! `make bench-engine`: steps per second of this binding against the PyPI `vizdoom`
//! package on the same workloads in the same run, and of the vector env with 1 and 2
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

/// Total env-steps per second of `envs` basic engines at frame skip 4.
fn vector(envs: usize, steps: usize) -> Result<f64> {
    let factory: Arc<vizdoom::GameFactory> = Arc::new(|_| basic(ScreenFormat::Gray8, false));
    let observer: Arc<vizdoom::Observer<()>> = Arc::new(|state, out| {
        out[0] = state.screen[0] as f32;
    });
    let config = VecEnvConfig {
        envs,
        frame_skip: 4,
        obs_len: 1,
        restart_attempts: 1,
    };
    let mut env = VecEnv::new(config, factory, observer)?;
    let actions: Vec<Vec<f64>> = (0..envs).map(|i| vec![(i % 2) as f64, 0.0, 1.0]).collect();
    let start = Instant::now();
    for _ in 0..steps {
        env.step(&actions)?;
    }
    Ok((steps * envs) as f64 / start.elapsed().as_secs_f64())
}

fn python_results(root: &Path) -> std::result::Result<serde_json::Value, String> {
    let python = root.join(".deps/venv-py/bin/python");
    if !python.exists() {
        return Err(format!("{} missing: run `make setup`", python.display()));
    }
    let script = root.join("vizdoom/benches/engine_py.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg(STEPS.to_string())
        .output()
        .map_err(|e| format!("running {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!(
            "python benchmark failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .ok_or("no JSON from python")?;
    serde_json::from_str(line).map_err(|e| e.to_string())
}

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    let python = python_results(&root)?;
    let rust = [
        (
            "basic_fs1",
            run(basic(ScreenFormat::Gray8, false)?, 1, STEPS)?,
        ),
        (
            "basic_fs4",
            run(basic(ScreenFormat::Gray8, false)?, 4, STEPS)?,
        ),
        ("cig_bots_fs1", run(cig_bots()?, 1, STEPS / 4)?),
        (
            "privileged_fs1",
            run(basic(ScreenFormat::Gray8, true)?, 1, STEPS)?,
        ),
    ];
    let vec1 = vector(1, STEPS / 2)?;
    let vec2 = vector(2, STEPS / 2)?;

    let mut json = serde_json::Map::new();
    println!(
        "{:<16} {:>12} {:>12} {:>8}",
        "workload", "rust step/s", "python", "ratio"
    );
    for (name, rust_sps) in rust {
        let py = python[name]
            .as_f64()
            .ok_or(format!("python result {name} missing"))?;
        let ratio = rust_sps / py;
        println!("{name:<16} {rust_sps:>12.0} {py:>12.0} {ratio:>8.2}");
        json.insert(format!("rust_{name}_steps_per_s"), rust_sps.into());
        json.insert(format!("python_{name}_steps_per_s"), py.into());
        json.insert(format!("ratio_{name}"), ratio.into());
    }
    println!("{:<16} {:>12.0}", "vec env x1", vec1);
    println!(
        "{:<16} {:>12.0} {:>12} {:>8.2}",
        "vec env x2",
        vec2,
        "",
        vec2 / vec1
    );
    json.insert("vec1_steps_per_s".into(), vec1.into());
    json.insert("vec2_steps_per_s".into(), vec2.into());
    json.insert("vec2_over_vec1".into(), (vec2 / vec1).into());
    json.insert(
        "workloads".into(),
        "basic: 160x120 GRAY8; cig: map01, 7 bots, 320x240 RGB24; privileged: basic with depth+labels+automap; vec: basic GRAY8 frame skip 4".into(),
    );
    let out = root.join("target/bench");
    std::fs::create_dir_all(&out)?;
    std::fs::write(
        out.join("engine.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    println!("wrote {}", out.join("engine.json").display());
    Ok(())
}
