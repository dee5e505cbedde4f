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
