//! Raw bindings to the project's C shim over ViZDoom's `DoomGame` (see `shim/vzd_shim.h`).
//!
//! The `extern` items are the raw layer; [`RawGame`] is the one place that calls them, a
//! thin owner of the engine pointer with status codes turned into [`RawError`]. The typed
//! API lives in the `vizdoom` crate, which has no `unsafe`. Every function returns a status (`VZD_OK` = 0) and the message of the
//! last failure on the calling thread comes from [`vzd_last_error`].
#![allow(non_camel_case_types)]

mod allocator;
#[cfg(feature = "matmul")]
pub mod matmul;
mod raw_game;
pub use allocator::keep_freed_memory;
pub use raw_game::{
    allowed_cpus, kill_process, pin_thread, process_alive, Label, RawBuffers, RawError, RawGame,
    RawServerState,
};

use std::os::raw::{c_char, c_int};

/// Opaque engine handle.
#[repr(C)]
pub struct vzd_game {
    _private: [u8; 0],
}

pub const VZD_OK: c_int = 0;
pub const VZD_ERR_FILE_NOT_FOUND: c_int = 1;
pub const VZD_ERR_NOT_RUNNING: c_int = 2;
pub const VZD_ERR_UNEXPECTED_EXIT: c_int = 3;
pub const VZD_ERR_ENGINE: c_int = 4;
pub const VZD_ERR_SHARED_MEMORY: c_int = 5;
pub const VZD_ERR_MESSAGE_QUEUE: c_int = 6;
pub const VZD_ERR_INVALID_ARGUMENT: c_int = 7;
pub const VZD_ERR_CONFIG: c_int = 8;
pub const VZD_ERR_NO_STATE: c_int = 9;
pub const VZD_ERR_OTHER: c_int = 10;

pub const VZD_MAX_PLAYERS: usize = 16;
pub const VZD_NAME_LEN: usize = 64;

/// Boolean setters (`vzd_set_flag`).
pub mod flag {
    use std::os::raw::c_int;
    pub const DEPTH_BUFFER: c_int = 0;
    pub const LABELS_BUFFER: c_int = 1;
    pub const AUTOMAP_BUFFER: c_int = 2;
    pub const OBJECTS_INFO: c_int = 3;
    pub const SECTORS_INFO: c_int = 4;
    pub const RENDER_HUD: c_int = 5;
    pub const RENDER_MINIMAL_HUD: c_int = 6;
    pub const RENDER_WEAPON: c_int = 7;
    pub const RENDER_CROSSHAIR: c_int = 8;
    pub const RENDER_DECALS: c_int = 9;
    pub const RENDER_PARTICLES: c_int = 10;
    pub const RENDER_EFFECTS_SPRITES: c_int = 11;
    pub const RENDER_MESSAGES: c_int = 12;
    pub const RENDER_CORPSES: c_int = 13;
    pub const RENDER_SCREEN_FLASHES: c_int = 14;
    pub const RENDER_ALL_FRAMES: c_int = 15;
    pub const WINDOW_VISIBLE: c_int = 16;
    pub const CONSOLE: c_int = 17;
    pub const SOUND: c_int = 18;
    pub const AUTOMAP_ROTATE: c_int = 19;
    pub const AUTOMAP_RENDER_TEXTURES: c_int = 20;
    pub const AUDIO_BUFFER: c_int = 21;
    pub const NOTIFICATIONS_BUFFER: c_int = 22;
}

/// Boolean getters (`vzd_get_flag`).
pub mod query {
    use std::os::raw::c_int;
    pub const RUNNING: c_int = 0;
    pub const EPISODE_FINISHED: c_int = 1;
    pub const NEW_EPISODE: c_int = 2;
    pub const PLAYER_DEAD: c_int = 3;
    pub const EPISODE_TIMEOUT_REACHED: c_int = 4;
    pub const MULTIPLAYER: c_int = 5;
    pub const DEPTH_BUFFER: c_int = 6;
    pub const LABELS_BUFFER: c_int = 7;
    pub const AUTOMAP_BUFFER: c_int = 8;
    pub const RECORDING: c_int = 9;
    pub const REPLAYING: c_int = 10;
}

