//! End-to-end tests: one binary, one module per area, all against the real engine.

/// The pixels-only bot: joining a host, no privileged buffers, bad input.
mod bot;
/// The engine binding: episodes, buffers, labels, bots, errors.
mod engine;
/// The committed deathmatch maps: manifest, starts, pickups, 1-minute bot matches.
mod maps;
/// `d2ah-bot match`: Table I reports, outside bots, the privileged demonstrator, forfeits.
mod matches;
/// Host and clients in separate processes over 127.0.0.1; a peer killed mid-match.
mod multiplayer;
/// `match --record` demos and `d2ah-bot replay` GIFs.
mod replay;
/// `d2ah-train`: kill and resume, an engine killed mid-run, a short D2AH run.
mod training;
/// N engines in parallel, auto-reset, an engine killed mid-run.
mod vecenv;
