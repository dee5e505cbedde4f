//! Training environments: the bot's pixel setup, plus (for D2AH) the depth and labels
//! buffers that only the trainer sees, turned into privileged perception and the
//! depth-detection target D(s)·s in each env's own thread.
use d2ah_agent::contract::{ModelCard, HUD_DIM, SCREEN_HEIGHT, SCREEN_WIDTH};
use d2ah_agent::obs::{band, subsampled, Hud, ScreenReader, HUD_VARIABLES, SCREEN_LEN};
use d2ah_agent::perception::{
    depth_detection_map, nearest_source, perceive, Frame, FrameInfo, SeenObject,
};
use d2ah_agent::rewards::EXTRINSIC_VARIABLES;
use d2ah_bot::setup::{pixel_game, use_map, MapRef, Timing};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use vizdoom::multiplayer::{add_bots, HostSettings};
use vizdoom::{Game, GameVariable, Timeouts, VecEnv, VecEnvConfig};

/// Where the agent trains.
#[derive(Debug, Clone, PartialEq)]
pub enum Arena {
    /// A single-player scenario `.cfg`; its own reward is the extrinsic reward.
    Scenario(PathBuf),
    /// Deathmatch against built-in bots; the envs take the maps in turn ([`map_for`]).
    Deathmatch {
        maps: Vec<MapRef>,
        bots: usize,
        timelimit_minutes: f64,
        bots_cfg: Option<PathBuf>,
    },
}

/// Everything an env's thread reports about its state besides the observation.
#[derive(Debug, Clone, Default)]
pub struct Extra {
    pub hud: Hud,
    /// Privileged perception (D2AH runs only).
    pub frame: Option<FrameInfo>,
    /// [`EXTRINSIC_VARIABLES`] values, for the deathmatch reward table.
    pub extrinsic: Vec<f64>,
    /// The depth buffer at the policy's resolution, nearest-sampled, when asked for
    /// (`keep_depth`): the saliency pictures show it beside the screen.
    pub depth: Option<Vec<u8>>,
}

/// Layout of one env's observation in the batch buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObsLayout {
    pub privileged: bool,
    /// Values of the fine screen, last (0: the card has none).
    pub fine: usize,
}

impl ObsLayout {
    pub const SCREEN: usize = 0;
    pub const HUD: usize = SCREEN_LEN;
    /// D(s)·s, the target screen of Eq 4 and 7, after the HUD.
    pub const DSCREEN: usize = SCREEN_LEN + HUD_DIM;

    /// The layout of a card's envs.
    pub fn of(card: &ModelCard, privileged: bool) -> ObsLayout {
        ObsLayout {
            privileged,
            fine: card
                .inputs
                .screen_source
                .fine_shape()
                .map_or(0, |s| s.iter().product()),
        }
    }

    /// Where the fine screen starts.
    pub fn fine_at(self) -> usize {
        if self.privileged {
            2 * SCREEN_LEN + HUD_DIM
        } else {
            SCREEN_LEN + HUD_DIM
        }
    }

    /// f32 values per env.
    pub fn per_env(self) -> usize {
        self.fine_at() + self.fine
    }
}

/// The game variables the trainer reads: the HUD's, the reward table's and the position,
/// each once (the engine drops repeats).
pub(crate) fn variables() -> Vec<GameVariable> {
    let mut vars: Vec<GameVariable> = Vec::new();
    let wanted = HUD_VARIABLES
        .iter()
        .chain(&EXTRINSIC_VARIABLES)
        .chain(&POSITION);
    for var in wanted {
        if !vars.contains(var) {
            vars.push(*var);
        }
    }
    vars
}

pub(crate) const POSITION: [GameVariable; 3] = [
    GameVariable::PositionX,
    GameVariable::PositionY,
    GameVariable::PositionZ,
];

/// Where each of `wanted` sits in [`variables`].
pub(crate) fn positions(wanted: &[GameVariable]) -> Vec<usize> {
    let all = variables();
    wanted
        .iter()
        .map(|v| {
            all.iter()
                .position(|a| a == v)
                .expect("every wanted variable is read")
        })
        .collect()
}

