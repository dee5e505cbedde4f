//! The pixels-only D2AH bot: loads an exported policy with tract, plays it in ViZDoom
//! (locally or joined to a host), hosts competition-style matches and reports them as the
//! paper's Table I. It never depends on the trainer.
#![forbid(unsafe_code)]

pub mod brain;
pub mod compare;
pub mod harness;
pub mod host;
pub mod player;
pub mod policy;
pub mod replay;
pub mod report;
pub mod setup;

use std::path::PathBuf;

/// Everything the bot can fail at, each naming its cause.
#[derive(Debug, thiserror::Error)]
pub enum BotError {
    #[error("model {path}: {why}")]
    Model { path: PathBuf, why: String },
    #[error("model contract: {0}")]
    Contract(String),
    #[error("inference failed: {0}")]
    Inference(String),
    #[error("cannot join {address}: {why}")]
    Unreachable { address: String, why: String },
    #[error("map: {0}")]
    Map(String),
    #[error("match harness: {0}")]
    Harness(String),
    #[error("replay: {0}")]
    Replay(String),
    #[error("trace {path}: {source}")]
    Trace {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Engine(#[from] vizdoom::Error),
    #[error(transparent)]
    Agent(#[from] d2ah_agent::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

pub type Result<T> = std::result::Result<T, BotError>;

/// Writes `value` as pretty JSON through a temporary file and a rename, so a reader
/// polling for the file never sees half of it.
pub fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(value)?)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// A free UDP port on 127.0.0.1 for a local (single-machine) deathmatch.
pub fn local_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(vizdoom::multiplayer::DEFAULT_PORT)
}
