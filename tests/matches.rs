use d2ah_e2e::{
    free_port, play_match, random_model, row, run_bin, spawn_host, venv_python, workspace_bin, Peer,
};
use std::path::Path;
use std::time::{Duration, Instant};

fn rows(report: &serde_json::Value) -> &Vec<serde_json::Value> {
    report["players"].as_array().unwrap()
}

fn assert_frags_are_kills_minus_suicides(report: &serde_json::Value) {
    for m in report["matches"].as_array().unwrap() {
        for p in m["players"].as_array().unwrap() {
            let f = |k: &str| p[k].as_f64().unwrap();
            assert_eq!(f("frags"), f("kills") - f("suicides"), "{p}");
        }
    }
}

fn outside_bot(extra: &str) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("outside_bot.py");
    format!(
        "{} {} --host {{host}} --port {{port}} --name {{name}} --colorset {{colorset}} --wad {{wad}} {extra}",
        venv_python().display(),
        script.display()
    )
}

#[test]
fn a_one_minute_match_of_two_bots_and_two_builtin_bots_reports_four_rows() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 11);
    let csv = dir.path().join("report.csv");
    let (report, out) = play_match(
        &model,
        "2",
        "1",
        // The play-time options reach both copies: a player refusing them would forfeit.
        &[
            "--copies",
            "2",
            "--csv",
            csv.to_str().unwrap(),
            "--play-arg=--fine-aim",
            "--play-arg=--fire-after=2",
        ],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    assert_eq!(rows(&report).len(), 4, "{report}");
    assert!(
        rows(&report)
            .iter()
            .all(|r| !r["forfeit"].as_bool().unwrap()),
        "{report}"
    );
    assert!(
        rows(&report).iter().any(|r| r["name"] == "D2AH1")
            && rows(&report).iter().any(|r| r["name"] == "D2AH2")
    );
    assert_eq!(report["matches"][0]["status"], "completed");
    assert_frags_are_kills_minus_suicides(&report);
    assert!(out.contains("F/D ratio"), "the table is printed: {out}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 5);
}

#[test]
fn an_outside_python_bot_joins_through_agent_and_appears_in_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 12);
    let agent = format!("Rando={}", outside_bot(""));
    let (report, _) = play_match(
        &model,
        "1",
        "0.5",
        &["--agent", &agent],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    let rando = row(&report, "Rando");
    assert!(!rando["forfeit"].as_bool().unwrap(), "{report}");
    assert_eq!(rows(&report).len(), 3);
    assert_frags_are_kills_minus_suicides(&report);
}

#[test]
fn the_privileged_demonstrator_plays_a_match_out_on_a_host_that_allows_its_buffers() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 13);
    // It sees whether an enemy is in view through the shipped band model's heads, which
    // read a band of its screen.
    let band = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models/d2ah_deathmatch_band.onnx");
    let agent = format!(
        "Teacher={} demonstrator --join {{host}}:{{port}} --name {{name}} --colorset {{colorset}} --map {{wad}}:{{map}} --student {} --student-perception sight",
        workspace_bin("d2ah-train").display(),
        band.display(),
    );
    let (report, _) = play_match(
        &model,
        "2",
        "1",
        &["--agent", &agent, "--allow-privileged"],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    assert_eq!(report["matches"][0]["status"], "completed", "{report}");
    // Not a forfeit: the host saw it in the game to the end of the minute.
    assert!(
        !row(&report, "Teacher")["forfeit"].as_bool().unwrap(),
        "{report}"
    );
    assert_eq!(rows(&report).len(), 4, "{report}");
    assert_frags_are_kills_minus_suicides(&report);
}

#[test]
fn the_demonstrator_refuses_a_host_that_forbids_its_buffers_and_says_why() {
    let port = free_port().to_string();
    let _host = spawn_host(&[
        "--map",
        "cig.wad:map01",
        "--players",
        "1",
        "--timelimit",
        "1",
        "--port",
        &port,
    ]);
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "demonstrator",
            "--join",
            &format!("127.0.0.1:{port}"),
            "--map",
            "cig.wad:map01",
        ],
        Duration::from_secs(120),
    );
    assert_ne!(code, Some(0), "{out} {err}");
    assert!(
        err.contains("forbids the depth and labels buffers") && err.contains("--allow-privileged"),
        "{err}"
    );
}