/// Starts the vector env for `arena`. `keep_depth` (privileged envs only) hands each step's
/// depth buffer on in [`Extra::depth`]; training leaves it off, the copy is not free.
pub fn vector_env(
    card: &ModelCard,
    arena: &Arena,
    envs: usize,
    privileged: bool,
    keep_depth: bool,
    seed: u32,
) -> vizdoom::Result<VecEnv<Extra>> {
    let factory_card = card.clone();
    let arena_maps = match arena {
        Arena::Deathmatch { maps, .. } => maps.len(),
        Arena::Scenario(_) => 1,
    };
    let arena = arena.clone();
    let factory: Arc<vizdoom::GameFactory> = Arc::new(move |index, episode| {
        let game = GameSlot {
            index,
            episode,
            envs,
        };
        make_game(&factory_card, &arena, game, privileged, seed)
    });
    let layout = ObsLayout::of(card, privileged);
    let hud_at = positions(&HUD_VARIABLES);
    let extrinsic_at = positions(&EXTRINSIC_VARIABLES);
    let position_at = positions(&POSITION);
    let source = &card.inputs.screen_source;
    let format =
        vizdoom::ScreenFormat::from_name(&source.format).unwrap_or(vizdoom::ScreenFormat::Rgb24);
    // The policy, its D(s) and its labels all see the card's band of rows, as one screen;
    // with a fine screen, of every `scale`-th pixel of the engine's.
    let w = source.width as usize;
    let view = source.view();
    let h = view.1;
    let reader = ScreenReader::new(source, format);
    let (engine_w, scale) = (reader.engine_width(), reader.scale());
    let frame_skip = card.inputs.frame_skip;
    let observer: Arc<vizdoom::Observer<Extra>> = Arc::new(move |state, out| {
        let (head, fine) = out.split_at_mut(layout.fine_at());
        let screen = &mut head[ObsLayout::SCREEN..ObsLayout::SCREEN + SCREEN_LEN];
        reader
            .read(state.screen, screen, fine)
            .expect("the engine screen has the card's size");
        let vars = state.game_variables;
        let pick = |at: &[usize]| -> Vec<f64> { at.iter().map(|&i| vars[i]).collect() };
        let hud = Hud::from_values(&pick(&hud_at)).expect("one value per HUD variable");
        head[ObsLayout::HUD..ObsLayout::HUD + HUD_DIM].copy_from_slice(&hud.features());
        let extrinsic = pick(&extrinsic_at);
        let mut frame_info = None;
        let mut small_depth = None;
        if layout.privileged {
            let source = |buffer| subsampled(buffer, engine_w, 1, scale);
            if let (Some(depth), Some(labels)) =
                (state.depth.map(source), state.labels_buffer.map(source))
            {
                let bands = |buffer| band(buffer, w, view).expect("buffers have the screen's size");
                let (depth, labels) = (bands(&depth), bands(&labels));
                if keep_depth {
                    small_depth = Some(nearest_resize(depth, w, h, SCREEN_WIDTH, SCREEN_HEIGHT));
                }
                let objects: Vec<SeenObject> = seen_objects(&state.labels)
                    .into_iter()
                    .map(|o| o.at_scale(scale as u32).in_band(view))
                    .collect();
                let own = pick(&position_at);
                let frame = Frame {
                    width: w,
                    height: h,
                    depth,
                    labels,
                    objects: &objects,
                    player_id: None,
                    own_position: Some([own[0], own[1], own[2]]),
                };
                frame_info = perceive(&frame).ok();
                let mut weights = vec![0f32; SCREEN_HEIGHT * SCREEN_WIDTH];
                if depth_detection_map(&frame, &mut weights).is_ok() {
                    let (screen, rest) = head.split_at_mut(ObsLayout::DSCREEN);
                    let target = &mut rest[..SCREEN_LEN];
                    for c in 0..3 {
                        let plane = c * SCREEN_HEIGHT * SCREEN_WIDTH;
                        for (i, weight) in weights.iter().enumerate() {
                            target[plane + i] = screen[plane + i] * weight;
                        }
                    }
                }
            }
        }
        Extra {
            hud,
            frame: frame_info,
            extrinsic,
            depth: small_depth,
        }
    });
    let config = VecEnvConfig {
        envs,
        frame_skip,
        obs_len: layout.per_env(),
        restart_attempts: 3,
        pin_cpus: true,
        engine_per_episode: rotates_maps(arena_maps, envs),
    };
    VecEnv::new(config, factory, observer)
}

/// The engine's labels as perception takes them.
pub(crate) fn seen_objects(labels: &[vizdoom::Label]) -> Vec<SeenObject> {
    labels
        .iter()
        .map(|l| SeenObject {
            object_id: l.object_id,
            name: l.object_name.clone(),
            category: l.object_category.clone(),
            label_value: l.value,
            x: l.x,
            y: l.y,
            width: l.width,
            height: l.height,
            position: l.position,
        })
        .collect()
}

/// Turns on the buffers privileged perception reads: depth and labels (never the bot's).
pub(crate) fn enable_privileged(game: &mut Game) -> vizdoom::Result<()> {
    game.set_depth_buffer_enabled(true)?;
    game.set_labels_buffer_enabled(true)
}

