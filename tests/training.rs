use d2ah_e2e::{engines_of, read_json, run_bin, workspace_bin, Peer};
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

fn basic_args<'a>(run: &'a Path, frames: &'a str) -> Vec<&'a str> {
    vec![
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
        run.to_str().unwrap(),
    ]
}

/// Starts `d2ah-train ARGS` and waits, up to two minutes, until its run in `run` has
/// checkpointed `updates` updates.
fn spawn_until_updates(argv: &[&str], run: &Path, updates: u64) -> Peer {
    let trainer = Peer::spawn(workspace_bin("d2ah-train").to_str().unwrap(), argv);
    let start = Instant::now();
    while updates_done(run) < updates {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint of update {updates} in time"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    trainer
}

fn train01() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../maps/train/train01.wad")
        .display()
        .to_string()
}

/// A short one-env `d2ah` run on `map` against `bots` bots (`extra`: curriculum, ablation,
/// initial weights) into `run`, asserted to finish cleanly.
fn short_d2ah_run(map: &str, bots: &str, minutes: &str, frames: &str, extra: &[&str], run: &Path) {
    let mut args = vec![
        "--threads",
        "1",
        "d2ah",
        "--maps",
        map,
        "--bots",
        bots,
        "--timelimit",
        minutes,
        "--envs",
        "1",
        "--rollout",
        "32",
        "--frames",
        frames,
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--run-dir", run.to_str().unwrap()]);
    let (code, out, err) = run_bin("d2ah-train", &args, Duration::from_secs(600));
    assert_eq!(code, Some(0), "{out} {err}");
}

#[test]
fn a_killed_run_resumes_from_its_checkpoint_and_continues() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let argv = basic_args(&run, "8192");
    let trainer = spawn_until_updates(&argv, &run, 2);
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
    // Resuming with other settings is refused, naming the setting.
    let mut changed = resumed.clone();
    changed[6] = "3";
    let (code, _, err) = run_bin("d2ah-train", &changed, Duration::from_secs(60));
    assert_ne!(code, Some(0));
    assert!(err.contains("rollout: 16 -> 3"), "{err}");
    // A larger frame budget trains the finished run on.
    let mut longer = resumed.clone();
    longer[8] = "12288";
    let (code, out, err) = run_bin("d2ah-train", &longer, Duration::from_secs(300));
    assert_eq!(code, Some(0), "{out} {err}");
    assert_eq!(updates_done(&run), 96, "12288 frames is 96 updates");
}

#[test]
fn an_engine_killed_mid_run_is_replaced_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let trainer = spawn_until_updates(&basic_args(&run, "6144"), &run, 1);
    let engines = engines_of(trainer.pid());
    assert_eq!(engines.len(), 2, "one engine per env");
    assert!(vizdoom::process::kill_hard(
        engines[0],
        Duration::from_secs(2)
    ));
    // A guard against a hung run, not a speed check: the restart and the run's 6,144
    // frames took up to 300 s beside other CI work.
    let (code, out, err) = trainer.finish(Duration::from_secs(900));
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
    let map = train01();
    let extra = ["--projection-pretrain-updates", "2", "--lr", "3e-4"];
    short_d2ah_run(&map, "3", "1", "6144", &extra, &run);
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
            &map,
            "--bots",
            "1",
            "--timelimit",
            "0.2",
        ],
        Duration::from_secs(120),
    );
    assert_eq!(code, Some(0), "{out} {err}");
}

/// `d2ah-train demos` on `map` with 3 bots, 1 env and 1-minute episodes, plus `extra`.
fn record_demos(map: &str, samples: &str, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "--threads",
        "1",
        "demos",
        "--maps",
        map,
        "--bots",
        "3",
        "--timelimit",
        "1",
        "--envs",
        "1",
        "--samples",
        samples,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(300));
    assert_eq!(code, Some(0), "{stdout} {stderr}");
}

