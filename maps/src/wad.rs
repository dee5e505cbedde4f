//! The WAD container: a 12-byte header (`IWAD`/`PWAD`, lump count, directory offset),
//! the lump data, and a directory of 16-byte entries (offset, size, 8-byte name).

use std::fmt;
use std::path::{Path, PathBuf};

const HEADER_LEN: usize = 12;
const DIR_ENTRY_LEN: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum WadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("not a WAD file: starts with {magic:?}, expected \"IWAD\" or \"PWAD\"")]
    NotAWad { magic: String },
    #[error("truncated WAD: {what} needs {needed} bytes but the file has {len}")]
    Truncated {
        what: String,
        needed: u64,
        len: usize,
    },
    #[error("corrupt WAD header: lump count {count}, directory offset {offset}")]
    BadHeader { count: i32, offset: i32 },
    #[error("corrupt WAD directory entry {index}: offset {offset}, size {size}")]
    BadEntry {
        index: usize,
        offset: i32,
        size: i32,
    },
    #[error("too large for a WAD: {0}")]
    TooLarge(String),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WadKind {
    Iwad,
    Pwad,
}

impl WadKind {
    fn magic(self) -> &'static [u8; 4] {
        match self {
            WadKind::Iwad => b"IWAD",
            WadKind::Pwad => b"PWAD",
        }
    }
}

/// One lump. The name keeps its raw 8 bytes so that a read/write round trip is exact.
#[derive(Clone, PartialEq, Eq)]
pub struct Lump {
    pub name: [u8; 8],
    pub data: Vec<u8>,
}

impl Lump {
    /// Panics on names over 8 bytes: lump names are program constants here.
    pub fn new(name: &str, data: Vec<u8>) -> Lump {
        assert!(name.len() <= 8, "lump name {name:?} is longer than 8 bytes");
        let mut raw = [0u8; 8];
        raw[..name.len()].copy_from_slice(name.as_bytes());
        Lump { name: raw, data }
    }

    /// The name up to its first NUL, upper-cased as the engine compares it.
    pub fn name(&self) -> String {
        let end = self.name.iter().position(|&b| b == 0).unwrap_or(8);
        String::from_utf8_lossy(&self.name[..end]).to_ascii_uppercase()
    }
}

impl fmt::Debug for Lump {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Lump({}, {} bytes)", self.name(), self.data.len())
    }
}

/// A map inside a WAD: its marker lump and the lumps that belong to it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MapEntry {
    pub name: String,
    /// Index of the marker lump (`MAP01`, `E1M1`, ...).
    pub marker: usize,
    /// Index one past the map's last lump.
    pub end: usize,
}

/// Lumps that may follow a map marker in Doom and Hexen format.
const BINARY_MAP_LUMPS: &[&str] = &[
    "THINGS", "LINEDEFS", "SIDEDEFS", "VERTEXES", "SEGS", "SSECTORS", "NODES", "SECTORS", "REJECT",
    "BLOCKMAP", "BEHAVIOR", "SCRIPTS",
];

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Wad {
    pub kind: WadKind,
    pub lumps: Vec<Lump>,
}

impl Wad {
    pub fn new(kind: WadKind) -> Wad {
        Wad {
            kind,
            lumps: Vec::new(),
        }
    }

