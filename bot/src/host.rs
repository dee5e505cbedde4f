//! `d2ah-bot host`: a spectator host with the competition's settings. It waits for its
//! players, adds built-in bots, runs to the time limit and records every player's kills,
//! suicides and deaths from the obituaries it sees.
use crate::report::PlayerRow;
use crate::setup::{use_map, MapRef, Timing};
use crate::Result;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;
use vizdoom::multiplayer::{add_bots, FragLog, HostSettings};
use vizdoom::{Game, Timeouts};

/// The host's own name; it watches and is left out of the results.
pub const HOST_NAME: &str = "_host";

#[derive(Debug, Clone, PartialEq)]
pub struct HostConfig {
    pub map: MapRef,
    /// Players that join over the network.
    pub players: u32,
    pub bots: usize,
    pub timelimit_minutes: f64,
    pub port: u16,
    pub timing: Timing,
    /// Seconds to wait for every player to join.
    pub join_timeout_s: u32,
    /// Seconds a step may stall (a peer that died) before the match is called off.
    pub step_timeout_s: u64,
    /// Write a demo of the match into this folder.
    pub record: Option<PathBuf>,
    pub seed: Option<u32>,
}

/// How a hosted match ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchStatus {
    /// Ran to the time limit.
    Completed,
    /// Not every player joined in time: nothing was played.
    NotStarted,
    /// A peer stopped answering (crashed or killed) and the match was called off; the
    /// rows hold what was played until then.
    Aborted,
}

/// What the host saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostedMatch {
    pub map: String,
    pub seed: Option<u32>,
    pub status: MatchStatus,
    pub detail: String,
    /// Game tics played, and the tics of the full time limit.
    pub tics: u32,
    pub timelimit_tics: u32,
    pub players: Vec<PlayerRow>,
    pub demo: Option<PathBuf>,
}

/// Runs a match; `progress(tic, total)` is called as it goes.
pub fn host(config: &HostConfig, mut progress: impl FnMut(u32, u32)) -> Result<HostedMatch> {
    let timelimit_tics = (config.timelimit_minutes * 60.0 * 35.0).round() as u32;
    let mut result = HostedMatch {
        map: config.map.label(),
        seed: config.seed,
        status: MatchStatus::NotStarted,
        detail: String::new(),
        tics: 0,
        timelimit_tics,
        players: Vec::new(),
        demo: None,
    };
    let mut game = Game::new()?;
    game.load_scenario("multi")?;
    use_map(&mut game, &config.map)?;
    game.set_mode(config.timing.player_mode())?;
    game.set_window_visible(false)?;
    game.set_screen_resolution(vizdoom::ScreenResolution::Res160x120)?;
    game.set_notifications_buffer(true, 1)?;
    if let Some(seed) = config.seed {
        game.set_seed(seed)?;
    }
    let settings = HostSettings {
        players: config.players,
        port: config.port,
        timelimit_minutes: config.timelimit_minutes,
        spectator: true,
        connect_timeout_s: config.join_timeout_s,
        ..Default::default()
    };
    settings.apply(&mut game);
    game.add_game_args(&format!("+name {HOST_NAME}"));
    if let Some(dir) = &config.record {
        std::fs::create_dir_all(dir)?;
        let demo = dir.join(format!(
            "{}-seed{}.lmp",
            config.map.label().replace([':', '.'], "_"),
            config.seed.unwrap_or(0)
        ));
        game.add_game_args(&format!("-record {}", demo.display()));
        result.demo = Some(demo);
    }
    game.set_timeouts(Timeouts {
        init: settings.init_timeout(),
        step: Duration::from_secs(config.step_timeout_s),
    });
    if let Err(e) = game.init() {
        result.detail = format!(
            "players did not all join within {} s: {e}",
            config.join_timeout_s
        );
        return Ok(result);
    }
    add_bots(&mut game, config.bots)?;

    let mut log = FragLog::default();
    // Everyone seen in the match, including players who left before its end.
    let mut seen: Vec<String> = Vec::new();
    let mut names: Vec<String> = game
        .server_state()?
        .players
        .into_iter()
        .map(|p| p.name)
        .collect();
    remember(&mut seen, &names);
    let outcome = (|| -> Result<()> {
        while !game.is_episode_finished()? {
            game.advance_action(1, true)?;
            let Some(state) = game.state()? else { break };
            let tic = state.tic;
            let notes = state.notifications.into_owned();
            if !notes.is_empty() {
                names = game
                    .server_state()?
                    .players
                    .into_iter()
                    .map(|p| p.name)
                    .collect();
                remember(&mut seen, &names);
                log.record(&notes, &names);
            }
            result.tics = tic;
            if tic % 35 == 0 {
                progress(tic, timelimit_tics);
            }
        }
        Ok(())
    })();
    result.status = match &outcome {
        Ok(()) => MatchStatus::Completed,
        Err(e) => {
            result.detail = format!("called off: {e}");
            MatchStatus::Aborted
        }
    };
    // After an abort the engine is gone: the names seen while it ran are all there is.
    if outcome.is_ok() {
        names = game
            .server_state()?
            .players
            .into_iter()
            .map(|p| p.name)
            .collect();
        remember(&mut seen, &names);
    }
    result.players = seen
        .iter()
        .filter(|n| n.as_str() != HOST_NAME)
        .map(|name| PlayerRow::from_record(name, &log.get(name)))
        .collect();
    progress(result.tics, timelimit_tics);
    Ok(result)
}

fn remember(seen: &mut Vec<String>, names: &[String]) {
    for name in names {
        if !seen.contains(name) {
            seen.push(name.clone());
        }
    }
}
