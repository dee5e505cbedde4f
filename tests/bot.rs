use d2ah_e2e::{
    engines_of, free_port, random_model, read_json, run_bin, spawn_host, workspace_bin, Peer,
};
use std::time::Duration;

fn one_line_error(code: Option<i32>, stderr: &str, expect: &str) {
    assert!(
        matches!(code, Some(c) if c != 0),
        "nonzero exit expected, got {code:?}: {stderr}"
    );
    assert!(
        !stderr.contains("panicked"),
        "a panic is not an error message: {stderr}"
    );
    // The engine's connection spinner shares stderr and ends without a newline, so find the
    // error by its prefix rather than at the start of a line.
    assert_eq!(
        stderr.matches("error: ").count(),
        1,
        "one error line expected in {stderr:?}"
    );
    let line = stderr
        .split("error: ")
        .nth(1)
        .unwrap()
        .lines()
        .next()
        .unwrap();
    assert!(line.contains(expect), "{line:?} should name {expect:?}");
}

#[test]
fn a_model_with_resource_columns_traces_where_it_sees_a_pickup() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("resources.onnx");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "init",
            "--out",
            model.to_str().unwrap(),
            "--seed",
            "4",
            "--resource-columns",
        ],
        Duration::from_secs(120),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    assert!(policy.resource_columns());
    assert!(
        !d2ah_bot::policy::Policy::load(&random_model(dir.path(), 4))
            .unwrap()
            .resource_columns()
    );
    let trace = dir.path().join("trace.csv");
    let (code, out, err) = play_basic(&model, &["--trace", trace.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{out} {err}");
    let text = std::fs::read_to_string(&trace).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[header.len() - 2..], ["sighted", "pickup_degrees"]);
    let mut rows = 0;
    for line in lines {
        let pickup = line.rsplit(',').next().unwrap();
        // A fresh branch's logits are all 0, the "none" logit's: no pickup seen.
        assert_eq!(pickup, "", "{line}");
        rows += 1;
    }
    assert!(rows > 0);
}

/// `d2ah-bot play --model M --config basic` plus `extra`: one local basic episode.
fn play_basic(model: &std::path::Path, extra: &[&str]) -> (Option<i32>, String, String) {
    let mut args = vec![
        "play",
        "--model",
        model.to_str().unwrap(),
        "--config",
        "basic",
    ];
    args.extend_from_slice(extra);
    run_bin("d2ah-bot", &args, Duration::from_secs(60))
}

/// `d2ah-bot play` of a local deathmatch on test02 against 7 built-in bots, seed 4 (a bot
/// joining after us telefrags us on the first tic), `minutes` long, plus `extra`.
fn play_test02(
    model: &std::path::Path,
    minutes: &str,
    extra: &[&str],
) -> (Option<i32>, String, String) {
    let map = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/test/test02.wad");
    let mut args = vec![
        "play",
        "--model",
        model.to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
        "--bots",
        "7",
        "--timelimit",
        minutes,
        "--seed",
        "4",
    ];
    args.extend_from_slice(extra);
    run_bin("d2ah-bot", &args, Duration::from_secs(120))
}

#[test]
fn play_joins_a_host_on_loopback_and_finishes_a_one_minute_match() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 7);
    let port = free_port().to_string();
    let host_json = dir.path().join("host.json");
    let host = spawn_host(&[
        "--map",
        "cig.wad:map01",
        "--players",
        "1",
        "--bots",
        "2",
        "--timelimit",
        "1",
        "--port",
        &port,
        "--json",
        host_json.to_str().unwrap(),
    ]);
    let score = dir.path().join("score.json");
    let (code, out, err) = run_bin(
        "d2ah-bot",
        &[
            "play",
            "--model",
            model.to_str().unwrap(),
            "--join",
            &format!("127.0.0.1:{port}"),
            "--name",
            "Joiner",
            "--json",
            score.to_str().unwrap(),
        ],
        Duration::from_secs(180),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    assert!(out.contains("Joiner: frags"), "score printed: {out}");
    let score = read_json(&score);
    let (frags, kills, suicides) = (
        score["frags"].as_i64().unwrap(),
        score["kills"].as_i64().unwrap(),
        score["suicides"].as_i64().unwrap(),
    );
    assert_eq!(frags, kills - suicides);
    assert_eq!(
        frags,
        score["engine_frags"].as_i64().unwrap(),
        "obituaries agree with the engine's frag count"
    );
    // A minute at frame skip 4 is 525 decisions, less the time spent dead.
    assert!(score["decisions"].as_u64().unwrap() > 100, "{score}");
    let (host_code, host_out, host_err) = host.finish(Duration::from_secs(30));
    assert_eq!(host_code, Some(0), "{host_out} {host_err}");
    let hosted = read_json(&host_json);
    assert_eq!(hosted["status"], "completed");
    assert_eq!(
        hosted["players"].as_array().unwrap().len(),
        3,
        "Joiner and two bots: {hosted}"
    );
}

