//! End-to-end tests: one binary, one module per area, all against the real engine.

/// The engine binding: episodes, buffers, labels, bots, errors.
mod engine;
/// Host and clients in separate processes over 127.0.0.1; a peer killed mid-match.
mod multiplayer;
/// N engines in parallel, auto-reset, an engine killed mid-run.
mod vecenv;
