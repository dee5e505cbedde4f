//! Engine settings for a bot that plays from pixels only.
//!
//! There is deliberately no way here to turn on the depth, labels or automap buffers:
//! whatever a config file says, they are switched off before the engine starts.
use crate::{BotError, Result};
use d2ah_agent::contract::ModelCard;
use d2ah_agent::obs::HUD_VARIABLES;
use std::path::{Path, PathBuf};
use vizdoom::multiplayer::notification_tics;
use vizdoom::{Game, Mode, Runtime, ScreenFormat, ScreenResolution};

/// A map to play: a WAD (a path, or a standard scenario WAD such as `cig.wad`) and a map
/// lump inside it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapRef {
    pub wad: PathBuf,
    pub map: String,
}

impl MapRef {
    /// Parses `WAD[:MAPNN]` (map01 when no map is given).
    pub fn parse(text: &str, runtime: &Runtime) -> Result<MapRef> {
        let (wad, map) = match text.rsplit_once(':') {
            Some((wad, map)) if !map.contains('/') => (wad, map.to_ascii_lowercase()),
            _ => (text, "map01".to_string()),
        };
        let direct = PathBuf::from(wad);
        let path = if direct.exists() {
            direct
        } else {
            let scenario = runtime.dir().join("scenarios").join(wad);
            if !scenario.exists() {
                return Err(BotError::Map(format!(
                    "no WAD {wad:?}: not a file and not a standard scenario in {}",
                    runtime.dir().join("scenarios").display()
                )));
            }
            scenario
        };
        Ok(MapRef { wad: path, map })
    }

    /// The `WAD:MAPNN` argument that names this map to `--map`.
    pub fn arg(&self) -> String {
        format!("{}:{}", self.wad.display(), self.map)
    }

    /// `name.wad:map01`, for reports.
    pub fn label(&self) -> String {
        let name = self
            .wad
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("{name}:{}", self.map)
    }
}

/// Sync (lock-step, faster than real time) or async (35 tics/s, as in the competition).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    Sync,
    Async,
}

impl Timing {
    pub fn player_mode(self) -> Mode {
        match self {
            Timing::Sync => Mode::Player,
            Timing::Async => Mode::AsyncPlayer,
        }
    }
}

/// `--sync` / `--async` on the command line.
#[derive(clap::Args, Clone, Copy)]
pub struct TimingArgs {
    /// Lock-step: as fast as every player can go (default).
    #[arg(long, conflicts_with = "async_")]
    sync: bool,
    /// Real time, 35 tics per second, as in the competition.
    #[arg(long = "async", id = "async_")]
    async_: bool,
}

impl TimingArgs {
    pub fn timing(self) -> Timing {
        if self.async_ {
            Timing::Async
        } else {
            Timing::Sync
        }
    }
}

/// A game configured as the model was trained: its screen source, its buttons, the HUD
/// variables, and no privileged buffers; running (`cl_run`) or walking as `run` says.
/// `config` is a `.cfg` to start from (scenario, rewards, timeout); the model's settings
/// override its screen and buttons.
pub fn pixel_game(
    card: &ModelCard,
    config: Option<&Path>,
    timing: Timing,
    run: bool,
) -> Result<Game> {
    let mut game = Game::new()?;
    if let Some(config) = config {
        game.load_config(config)?;
    }
    let source = &card.inputs.screen_source;
    // A model with a fine screen has the engine render finer than its source.
    let [width, height] = source.engine_size();
    let resolution = ScreenResolution::from_size(width, height).ok_or_else(|| {
        BotError::Contract(format!("the engine has no {width}x{height} resolution"))
    })?;
    let format = ScreenFormat::from_name(&source.format)
        .ok_or_else(|| BotError::Contract(format!("unknown screen format {}", source.format)))?;
    game.set_screen_resolution(resolution)?;
    game.set_screen_format(format)?;
    game.set_available_buttons(&card.action_space.buttons())?;
    game.set_available_game_variables(&HUD_VARIABLES)?;
    game.set_mode(timing.player_mode())?;
    game.set_window_visible(false)?;
    // The same picture in training and at play: no HUD (its numbers come as the `hud`
    // input), the crosshair shown, the weapon as the card says, no clutter.
    game.set_render_hud(false)?;
    game.set_render_crosshair(true)?;
    game.set_render_weapon(source.weapon)?;
    game.set_render_decals(false)?;
    game.set_render_particles(false)?;
    game.set_render_messages(false)?;
    // Obituaries are on-screen messages a human reads too; they give the bot its score.
    game.set_notifications_buffer(true, notification_tics(card.inputs.frame_skip))?;
    // Always said: the engine keeps cl_run in the working directory's _vizdoom.ini, so a
    // game that ran would make the next one there run too.
    game.add_game_args(&format!("+cl_run {}", u8::from(run)));
    forbid_privileged(&mut game)?;
    Ok(game)
}

/// Turns off every buffer a human player does not see.
fn forbid_privileged(game: &mut Game) -> Result<()> {
    game.set_depth_buffer_enabled(false)?;
    game.set_labels_buffer_enabled(false)?;
    game.set_automap_buffer_enabled(false)?;
    game.set_objects_info_enabled(false)?;
    Ok(())
}

/// Selects a map of a WAD for the next `init`.
pub fn use_map(game: &mut Game, map: &MapRef) -> Result<()> {
    game.set_doom_scenario_path(&map.wad)?;
    game.set_doom_map(&map.map)?;
    Ok(())
}
