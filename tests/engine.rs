use std::time::Duration;
use vizdoom::multiplayer::{add_bots, HostSettings};
use vizdoom::{Button, Error, Game, GameVariable, Mode, Runtime, ScreenFormat, ScreenResolution};

fn basic(format: ScreenFormat) -> Game {
    let mut game = Game::new().expect("runtime from make setup");
    game.load_scenario("basic").unwrap();
    game.set_screen_resolution(ScreenResolution::Res160x120)
        .unwrap();
    game.set_screen_format(format).unwrap();
    game
}

#[test]
fn basic_episode_runs_to_its_end_with_rewards() {
    let mut game = basic(ScreenFormat::Gray8);
    game.init().unwrap();
    game.new_episode().unwrap();
    let buttons = game.available_buttons().unwrap();
    assert_eq!(
        buttons,
        vec![Button::MoveLeft, Button::MoveRight, Button::Attack]
    );
    let mut rewards = Vec::new();
    while !game.is_episode_finished().unwrap() {
        // Hold still and fire: the basic monster stands in front at random offsets.
        rewards.push(game.make_action(&[0.0, 0.0, 1.0], 4).unwrap());
        assert!(rewards.len() < 200, "basic episodes last at most 300 tics");
    }
    let total = game.total_reward().unwrap();
    let summed: f64 = rewards.iter().sum();
    assert!(
        (summed - total).abs() < 1e-6,
        "step rewards {summed} sum to the total {total}"
    );
    // Every step is rewarded: -1 a tic alive, -5 a missed shot, +101 the kill (steps of
    // -4, -9, 97 or 99). The return itself is 0 in about 2% of episodes (6 of 300, a
    // kill after enough misses), so it is not what this checks.
    assert!(
        rewards.iter().all(|&r| r != 0.0),
        "a step without its living reward: {rewards:?}"
    );
    assert!(
        game.state().unwrap().is_none(),
        "no state once the episode is over"
    );
}

#[test]
fn screen_depth_labels_automap_buffers_have_their_shapes() {
    for (format, channels) in [(ScreenFormat::Gray8, 1), (ScreenFormat::Rgb24, 3)] {
        let mut game = basic(format);
        game.set_depth_buffer_enabled(true).unwrap();
        game.set_labels_buffer_enabled(true).unwrap();
        game.set_automap_buffer_enabled(true).unwrap();
        game.init().unwrap();
        game.new_episode().unwrap();
        assert_eq!(game.screen_shape().unwrap(), (160, 120, channels));
        let state = game.state().unwrap().expect("a state at episode start");
        assert_eq!(state.screen.len(), 160 * 120 * channels);
        assert_eq!(state.depth.expect("depth on").len(), 160 * 120);
        assert_eq!(state.labels_buffer.expect("labels on").len(), 160 * 120);
        assert_eq!(
            state.automap.expect("automap on").len(),
            160 * 120 * channels
        );
        // A screen is an image, not a blank buffer.
        let first = state.screen[0];
        assert!(state.screen.iter().any(|v| *v != first));
    }
    let mut plain = basic(ScreenFormat::Rgb24);
    plain.init().unwrap();
    plain.new_episode().unwrap();
    let state = plain.state().unwrap().unwrap();
    assert!(state.depth.is_none() && state.labels_buffer.is_none() && state.automap.is_none());
}

#[test]
fn labels_list_agrees_with_labels_buffer() {
    let mut game = basic(ScreenFormat::Rgb24);
    game.set_labels_buffer_enabled(true).unwrap();
    game.init().unwrap();
    game.new_episode().unwrap();
    let state = game.state().unwrap().unwrap();
    let buffer = state.labels_buffer.unwrap();
    assert!(!state.labels.is_empty(), "the basic monster is in view");
    for label in &state.labels {
        let mut inside = 0;
        for y in label.y..label.y + label.height {
            for x in label.x..label.x + label.width {
                if buffer[(y * 160 + x) as usize] == label.value {
                    inside += 1;
                }
            }
        }
        assert!(
            inside > 0,
            "label {} ({}) has pixels in its box",
            label.value,
            label.object_name
        );
        let everywhere = buffer.iter().filter(|v| **v == label.value).count();
        assert_eq!(
            inside, everywhere,
            "all of {}'s pixels lie in its box",
            label.object_name
        );
    }
    // 0 marks walls, 1 floors and ceilings, 255 the player's own weapon sprite.
    for value in buffer.iter().filter(|v| !matches!(**v, 0 | 1 | 255)) {
        assert!(
            state.labels.iter().any(|l| l.value == *value),
            "pixel value {value} has a label"
        );
    }
    assert!(
        state.labels.iter().any(|l| l.object_name == "Cacodemon"),
        "{:?}",
        state.labels
    );
}