#[test]
fn the_bot_game_never_turns_on_depth_labels_or_automap() {
    use d2ah_agent::contract::ModelCard;
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 3);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    let card: &ModelCard = policy.card();
    // A config that asks for every privileged buffer.
    let cfg = dir.path().join("greedy.cfg");
    std::fs::write(&cfg, "doom_scenario_path = basic.wad\ndepth_buffer_enabled = true\nlabels_buffer_enabled = true\nautomap_buffer_enabled = true\n").unwrap();
    std::os::unix::fs::symlink(
        vizdoom::Runtime::locate()
            .unwrap()
            .dir()
            .join("scenarios/basic.wad"),
        dir.path().join("basic.wad"),
    )
    .unwrap();
    let mut game =
        d2ah_bot::setup::pixel_game(card, Some(&cfg), d2ah_bot::setup::Timing::Sync, false)
            .unwrap();
    game.init().unwrap();
    game.new_episode().unwrap();
    assert_eq!(game.privileged_buffers().unwrap(), (false, false, false));
    let state = game.state().unwrap().unwrap();
    assert!(state.depth.is_none() && state.labels_buffer.is_none() && state.automap.is_none());
    assert!(state.labels.is_empty());
    assert_eq!(state.screen.len(), 160 * 120 * 3);
}

/// How far the bot's game moves in 12 tics of walking forward, running (`cl_run`) or not.
fn distance_forward(
    card: &d2ah_agent::contract::ModelCard,
    wad: &std::path::Path,
    run: bool,
) -> f64 {
    use vizdoom::{Button, GameVariable};
    let mut game =
        d2ah_bot::setup::pixel_game(card, None, d2ah_bot::setup::Timing::Sync, run).unwrap();
    game.set_doom_scenario_path(wad).unwrap();
    game.set_available_game_variables(&[GameVariable::PositionX, GameVariable::PositionY])
        .unwrap();
    game.init().unwrap();
    game.new_episode().unwrap();
    let at = |game: &mut vizdoom::Game| {
        let state = game.state().unwrap().unwrap();
        (state.game_variables[0], state.game_variables[1])
    };
    let start = at(&mut game);
    let buttons = card.action_space.buttons();
    let action: Vec<f64> = buttons
        .iter()
        .map(|&b| f64::from(u8::from(b == Button::MoveForward)))
        .collect();
    game.make_action(&action, 12).unwrap();
    let end = at(&mut game);
    (end.0 - start.0).hypot(end.1 - start.1)
}

/// `play --run` starts its game running, and a game after it walks again: the engine keeps
/// cl_run in the working directory's `_vizdoom.ini`, which every game here shares.
#[test]
fn a_running_game_moves_twice_as_far_and_the_next_game_walks_again() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 3);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    let wad = vizdoom::Runtime::locate()
        .unwrap()
        .dir()
        .join("scenarios/basic.wad");
    let walked = distance_forward(policy.card(), &wad, false);
    let ran = distance_forward(policy.card(), &wad, true);
    let walked_after = distance_forward(policy.card(), &wad, false);
    assert!(walked > 10.0, "walking forward moved {walked} units");
    let ratio = ran / walked;
    assert!(
        (1.8..2.2).contains(&ratio),
        "ran {ran} against walked {walked}"
    );
    assert!(
        (walked_after - walked).abs() < 1e-6,
        "{walked_after} after running, {walked} before"
    );
}

