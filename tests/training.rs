use d2ah_e2e::{engines_of, run_bin, workspace_bin, Peer};
use std::path::Path;
use std::time::{Duration, Instant};

/// Values of one scalar in a run's metrics.csv, in order.
fn scalar(run: &Path, name: &str) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.len() == 4 && f[2] == name).then(|| (f[0].parse().unwrap(), f[3].parse().unwrap()))
        })
        .collect()
}

fn updates_done(run: &Path) -> u64 {
    std::fs::read_to_string(run.join("state.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["update"].as_u64())
        .unwrap_or(0)
}

fn basic_args(run: &Path, frames: &str) -> Vec<String> {
    [
        "ppo",
        "--scenario",
        "basic",
        "--envs",
        "2",
        "--rollout",
        "16",
        "--frames",
        frames,
        "--checkpoint-every",
        "1",
        "--threads",
        "1",
        "--run-dir",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([run.display().to_string()])
    .collect()
}

#[test]
fn a_killed_run_resumes_from_its_checkpoint_and_continues() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = basic_args(&run, "8192");
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let trainer = Peer::spawn(workspace_bin("d2ah-train").to_str().unwrap(), &argv);
    let start = Instant::now();
    while updates_done(&run) < 2 {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint in time"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let pid = trainer.pid();
    drop(trainer); // SIGKILL, mid-run
    for engine in engines_of(pid) {
        assert!(
            d2ah_e2e::wait_gone(engine, Duration::from_secs(5)),
            "engine outlived the killed trainer"
        );
    }
    let at_kill = updates_done(&run);
    assert!(at_kill < 64, "the run was still going when killed");
    let resumed: Vec<&str> = argv.iter().copied().chain(["--resume"]).collect();
    let (code, out, err) = run_bin("d2ah-train", &resumed, Duration::from_secs(300));
    assert_eq!(code, Some(0), "{out} {err}");
    assert_eq!(
        updates_done(&run),
        64,
        "8192 frames at 2 envs x 16 steps x frame skip 4 is 64 updates"
    );
    let sps = scalar(&run, "charts/SPS");
    assert_eq!(
        sps.last().map(|(step, _)| *step),
        Some(8192),
        "metrics go on to the end"
    );
    assert!(run.join("model.onnx").exists() && run.join("curves.png").exists());
    // Resuming with other settings is refused, naming the reason.
    let mut changed = resumed.clone();
    changed[6] = "3";
    let (code, _, err) = run_bin("d2ah-train", &changed, Duration::from_secs(60));
    assert_ne!(code, Some(0));
    assert!(err.contains("differ"), "{err}");
}

#[test]
fn an_engine_killed_mid_run_is_replaced_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = basic_args(&run, "6144");
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let trainer = Peer::spawn(workspace_bin("d2ah-train").to_str().unwrap(), &argv);
    let start = Instant::now();
    while updates_done(&run) < 1 {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no progress in time"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let engines = engines_of(trainer.pid());
    assert_eq!(engines.len(), 2, "one engine per env");
    assert!(vizdoom::process::kill_hard(
        engines[0],
        Duration::from_secs(2)
    ));
    let (code, out, err) = trainer.finish(Duration::from_secs(300));
    assert_eq!(code, Some(0), "{out} {err}");
    let restarts = scalar(&run, "charts/engine_restarts");
    assert!(
        restarts.last().is_some_and(|(_, r)| *r >= 1.0),
        "{restarts:?}"
    );
}

#[test]
fn a_short_d2ah_run_on_a_training_map_lowers_the_mask_and_projection_losses() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/train/train01.wad");
    let args = [
        "d2ah",
        "--maps",
        map.to_str().unwrap(),
        "--bots",
        "3",
        "--timelimit",
        "1",
        "--envs",
        "1",
        "--rollout",
        "32",
        "--frames",
        "6144",
        "--projection-pretrain-updates",
        "2",
        "--lr",
        "3e-4",
        "--threads",
        "1",
        "--run-dir",
        run.to_str().unwrap(),
    ];
    let (code, out, err) = run_bin("d2ah-train", &args, Duration::from_secs(600));
    assert_eq!(code, Some(0), "{out} {err}");
    for name in ["losses/mask_loss", "losses/projection_loss"] {
        let values: Vec<f64> = scalar(&run, name)
            .into_iter()
            .map(|(_, v)| v)
            .filter(|v| *v > 0.0)
            .collect();
        assert!(values.len() >= 10, "{name}: {values:?}");
        let k = values.len() / 4;
        let first: f64 = values[..k].iter().sum::<f64>() / k as f64;
        let last: f64 = values[values.len() - k..].iter().sum::<f64>() / k as f64;
        assert!(
            last < first,
            "{name} fell: first quarter {first:.4}, last quarter {last:.4}"
        );
    }
    assert!(run.join("model.onnx").exists());
    // The exported D2AH policy plays through the bot.
    let (code, out, err) = run_bin(
        "d2ah-bot",
        &[
            "play",
            "--model",
            run.join("model.onnx").to_str().unwrap(),
            "--map",
            map.to_str().unwrap(),
            "--bots",
            "1",
            "--timelimit",
            "0.2",
        ],
        Duration::from_secs(120),
    );
    assert_eq!(code, Some(0), "{out} {err}");
}