#[test]
fn cig_deathmatch_with_seven_bots_has_eight_players_and_frags() {
    let mut game = Game::new().unwrap();
    game.load_scenario("cig").unwrap();
    game.set_mode(Mode::Player).unwrap();
    game.set_screen_resolution(ScreenResolution::Res160x120)
        .unwrap();
    game.set_doom_map("map01").unwrap();
    game.add_game_args("-host 1 -deathmatch +timelimit 1 +sv_spawnfarthest 1 +name D2AH");
    game.set_available_game_variables(&[GameVariable::Fragcount, GameVariable::PlayerCount])
        .unwrap();
    game.init().unwrap();
    add_bots(&mut game, 7).unwrap();
    let server = game.server_state().unwrap();
    assert_eq!(server.players.len(), 8, "{server:?}");
    assert!(server.players.iter().any(|p| p.name == "D2AH"));
    assert_eq!(game.game_variable(GameVariable::PlayerCount).unwrap(), 8.0);
    let buttons = game.available_buttons().unwrap().len();
    let mut tics = 0;
    while !game.is_episode_finished().unwrap() {
        if game.is_player_dead().unwrap() {
            game.respawn_player().unwrap();
        }
        game.make_action(&vec![0.0; buttons], 8).unwrap();
        tics += 8;
    }
    // One game minute is 35 * 60 tics.
    assert!(
        (2000..2200).contains(&tics),
        "{tics} tics in a 1-minute match"
    );
    let server = game.server_state().unwrap();
    assert_eq!(server.players.len(), 8);
    // Any nonzero count: kills and suicides can cancel in a sum.
    assert!(
        server.players.iter().any(|p| p.frags != 0),
        "seven bots frag someone in a minute: {server:?}"
    );
}

#[test]
fn a_pinned_game_runs_its_engine_on_that_cpu_and_refuses_a_cpu_it_lacks() {
    let cpu = *vizdoom::process::allowed_cpus().last().unwrap();
    let mut game = basic(ScreenFormat::Gray8);
    game.pin_to_cpu(cpu).unwrap();
    game.init().unwrap();
    game.new_episode().unwrap();
    game.make_action(&[0.0, 0.0, 1.0], 4).unwrap();
    let lists = d2ah_e2e::thread_cpu_lists(game.engine_pid().unwrap());
    assert!(
        lists.iter().all(|l| *l == cpu.to_string()),
        "engine threads on {lists:?}, pinned to {cpu}"
    );
    match game.pin_to_cpu(4096) {
        Err(Error::InvalidArgument(message)) => assert!(message.contains("CPU 4096"), "{message}"),
        other => panic!("pinning to CPU 4096 gave {other:?}"),
    }
}