/// Samples a `w x h` single-channel image at `out_w x out_h`, each output pixel taking the
/// source pixel under its centre.
pub fn nearest_resize(src: &[u8], w: usize, h: usize, out_w: usize, out_h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(out_w * out_h);
    for y in 0..out_h {
        let sy = nearest_source(y, out_h, h);
        for x in 0..out_w {
            let sx = nearest_source(x, out_w, w);
            out.push(src[sy * w + sx]);
        }
    }
    out
}

/// The deathmatch arena of `maps` (`WAD[:MAPNN]`, standard names or files).
pub fn deathmatch_arena(
    maps: &[String],
    bots: usize,
    timelimit_minutes: f64,
    bots_cfg: Option<PathBuf>,
) -> anyhow::Result<Arena> {
    anyhow::ensure!(!maps.is_empty(), "a deathmatch run needs --maps");
    let runtime = vizdoom::Runtime::locate()?;
    let maps = maps
        .iter()
        .map(|m| MapRef::parse(m, &runtime))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    Ok(Arena::Deathmatch {
        maps,
        bots,
        timelimit_minutes,
        bots_cfg,
    })
}

/// Which game of which env a factory call is for.
#[derive(Debug, Clone, Copy)]
struct GameSlot {
    index: usize,
    episode: u64,
    envs: usize,
}

/// The map of env `index`'s `episode`-th game: the envs take the maps in turn, so that
/// together they play every map even when there are more maps than envs.
pub fn map_for(index: usize, episode: u64, envs: usize, maps: usize) -> usize {
    ((index as u64 + episode * envs as u64) % maps.max(1) as u64) as usize
}

/// With more maps than envs a fixed map per env would leave maps unplayed: each episode
/// then gets a fresh engine on the next map of the env's turn.
fn rotates_maps(maps: usize, envs: usize) -> bool {
    maps > envs
}

fn make_game(
    card: &ModelCard,
    arena: &Arena,
    slot: GameSlot,
    privileged: bool,
    seed: u32,
) -> vizdoom::Result<Game> {
    let GameSlot {
        index,
        episode,
        envs,
    } = slot;
    let to_engine = |e: d2ah_bot::BotError| match e {
        d2ah_bot::BotError::Engine(e) => e,
        other => vizdoom::Error::InvalidArgument(other.to_string()),
    };
    let config = match arena {
        Arena::Scenario(path) => Some(path.as_path()),
        Arena::Deathmatch { .. } => None,
    };
    // Walking, as every demonstration and training run so far.
    let mut game = pixel_game(card, config, Timing::Sync, false).map_err(to_engine)?;
    game.set_available_game_variables(&variables())?;
    game.set_seed(
        seed.wrapping_add(index as u32 * 7919)
            .wrapping_add((episode as u32).wrapping_mul(104_729)),
    )?;
    if privileged {
        enable_privileged(&mut game)?;
    }
    game.set_timeouts(Timeouts {
        init: Duration::from_secs(60),
        step: Duration::from_secs(20),
    });
    if let Arena::Deathmatch {
        maps,
        bots,
        timelimit_minutes,
        bots_cfg,
    } = arena
    {
        let map = &maps[map_for(index, episode, envs, maps.len())];
        use_map(&mut game, map).map_err(to_engine)?;
        let host = HostSettings {
            players: 1,
            spectator: false,
            nocheat: false,
            timelimit_minutes: *timelimit_minutes,
            port: d2ah_bot::local_port(),
            respawn_delay_s: 0,
            ..Default::default()
        };
        host.apply(&mut game);
        game.add_game_args("+name D2AH");
        if let Some(path) = bots_cfg {
            game.add_game_args(&format!("+viz_bots_path {}", path.display()));
        }
        game.init()?;
        add_bots(&mut game, *bots)?;
    } else {
        game.init()?;
    }
    Ok(game)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_envs_play_all_seven_maps_in_turn() {
        let turn = |index| -> Vec<usize> { (0..7).map(|e| map_for(index, e, 2, 7)).collect() };
        assert_eq!(turn(0), vec![0, 2, 4, 6, 1, 3, 5]);
        assert_eq!(turn(1), vec![1, 3, 5, 0, 2, 4, 6]);
        assert!(rotates_maps(7, 2));
    }

    #[test]
    fn as_many_envs_as_maps_keep_one_map_each() {
        for index in 0..3 {
            assert!((0..5).all(|e| map_for(index, e, 3, 3) == index));
        }
        assert!(!rotates_maps(3, 3));
        assert!(!rotates_maps(1, 2));
    }
}