/// Reward setters (`vzd_set_reward`).
pub mod reward {
    use std::os::raw::c_int;
    pub const LIVING: c_int = 0;
    pub const DEATH_PENALTY: c_int = 1;
    pub const DEATH: c_int = 2;
    pub const MAP_EXIT: c_int = 3;
    pub const KILL: c_int = 4;
    pub const SECRET: c_int = 5;
    pub const ITEM: c_int = 6;
    pub const FRAG: c_int = 7;
    pub const HIT: c_int = 8;
    pub const HIT_TAKEN: c_int = 9;
    pub const HIT_TAKEN_PENALTY: c_int = 10;
    pub const DAMAGE_MADE: c_int = 11;
    pub const DAMAGE_TAKEN: c_int = 12;
    pub const DAMAGE_TAKEN_PENALTY: c_int = 13;
    pub const HEALTH: c_int = 14;
    pub const ARMOR: c_int = 15;
}

/// String setters (`vzd_set_string`).
pub mod string {
    use std::os::raw::c_int;
    pub const VIZDOOM_PATH: c_int = 0;
    pub const DOOM_GAME_PATH: c_int = 1;
    pub const DOOM_SCENARIO_PATH: c_int = 2;
    pub const DOOM_MAP: c_int = 3;
    pub const DOOM_CONFIG_PATH: c_int = 4;
    pub const GAME_ARGS: c_int = 5;
    pub const ADD_GAME_ARGS: c_int = 6;
    pub const CONFIG: c_int = 7;
}

/// Unsigned setters (`vzd_set_uint`).
pub mod uint {
    use std::os::raw::c_int;
    pub const MODE: c_int = 0;
    pub const TICRATE: c_int = 1;
    pub const SEED: c_int = 2;
    pub const EPISODE_START_TIME: c_int = 3;
    pub const EPISODE_TIMEOUT: c_int = 4;
    pub const SCREEN_RESOLUTION: c_int = 5;
    pub const SCREEN_FORMAT: c_int = 6;
    pub const DOOM_SKILL: c_int = 7;
    pub const AUTOMAP_MODE: c_int = 8;
    pub const NOTIFICATIONS_BUFFER_TICS: c_int = 9;
}

/// Unsigned getters (`vzd_get_uint`).
pub mod uint_query {
    use std::os::raw::c_int;
    pub const MODE: c_int = 0;
    pub const TICRATE: c_int = 1;
    pub const SEED: c_int = 2;
    pub const EPISODE_TIMEOUT: c_int = 3;
    pub const EPISODE_TIME: c_int = 4;
    pub const SCREEN_WIDTH: c_int = 5;
    pub const SCREEN_HEIGHT: c_int = 6;
    pub const SCREEN_CHANNELS: c_int = 7;
    pub const SCREEN_FORMAT: c_int = 8;
    pub const AVAILABLE_BUTTONS: c_int = 9;
    pub const AVAILABLE_GAME_VARIABLES: c_int = 10;
}