#[test]
fn a_player_killed_mid_match_is_a_forfeit_and_nothing_hangs() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 13);
    let agent = format!("Doomed={}", outside_bot("--die-after 150"));
    let (report, _) = play_match(
        &model,
        "1",
        "3",
        &["--agent", &agent],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    let doomed = row(&report, "Doomed");
    assert!(doomed["forfeit"].as_bool().unwrap(), "{report}");
    // Our bot fell with the host's engine when the match was called off: no forfeit.
    assert!(
        !row(&report, "D2AH")["forfeit"].as_bool().unwrap(),
        "{report}"
    );
    // Called off by the host's step watchdog, not played out to its 3 game minutes.
    assert_eq!(report["matches"][0]["status"], "aborted", "{report}");
    let tics = report["matches"][0]["tics"].as_u64().unwrap();
    assert!(tics < 3 * 60 * 35, "{report}");
    assert!(
        vizdoom::process::all_engines()
            .iter()
            .all(|pid| !engine_with(*pid, "+name", "Doomed")),
        "the crashed bot's engine was reaped"
    );
}

/// A player that leaves cleanly before the end does not stop the match, but it did not
/// play the match out: a forfeit too.
#[test]
fn a_player_that_leaves_early_forfeits_a_completed_match() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 15);
    let agent = format!("Quitter={}", outside_bot("--leave-after 100"));
    let (report, _) = play_match(
        &model,
        "1",
        "1",
        &["--agent", &agent],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    assert_eq!(report["matches"][0]["status"], "completed", "{report}");
    assert!(
        row(&report, "Quitter")["forfeit"].as_bool().unwrap(),
        "{report}"
    );
    assert!(
        !row(&report, "D2AH")["forfeit"].as_bool().unwrap(),
        "{report}"
    );
}

/// SIGTERM, what `timeout` and job schedulers send, stops a series as Ctrl-C does: the
/// match in play is called off, its host, players and their engines end with it, and the
/// report of what was played is still written. (Before, the host and players ran on alone.)
#[test]
fn a_terminated_series_ends_its_host_and_players_and_still_reports() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 16);
    let report = dir.path().join("report.json");
    let port = free_port().to_string();
    let series = Peer::spawn(
        workspace_bin("d2ah-bot").to_str().unwrap(),
        &[
            "match",
            "--model",
            model.to_str().unwrap(),
            "--map",
            "cig.wad:map01",
            "--seed",
            "1",
            "--seed",
            "2",
            "--bots",
            "1",
            "--timelimit",
            "10",
            "--port",
            &port,
            "--json",
            report.to_str().unwrap(),
        ],
    );
    let on_port = || {
        vizdoom::process::all_engines()
            .into_iter()
            .filter(|pid| engine_with(*pid, "-port", &port))
            .count()
    };
    let started = Instant::now();
    while on_port() < 2 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the match never started"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));
    let signal = std::process::Command::new("kill")
        .args(["-TERM", &series.pid().to_string()])
        .status()
        .unwrap();
    assert!(signal.success());
    let (code, out, err) = series.finish(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{out} {err}");
    assert!(out.contains("interrupted: 1 of 2 matches played"), "{out}");
    let report = d2ah_e2e::read_json(&report);
    assert_eq!(report["matches"].as_array().unwrap().len(), 1, "{report}");
    assert_eq!(report["matches"][0]["status"], "aborted", "{report}");
    assert_eq!(
        report["matches"][0]["detail"], "called off: the series was interrupted",
        "{report}"
    );
    // Our processes all carry the temporary directory (the model, the host's report).
    let ours = std::process::Command::new("pgrep")
        .args(["-f", dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(ours.stdout.is_empty(), "left running: {ours:?}");
    assert_eq!(on_port(), 0, "engines left on port {port}");
}

/// Whether engine `pid` was started with `flag value` on its command line (`+name NAME`:
/// it plays as NAME; `-port P`: it hosts or joins on P).
fn engine_with(pid: i32, flag: &str, value: &str) -> bool {
    vizdoom::process::command_line(pid)
        .is_some_and(|args| args.windows(2).any(|w| w[0] == flag && w[1] == value))
}

#[test]
fn a_player_that_never_joins_forfeits_and_the_match_ends_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 14);
    let (report, _) = play_match(
        &model,
        "1",
        "1",
        &["--agent", "Ghost=sleep 30", "--join-timeout", "5"],
        &dir.path().join("report.json"),
        Duration::from_secs(120),
    );
    assert_eq!(report["matches"][0]["status"], "not_started", "{report}");
    assert!(row(&report, "Ghost")["forfeit"].as_bool().unwrap());
    // The host cannot tell who was missing (the engine names players only once all are
    // in), so it says why the match did not start.
    let detail = report["matches"][0]["detail"].as_str().unwrap();
    assert!(detail.contains("did not all join"), "{detail}");
}

