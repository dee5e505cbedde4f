//! `d2ah-bot replay`: plays back a recorded demo on its map, in a window or into a GIF.
use crate::setup::{use_map, MapRef};
use crate::{BotError, Result};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use std::path::Path;
use vizdoom::{Game, Mode, ScreenFormat, ScreenResolution};

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Seen through this player's eyes (1-based in multiplayer demos).
    pub player: u32,
    /// Keep one frame in `every` tics of the GIF.
    pub every: u32,
    /// Stop after this many tics (the whole demo when `None`).
    pub max_tics: Option<u32>,
    pub window: bool,
}

/// Replays `demo` on `map`; with `gif`, writes the frames as an animated GIF. Returns the
/// tics played.
pub fn replay(demo: &Path, map: &MapRef, gif: Option<&Path>, config: &ReplayConfig) -> Result<u32> {
    if !demo.exists() {
        return Err(BotError::Replay(format!("no demo file {}", demo.display())));
    }
    let mut game = Game::new()?;
    game.load_scenario("multi")?;
    use_map(&mut game, map)?;
    game.set_mode(Mode::Player)?;
    game.set_screen_resolution(ScreenResolution::Res320x240)?;
    game.set_screen_format(ScreenFormat::Rgb24)?;
    game.set_render_hud(true)?;
    game.set_window_visible(config.window)?;
    game.init()?;
    game.replay_episode(demo, config.player)?;
    let (width, height, _) = game.screen_shape()?;
    let mut frames = Vec::new();
    let mut tics = 0;
    while !game.is_episode_finished()? && config.max_tics.is_none_or(|m| tics < m) {
        if gif.is_some() && tics % config.every.max(1) == 0 {
            if let Some(state) = game.state()? {
                frames.push(rgba(state.screen, width as u32, height as u32));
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
        write_gif(path, frames, config.every)?;
    }
    Ok(tics)
}

fn rgba(rgb: &[u8], width: u32, height: u32) -> RgbaImage {
    let mut out = RgbaImage::new(width, height);
    for (px, src) in out.pixels_mut().zip(rgb.chunks_exact(3)) {
        *px = image::Rgba([src[0], src[1], src[2], 255]);
    }
    out
}

/// Writes frames taken every `every` tics at the game's 35 tics per second.
pub fn write_gif(path: &Path, frames: Vec<RgbaImage>, every: u32) -> Result<()> {
    let file = std::fs::File::create(path)?;
    let mut encoder = GifEncoder::new_with_speed(file, 10);
    encoder
        .set_repeat(Repeat::Infinite)
        .map_err(|e| BotError::Replay(e.to_string()))?;
    let delay = Delay::from_numer_denom_ms(1000 * every.max(1), 35);
    encoder
        .encode_frames(
            frames
                .into_iter()
                .map(|f| Frame::from_parts(f, 0, 0, delay)),
        )
        .map_err(|e| BotError::Replay(format!("writing {}: {e}", path.display())))
}
