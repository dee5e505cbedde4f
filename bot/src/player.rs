//! `d2ah-bot play`: one bot in one game, local or joined to a host, until the match or
//! the episodes end.
use crate::brain::{Brain, Decision, Sampling, StyleChoice};
use crate::policy::Policy;
use crate::report::mean_and_spread;
use crate::setup::{pixel_game, use_map, MapRef, Timing};
use crate::{BotError, Result};
use d2ah_agent::contract::{AUX_HEADS, ENEMY_COLUMNS};
use d2ah_agent::masks::FIELD_OF_VIEW_DEGREES;
use d2ah_agent::obs::{Hud, ScreenReader, SCREEN_LEN};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;
use vizdoom::multiplayer::{add_bots, FragLog, HostSettings, JoinSettings};
use vizdoom::{Game, Timeouts};

/// Where the bot plays.
#[derive(Debug, Clone, PartialEq)]
pub enum Arena {
    /// Join a host at this address, loading the WAD the host plays: ZDoom sends no maps
    /// over the network, and a player without the host's WAD plays the IWAD's level of
    /// that name while the others play the host's (its game ended after about 500 tics).
    Join {
        host: String,
        port: u16,
        map: MapRef,
    },
    /// Host a local deathmatch on `map` against `bots` built-in bots.
    Deathmatch {
        map: MapRef,
        bots: usize,
        timelimit_minutes: f64,
        respawn_delay_s: u32,
    },
    /// Play `episodes` episodes of a single-player scenario (`.cfg`).
    Scenario { config: PathBuf, episodes: usize },
}

#[derive(Debug, Clone, PartialEq)]
pub struct PlayConfig {
    pub model: PathBuf,
    pub arena: Arena,
    pub name: String,
    pub colorset: u32,
    pub timing: Timing,
    /// Tics per decision; the model card's frame skip by default.
    pub frame_skip: Option<u32>,
    /// The logit above which an enemy column counts as an enemy (the model card's if
    /// `None`).
    pub enemy_threshold: Option<f32>,
    pub sampling: Sampling,
    pub seed: Option<u32>,
    /// Seconds a join may wait for the host and a step for the peers.
    pub join_timeout_s: u64,
    pub step_timeout_s: u64,
    /// The rule-based action masks at play time.
    pub masks: bool,
    pub style: StyleChoice,
    /// A CSV of every decision ([`Trace`]), for looking into how the bot plays.
    pub trace: Option<PathBuf>,
}

/// The bot's score: frags = kills - suicides, as the competition counted.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Score {
    pub name: String,
    pub frags: i64,
    pub kills: u32,
    pub suicides: u32,
    pub deaths: u32,
    /// The engine's own frag counter, as a cross-check of the obituary count.
    pub engine_frags: i64,
    /// Single-player scenarios: return of each episode.
    pub episode_returns: Vec<f64>,
    pub decisions: u64,
}

impl Score {
    /// One line of a match's score: `NAME: frags F kills K suicides S deaths D`.
    pub fn tally(&self) -> String {
        format!(
            "{}: frags {} kills {} suicides {} deaths {}",
            self.name, self.frags, self.kills, self.suicides, self.deaths
        )
    }

    pub fn mean_return(&self) -> Option<f64> {
        mean_and_spread(&self.episode_returns).map(|(mean, _)| mean)
    }

    pub fn std_return(&self) -> Option<f64> {
        mean_and_spread(&self.episode_returns).map(|(_, spread)| spread)
    }
}

fn start(config: &PlayConfig, brain: &Brain) -> Result<Game> {
    let card = brain.policy().card();
    let scenario = match &config.arena {
        Arena::Scenario { config, .. } => Some(config.as_path()),
        _ => None,
    };
    let mut game = pixel_game(card, scenario, config.timing, brain.style().run)?;
    if let Some(seed) = config.seed {
        game.set_seed(seed)?;
    }
    let step = Duration::from_secs(config.step_timeout_s);
    match &config.arena {
        Arena::Join { host, port, map } => {
            let join = JoinSettings {
                host: host.clone(),
                port: *port,
                name: config.name.clone(),
                colorset: config.colorset,
            };
            join_host(&mut game, &join, map, config.join_timeout_s, step)?;
        }
        Arena::Deathmatch {
            map,
            bots,
            timelimit_minutes,
            respawn_delay_s,
        } => {
            use_map(&mut game, map)?;
            let host = HostSettings {
                players: 1,
                spectator: false,
                timelimit_minutes: *timelimit_minutes,
                respawn_delay_s: *respawn_delay_s,
                port: crate::local_port(),
                ..Default::default()
            };
            host.apply(&mut game);
            game.add_game_args(&format!(
                "+name {} +colorset {}",
                config.name, config.colorset
            ));
            game.set_timeouts(Timeouts {
                init: Duration::from_secs(60),
                step,
            });
            game.init()?;
            add_bots(&mut game, *bots)?;
        }
        Arena::Scenario { .. } => {
            game.set_timeouts(Timeouts {
                init: Duration::from_secs(60),
                step,
            });
            game.init()?;
        }
    }
    Ok(game)
}