/// `d2ah-train pretrain` on the pooled `demos`, batch 64, a fifth held out, plus `extra`;
/// returns its stdout and stderr.
fn pretrain(demos: &[&Path], out: &Path, extra: &[&str]) -> (String, String) {
    let mut args = vec!["--threads", "1", "pretrain"];
    for d in demos {
        args.extend(["--demos", d.to_str().unwrap()]);
    }
    args.extend([
        "--out",
        out.to_str().unwrap(),
        "--batch",
        "64",
        "--holdout",
        "0.2",
    ]);
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(600));
    assert_eq!(code, Some(0), "{stdout} {stderr}");
    (stdout, stderr)
}

/// `d2ah-train pretrain` on `demos`, a fifth held out, plus `extra`, asserted to fail;
/// returns its stderr, which says why.
fn refused_pretrain(demos: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "pretrain",
        "--demos",
        demos.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--holdout",
        "0.2",
    ];
    args.extend_from_slice(extra);
    let (code, _, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(120));
    assert_ne!(code, Some(0), "{args:?}");
    stderr
}

/// `d2ah-train perception` of `model` on the recording `demos`, plus `extra`, asserted to
/// succeed; returns its stdout.
fn perception(model: &Path, demos: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "perception",
        "--model",
        model.to_str().unwrap(),
        "--demos",
        demos.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, out, err) = run_bin("d2ah-train", &args, Duration::from_secs(120));
    assert_eq!(code, Some(0), "{out} {err}");
    out
}

/// `d2ah-train export` of a checkpoint to an ONNX file, with the default card, plus `extra`.
fn export(checkpoint: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "export",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(120));
    assert_eq!(code, Some(0), "{stdout} {stderr}");
}

/// A `d2ah` run seeded from `model` that must fail before training; its stderr.
fn refused_d2ah_run(map: &str, model: &Path, run: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "d2ah",
        "--maps",
        map,
        "--frames",
        "128",
        "--init-from",
        model.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, _, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(120));
    assert_ne!(code, Some(0), "{stderr}");
    stderr
}

/// `model` plays a one-minute match on cig.wad MAP01 against one built-in bot to its end,
/// without forfeit.
fn plays_a_match_out(model: &Path, report: &Path) {
    let (report, _) = d2ah_e2e::play_match(model, "1", "1", &[], report, Duration::from_secs(180));
    assert_eq!(report["matches"][0]["status"], "completed", "{report}");
    assert_eq!(d2ah_e2e::row(&report, "D2AH")["forfeit"], false, "{report}");
}

/// A model trained on a band of the screen (`demos --rows`, `export --rows`) sees that band
/// in perception and in play; a model of the whole screen is refused that recording.
#[test]
fn a_recording_of_a_screen_band_trains_a_model_that_plays_seeing_that_band() {
    let dir = tempfile::tempdir().unwrap();
    let band = dir.path().join("band");
    let map = train01();
    record_demos(&map, "1300", &band, &["--rows", "24:96"]);
    assert_eq!(
        read_json(&band.join("demos.json"))["config"]["rows"],
        serde_json::json!([24, 96])
    );
    let checkpoint = dir.path().join("band.safetensors");
    pretrain(&[&band], &checkpoint, &["--epochs", "1", "--workers"]);
    let model = dir.path().join("band.onnx");
    export(&checkpoint, &model, &["--rows", "24:96"]);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    assert_eq!(policy.card().inputs.screen_source.rows, Some([24, 96]));
    assert!(perception(&model, &band, &[]).contains("enemy"));

    let whole = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/d2ah_deathmatch.onnx");
    let args = [
        "perception",
        "--model",
        whole.to_str().unwrap(),
        "--demos",
        band.to_str().unwrap(),
    ];
    let (code, _, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(120));
    assert_ne!(code, Some(0));
    assert!(
        stderr.contains("sees the whole 160x120 screen")
            && stderr.contains("shows rows 24:96 of 160x120"),
        "{stderr}"
    );

    // A run from the banded model goes on seeing its band, and must be told so.
    let run = dir.path().join("run");
    let stderr = refused_d2ah_run(&map, &model, &run, &[]);
    assert!(stderr.contains("same --rows"), "{stderr}");
    let banded = ["--init-from", model.to_str().unwrap(), "--rows", "24:96"];
    short_d2ah_run(&map, "1", "1", "128", &banded, &run);
    let trained = d2ah_bot::policy::Policy::load(&run.join("model.onnx")).unwrap();
    assert_eq!(trained.card().inputs.screen_source.rows, Some([24, 96]));

    // The bot crops the engine's screen to the card's band and plays the match out.
    plays_a_match_out(&model, &dir.path().join("report.json"));
}