/// The bot's game's screen on basic.wad for `card`, its weapon up.
fn screen_of(card: &d2ah_agent::contract::ModelCard) -> Vec<u8> {
    let mut game =
        d2ah_bot::setup::pixel_game(card, None, d2ah_bot::setup::Timing::Sync, false).unwrap();
    let wad = vizdoom::Runtime::locate()
        .unwrap()
        .dir()
        .join("scenarios/basic.wad");
    game.set_doom_scenario_path(&wad).unwrap();
    // basic.wad places its monster at random.
    game.set_seed(1).unwrap();
    game.init().unwrap();
    game.new_episode().unwrap();
    // A new life raises its weapon from below the screen first.
    let idle = vec![0.0; card.action_space.buttons().len()];
    game.make_action(&idle, 20).unwrap();
    game.state().unwrap().unwrap().screen.to_vec()
}

/// A card that saw no weapon drawn has the engine draw none: the bottom middle of the
/// screen, where the pistol is, changes and nothing else does.
#[test]
fn a_card_without_the_weapon_has_the_engine_draw_none() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 3);
    let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
    let mut card = policy.card().clone();
    assert!(card.inputs.screen_source.weapon);
    let drawn = screen_of(&card);
    card.inputs.screen_source.weapon = false;
    let bare = screen_of(&card);
    assert_eq!(drawn.len(), bare.len());
    let (width, height) = (160, 120);
    let (mut below, mut above) = (0, 0);
    for (i, (a, b)) in drawn.chunks(3).zip(bare.chunks(3)).enumerate() {
        if a != b {
            let (x, y) = (i % width, i / width);
            assert!(
                (width / 4..3 * width / 4).contains(&x),
                "pixel {x},{y} changed, away from the weapon"
            );
            match y >= height / 2 {
                true => below += 1,
                false => above += 1,
            }
        }
    }
    assert!(below > 200, "only {below} pixels of the weapon changed");
    assert_eq!(above, 0, "pixels above the horizon changed");
}

#[test]
fn a_model_asking_for_depth_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let card = dir.path().join("card.json");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &["card", "--out", card.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let mut json = read_json(&card);
    json["inputs"]["tensors"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"name": "depth", "shape": [1, 72, 128]}));
    std::fs::write(&card, json.to_string()).unwrap();
    let model = dir.path().join("depth.onnx");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "init",
            "--out",
            model.to_str().unwrap(),
            "--card",
            card.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let (code, _, err) = play_basic(&model, &[]);
    one_line_error(code, &err, "depth");
}

#[test]
fn bad_models_and_unreachable_hosts_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 5);
    let bytes = std::fs::read(&model).unwrap();
    let truncated = dir.path().join("truncated.onnx");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let not_onnx = dir.path().join("notes.onnx");
    std::fs::write(&not_onnx, "this is a text file, not a model\n").unwrap();
    // A graph whose heads do not match its card: 10 action logits per worker, card says 24.
    let mismatched = dir.path().join("mismatched.onnx");
    let (code, out, err) = run_bin(
        "d2ah-train",
        &[
            "init",
            "--out",
            mismatched.to_str().unwrap(),
            "--action-total",
            "10",
        ],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "{out} {err}");

    let missing = dir.path().join("missing.onnx");
    for (path, expect) in [
        (&missing, "cannot read"),
        (&truncated, "ONNX"),
        (&not_onnx, "ONNX"),
        (&mismatched, "action"),
    ] {
        let (code, _, err) = play_basic(path, &[]);
        one_line_error(code, &err, expect);
        let path = path.to_str().unwrap();
        assert!(err.contains(path), "the error names the file: {err}");
    }
    // Firing after no sighting at all would fire at nothing: refused by name.
    let (code, _, err) = play_basic(&model, &["--fire-after", "0"]);
    one_line_error(code, &err, "--fire-after");

    let port = free_port();
    let bot = Peer::spawn(
        workspace_bin("d2ah-bot").to_str().unwrap(),
        &[
            "play",
            "--model",
            model.to_str().unwrap(),
            "--join",
            &format!("127.0.0.1:{port}"),
            "--join-timeout",
            "3",
        ],
    );
    let pid = bot.pid();
    let (code, _, err) = bot.finish(Duration::from_secs(60));
    one_line_error(code, &err, &format!("127.0.0.1:{port}"));
    assert!(engines_of(pid).is_empty());
}

