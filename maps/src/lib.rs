//! Doom WAD files and the maps inside them: reading and writing the WAD container,
//! decoding the Doom-format map lumps, and making a generated map ready for
//! deathmatch (no monsters, spread-out deathmatch starts on reachable floor).
#![forbid(unsafe_code)]

pub mod deathmatch;
pub mod map;
pub mod things;
pub mod wad;

pub use deathmatch::{make_deathmatch, DeathmatchOptions, DeathmatchReport};
pub use map::{
    Bsp, Linedef, Map, MapError, MapFormat, Node, Sector, Seg, Sidedef, Subsector, Thing, Vertex,
};
pub use wad::{Lump, MapEntry, Wad, WadError, WadKind};
