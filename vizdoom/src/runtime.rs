//! Where the engine and its data live: `make setup` builds them into `.deps/vizdoom`,
//! whose path is baked in at build time; `VIZDOOM_DIR` overrides it.
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Environment variable that points at another runtime folder.
pub const RUNTIME_ENV: &str = "VIZDOOM_DIR";

/// The folder holding `vizdoom`, `vizdoom.pk3`, `freedoom2.wad`, `scenarios/` and, for
/// built-in bots, `bots.cfg`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Runtime {
    dir: PathBuf,
}

impl Runtime {
    /// The runtime from `VIZDOOM_DIR`, else the one `make setup` built; checks its files.
    pub fn locate() -> Result<Runtime> {
        let dir = std::env::var_os(RUNTIME_ENV)
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(vizdoom_sys::DEFAULT_RUNTIME_DIR));
        Runtime::at(dir)
    }

    /// The runtime in `dir`, if it has every file the engine needs.
    pub fn at(dir: impl Into<PathBuf>) -> Result<Runtime> {
        let runtime = Runtime { dir: dir.into() };
        for path in [
            runtime.engine(),
            runtime.pk3(),
            runtime.freedoom2(),
            runtime.dir.join("scenarios"),
        ] {
            if !path.exists() {
                return Err(Error::RuntimeMissing { path });
            }
        }
        Ok(runtime)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn engine(&self) -> PathBuf {
        self.dir.join("vizdoom")
    }

    pub fn pk3(&self) -> PathBuf {
        self.dir.join("vizdoom.pk3")
    }

    pub fn freedoom2(&self) -> PathBuf {
        self.dir.join("freedoom2.wad")
    }

    /// The built-in bots' definitions; the engine reads them from beside itself, and
    /// adding bots without them is refused (the engine would silently add none).
    pub fn bots_cfg(&self) -> PathBuf {
        self.dir.join("bots.cfg")
    }

    /// A standard scenario's `.cfg` by name (`basic`, `basic.cfg`) or a WAD in
    /// `scenarios/` (`cig.wad`).
    pub fn scenario(&self, name: &str) -> Result<PathBuf> {
        let file = if Path::new(name).extension().is_some() {
            name.to_string()
        } else {
            format!("{name}.cfg")
        };
        let path = self.dir.join("scenarios").join(file);
        if path.exists() {
            Ok(path)
        } else {
            Err(Error::FileNotFound(format!(
                "no standard scenario {name:?} in {}",
                self.dir.join("scenarios").display()
            )))
        }
    }
}
