//! The crate's one error type.
use std::path::PathBuf;
use std::time::Duration;

/// What went wrong talking to the engine.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("file not found: {0}")]
    FileNotFound(String),
    #[error("ViZDoom runtime incomplete: {path} is missing (run `make setup`, or set VIZDOOM_DIR to a folder with vizdoom, vizdoom.pk3, freedoom2.wad, bots.cfg and scenarios/)")]
    RuntimeMissing { path: PathBuf },
    #[error("config {path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("unknown {kind} name {name:?}")]
    UnknownName { kind: &'static str, name: String },
    #[error("the engine is not running: {0}")]
    NotRunning(String),
    #[error("the engine exited unexpectedly: {0}")]
    EngineExited(String),
    #[error("{operation} did not finish within {limit:?}: the engine (or a multiplayer peer) stalled, so it was killed")]
    Timeout {
        operation: &'static str,
        limit: Duration,
    },
    #[error("engine error: {0}")]
    Engine(String),
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("no built-in bots can be added: {0}")]
    NoBots(String),
    #[error("action has {got} values but the game has {expected} buttons")]
    ActionLength { got: usize, expected: usize },
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

impl From<vizdoom_sys::RawError> for Error {
    fn from(e: vizdoom_sys::RawError) -> Error {
        use vizdoom_sys::*;
        match e.code {
            VZD_ERR_FILE_NOT_FOUND => Error::FileNotFound(e.message),
            VZD_ERR_NOT_RUNNING => Error::NotRunning(e.message),
            VZD_ERR_UNEXPECTED_EXIT => Error::EngineExited(e.message),
            VZD_ERR_INVALID_ARGUMENT => Error::InvalidArgument(e.message),
            _ => Error::Engine(e.message),
        }
    }
}