#[test]
fn a_trace_has_one_row_per_decision_with_the_choices_taken() {
    use d2ah_agent::contract::ModelCard;
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 9);
    let trace = dir.path().join("trace.csv");
    let score = dir.path().join("score.json");
    let (code, out, err) = play_basic(
        &model,
        &[
            "--trace",
            trace.to_str().unwrap(),
            "--json",
            score.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let card: ModelCard = {
        let policy = d2ah_bot::policy::Policy::load(&model).unwrap();
        policy.card().clone()
    };
    let text = std::fs::read_to_string(&trace).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let subs: Vec<&str> = card
        .action_space
        .sub_spaces
        .iter()
        .map(|s| s.name.as_str())
        .collect();
    assert_eq!(
        &header[..7],
        [
            "tic",
            "health",
            "weapon_in_hand",
            "ammo",
            "worker",
            "p_enemy_visible",
            "p_obstacle_ahead"
        ]
    );
    // A model with enemy columns traces each of them after the flags.
    let aux_end = 7 + d2ah_agent::contract::ENEMY_COLUMNS;
    let columns: Vec<String> = (0..d2ah_agent::contract::ENEMY_COLUMNS)
        .map(|c| format!("p_enemy_column{c}"))
        .collect();
    assert_eq!(&header[7..aux_end], columns.as_slice());
    let subs_end = aux_end + subs.len();
    assert_eq!(&header[aux_end..subs_end], subs.as_slice());
    assert_eq!(header[subs_end..], ["view_change", "sighted"]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let decisions = read_json(&score)["decisions"].as_u64().unwrap();
    assert!(decisions > 0);
    assert_eq!(rows.len() as u64, decisions, "one row per decision");
    let mut last_tic = 0;
    for row in &rows {
        assert_eq!(row.len(), header.len(), "{row:?}");
        let tic: u32 = row[0].parse().unwrap();
        assert!(tic > last_tic, "tics increase: {row:?}");
        last_tic = tic;
        assert!(
            d2ah_agent::options::Worker::ALL
                .iter()
                .any(|w| w.name() == row[4]),
            "{row:?}"
        );
        // -1 on the odd tic with no weapon up.
        let weapon: i64 = row[2].parse().unwrap();
        let slots = d2ah_agent::obs::WEAPON_SLOTS as i64;
        assert!((-1..=slots).contains(&weapon), "{row:?}");
        let ammo: i32 = row[3].parse().unwrap();
        assert!(ammo >= 0, "{row:?}");
        for p in &row[5..aux_end] {
            let p: f32 = p.parse().unwrap();
            assert!((0.0..=1.0).contains(&p), "{row:?}");
        }
        for (sub, choice) in card
            .action_space
            .sub_spaces
            .iter()
            .zip(&row[aux_end..subs_end])
        {
            assert!(
                sub.choices.iter().any(|c| c.name == *choice),
                "{choice} in {}",
                sub.name
            );
        }
        let change: f32 = row[subs_end].parse().unwrap();
        assert!(change >= 0.0, "{row:?}");
        assert!(["0", "1"].contains(&row[subs_end + 1]), "{row:?}");
    }
}

/// The workers the shipped bot ran on the decisions its heads sighted an enemy, in a traced
/// 2-minute deathmatch on test02.
fn workers_on_sightings(dir: &std::path::Path, extra: &[&str]) -> Vec<String> {
    let model =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/d2ah_deathmatch.onnx");
    let trace = dir.join("sightings.csv");
    let mut args = vec!["--trace", trace.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, out, err) = play_test02(&model, "2", &args);
    assert_eq!(code, Some(0), "{out} {err}");
    let text = std::fs::read_to_string(&trace).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (worker, sighted) = (column("worker"), column("sighted"));
    lines
        .map(|line| line.split(',').collect::<Vec<_>>())
        .filter(|row| row[sighted] == "1")
        .map(|row| row[worker].to_string())
        .collect()
}

#[test]
fn attack_on_sight_hands_every_sighting_to_the_attacker() {
    let dir = tempfile::tempdir().unwrap();
    let attacker = d2ah_agent::options::Worker::Attacker.name();
    let default = workers_on_sightings(dir.path(), &[]);
    assert!(
        default.iter().any(|w| w != attacker),
        "without the option other workers run on sightings: {default:?}"
    );
    let handed = workers_on_sightings(dir.path(), &["--attack-on-sight"]);
    assert!(!handed.is_empty());
    assert!(
        handed.iter().all(|w| w == attacker),
        "every sighting is the Attacker's: {handed:?}"
    );
}

#[test]
fn a_trace_that_cannot_be_written_is_a_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 9);
    let trace = dir.path().join("no-such-dir").join("trace.csv");
    let (code, _, err) = play_basic(&model, &["--trace", trace.to_str().unwrap()]);
    one_line_error(code, &err, "no-such-dir");
    assert!(
        err.contains(trace.to_str().unwrap()),
        "the error names the file: {err}"
    );
}