#[test]
fn missing_config_bad_button_and_missing_engine_are_clear_errors() {
    let mut game = Game::new().unwrap();
    let err = game.load_config("/nonexistent/none.cfg").unwrap_err();
    assert!(matches!(err, Error::Config { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/none.cfg"));

    let err = game
        .set_available_buttons_by_name(&["ATTACK", "JUMPY"])
        .unwrap_err();
    assert!(err.to_string().contains("JUMPY"), "{err}");

    let err = game.load_scenario("no_such_scenario").unwrap_err();
    assert!(err.to_string().contains("no_such_scenario"), "{err}");

    let empty = tempfile::tempdir().unwrap();
    let err = Runtime::at(empty.path()).unwrap_err();
    assert!(matches!(err, Error::RuntimeMissing { .. }), "{err}");
    assert!(err.to_string().contains("vizdoom"), "{err}");
}

#[test]
fn addbot_without_bot_definitions_is_an_error() {
    // A runtime folder like the real one but without bots.cfg beside the engine.
    let real = Runtime::locate().unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(real.engine(), dir.path().join("vizdoom")).unwrap();
    for name in ["vizdoom.pk3", "freedoom2.wad", "scenarios"] {
        std::os::unix::fs::symlink(real.dir().join(name), dir.path().join(name)).unwrap();
    }
    let mut game = Game::with_runtime(Runtime::at(dir.path()).unwrap()).unwrap();
    game.load_scenario("cig").unwrap();
    game.set_mode(Mode::Player).unwrap();
    game.set_screen_resolution(ScreenResolution::Res160x120)
        .unwrap();
    game.add_game_args("-host 1 -deathmatch");
    game.init().unwrap();
    let err = add_bots(&mut game, 3).unwrap_err();
    assert!(matches!(err, Error::NoBots(_)), "{err}");
    assert!(err.to_string().contains("bots.cfg"), "{err}");
    assert_eq!(
        game.server_state().unwrap().players.len(),
        1,
        "nobody was added"
    );
}

#[test]
fn a_host_whose_players_never_join_times_out_without_taking_the_process_down() {
    let port = d2ah_e2e::free_port();
    let mut game = Game::new().unwrap();
    game.load_scenario("multi").unwrap();
    game.set_mode(Mode::Player).unwrap();
    let host = HostSettings {
        players: 2,
        port,
        connect_timeout_s: 30,
        ..Default::default()
    };
    host.apply(&mut game);
    game.set_timeouts(vizdoom::Timeouts {
        init: Duration::from_secs(3),
        step: Duration::from_secs(3),
    });
    let start = std::time::Instant::now();
    let err = game.init().unwrap_err();
    assert!(
        matches!(
            err,
            Error::Timeout {
                operation: "init",
                ..
            }
        ),
        "{err}"
    );
    assert!(start.elapsed() < Duration::from_secs(15));
}

/// What the fine screen's models rest on: a 320x240 frame, every other pixel of it kept, is
/// the frame a 160x120 engine renders on the same tic of the same game, up to the textures
/// it samples a fraction of a pixel over (pixel by pixel, about a tenth of the bytes differ
/// by more than 16). Measured on 4x4 blocks, as the policy's squeezed input sees them, the
/// two differ by about a hundredth of the byte range at most, a fraction of what one
/// step's turn moves.
#[test]
fn every_other_pixel_of_a_320x240_frame_is_the_160x120_frame() {
    let map = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/train/train01.wad");
    let start = |resolution| {
        let mut game = Game::new().expect("runtime from make setup");
        game.set_doom_scenario_path(&map).unwrap();
        game.set_doom_map("map01").unwrap();
        game.set_screen_resolution(resolution).unwrap();
        game.set_screen_format(ScreenFormat::Rgb24).unwrap();
        game.set_available_buttons(&[Button::TurnLeft]).unwrap();
        game.set_window_visible(false).unwrap();
        game.set_seed(7).unwrap();
        game.init().unwrap();
        game.new_episode().unwrap();
        game
    };
    let mut coarse = start(ScreenResolution::Res160x120);
    let mut fine = start(ScreenResolution::Res320x240);
    // How far apart two 160x120 RGB frames are as the squeezed input sees them: the mean
    // absolute difference of their 4x4 blocks' means, over the bytes' 255.
    let blocks = |frame: &[u8]| -> Vec<f64> {
        let mut means = vec![0.0; 40 * 30 * 3];
        for (i, &v) in frame.iter().enumerate() {
            let (pixel, c) = (i / 3, i % 3);
            let (x, y) = (pixel % 160, pixel / 160);
            means[((y / 4) * 40 + x / 4) * 3 + c] += f64::from(v) / 16.0;
        }
        means
    };
    let apart = |a: &[u8], b: &[u8]| {
        let (a, b) = (blocks(a), blocks(b));
        a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f64>() / (a.len() as f64 * 255.0)
    };
    let (mut same_tic, mut next_step) = (Vec::new(), Vec::new());
    let mut before: Option<Vec<u8>> = None;
    for _ in 0..12 {
        let native = coarse.state().unwrap().unwrap().screen.to_vec();
        let fine_frame = fine.state().unwrap().unwrap().screen.to_vec();
        let kept = d2ah_agent::obs::subsampled(&fine_frame, 320, 3, 2);
        assert_eq!(kept.len(), native.len());
        same_tic.push(apart(&native, &kept));
        if let Some(before) = &before {
            next_step.push(apart(before, &kept));
        }
        before = Some(native);
        coarse.make_action(&[1.0], 4).unwrap();
        fine.make_action(&[1.0], 4).unwrap();
    }
    let median = |xs: &[f64]| {
        let mut xs = xs.to_vec();
        xs.sort_by(f64::total_cmp);
        xs[xs.len() / 2]
    };
    let worst = same_tic.iter().copied().fold(0.0, f64::max);
    println!("apart on the same tic, worst {worst:.4}: {same_tic:.4?}");
    println!("apart a step later: {next_step:.4?}");
    assert!(worst < 0.02, "the same tic differs: {same_tic:?}");
    assert!(
        median(&next_step) > 4.0 * median(&same_tic),
        "the renders of one tic differ as much as a step apart: {same_tic:?} {next_step:?}"
    );
}
