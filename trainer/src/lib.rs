//! D2AH-PPO trainer library: fast CPU kernels, the policy network, ONNX export and the
//! training-step benchmark.
#![forbid(unsafe_code)]
pub mod bench;
pub mod demonstrator;
pub mod demos;
pub mod envs;
pub mod kernels;
pub mod metrics;
pub mod onnx;
pub mod perception;
pub mod policy;
pub mod ppo;
pub mod saliency;
pub mod train;

use std::path::Path;

/// A line for the person watching: above the progress bar on a terminal, and on stderr
/// when the bar is hidden (output to a log file), where `ProgressBar::println` drops it.
pub(crate) fn announce(bar: &indicatif::ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// Writes `path` through `write` on a temporary beside it, then renames it into place: a
/// crash mid-write never leaves a broken file.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| anyhow::anyhow!("replacing {}: {e}", path.display()))
}