/// A death the bot waits out (the competition's 10 s respawn delay) still counts: its
/// obituary is shown while the bot is dead, and is read then.
#[test]
fn a_death_waited_out_before_respawning_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 4);
    let trace = dir.path().join("trace.csv");
    let score = dir.path().join("score.json");
    let (code, out, err) = play_test02(
        &model,
        "1",
        &[
            "--trace",
            trace.to_str().unwrap(),
            "--json",
            score.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(0), "{out} {err}");
    // Each wait for a respawn is a stretch of tics without a decision (the first one, when
    // the bot starts dead, begins at tic 0).
    let text = std::fs::read_to_string(&trace).unwrap();
    let mut tics = vec![0u32];
    tics.extend(
        text.lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse::<u32>().unwrap()),
    );
    let waits = tics.windows(2).filter(|w| w[1] - w[0] > 300).count();
    assert!(
        waits >= 1,
        "the bot waited to respawn at least once: {tics:?}"
    );
    let deaths = read_json(&score)["deaths"].as_u64().unwrap();
    assert!(
        deaths >= waits as u64,
        "{deaths} deaths counted for {waits} waits to respawn"
    );
}

/// `play --respawn-delay` sets a local game's wait: the same first-tic telefrag as above,
/// waited out in about a second instead of ten.
#[test]
fn a_local_game_waits_the_respawn_delay_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path(), 4);
    let trace = dir.path().join("trace.csv");
    let (code, out, err) = play_test02(
        &model,
        "0.5",
        &["--respawn-delay", "1", "--trace", trace.to_str().unwrap()],
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let text = std::fs::read_to_string(&trace).unwrap();
    let first: u32 = text
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    // 1 s is 35 tics; the respawn itself takes a few more.
    assert!(
        (35..100).contains(&first),
        "the first decision came at tic {first}, after a 1-second wait"
    );
}

/// Every policy shipped in `models/` loads through the bot's own path (tract, contract and
/// card checks), decides on a blank view with finite outputs, and says how it was trained.
#[test]
fn every_shipped_model_loads_and_decides() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut shipped: Vec<_> = std::fs::read_dir(&models)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "onnx"))
        .collect();
    shipped.sort();
    assert!(
        shipped.iter().any(|p| p.ends_with("d2ah_deathmatch.onnx")),
        "{shipped:?}"
    );
    let [c, h, w] = d2ah_agent::contract::SCREEN_SHAPE;
    for path in &shipped {
        let policy = d2ah_bot::policy::Policy::load(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let card = policy.card();
        assert!(card.training.frames > 0, "{}: no frames", path.display());
        assert!(!card.training.command.is_empty(), "{}", path.display());
        let name = path.file_name().unwrap().to_string_lossy();
        // The deathmatch models are the full hierarchy, with the enemy columns since the
        // columns model.
        if name.starts_with("d2ah_deathmatch") {
            assert!(card.controller, "{name}");
            assert_eq!(
                policy.enemy_columns(),
                name != "d2ah_deathmatch_flags.onnx",
                "{name}"
            );
        }
        let out = policy
            .run(
                &vec![0.0; c * h * w],
                &[],
                &[0.0; d2ah_agent::contract::HUD_DIM],
            )
            .unwrap();
        for v in [
            &out.option_logits,
            &out.action_logits,
            &out.values,
            &out.mask,
            &out.aux_logits,
        ] {
            assert!(v.iter().all(|x| x.is_finite()), "{name}: {v:?}");
        }
    }
}