#[repr(C)]
#[derive(Clone, Copy)]
pub struct vzd_label {
    pub value: u8,
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    pub object_id: u32,
    pub position: [f64; 3],
    pub angle: f64,
    pub pitch: f64,
    pub roll: f64,
    pub velocity: [f64; 3],
    pub name: [c_char; VZD_NAME_LEN],
    pub category: [c_char; VZD_NAME_LEN],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub struct vzd_server_state {
    pub tic: u32,
    pub player_count: u32,
    pub in_game: [u8; VZD_MAX_PLAYERS],
    pub frags: [i32; VZD_MAX_PLAYERS],
    pub names: [[c_char; VZD_NAME_LEN]; VZD_MAX_PLAYERS],
    pub afk: [u8; VZD_MAX_PLAYERS],
    pub last_action_tic: [u32; VZD_MAX_PLAYERS],
    pub last_kill_tic: [u32; VZD_MAX_PLAYERS],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub struct vzd_buffers {
    pub number: u32,
    pub tic: u32,
    pub game_variables: *const f64,
    pub game_variables_len: usize,
    pub screen: *const u8,
    pub screen_len: usize,
    pub depth: *const u8,
    pub depth_len: usize,
    pub labels: *const u8,
    pub labels_len: usize,
    pub automap: *const u8,
    pub automap_len: usize,
    pub labels_count: usize,
    pub notifications: *const c_char,
    pub notifications_len: usize,
}

extern "C" {
    pub fn vzd_last_error() -> *const c_char;

    pub fn vzd_new(out: *mut *mut vzd_game) -> c_int;
    pub fn vzd_free(game: *mut vzd_game);

    pub fn vzd_load_config(game: *mut vzd_game, path: *const c_char) -> c_int;
    pub fn vzd_init(game: *mut vzd_game) -> c_int;
    pub fn vzd_close(game: *mut vzd_game) -> c_int;
    pub fn vzd_new_episode(game: *mut vzd_game, record_path: *const c_char) -> c_int;
    pub fn vzd_replay_episode(game: *mut vzd_game, path: *const c_char, player: u32) -> c_int;
    pub fn vzd_instance_id(game: *mut vzd_game, out: *mut c_char, cap: usize) -> c_int;

    pub fn vzd_set_flag(game: *mut vzd_game, flag: c_int, value: c_int) -> c_int;
    pub fn vzd_get_flag(game: *mut vzd_game, query: c_int, out: *mut c_int) -> c_int;
    pub fn vzd_set_reward(game: *mut vzd_game, which: c_int, value: f64) -> c_int;
    pub fn vzd_set_string(game: *mut vzd_game, which: c_int, value: *const c_char) -> c_int;
    pub fn vzd_set_uint(game: *mut vzd_game, which: c_int, value: u32) -> c_int;
    pub fn vzd_get_uint(game: *mut vzd_game, which: c_int, out: *mut u32) -> c_int;

    pub fn vzd_set_available_buttons(game: *mut vzd_game, buttons: *const i32, len: usize)
        -> c_int;
    pub fn vzd_get_available_buttons(
        game: *mut vzd_game,
        out: *mut i32,
        cap: usize,
        len: *mut usize,
    ) -> c_int;
    pub fn vzd_set_button_max_value(game: *mut vzd_game, button: i32, value: f64) -> c_int;
    pub fn vzd_set_available_game_variables(
        game: *mut vzd_game,
        vars: *const i32,
        len: usize,
    ) -> c_int;
    pub fn vzd_get_available_game_variables(
        game: *mut vzd_game,
        out: *mut i32,
        cap: usize,
        len: *mut usize,
    ) -> c_int;
    pub fn vzd_get_game_variable(game: *mut vzd_game, var: i32, out: *mut f64) -> c_int;

    pub fn vzd_set_action(game: *mut vzd_game, action: *const f64, len: usize) -> c_int;
    pub fn vzd_advance_action(game: *mut vzd_game, tics: u32, update_state: c_int) -> c_int;
    pub fn vzd_make_action(
        game: *mut vzd_game,
        action: *const f64,
        len: usize,
        tics: u32,
        reward: *mut f64,
    ) -> c_int;
    pub fn vzd_respawn_player(game: *mut vzd_game) -> c_int;
    pub fn vzd_send_game_command(game: *mut vzd_game, command: *const c_char) -> c_int;
    pub fn vzd_last_reward(game: *mut vzd_game, out: *mut f64) -> c_int;
    pub fn vzd_total_reward(game: *mut vzd_game, out: *mut f64) -> c_int;

    pub fn vzd_update_state(game: *mut vzd_game, out: *mut vzd_buffers) -> c_int;
    pub fn vzd_state_label(game: *mut vzd_game, index: usize, out: *mut vzd_label) -> c_int;
    pub fn vzd_get_server_state(game: *mut vzd_game, out: *mut vzd_server_state) -> c_int;
}

/// Path of the engine guard built with this crate: it execs the engine with SIGKILL
/// armed for the death of its launching thread, so no engine outlives its controller.
pub const GUARD_PATH: &str = env!("VZD_GUARD_PATH");

/// Where `make setup` put the engine, `vizdoom.pk3`, `freedoom2.wad`, `bots.cfg` and the
/// scenarios, as seen at build time.
pub const DEFAULT_RUNTIME_DIR: &str = env!("VZD_DEFAULT_RUNTIME_DIR");