/// The host's WAD is loaded by every player: without it a joining bot played the IWAD's
/// MAP01 while the host played the test map (ZDoom sends no maps), and its own game ended
/// after about 500 tics while the host's went on.
#[test]
fn our_bot_loads_the_hosts_wad_and_stays_in_the_match_to_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 14);
    let report_path = dir.path().join("report.json");
    let map = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("maps/test/test01.wad")
        .canonicalize()
        .unwrap();
    let args = [
        "match",
        "--model",
        model.to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
        "--bots",
        "2",
        "--timelimit",
        "1",
        "--json",
        report_path.to_str().unwrap(),
        // A name no other test's bot has: tests run side by side.
        "--name",
        "Loader",
    ];
    let bin = d2ah_e2e::workspace_bin("d2ah-bot");
    let running = d2ah_e2e::Peer::spawn(bin.to_str().unwrap(), &args);
    let start = Instant::now();
    let ours = loop {
        let found = vizdoom::process::all_engines()
            .into_iter()
            .find_map(|pid| {
                engine_with(pid, "+name", "Loader").then(|| vizdoom::process::command_line(pid))
            })
            .flatten();
        if let Some(args) = found {
            break args;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "our bot's engine never started"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let (code, out, err) = running.finish(Duration::from_secs(240));
    assert_eq!(code, Some(0), "{out} {err}");
    assert!(ours.iter().any(|a| a == "-join"), "{ours:?}");
    let loads = ours
        .windows(2)
        .any(|w| w[0] == "-file" && Path::new(&w[1]).canonicalize().ok().as_ref() == Some(&map));
    assert!(
        loads,
        "the joining engine loads {}: {ours:?}",
        map.display()
    );
    let report = d2ah_e2e::read_json(&report_path);
    let played = &report["matches"][0];
    assert_eq!(played["status"], "completed", "{report}");
    let at_the_end = played["engine_frags"].as_object().unwrap();
    assert!(at_the_end.contains_key("Loader"), "{report}");
    assert_eq!(
        at_the_end.len(),
        3,
        "our bot and two built-in bots: {report}"
    );
}

/// `d2ah-bot compare` over the committed reports of session 21's play comparison
/// (`models/results/play_s21`): the paired gain models/README.md states, recomputed.
#[test]
fn compare_pairs_the_committed_play_reports_by_map_and_seed() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/results/play_s21");
    let out = tempfile::tempdir().unwrap();
    let json = out.path().join("compare.json");
    let path = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let (base, base2, probe, probe2) = (
        path("base.json"),
        path("base2.json"),
        path("aimfire.json"),
        path("aimfire2.json"),
    );
    let (code, stdout, stderr) = d2ah_e2e::run_bin(
        "d2ah-bot",
        &[
            "compare",
            "--base",
            &base,
            "--base",
            &base2,
            "--probe",
            &probe,
            "--probe",
            &probe2,
            "--json",
            json.to_str().unwrap(),
        ],
        Duration::from_secs(30),
    );
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stdout.contains("96 pairs"), "{stdout}");
    let c = d2ah_e2e::read_json(&json);
    assert_eq!(c["pairs"], 96);
    assert_eq!(
        (c["better"].as_u64(), c["worse"].as_u64()),
        (Some(51), Some(29))
    );
    let difference = c["difference"].as_f64().unwrap();
    let error = c["standard_error"].as_f64().unwrap();
    assert!((difference - 0.677).abs() < 1e-3, "{difference}");
    assert!((error - 0.247).abs() < 1e-3, "{error}");
    assert_eq!(c["maps"].as_array().unwrap().len(), 3);

    // The same base twice is refused by the pair it repeats; a file that is no report, by
    // its name.
    let (code, _, stderr) = d2ah_e2e::run_bin(
        "d2ah-bot",
        &[
            "compare", "--base", &base, "--base", &base, "--probe", &probe,
        ],
        Duration::from_secs(30),
    );
    assert!(code != Some(0) && stderr.contains("twice"), "{stderr}");
    let cargo = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let (code, _, stderr) = d2ah_e2e::run_bin(
        "d2ah-bot",
        &[
            "compare",
            "--base",
            cargo.to_str().unwrap(),
            "--probe",
            &probe,
        ],
        Duration::from_secs(30),
    );
    assert!(
        code != Some(0) && stderr.contains("Cargo.toml is not a `match --json` report"),
        "{stderr}"
    );
}