/// Starts `game` joined to the host `join` names, on the host's WAD `map`: an init that
/// times out or whose engine gives up is an unreachable host, said so.
pub fn join_host(
    game: &mut Game,
    join: &JoinSettings,
    map: &MapRef,
    join_timeout_s: u64,
    step: Duration,
) -> Result<()> {
    use_map(game, map)?;
    join.apply(game)?;
    game.set_timeouts(Timeouts {
        init: Duration::from_secs(join_timeout_s),
        step,
    });
    game.init().map_err(|e| match e {
        vizdoom::Error::Timeout { .. } | vizdoom::Error::EngineExited(_) => BotError::Unreachable {
            address: format!("{}:{}", join.host, join.port),
            why: "no host answered, or it is full or already playing".into(),
        },
        other => other.into(),
    })?;
    Ok(())
}

/// What picks the buttons on each step a player is alive: `play`'s pixels-only [`Brain`],
/// or any other player [`play_out`] can drive (the trainer's privileged demonstrator).
pub trait Controller {
    /// The buttons for `state`, a step on which the player is alive.
    fn act(&mut self, state: &vizdoom::State) -> Result<Vec<f64>>;
    /// A new life or episode begins: forget what the last one saw.
    fn reset(&mut self);
}

/// How long [`play_out`] plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Length {
    /// A multiplayer game, to its end; scored by its obituaries.
    Match,
    /// This many episodes of a single-player scenario; scored by their returns.
    Episodes(usize),
}

/// Steps a started `game` with `controller`, `frame_skip` tics a decision, for `length`,
/// and scores the player `name`. The game is left open.
pub fn play_out(
    game: &mut Game,
    controller: &mut impl Controller,
    name: &str,
    length: Length,
    frame_skip: u32,
) -> Result<Score> {
    let multiplayer = length == Length::Match;
    let mut log = FragLog::default();
    let mut players: Vec<vizdoom::PlayerSlot> = Vec::new();
    let mut score = Score {
        name: name.to_string(),
        ..Score::default()
    };
    loop {
        if game.is_episode_finished()? {
            match length {
                Length::Match => break,
                Length::Episodes(episodes) => {
                    score.episode_returns.push(game.total_reward()?);
                    if score.episode_returns.len() >= episodes {
                        break;
                    }
                    game.new_episode()?;
                    controller.reset();
                    continue;
                }
            }
        }
        let dead = game.is_player_dead()?;
        let mut buttons = None;
        if let Some(state) = game.state()? {
            // Read while dead too: the obituary of our own death, and of a kill by a rocket
            // still in flight, is shown while we wait to respawn (10 s in the competition's
            // settings), and would be gone by the time we are back.
            let notes = state.notifications.clone().into_owned();
            if !dead {
                buttons = Some(controller.act(&state)?);
            }
            if multiplayer {
                // Names change as players join, frag counts as they score; read them only
                // when there is news.
                if !notes.is_empty() {
                    players = game.server_state()?.players;
                }
                log.record(&notes, &players);
            }
        }
        if dead {
            game.respawn_player()?;
            controller.reset();
            continue;
        }
        let Some(buttons) = buttons else { continue };
        game.make_action(&buttons, frame_skip)?;
        score.decisions += 1;
    }
    if multiplayer {
        let record = log.get(name);
        score.kills = record.kills;
        score.suicides = record.suicides;
        score.deaths = record.deaths;
        score.frags = record.frags();
        score.engine_frags = game.game_variable(vizdoom::GameVariable::Fragcount)? as i64;
    }
    Ok(score)
}

/// The bot as a [`Controller`]: the screen as the model takes it, the HUD, the brain's
/// decision, and the decision traced when asked.
struct PixelPlayer {
    brain: Brain,
    screen: Vec<f32>,
    fine: Vec<f32>,
    /// Reads the model's screens as its card says.
    reader: ScreenReader,
    trace: Option<Trace>,
}

impl Controller for PixelPlayer {
    fn act(&mut self, state: &vizdoom::State) -> Result<Vec<f64>> {
        self.reader
            .read(state.screen, &mut self.screen, &mut self.fine)?;
        let hud = Hud::from_values(state.game_variables)?;
        let decision = self
            .brain
            .decide(&self.screen, &self.fine, &hud.features(), hud)?;
        if let Some(trace) = &mut self.trace {
            trace.write(state.tic, &hud, &decision)?;
        }
        Ok(decision.buttons)
    }

    fn reset(&mut self) {
        self.brain.reset();
    }
}

