//! Safe, typed ViZDoom: [`Game`] owns one engine process; [`multiplayer`] builds host
//! and join settings the way the Visual Doom AI Competition ran; [`VecEnv`] steps N
//! engines in parallel for training. No `unsafe` here: the FFI lives in `vizdoom-sys`.
#![forbid(unsafe_code)]

mod error;
mod game;
pub mod multiplayer;
pub mod process;
mod runtime;
mod types;
mod vector;

pub use error::{Error, Result};
pub use game::{Game, Label, PlayerSlot, ServerState, State, Timeouts};
pub use runtime::{Runtime, RUNTIME_ENV};
pub use types::*;
pub use vector::{EnvStep, GameFactory, Observer, VecEnv, VecEnvConfig};
/// Allocator tuning for processes that churn large buffers (the trainer); its FFI call
/// lives in `vizdoom-sys` with the rest.
pub use vizdoom_sys::keep_freed_memory;