/// A recording with a fine screen (`demos --fine`) fits a detector of it beside the shipped
/// band model (`pretrain --column-detector --fine-detector --detector-only`): the exported
/// card says which fine screen the model reads, perception reads it from the recording, a
/// model without one reads the same recording's screens alone, PPO runs refuse it, and the
/// bot plays a match out from the finer engine screen.
#[test]
fn a_detector_of_the_fine_screen_fits_beside_the_band_model_and_plays_from_the_finer_engine() {
    let dir = tempfile::tempdir().unwrap();
    let fine = dir.path().join("fine");
    let map = train01();
    record_demos(&map, "1300", &fine, &["--rows", "24:96", "--fine", "38:82"]);
    assert_eq!(
        read_json(&fine.join("demos.json"))["config"]["fine"],
        serde_json::json!({"scale": 2, "rows": [38, 82]})
    );
    assert!(fine.join("fine.safetensors").exists());
    let band = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/d2ah_deathmatch_band.onnx");
    let checkpoint = dir.path().join("fine.safetensors");
    let fit = [
        "--epochs",
        "1",
        "--init-from",
        band.to_str().unwrap(),
        "--column-detector",
        "--fine-detector",
        "--detector-only",
    ];
    pretrain(&[&fine], &checkpoint, &fit);
    let model = dir.path().join("fine.onnx");
    export(&checkpoint, &model, &["--rows", "24:96"]);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    let source = &policy.card().inputs.screen_source;
    assert_eq!(
        source.fine,
        Some(d2ah_agent::contract::FineScreen {
            scale: 2,
            rows: [38, 82]
        })
    );
    assert_eq!(
        (source.rows, policy.fine_len()),
        (Some([24, 96]), 3 * 88 * 320)
    );
    assert!(perception(&model, &fine, &[]).contains("enemy"));
    assert!(perception(&band, &fine, &[]).contains("enemy"));

    // PPO runs keep no fine screen, so they refuse it and say why.
    let run = dir.path().join("run");
    let stderr = refused_d2ah_run(&map, &model, &run, &["--rows", "24:96"]);
    assert!(stderr.contains("reads a fine screen"), "{stderr}");

    // The bot has the engine render 320x240, reads both screens from it, and plays on.
    plays_a_match_out(&model, &dir.path().join("report.json"));
}

/// A shipped one-frame model grown to see two frames (`pretrain --screen-frames 2`) fits a
/// recording through each step's frame and the one before, says so in its card, is measured
/// and plays from the frames the bot stacks; PPO runs, which keep no frame before, refuse it.
#[test]
fn a_model_grown_to_two_frames_fits_a_recording_and_plays_from_the_frames_the_bot_stacks() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos");
    let map = train01();
    record_demos(&map, "1300", &demos, &[]);
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/d2ah_deathmatch.onnx");
    let checkpoint = dir.path().join("two.safetensors");
    let init = ["--init-from", shipped.to_str().unwrap()];
    let grow = [
        init[0],
        init[1],
        "--screen-frames",
        "2",
        "--epochs",
        "1",
        "--workers",
    ];
    pretrain(&[&demos], &checkpoint, &grow);
    let report = read_json(&checkpoint.with_extension("json"));
    assert_eq!(report["config"]["screen_frames"], 2, "{report}");
    let model = dir.path().join("two.onnx");
    export(&checkpoint, &model, &[]);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    assert_eq!(policy.card().inputs.screen_frames, 2);
    assert_eq!(policy.card().screen_shape(), [6, 72, 128]);
    assert!(perception(&model, &demos, &[]).contains("enemy"));

    // A policy of two frames does not shrink back to one.
    let one = dir.path().join("one.safetensors");
    let shrink = [
        "--init-from",
        model.to_str().unwrap(),
        "--screen-frames",
        "1",
    ];
    let stderr = refused_pretrain(&demos, &one, &shrink);
    assert!(stderr.contains("only a one-frame policy grows"), "{stderr}");

    let stderr = refused_d2ah_run(&map, &model, &dir.path().join("run"), &[]);
    assert!(stderr.contains("sees 2 frames at once"), "{stderr}");

    plays_a_match_out(&model, &dir.path().join("report.json"));
}