/// Plays until the match ends (multiplayer) or the episodes are done, and scores it.
pub fn play(config: &PlayConfig) -> Result<Score> {
    let policy = Policy::load(&config.model)?;
    let mut brain = Brain::new(policy, config.sampling, config.masks);
    let frame_skip = config
        .frame_skip
        .unwrap_or(brain.policy().card().inputs.frame_skip)
        .max(1);
    brain.set_frame_skip(frame_skip);
    brain.set_style(config.style.over(brain.style()));
    if let Some(logit) = config.enemy_threshold {
        brain.set_enemy_threshold(logit);
    }
    // Before the engine starts, so an unwritable path fails at once.
    let trace = match &config.trace {
        Some(path) => Some(Trace::create(path, brain.policy())?),
        None => None,
    };
    let mut game = start(config, &brain)?;
    let length = match config.arena {
        Arena::Scenario { episodes, .. } => Length::Episodes(episodes),
        _ => Length::Match,
    };
    let reader = ScreenReader::new(
        &brain.policy().card().inputs.screen_source,
        game.screen_format()?,
    );
    let mut player = PixelPlayer {
        fine: vec![0f32; reader.fine_len()],
        reader,
        brain,
        screen: vec![0f32; SCREEN_LEN],
        trace,
    };
    let score = play_out(&mut game, &mut player, &config.name, length, frame_skip)?;
    game.close()?;
    if let Some(trace) = player.trace {
        trace.finish()?;
    }
    Ok(score)
}

/// Decisions as CSV rows:
/// `tic,health,weapon_in_hand,ammo,worker,p_<aux head>...,<sub-space>...,view_change,sighted`
/// with the slot and ammunition of the weapon in hand as the HUD shows them, the name of the
/// choice taken in each sub-space, the stall watch's measure of how much the view changed
/// (`inf` until it has a view a second old) and whether the heads saw an enemy on the
/// decision itself ([`Decision::sighted`], 0 or 1); then, for a model with resource columns,
/// `pickup_degrees`, where the heads see the pickup nearest the crosshair (negative: left;
/// empty for none).
pub struct Trace {
    path: PathBuf,
    out: std::io::LineWriter<std::fs::File>,
    space: d2ah_agent::actions::ActionSpace,
    resource_columns: bool,
}

impl Trace {
    /// A trace of a model's decisions, with a column per aux head (the enemy columns too,
    /// when it has them).
    pub fn create(path: &std::path::Path, policy: &crate::policy::Policy) -> Result<Trace> {
        let card = policy.card();
        let file = std::fs::File::create(path).map_err(|source| BotError::Trace {
            path: path.to_path_buf(),
            source,
        })?;
        let mut trace = Trace {
            path: path.to_path_buf(),
            out: std::io::LineWriter::new(file),
            space: card.action_space.clone(),
            resource_columns: policy.resource_columns(),
        };
        let mut header = vec![
            "tic".to_string(),
            "health".into(),
            "weapon_in_hand".into(),
            "ammo".into(),
            "worker".into(),
        ];
        header.extend(AUX_HEADS.iter().map(|head| format!("p_{}", head.name())));
        if policy.enemy_columns() {
            header.extend((0..ENEMY_COLUMNS).map(|c| format!("p_enemy_column{c}")));
        }
        header.extend(trace.space.sub_spaces.iter().map(|sub| sub.name.clone()));
        header.push("view_change".into());
        header.push("sighted".into());
        if trace.resource_columns {
            header.push("pickup_degrees".into());
        }
        trace.line(&header.join(","))?;
        Ok(trace)
    }

    fn line(&mut self, text: &str) -> Result<()> {
        use std::io::Write;
        writeln!(self.out, "{text}").map_err(|source| self.failed(source))
    }

    pub fn write(&mut self, tic: u32, hud: &Hud, decision: &Decision) -> Result<()> {
        let mut row = vec![
            tic.to_string(),
            hud.health.to_string(),
            hud.selected_weapon.to_string(),
            hud.selected_weapon_ammo.to_string(),
            decision.worker.name().to_string(),
        ];
        row.extend(decision.aux_probabilities.iter().map(|p| format!("{p:.3}")));
        row.extend(
            self.space
                .sub_spaces
                .iter()
                .zip(&decision.joint)
                .map(|(sub, &i)| sub.choices[i].name.clone()),
        );
        row.push(format!("{:.4}", decision.view_change));
        row.push(u8::from(decision.sighted).to_string());
        if self.resource_columns {
            // Empty when the heads see no pickup.
            let bearing = decision.seen.resources.first().map(|s| s.bearing);
            row.push(bearing.map_or(String::new(), |b| {
                format!("{:.1}", b * FIELD_OF_VIEW_DEGREES)
            }));
        }
        self.line(&row.join(","))
    }

    pub fn finish(mut self) -> Result<()> {
        use std::io::Write;
        self.out.flush().map_err(|source| self.failed(source))
    }

    fn failed(&self, source: std::io::Error) -> BotError {
        BotError::Trace {
            path: self.path.clone(),
            source,
        }
    }
}
