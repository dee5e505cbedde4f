//! A multiplayer peer for the end-to-end tests, in its own process:
//!   e2e-peer host PORT JOINING TIMELIMIT_MIN STEP_TIMEOUT_S [BOTS]
//!   e2e-peer join PORT NAME STEP_TIMEOUT_S
//! It plays random moves until the match ends, then prints one JSON line with every
//! player's frags as this peer's server state sees them. Exit codes: 0 done, 2 engine
//! error, 3 timeout (a peer stalled).
use std::time::Duration;
use vizdoom::multiplayer::{add_bots, HostSettings, JoinSettings};
use vizdoom::{Error, Game, Mode, ScreenResolution, Timeouts};

fn run(args: &[String]) -> vizdoom::Result<String> {
    let mut game = Game::new()?;
    game.load_scenario("multi")?;
    game.set_mode(Mode::Player)?;
    game.set_window_visible(false)?;
    game.set_screen_resolution(ScreenResolution::Res160x120)?;
    let step_timeout = |s: &str| Duration::from_secs_f64(s.parse().expect("step timeout seconds"));
    let bots = match args[0].as_str() {
        "host" => {
            let host = HostSettings {
                players: args[2].parse::<u32>().expect("joining players") + 1,
                port: args[1].parse().expect("port"),
                timelimit_minutes: args[3].parse().expect("timelimit"),
                spectator: false,
                respawn_delay_s: 1,
                connect_timeout_s: 30,
                ..Default::default()
            };
            host.apply(&mut game);
            game.add_game_args("+name Host +colorset 0");
            game.set_timeouts(Timeouts {
                init: host.init_timeout(),
                step: step_timeout(&args[4]),
            });
            args.get(5).map(|b| b.parse().expect("bots")).unwrap_or(0)
        }
        "join" => {
            let join = JoinSettings {
                host: "127.0.0.1".into(),
                port: args[1].parse().expect("port"),
                name: args[2].clone(),
                colorset: 3,
            };
            join.apply(&mut game)?;
            game.set_timeouts(Timeouts {
                init: Duration::from_secs(30),
                step: step_timeout(&args[3]),
            });
            0
        }
        other => panic!("unknown role {other}"),
    };
    game.init()?;
    println!("ready {}", game.engine_pid().unwrap_or(0));
    if bots > 0 {
        add_bots(&mut game, bots)?;
    }
    let buttons = game.available_buttons()?.len();
    let mut step = 0usize;
    while !game.is_episode_finished()? {
        if game.is_player_dead()? {
            game.respawn_player()?;
            continue;
        }
        let mut action = vec![0.0; buttons];
        action[step % 7] = 1.0;
        game.make_action(&action, 4)?;
        step += 1;
    }
    let state = game.server_state()?;
    let frags: serde_json::Map<String, serde_json::Value> = state
        .players
        .iter()
        .map(|p| (p.name.clone(), p.frags.into()))
        .collect();
    Ok(serde_json::Value::Object(frags).to_string())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(line) => println!("{line}"),
        Err(e @ Error::Timeout { .. }) => {
            println!("timeout: {e}");
            std::process::exit(3);
        }
        Err(e) => {
            println!("error: {e}");
            std::process::exit(2);
        }
    }
}
