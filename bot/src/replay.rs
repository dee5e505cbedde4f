//! `d2ah-bot replay`: plays back a recorded demo on its map, in a window or into a GIF.
//!
//! Demos come from `d2ah-bot host --record DIR` (and `match --record DIR`): the spectating
//! host records the whole match, and a `DEMO.json` beside the `.lmp` says which WAD and
//! map it was played on and who held which player number ([`DemoInfo`]).
use crate::host::DemoInfo;
use crate::setup::{use_map, MapRef};
use crate::{BotError, Result};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use std::path::Path;
use std::time::Duration;
use vizdoom::{Game, Mode, Runtime, ScreenFormat, ScreenResolution, Timeouts};

/// Game tics per second.
const TICRATE: u32 = 35;

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Seen through this player's eyes (the engine's player number, 1-based; in demos
    /// recorded by `d2ah-bot host`, 1 is the spectating host).
    pub player: u32,
    /// Keep one frame in `every` tics of the GIF.
    pub every: u32,
    /// The GIF's first frame is taken at this tic.
    pub first_tic: u32,
    /// Stop after this many tics (the whole demo when `None`).
    pub max_tics: Option<u32>,
    pub window: bool,
}

/// What a replay found out about a demo before playing it.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayTarget {
    pub map: MapRef,
    pub player: u32,
    /// The name of that player, when the demo's sidecar knows it.
    pub name: Option<String>,
}

/// Picks the map and the player of a replay: what the caller gave, else what the demo's
/// sidecar says (the first player who is not the host), else cig.wad:map01 and player 1.
pub fn target(
    demo: &Path,
    map: Option<&str>,
    player: Option<u32>,
    runtime: &Runtime,
) -> Result<ReplayTarget> {
    let info = DemoInfo::read(demo)?;
    let map = match (map, &info) {
        (Some(text), _) => MapRef::parse(text, runtime)?,
        (None, Some(info)) => {
            if !info.wad.exists() {
                return Err(BotError::Replay(format!(
                    "{} was recorded on {}, which is not there any more: give --map",
                    demo.display(),
                    info.wad.display()
                )));
            }
            MapRef {
                wad: info.wad.clone(),
                map: info.map.clone(),
            }
        }
        (None, None) => MapRef::parse("cig.wad:map01", runtime)?,
    };
    let players = info.as_ref().map(|i| i.players.as_slice()).unwrap_or(&[]);
    let player = player
        .or_else(|| {
            players
                .iter()
                .find(|p| p.name != crate::host::HOST_NAME)
                .map(|p| p.number)
        })
        .unwrap_or(1);
    let name = players
        .iter()
        .find(|p| p.number == player)
        .map(|p| p.name.clone());
    Ok(ReplayTarget { map, player, name })
}

/// Replays `demo` on `map`; with `gif`, writes the frames as an animated GIF. Returns the
/// tics played.
pub fn replay(demo: &Path, map: &MapRef, gif: Option<&Path>, config: &ReplayConfig) -> Result<u32> {
    if !demo.is_file() {
        return Err(BotError::Replay(format!("no demo file {}", demo.display())));
    }
    if config.player == 0 {
        return Err(BotError::Replay("players are numbered from 1".into()));
    }
    let mut game = Game::new()?;
    game.load_scenario("multi")?;
    use_map(&mut game, map)?;
    // The engine starts the map before the demo takes over: as a deathmatch, so that a map
    // with deathmatch starts only (cig.wad) does not stop it with "No player 1 start".
    game.add_game_args("-deathmatch");
    game.set_mode(Mode::Player)?;
    game.set_screen_resolution(ScreenResolution::Res320x240)?;
    game.set_screen_format(ScreenFormat::Rgb24)?;
    game.set_render_hud(true)?;
    game.set_window_visible(config.window)?;
    game.set_timeouts(Timeouts {
        init: Duration::from_secs(60),
        step: Duration::from_secs(30),
    });
    game.init()?;
    game.replay_episode(demo, config.player)?;
    let (width, height, channels) = game.screen_shape()?;
    if channels != 3 {
        return Err(BotError::Replay(format!(
            "expected an RGB screen, the engine gives {channels} channels"
        )));
    }
    let every = config.every.max(1);
    let mut frames = Vec::new();
    let mut tics = 0;
    while !game.is_episode_finished()? && config.max_tics.is_none_or(|m| tics < m) {
        if gif.is_some() && tics >= config.first_tic && tics % every == 0 {
            if let Some(state) = game.state()? {
                frames.push(rgba(state.screen, width as u32, height as u32)?);
            }
        }
        game.advance_action(1, true)?;
        tics += 1;
    }
    game.close()?;
    if let Some(path) = gif {
        if frames.is_empty() {
            return Err(BotError::Replay(format!(
                "{} has no frames to draw",
                demo.display()
            )));
        }
        write_gif(path, frames, every)?;
    }
    Ok(tics)
}

fn rgba(rgb: &[u8], width: u32, height: u32) -> Result<RgbaImage> {
    let want = width as usize * height as usize * 3;
    if rgb.len() < want {
        return Err(BotError::Replay(format!(
            "screen has {} bytes, {width}x{height} RGB needs {want}",
            rgb.len()
        )));
    }
    let mut out = RgbaImage::new(width, height);
    for (px, src) in out.pixels_mut().zip(rgb.chunks_exact(3)) {
        *px = image::Rgba([src[0], src[1], src[2], 255]);
    }
    Ok(out)
}

/// Writes frames taken every `every` tics at the game's 35 tics per second.
pub fn write_gif(path: &Path, frames: Vec<RgbaImage>, every: u32) -> Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut encoder = GifEncoder::new_with_speed(file, 10);
    encoder
        .set_repeat(Repeat::Infinite)
        .map_err(|e| BotError::Replay(e.to_string()))?;
    let delay = Delay::from_numer_denom_ms(1000 * every.max(1), TICRATE);
    encoder
        .encode_frames(
            frames
                .into_iter()
                .map(|f| Frame::from_parts(f, 0, 0, delay)),
        )
        .map_err(|e| BotError::Replay(format!("writing {}: {e}", path.display())))
}