    pub fn read(path: &Path) -> Result<Wad, WadError> {
        let bytes = std::fs::read(path).map_err(|source| WadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Wad::parse(&bytes)
    }

    pub fn parse(bytes: &[u8]) -> Result<Wad, WadError> {
        let len = bytes.len();
        if len < 4 || (&bytes[..4] != b"IWAD" && &bytes[..4] != b"PWAD") {
            let magic = String::from_utf8_lossy(&bytes[..len.min(4)]).into_owned();
            return Err(WadError::NotAWad { magic });
        }
        let kind = if &bytes[..4] == b"IWAD" {
            WadKind::Iwad
        } else {
            WadKind::Pwad
        };
        if len < HEADER_LEN {
            return Err(WadError::Truncated {
                what: "the header".into(),
                needed: HEADER_LEN as u64,
                len,
            });
        }
        let count = i32_at(bytes, 4);
        let offset = i32_at(bytes, 8);
        if count < 0 || offset < 0 {
            return Err(WadError::BadHeader { count, offset });
        }
        let dir_end = offset as u64 + count as u64 * DIR_ENTRY_LEN as u64;
        if dir_end > len as u64 {
            return Err(WadError::Truncated {
                what: format!("the directory of {count} lumps at offset {offset}"),
                needed: dir_end,
                len,
            });
        }
        let mut lumps = Vec::with_capacity(count as usize);
        for index in 0..count as usize {
            let at = offset as usize + index * DIR_ENTRY_LEN;
            let pos = i32_at(bytes, at);
            let size = i32_at(bytes, at + 4);
            if pos < 0 || size < 0 {
                return Err(WadError::BadEntry {
                    index,
                    offset: pos,
                    size,
                });
            }
            let name: [u8; 8] = bytes[at + 8..at + 16].try_into().expect("8-byte slice");
            let end = pos as u64 + size as u64;
            if end > len as u64 {
                return Err(WadError::Truncated {
                    what: format!("lump {index} ({})", Lump { name, data: vec![] }.name()),
                    needed: end,
                    len,
                });
            }
            let data = bytes[pos as usize..end as usize].to_vec();
            lumps.push(Lump { name, data });
        }
        Ok(Wad { kind, lumps })
    }

    /// Header, then the lump data in directory order, then the directory.
    pub fn to_bytes(&self) -> Result<Vec<u8>, WadError> {
        let data_len: usize = self.lumps.iter().map(|l| l.data.len()).sum();
        let dir_offset = HEADER_LEN + data_len;
        let total = dir_offset + self.lumps.len() * DIR_ENTRY_LEN;
        let to_i32 = |n: usize, what: &str| {
            i32::try_from(n).map_err(|_| WadError::TooLarge(format!("{what} {n}")))
        };
        to_i32(total, "file size")?;
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(self.kind.magic());
        out.extend_from_slice(&to_i32(self.lumps.len(), "lump count")?.to_le_bytes());
        out.extend_from_slice(&to_i32(dir_offset, "directory offset")?.to_le_bytes());
        for lump in &self.lumps {
            out.extend_from_slice(&lump.data);
        }
        let mut pos = HEADER_LEN;
        for lump in &self.lumps {
            out.extend_from_slice(&(pos as i32).to_le_bytes());
            out.extend_from_slice(&(lump.data.len() as i32).to_le_bytes());
            out.extend_from_slice(&lump.name);
            pos += lump.data.len();
        }
        Ok(out)
    }

    pub fn write(&self, path: &Path) -> Result<(), WadError> {
        let bytes = self.to_bytes()?;
        std::fs::write(path, bytes).map_err(|source| WadError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Maps in directory order. A map is a marker lump followed by `THINGS`
    /// (Doom/Hexen format) or `TEXTMAP` (UDMF, which runs to `ENDMAP`).
    pub fn maps(&self) -> Vec<MapEntry> {
        let mut maps = Vec::new();
        let mut i = 0;
        while i + 1 < self.lumps.len() {
            let next = self.lumps[i + 1].name();
            let end = if next == "THINGS" {
                let mut end = i + 1;
                while end < self.lumps.len()
                    && BINARY_MAP_LUMPS.contains(&self.lumps[end].name().as_str())
                {
                    end += 1;
                }
                end
            } else if next == "TEXTMAP" {
                let mut end = i + 1;
                while end < self.lumps.len() && self.lumps[end].name() != "ENDMAP" {
                    end += 1;
                }
                (end + 1).min(self.lumps.len())
            } else {
                i += 1;
                continue;
            };
            maps.push(MapEntry {
                name: self.lumps[i].name(),
                marker: i,
                end,
            });
            i = end;
        }
        maps
    }

    /// glBSP writes its build time into the `GL_<map>` marker, the only part of
    /// an Oblige WAD that differs between two runs with the same seed. This zeroes
    /// the digits of every such `TIME=` line, keeping the lump's length. Returns
    /// how many lumps changed.
    pub fn clear_glbsp_time(&mut self) -> usize {
        let mut changed = 0;
        for lump in &mut self.lumps {
            if !lump.name().starts_with("GL_") {
                continue;
            }
            let Some(start) = find(&lump.data, b"TIME=") else {
                continue;
            };
            let line = &mut lump.data[start + 5..];
            let end = line.iter().position(|&b| b == b'\n').unwrap_or(line.len());
            let mut touched = false;
            for b in &mut line[..end] {
                if b.is_ascii_digit() && *b != b'0' {
                    *b = b'0';
                    touched = true;
                }
            }
            changed += usize::from(touched);
        }
        changed
    }
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes(b[at..at + 4].try_into().expect("4-byte slice"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Wad {
        let mut wad = Wad::new(WadKind::Pwad);
        wad.lumps.push(Lump::new("MAP01", vec![]));
        wad.lumps
            .push(Lump::new("THINGS", vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10]));
        wad.lumps.push(Lump::new("LINEDEFS", vec![]));
        wad.lumps.push(Lump::new("DEHACKED", b"# patch\n".to_vec()));
        wad.lumps.push(Lump::new("MAP02", vec![]));
        wad.lumps.push(Lump::new("THINGS", vec![]));
        wad.lumps.push(Lump::new("BLOCKMAP", vec![0; 9]));
        wad
    }

    #[test]
    fn round_trip_in_memory_and_on_disk() {
        let wad = sample();
        let bytes = wad.to_bytes().unwrap();
        assert_eq!(&bytes[..4], b"PWAD");
        let back = Wad::parse(&bytes).unwrap();
        assert_eq!(back, wad);
        assert_eq!(
            back.to_bytes().unwrap(),
            bytes,
            "re-encoding is byte-identical"
        );

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.wad");
        let mut iwad = wad.clone();
        iwad.kind = WadKind::Iwad;
        iwad.write(&path).unwrap();
        assert_eq!(Wad::read(&path).unwrap(), iwad);
    }

    #[test]
    fn finds_maps_and_their_lumps() {
        let maps = sample().maps();
        let names: Vec<_> = maps
            .iter()
            .map(|m| (m.name.as_str(), m.marker, m.end))
            .collect();
        assert_eq!(names, vec![("MAP01", 0, 3), ("MAP02", 4, 7)]);
    }

    #[test]
    fn non_wad_is_a_typed_error() {
        let err = Wad::parse(b"PK\x03\x04 a zip file, not a wad").unwrap_err();
        assert!(matches!(&err, WadError::NotAWad { magic } if magic == "PK\u{3}\u{4}"));
        assert!(matches!(Wad::parse(b""), Err(WadError::NotAWad { .. })));
    }

    #[test]
    fn truncated_files_are_typed_errors() {
        let bytes = sample().to_bytes().unwrap();
        // Header cut short.
        assert!(matches!(
            Wad::parse(&bytes[..8]),
            Err(WadError::Truncated { .. })
        ));
        // Directory cut short.
        let cut = &bytes[..bytes.len() - 5];
        let err = Wad::parse(cut).unwrap_err();
        assert!(matches!(err, WadError::Truncated { .. }), "{err}");
        // A directory entry pointing past the end of the file.
        let mut bad = bytes.clone();
        let dir = i32_at(&bad, 8) as usize;
        bad[dir + 16 + 4..dir + 16 + 8].copy_from_slice(&1_000_000i32.to_le_bytes());
        let err = Wad::parse(&bad).unwrap_err();
        assert!(err.to_string().contains("THINGS"), "{err}");
        // Negative lump count.
        let mut neg = bytes;
        neg[4..8].copy_from_slice(&(-1i32).to_le_bytes());
        assert!(matches!(Wad::parse(&neg), Err(WadError::BadHeader { .. })));
    }

    #[test]
    fn missing_file_is_an_io_error() {
        let err = Wad::read(Path::new("/nonexistent/x.wad")).unwrap_err();
        assert!(matches!(err, WadError::Io { .. }));
    }

    #[test]
    fn glbsp_time_is_zeroed_in_place() {
        let text = b"BUILDER=glBSP 2.27\nTIME=2026-12-14 20:11:04.0000\nCHECKSUM=0x8902e8f7\n";
        let mut wad = Wad::new(WadKind::Pwad);
        wad.lumps.push(Lump::new("GL_MAP01", text.to_vec()));
        wad.lumps.push(Lump::new("TIME", b"TIME=12".to_vec()));
        assert_eq!(wad.clear_glbsp_time(), 1);
        assert_eq!(
            wad.lumps[0].data,
            b"BUILDER=glBSP 2.27\nTIME=0000-00-00 00:00:00.0000\nCHECKSUM=0x8902e8f7\n"
        );
        assert_eq!(
            wad.lumps[1].data, b"TIME=12",
            "only GL_ markers are touched"
        );
        assert_eq!(wad.clear_glbsp_time(), 0);
    }
}