#[test]
fn demonstrations_pretrain_the_controller_which_seeds_a_run_and_shows_its_saliency() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos");
    let map = train01();
    record_demos(&map, "1300", &demos, &[]);
    let summary = read_json(&demos.join("demos.json"));
    assert_eq!(summary["samples"], 1300);
    let counts: Vec<u64> = summary["option_counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    assert_eq!(counts.iter().sum::<u64>(), 1300);
    assert!(
        counts.iter().filter(|c| **c > 0).count() >= 2,
        "the labeller names more than one sub-task: {counts:?}"
    );

    let checkpoint = dir.path().join("pre.safetensors");
    let extra = ["--epochs", "3", "--workers", "--attacker-weight", "3"];
    let (out, err) = pretrain(&[&demos], &checkpoint, &extra);
    assert!(out.contains("held-out accuracy"), "{out}");
    // Piped, the progress bar is hidden; the epochs are still reported.
    for epoch in 1..=3 {
        assert!(err.contains(&format!("epoch {epoch}: train loss")), "{err}");
    }
    let report = read_json(&checkpoint.with_extension("json"));
    assert_eq!(report["config"]["attacker_weight"], 3.0);
    // Of the five whole blocks of 256 steps and the 20 left over, block 4 is held out.
    assert_eq!(report["heldout_samples"], 256);
    let epochs = report["epochs"].as_array().unwrap();
    assert_eq!(epochs.len(), 3);
    let nll = |e: &serde_json::Value| e["heldout_nll"].as_f64().unwrap();
    let train = |e: &serde_json::Value| e["train_loss"].as_f64().unwrap();
    // Two and a half short games are no i.i.d. sample, so the check is that fitting goes the
    // right way, not a level.
    assert!(
        nll(&epochs[2]) < nll(&epochs[0]),
        "held-out NLL falls: {epochs:?}"
    );
    assert!(train(&epochs[2]) < train(&epochs[0]), "{epochs:?}");
    // Scored only where the held-out block has an enemy in view.
    let aim = &epochs[2]["heldout_aim_accuracy"];
    assert!(
        aim.is_null() || (0.0..=1.0).contains(&aim.as_f64().unwrap()),
        "{aim}"
    );

    // A second round goes on from the first round's weights: its first epoch fits far
    // better than the first round's did from fresh ones, recoloured screens and all.
    let again = dir.path().join("again.safetensors");
    let init = [
        "--epochs",
        "1",
        "--workers",
        "--recolour",
        "--init-from",
        checkpoint.to_str().unwrap(),
    ];
    pretrain(&[&demos], &again, &init);
    let continued = read_json(&again.with_extension("json"));
    assert!(continued["config"]["init_from"].is_string());
    assert_eq!(continued["config"]["recolour"], true);
    let first = &continued["epochs"][0];
    assert!(
        train(first) < train(&epochs[0]),
        "{first} against {epochs:?}"
    );
    let missing = dir.path().join("no-such.safetensors");
    let stderr = refused_pretrain(&demos, &again, &["--init-from", missing.to_str().unwrap()]);
    assert!(
        stderr.contains("--init-from") && stderr.contains("no-such"),
        "{stderr}"
    );

    // The pre-trained weights start a D2AH run.
    let run = dir.path().join("run");
    let init = ["--init-from", checkpoint.to_str().unwrap()];
    short_d2ah_run(&map, "1", "1", "256", &init, &run);
    assert!(read_json(&run.join("config.json"))["init_from"].is_string());
    let exported = d2ah_bot::policy::Policy::load(&run.join("model.onnx")).unwrap();
    assert!(
        exported.enemy_columns(),
        "demonstrations now train the enemy columns"
    );

    // DAgger: the exported policy drives while the demonstrator labels; both pools train.
    let dagger = dir.path().join("dagger");
    let student = run.join("model.onnx");
    let student = [
        "--student",
        student.to_str().unwrap(),
        "--student-share",
        "1",
        "--student-fine-aim",
        "--student-fire-after",
        "2",
    ];
    record_demos(&map, "300", &dagger, &student);
    let summary = read_json(&dagger.join("demos.json"));
    assert_eq!(summary["samples"], 300);
    assert!(summary["config"]["student"].is_string());
    assert!(
        summary["student_steps"].as_u64().unwrap() >= 300,
        "the student drove every step: {summary}"
    );
    assert_eq!(summary["config"]["student_fine_aim"], true, "{summary}");
    assert_eq!(summary["config"]["student_fire_after"], 2, "{summary}");
    // The student's shots and aims are counted against the labels.
    let fire = &summary["student_fire"];
    assert!(fire["at_no_enemy"].as_u64().unwrap() <= fire["steps"].as_u64().unwrap());
    let aim = &summary["student_aim"];
    assert!(
        (0.0..=1.0).contains(&aim["within_2_degrees"].as_f64().unwrap()),
        "{summary}"
    );
    assert!(aim["median_degrees"].as_f64().unwrap() >= 0.0, "{summary}");
    // The probe: the demonstrator drives, seeing enemies and walls through the student,
    // roaming along the open way.
    let probe = dir.path().join("probe");
    let handicap = [
        "--student",
        student[1],
        "--student-share",
        "0",
        "--student-perception",
        "enemies,obstacle",
        "--roam",
    ];
    record_demos(&map, "100", &probe, &handicap);
    let summary = read_json(&probe.join("demos.json"));
    assert_eq!(summary["student_steps"], 0, "{summary}");
    assert_eq!(summary["config"]["roam"], true, "{summary}");
    assert_eq!(
        read_json(&dagger.join("demos.json"))["config"]["roam"],
        false
    );
    assert_eq!(
        summary["config"]["student_perception"],
        serde_json::json!(["enemies", "obstacle"])
    );
    // The student's side of the probe: it drives with the labels for eyes and hands the
    // play to its Attacker on sight, so what it aims at is a labelled enemy itself. Two
    // games' worth of steps, as in the first 200 it met no enemy.
    let eyes = dir.path().join("eyes");
    let perfect = [
        "--student",
        student[1],
        "--student-share",
        "1",
        "--student-eyes",
        "labels",
        "--student-attack-on-sight",
    ];
    record_demos(&map, "1000", &eyes, &perfect);
    let summary = read_json(&eyes.join("demos.json"));
    assert_eq!(summary["config"]["student_eyes"], "labels", "{summary}");
    assert_eq!(
        summary["config"]["student_attack_on_sight"], true,
        "{summary}"
    );
    let aim = &summary["student_aim"];
    assert!(
        aim["steps"].as_u64().unwrap() > 0,
        "the student met an enemy to aim at: {summary}"
    );
    assert_eq!(aim["median_degrees"].as_f64().unwrap(), 0.0, "{summary}");
    // Eyes for a student that never drives would change nothing, and are refused.
    let args = [
        "demos",
        "--maps",
        &map,
        "--samples",
        "10",
        "--student",
        student[1],
        "--student-share",
        "0",
        "--student-eyes",
        "no-phantoms",
        "--out",
        eyes.to_str().unwrap(),
    ];
    let (code, _, stderr) = run_bin("d2ah-train", &args, Duration::from_secs(60));
    assert_ne!(code, Some(0));
    assert!(
        stderr.contains("--student-eyes") && stderr.contains("--student-share"),
        "{stderr}"
    );
    let pooled = dir.path().join("pooled.safetensors");
    pretrain(&[&demos, &dagger], &pooled, &["--epochs", "1"]);
    let report = read_json(&pooled.with_extension("json"));
    let pooled_samples =
        report["train_samples"].as_u64().unwrap() + report["heldout_samples"].as_u64().unwrap();
    assert_eq!(pooled_samples, 1600, "both pools: {report}");

    // A column detector given to the exported student and fitted alone: the student's
    // decisions stay as they were, and only its aux logits change.
    let detected = dir.path().join("detected.safetensors");
    let fit_alone = [
        "--epochs",
        "1",
        "--column-detector",
        "--detector-only",
        "--init-from",
        student[1],
    ];
    pretrain(&[&demos, &dagger], &detected, &fit_alone);
    let report = read_json(&detected.with_extension("json"));
    assert_eq!(report["config"]["detector_only"], true, "{report}");
    let detected_onnx = dir.path().join("detected.onnx");
    export(&detected, &detected_onnx, &[]);
    let before = d2ah_bot::policy::Policy::load(Path::new(student[1])).unwrap();
    let after = d2ah_bot::policy::Policy::load(&detected_onnx).unwrap();
    let screen: Vec<f32> = (0..d2ah_agent::obs::SCREEN_LEN)
        .map(|i| (i * 7919 % 256) as f32 / 255.0)
        .collect();
    let hud = vec![0.5; d2ah_agent::contract::HUD_DIM];
    let (a, b) = (
        before.run(&screen, &[], &hud).unwrap(),
        after.run(&screen, &[], &hud).unwrap(),
    );
    assert_eq!(a.option_logits, b.option_logits);
    assert_eq!(a.action_logits, b.action_logits);
    assert_ne!(
        a.aux_logits, b.aux_logits,
        "the detector adds to the aux logits"
    );
    // A D2AH run goes on from it, detector and all.
    let on = dir.path().join("on");
    let init = ["--init-from", detected_onnx.to_str().unwrap()];
    short_d2ah_run(&map, "1", "1", "256", &init, &on);
    let exported = std::fs::read(on.join("model.onnx")).unwrap();
    let name = b"detector.mix.weight";
    assert!(
        exported.windows(name.len()).any(|w| w == name),
        "the run's model keeps the detector"
    );
    // Resource columns given to the student and fitted alone: its decisions and its enemy
    // sight stay as they were, and a new output says where the pickups are.
    let resources = dir.path().join("resources.safetensors");
    let fit_alone = [
        "--epochs",
        "2",
        "--lr",
        "1e-3",
        "--resource-columns",
        "--resources-only",
        "--init-from",
        student[1],
    ];
    pretrain(&[&demos, &dagger], &resources, &fit_alone);
    let report = read_json(&resources.with_extension("json"));
    let epochs = report["epochs"].as_array().unwrap();
    assert!(
        train(&epochs[1]) < train(&epochs[0]),
        "the resource columns fit: {epochs:?}"
    );
    for key in ["heldout_resource_accuracy", "heldout_resource_false_alarms"] {
        let share = epochs[1][key].as_f64().unwrap_or(-1.0);
        assert!((0.0..=1.0).contains(&share), "{key}: {report}");
    }
    let resources_onnx = dir.path().join("resources.onnx");
    export(&resources, &resources_onnx, &[]);
    let after = d2ah_bot::policy::Policy::load(&resources_onnx).unwrap();
    assert!(after.resource_columns() && !before.resource_columns());
    let c = after.run(&screen, &[], &hud).unwrap();
    assert_eq!(a.option_logits, c.option_logits);
    assert_eq!(a.action_logits, c.action_logits);
    assert_eq!(a.aux_logits, c.aux_logits);
    assert!(a.resource_logits.is_none());
    let pickups = c.resource_logits.unwrap();
    assert_eq!(pickups.len(), d2ah_agent::contract::RESOURCE_COLUMNS);
    assert!(
        pickups.iter().any(|&l| l != 0.0),
        "fitted from 0: {pickups:?}"
    );
    // Fitting a part alone needs the flag that gives the policy that part.
    for (alone, part) in [
        ("--resources-only", "--resource-columns"),
        ("--detector-only", "--column-detector"),
        ("--detector-fit=apart", "--detector-only"),
    ] {
        let stderr = refused_pretrain(&dagger, &detected, &[alone]);
        assert!(stderr.contains(part), "{alone}: {stderr}");
    }

    // The student's heads measured on the DAgger recording, step by step.
    let measured = dir.path().join("perception.json");
    let calls_dir = dir.path().join("calls");
    let out = perception(
        &run.join("model.onnx"),
        &dagger,
        &[
            "--json",
            measured.to_str().unwrap(),
            "--pictures",
            calls_dir.to_str().unwrap(),
            "--pictures-per-kind",
            "5",
        ],
    );
    assert!(
        out.contains("enemy in view") && out.contains("obstacle ahead"),
        "{out}"
    );
    let p = read_json(&measured);
    assert_eq!(p["samples"], 300);
    let count = |head: &str, field: &str| p[head][field].as_u64().unwrap();
    for head in ["enemy", "obstacle"] {
        assert_eq!(count(head, "present") + count(head, "absent"), 300, "{p}");
        assert!(count(head, "hits") <= count(head, "present"), "{p}");
        assert!(count(head, "false_alarms") <= count(head, "absent"), "{p}");
    }
    // A picture for each kind of call that happened, of up to 5 screens of 384x228.
    let calls = [
        (
            "missed.png",
            count("enemy", "present") - count("enemy", "hits"),
        ),
        ("seen.png", count("enemy", "hits")),
        ("false_alarms.png", count("enemy", "false_alarms")),
    ];
    for (file, steps) in calls {
        let path = calls_dir.join(file);
        assert_eq!(path.exists(), steps > 0, "{file} for {steps} steps");
        if steps > 0 {
            let img = image::open(&path).unwrap();
            let tiles = steps.min(5) as u32;
            let (across, down) = (tiles.min(4), tiles.div_ceil(4));
            assert_eq!(img.width(), across * 384 + (across - 1) * 4, "{file}");
            assert_eq!(img.height(), down * 228 + (down - 1) * 4, "{file}");
            assert!(out.contains(file), "{out}");
        }
    }
    // Recordings keep each step's largest enemy, so every enemy step falls in one size bin,
    // none below the 20 pixels the labels count from. The demonstrator's recording is the
    // one with enemies in view (the student's 300 steps here may have none).
    let sized = dir.path().join("sized.json");
    let chart = dir.path().join("sizes.png");
    let out = perception(
        &run.join("model.onnx"),
        &demos,
        &[
            "--json",
            sized.to_str().unwrap(),
            "--size-chart",
            chart.to_str().unwrap(),
        ],
    );
    let s = read_json(&sized);
    let present = s["enemy"]["present"].as_u64().unwrap();
    assert!(present > 0, "{s}");
    let bins = s["enemy_by_size"].as_array().unwrap();
    let binned: u64 = bins.iter().map(|b| b["steps"].as_u64().unwrap()).sum();
    assert_eq!(binned, present, "{s}");
    for bin in bins {
        assert!(bin["min_pixels"].as_u64().unwrap() >= 20, "{bin}");
        let recall = bin["recall"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&recall), "{bin}");
    }
    assert!(
        out.contains("source pixels") && out.contains("sizes.png"),
        "{out}"
    );
    let drawn = image::open(&chart).unwrap();
    assert_eq!((drawn.width(), drawn.height()), (1000, 620));
    // Every labelled enemy lights its column, so each step with one is an aiming step.
    assert_eq!(p["aim_steps"], p["enemy"]["present"], "{p}");
    assert!(
        p["aim_exact"].as_u64() <= p["aim_within_one"].as_u64(),
        "{p}"
    );

    // Saliency pictures: four panels of 256x144, a real screen in the first.
    let pictures = dir.path().join("saliency");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "--threads",
            "1",
            "saliency",
            "--model",
            run.join("checkpoint.safetensors").to_str().unwrap(),
            "--frames",
            "2",
            "--every",
            "5",
            "--map",
            &map,
            "--bots",
            "1",
            "--out",
            pictures.to_str().unwrap(),
        ],
        Duration::from_secs(300),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    for k in 1..=2 {
        let img = image::open(pictures.join(format!("frame_{k:04}.png")))
            .unwrap()
            .to_rgb8();
        assert_eq!((img.width(), img.height()), (4 * 256 + 3 * 4, 144));
        let first: std::collections::HashSet<[u8; 3]> =
            (0..256).map(|x| img.get_pixel(x, 72).0).collect();
        assert!(first.len() > 10, "the screen panel shows a scene");
    }
    // An exported model gives them too: it imports back into the trainer's network.
    let from_onnx = dir.path().join("saliency-onnx");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "--threads",
            "1",
            "saliency",
            "--model",
            run.join("model.onnx").to_str().unwrap(),
            "--frames",
            "1",
            "--map",
            &map,
            "--bots",
            "1",
            "--out",
            from_onnx.to_str().unwrap(),
        ],
        Duration::from_secs(300),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    assert!(from_onnx.join("frame_0001.png").exists());
    // A file that is no model: a clear refusal naming it.
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, "not a model").unwrap();
    let (code, _, err) = run_bin(
        "d2ah-train",
        &[
            "saliency",
            "--model",
            junk.to_str().unwrap(),
            "--out",
            pictures.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_ne!(code, Some(0));
    assert!(err.contains("junk.onnx"), "{err}");
}

#[test]
fn a_curriculum_run_meets_weaker_bots_first_and_ablation_runs_make_fig3() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("ablation");
    let map = train01();
    let full = runs.join("full__seed1");
    short_d2ah_run(&map, "2", "0.5", "2048", &["--curriculum", "0.25,1"], &full);
    let stage1 = std::fs::read_to_string(full.join("bots-stage1.cfg")).unwrap();
    let stage2 = std::fs::read_to_string(full.join("bots-stage2.cfg")).unwrap();
    // Rambo's aiming 67 in the engine's bots.cfg.
    assert!(stage1.contains("aiming 17"), "{stage1}");
    assert!(stage2.contains("aiming 67"), "{stage2}");
    let skills: Vec<f64> = scalar(&full, "charts/bot_skill")
        .into_iter()
        .map(|(_, v)| v)
        .collect();
    assert_eq!(skills.first(), Some(&0.25));
    assert_eq!(skills.last(), Some(&1.0));

    let ablated = runs.join("no-rbam__seed1");
    short_d2ah_run(&map, "2", "0.5", "2048", &["--no-rbam"], &ablated);
    let png = dir.path().join("fig3.png");
    let summary = dir.path().join("summary.json");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "ablation-report",
            "--runs",
            runs.to_str().unwrap(),
            "--metric",
            "losses/value_loss",
            "--png",
            png.to_str().unwrap(),
            "--json",
            summary.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let groups = read_json(&summary)["groups"].as_array().unwrap().clone();
    let names: Vec<&str> = groups
        .iter()
        .map(|g| g["group"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["full", "no-rbam"]);
    assert!(groups
        .iter()
        .all(|g| g["seeds"] == 1 && g["final_mean"].is_f64()));
    let img = image::open(&png).unwrap();
    assert!(img.width() > 400 && img.height() > 300);
}
