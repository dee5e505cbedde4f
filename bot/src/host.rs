//! `d2ah-bot host`: a spectator host with the competition's settings. It waits for its
//! players, adds built-in bots, runs to the time limit and records every player's kills,
//! suicides and deaths from the obituaries it sees.
use crate::report::PlayerRow;
use crate::setup::{use_map, MapRef, Timing};
use crate::Result;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;
use vizdoom::multiplayer::{add_bots, notification_tics, FragLog, HostSettings};
use vizdoom::{Game, PlayerSlot, Timeouts};

/// The host's own name; it watches and is left out of the results.
pub const HOST_NAME: &str = "_host";

/// How long before the end of a match a player may be gone and still count as having
/// played it out: the host looks once a game second, and players quit on the last tic.
const LEAVE_GRACE_TICS: u32 = 3 * 35;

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
    /// Hosts with `viz_nocheat 0`, so that a player may turn on the depth and labels
    /// buffers (the trainer's demonstrator does). Competition hosts forbid them, as every
    /// other match here does; our bot never turns them on either way.
    pub allow_privileged: bool,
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
    /// The engine's own frag count per player who played a completed match out (no
    /// forfeit), as the host last saw it: a cross-check of the rows' obituary count.
    #[serde(default)]
    pub engine_frags: std::collections::BTreeMap<String, i32>,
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
        engine_frags: Default::default(),
        demo: None,
    };
    let mut game = Game::new()?;
    game.load_scenario("multi")?;
    use_map(&mut game, &config.map)?;
    game.set_mode(config.timing.player_mode())?;
    game.set_window_visible(false)?;
    game.set_screen_resolution(vizdoom::ScreenResolution::Res160x120)?;
    game.set_notifications_buffer(true, notification_tics(1))?;
    if let Some(seed) = config.seed {
        game.set_seed(seed)?;
    }
    let settings = HostSettings {
        players: config.players,
        port: config.port,
        timelimit_minutes: config.timelimit_minutes,
        spectator: true,
        connect_timeout_s: config.join_timeout_s,
        nocheat: !config.allow_privileged,
        ..Default::default()
    };
    settings.apply(&mut game);
    game.add_game_args(&format!("+name {HOST_NAME}"));
    // The engine records from the first tic and writes the file when told to stop, which
    // `close` does: only a match that ends properly leaves a demo.
    let demo = match &config.record {
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            let demo = std::path::absolute(dir.join(format!(
                "{}-seed{}.lmp",
                config.map.label().replace([':', '.'], "_"),
                config.seed.unwrap_or(0)
            )))?;
            if demo
                .to_str()
                .is_none_or(|d| d.contains(char::is_whitespace))
            {
                return Err(crate::BotError::Replay(format!(
                    "the demo path must be UTF-8 without spaces (engine arguments): {}",
                    demo.display()
                )));
            }
            // A stale demo of an earlier match must not pass for this one's.
            let _ = std::fs::remove_file(&demo);
            game.add_game_args(&format!("-record {}", demo.display()));
            Some(demo)
        }
        None => None,
    };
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
    let mut seen: Vec<Seen> = Vec::new();
    // Who held each player number, for the demo's sidecar.
    let mut slots: Vec<DemoPlayer> = Vec::new();
    let mut players: Vec<PlayerSlot> = Vec::new();
    refresh(&mut game, 0, &mut players, &mut seen, &mut slots)?;
    let outcome = (|| -> Result<()> {
        while !game.is_episode_finished()? {
            game.advance_action(1, true)?;
            let Some(state) = game.state()? else { break };
            let tic = state.tic;
            let notes = state.notifications.into_owned();
            let new_second = tic % 35 == 0;
            // On news, and once a game second as well: a player who joins late, is in no
            // obituary and leaves as the match ends would otherwise never be seen.
            if !notes.is_empty() || new_second {
                refresh(&mut game, tic, &mut players, &mut seen, &mut slots)?;
            }
            log.record(&notes, &players);
            result.tics = tic;
            if new_second {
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
    // A player gone from a completed match more than a few game seconds before its end
    // left it early: a forfeit, as a crash is. (Players who stay to the end may quit on
    // its last tic, before the host's last look; after an abort nobody can tell who
    // would have stayed.)
    let left_early = |last: u32| outcome.is_ok() && last + LEAVE_GRACE_TICS < result.tics;
    // After an abort the engine is gone: the names seen while it ran are all there is.
    if outcome.is_ok() {
        refresh(&mut game, result.tics, &mut players, &mut seen, &mut slots)?;
        // From the host's last look at each player who played the match out: one who quit
        // on the last tic is already gone from the final look (a frag comes with an
        // obituary, which makes the host look, so the count is the final one).
        result.engine_frags = seen
            .iter()
            .filter(|s| s.name != HOST_NAME && !left_early(s.last_tic))
            .map(|s| (s.name.clone(), s.frags))
            .collect();
        if let Some(demo) = &demo {
            // A gentle close stops the recording, which writes the demo. (Dropping a game
            // kills its engine first, and libvizdoom then waits forever for the engine to
            // confirm the stop of a recording: never drop a recording game whose match
            // completed.)
            game.close()?;
            if demo.exists() {
                DemoInfo {
                    wad: std::path::absolute(&config.map.wad)?,
                    map: config.map.map.clone(),
                    seed: config.seed,
                    players: slots.clone(),
                }
                .write(demo)?;
                result.demo = Some(demo.clone());
            }
        }
    }
    result.players = seen
        .iter()
        .filter(|s| s.name != HOST_NAME)
        .map(|s| PlayerRow {
            forfeit: left_early(s.last_tic),
            ..PlayerRow::from_record(&s.name, &log.get(&s.name))
        })
        .collect();
    progress(result.tics, timelimit_tics);
    Ok(result)
}

/// What a replay needs to know about a demo besides the file: written beside it as
/// `DEMO.json` (the `.lmp` names the map lump, not the WAD it came from).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoInfo {
    pub wad: PathBuf,
    pub map: String,
    pub seed: Option<u32>,
    /// Who played under which number (`d2ah-bot replay --player N`); number 1 is the
    /// spectating host.
    pub players: Vec<DemoPlayer>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DemoPlayer {
    pub number: u32,
    pub name: String,
}

impl DemoInfo {
    /// The sidecar file of `demo`.
    pub fn path_for(demo: &std::path::Path) -> PathBuf {
        demo.with_extension("json")
    }

    pub fn write(&self, demo: &std::path::Path) -> Result<()> {
        crate::write_json(&Self::path_for(demo), self)
    }

    /// The sidecar of `demo`, if there is one.
    pub fn read(demo: &std::path::Path) -> Result<Option<DemoInfo>> {
        match std::fs::read_to_string(Self::path_for(demo)) {
            Ok(text) => Ok(Some(serde_json::from_str(&text)?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e.into()),
        }
    }
}

/// Reads the players in game at `tic`: their names and frag counts (for the obituaries),
/// everyone seen so far, and who holds which player number.
fn refresh(
    game: &mut Game,
    tic: u32,
    players: &mut Vec<PlayerSlot>,
    seen: &mut Vec<Seen>,
    slots: &mut Vec<DemoPlayer>,
) -> Result<()> {
    *players = game.server_state()?.players;
    for p in players.iter() {
        let number = p.slot as u32 + 1;
        if !slots.iter().any(|s| s.number == number && s.name == p.name) {
            slots.retain(|s| s.number != number);
            slots.push(DemoPlayer {
                number,
                name: p.name.clone(),
            });
        }
    }
    slots.sort_by_key(|s| s.number);
    remember(seen, players, tic);
    Ok(())
}

/// A player the host has seen in the game: at which tic last, and with what frag count.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Seen {
    name: String,
    last_tic: u32,
    frags: i32,
}

fn remember(seen: &mut Vec<Seen>, players: &[PlayerSlot], tic: u32) {
    for p in players {
        let now = Seen {
            name: p.name.clone(),
            last_tic: tic,
            frags: p.frags,
        };
        match seen.iter_mut().find(|s| s.name == p.name) {
            Some(earlier) => *earlier = now,
            None => seen.push(now),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slot(name: &str, frags: i32) -> PlayerSlot {
        PlayerSlot {
            slot: 0,
            name: name.into(),
            frags,
            afk: false,
        }
    }

    #[test]
    fn a_player_gone_from_the_last_look_keeps_the_tic_and_frags_it_was_last_seen_with() {
        let mut seen = Vec::new();
        remember(&mut seen, &[slot("Loader", 0), slot("Bot1", 1)], 35);
        remember(&mut seen, &[slot("Loader", 2), slot("Bot1", 1)], 2065);
        // Loader quit on the last tic: the host's final look has only the built-in bot.
        remember(&mut seen, &[slot("Bot1", 3)], 2100);
        let by_name = |n: &str| seen.iter().find(|s| s.name == n).unwrap().clone();
        assert_eq!(seen.len(), 2);
        assert_eq!(
            (by_name("Loader").last_tic, by_name("Loader").frags),
            (2065, 2)
        );
        assert_eq!((by_name("Bot1").last_tic, by_name("Bot1").frags), (2100, 3));
    }
}
