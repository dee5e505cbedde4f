//! Doom-format map lumps: fixed-size little-endian records, decoded into plain
//! structs and encoded back byte for byte. Hexen-format maps (a `BEHAVIOR` lump,
//! 20-byte things, 16-byte linedefs) and UDMF maps (`TEXTMAP`) are detected and
//! refused: Oblige writes Doom format, and the deathmatch pass only needs that.

use crate::wad::{Lump, MapEntry, Wad};

/// Sidedef/linedef index meaning "no side".
pub const NO_SIDE: u16 = 0xFFFF;
/// Node child flag: the rest of the value indexes SSECTORS, not NODES.
pub const SUBSECTOR_BIT: u16 = 0x8000;

#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("{map}: {format} maps are not supported (only Doom format: {why})")]
    UnsupportedFormat {
        map: String,
        format: &'static str,
        why: &'static str,
    },
    #[error("{map}: missing {lump} lump")]
    MissingLump { map: String, lump: &'static str },
    #[error("{map}: {lump} lump is {size} bytes, not a multiple of its {record}-byte records")]
    BadLumpSize {
        map: String,
        lump: &'static str,
        size: usize,
        record: usize,
    },
    #[error("{map}: {what}")]
    BadReference { map: String, what: String },
    #[error("{map}: no player 1 start (thing type 1)")]
    NoPlayerStart { map: String },
    #[error("{map}: player 1 start at ({x}, {y}) is outside every sector")]
    StartOutsideMap { map: String, x: i16, y: i16 },
    #[error("{map}: only {found} well-separated spots for {wanted} deathmatch starts")]
    NotEnoughSpots {
        map: String,
        wanted: usize,
        found: usize,
    },
    #[error("the WAD has no maps")]
    NoMaps,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapFormat {
    Doom,
    Hexen,
    Udmf,
}

impl MapFormat {
    pub fn of(wad: &Wad, entry: &MapEntry) -> MapFormat {
        let names: Vec<String> = wad.lumps[entry.marker + 1..entry.end]
            .iter()
            .map(Lump::name)
            .collect();
        if names.iter().any(|n| n == "TEXTMAP") {
            MapFormat::Udmf
        } else if names.iter().any(|n| n == "BEHAVIOR") {
            MapFormat::Hexen
        } else {
            MapFormat::Doom
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Thing {
    pub x: i16,
    pub y: i16,
    /// Degrees, 0 = east, counter-clockwise.
    pub angle: u16,
    pub kind: u16,
    /// Bits 0-2: skills 1-2, 3, 4-5; bit 3 ambush; bit 4 multiplayer only.
    pub flags: u16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Linedef {
    pub v1: u16,
    pub v2: u16,
    /// Bit 0 blocks players and monsters; bit 2 marks the line two-sided.
    pub flags: u16,
    pub special: u16,
    pub tag: u16,
    /// Front (right) sidedef, then back (left) sidedef or [`NO_SIDE`].
    pub sides: [u16; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sidedef {
    pub x_offset: i16,
    pub y_offset: i16,
    pub upper: [u8; 8],
    pub lower: [u8; 8],
    pub middle: [u8; 8],
    pub sector: u16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Vertex {
    pub x: i16,
    pub y: i16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sector {
    pub floor: i16,
    pub ceiling: i16,
    pub floor_tex: [u8; 8],
    pub ceiling_tex: [u8; 8],
    pub light: i16,
    pub special: u16,
    pub tag: u16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Seg {
    pub v1: u16,
    pub v2: u16,
    pub angle: i16,
    pub linedef: u16,
    /// 0: along the linedef's front side, 1: its back side.
    pub direction: u16,
    pub offset: i16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Subsector {
    pub seg_count: u16,
    pub first_seg: u16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Node {
    pub x: i16,
    pub y: i16,
    pub dx: i16,
    pub dy: i16,
    /// Right then left child bounding box: top, bottom, left, right.
    pub bbox: [[i16; 4]; 2],
    /// Right then left child; [`SUBSECTOR_BIT`] set means a subsector.
    pub children: [u16; 2],
}

/// The node builder's output in classic Doom format.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Bsp {
    pub segs: Vec<Seg>,
    pub subsectors: Vec<Subsector>,
    pub nodes: Vec<Node>,
}

/// A Doom-format map. `REJECT`, `BLOCKMAP` and any GL node lumps stay in the WAD
/// untouched: nothing here changes geometry, so they stay valid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Map {
    pub name: String,
    pub things: Vec<Thing>,
    pub linedefs: Vec<Linedef>,
    pub sidedefs: Vec<Sidedef>,
    pub vertexes: Vec<Vertex>,
    pub sectors: Vec<Sector>,
    /// `None` when the map has no node lumps or they are in ZDoom's extended
    /// format (kept as they are, not decoded).
    pub bsp: Option<Bsp>,
}

trait Record: Sized {
    const SIZE: usize;
    const LUMP: &'static str;
    fn decode(b: &[u8]) -> Self;
    fn encode(&self, out: &mut Vec<u8>);
}

fn i16_at(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([b[at], b[at + 1]])
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn name_at(b: &[u8], at: usize) -> [u8; 8] {
    b[at..at + 8].try_into().expect("8-byte slice")
}

fn put_i16(out: &mut Vec<u8>, v: i16) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

impl Record for Thing {
    const SIZE: usize = 10;
    const LUMP: &'static str = "THINGS";
    fn decode(b: &[u8]) -> Self {
        Thing {
            x: i16_at(b, 0),
            y: i16_at(b, 2),
            angle: u16_at(b, 4),
            kind: u16_at(b, 6),
            flags: u16_at(b, 8),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_i16(out, self.x);
        put_i16(out, self.y);
        put_u16(out, self.angle);
        put_u16(out, self.kind);
        put_u16(out, self.flags);
    }
}

impl Record for Linedef {
    const SIZE: usize = 14;
    const LUMP: &'static str = "LINEDEFS";
    fn decode(b: &[u8]) -> Self {
        Linedef {
            v1: u16_at(b, 0),
            v2: u16_at(b, 2),
            flags: u16_at(b, 4),
            special: u16_at(b, 6),
            tag: u16_at(b, 8),
            sides: [u16_at(b, 10), u16_at(b, 12)],
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        for v in [self.v1, self.v2, self.flags, self.special, self.tag] {
            put_u16(out, v);
        }
        put_u16(out, self.sides[0]);
        put_u16(out, self.sides[1]);
    }
}

impl Record for Sidedef {
    const SIZE: usize = 30;
    const LUMP: &'static str = "SIDEDEFS";
    fn decode(b: &[u8]) -> Self {
        Sidedef {
            x_offset: i16_at(b, 0),
            y_offset: i16_at(b, 2),
            upper: name_at(b, 4),
            lower: name_at(b, 12),
            middle: name_at(b, 20),
            sector: u16_at(b, 28),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_i16(out, self.x_offset);
        put_i16(out, self.y_offset);
        out.extend_from_slice(&self.upper);
        out.extend_from_slice(&self.lower);
        out.extend_from_slice(&self.middle);
        put_u16(out, self.sector);
    }
}

impl Record for Vertex {
    const SIZE: usize = 4;
    const LUMP: &'static str = "VERTEXES";
    fn decode(b: &[u8]) -> Self {
        Vertex {
            x: i16_at(b, 0),
            y: i16_at(b, 2),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_i16(out, self.x);
        put_i16(out, self.y);
    }
}

impl Record for Sector {
    const SIZE: usize = 26;
    const LUMP: &'static str = "SECTORS";
    fn decode(b: &[u8]) -> Self {
        Sector {
            floor: i16_at(b, 0),
            ceiling: i16_at(b, 2),
            floor_tex: name_at(b, 4),
            ceiling_tex: name_at(b, 12),
            light: i16_at(b, 20),
            special: u16_at(b, 22),
            tag: u16_at(b, 24),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_i16(out, self.floor);
        put_i16(out, self.ceiling);
        out.extend_from_slice(&self.floor_tex);
        out.extend_from_slice(&self.ceiling_tex);
        put_i16(out, self.light);
        put_u16(out, self.special);
        put_u16(out, self.tag);
    }
}

impl Record for Seg {
    const SIZE: usize = 12;
    const LUMP: &'static str = "SEGS";
    fn decode(b: &[u8]) -> Self {
        Seg {
            v1: u16_at(b, 0),
            v2: u16_at(b, 2),
            angle: i16_at(b, 4),
            linedef: u16_at(b, 6),
            direction: u16_at(b, 8),
            offset: i16_at(b, 10),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_u16(out, self.v1);
        put_u16(out, self.v2);
        put_i16(out, self.angle);
        put_u16(out, self.linedef);
        put_u16(out, self.direction);
        put_i16(out, self.offset);
    }
}

impl Record for Subsector {
    const SIZE: usize = 4;
    const LUMP: &'static str = "SSECTORS";
    fn decode(b: &[u8]) -> Self {
        Subsector {
            seg_count: u16_at(b, 0),
            first_seg: u16_at(b, 2),
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        put_u16(out, self.seg_count);
        put_u16(out, self.first_seg);
    }
}

impl Record for Node {
    const SIZE: usize = 28;
    const LUMP: &'static str = "NODES";
    fn decode(b: &[u8]) -> Self {
        let bbox = |at: usize| std::array::from_fn(|i| i16_at(b, at + 2 * i));
        Node {
            x: i16_at(b, 0),
            y: i16_at(b, 2),
            dx: i16_at(b, 4),
            dy: i16_at(b, 6),
            bbox: [bbox(8), bbox(16)],
            children: [u16_at(b, 24), u16_at(b, 26)],
        }
    }
    fn encode(&self, out: &mut Vec<u8>) {
        for v in [self.x, self.y, self.dx, self.dy] {
            put_i16(out, v);
        }
        for v in self.bbox.iter().flatten() {
            put_i16(out, *v);
        }
        put_u16(out, self.children[0]);
        put_u16(out, self.children[1]);
    }
}

fn encode_all<R: Record>(records: &[R]) -> Lump {
    let mut data = Vec::with_capacity(records.len() * R::SIZE);
    for r in records {
        r.encode(&mut data);
    }
    Lump::new(R::LUMP, data)
}

/// Magic of ZDoom's extended/compressed node formats, stored in the NODES lump.
const EXTENDED_NODE_MAGIC: &[&[u8; 4]] = &[
    b"XNOD", b"ZNOD", b"XGLN", b"ZGLN", b"XGL2", b"ZGL2", b"XGL3", b"ZGL3",
];

impl Map {
    /// Decodes and cross-checks the map at `entry`: every index into another
    /// lump must be in range, so the geometry code can index without checks.
    pub fn read(wad: &Wad, entry: &MapEntry) -> Result<Map, MapError> {
        let map = entry.name.clone();
        match MapFormat::of(wad, entry) {
            MapFormat::Doom => {}
            MapFormat::Hexen => {
                return Err(MapError::UnsupportedFormat {
                    map,
                    format: "Hexen/ZDoom",
                    why: "a BEHAVIOR lump means 20-byte THINGS and 16-byte LINEDEFS records",
                })
            }
            MapFormat::Udmf => {
                return Err(MapError::UnsupportedFormat {
                    map,
                    format: "UDMF",
                    why: "a TEXTMAP lump means a text map, not binary records",
                })
            }
        }
        let lumps = &wad.lumps[entry.marker + 1..entry.end];
        let find = |name: &str| {
            lumps
                .iter()
                .find(|l| l.name() == name)
                .map(|l| l.data.as_slice())
        };
        let required = |name: &'static str| {
            find(name).ok_or_else(|| MapError::MissingLump {
                map: map.clone(),
                lump: name,
            })
        };
        let nodes_raw = find(Node::LUMP);
        let extended = nodes_raw
            .is_some_and(|d| d.len() >= 4 && EXTENDED_NODE_MAGIC.iter().any(|m| &d[..4] == *m));
        let bsp = match (find(Seg::LUMP), find(Subsector::LUMP), nodes_raw) {
            (Some(segs), Some(ssectors), Some(nodes)) if !extended => Some(Bsp {
                segs: decode_all(&map, segs)?,
                subsectors: decode_all(&map, ssectors)?,
                nodes: decode_all(&map, nodes)?,
            }),
            _ => None,
        };
        let out = Map {
            things: decode_all(&map, required(Thing::LUMP)?)?,
            linedefs: decode_all(&map, required(Linedef::LUMP)?)?,
            sidedefs: decode_all(&map, required(Sidedef::LUMP)?)?,
            vertexes: decode_all(&map, required(Vertex::LUMP)?)?,
            sectors: decode_all(&map, required(Sector::LUMP)?)?,
            bsp,
            name: map,
        };
        out.validate()?;
        Ok(out)
    }

    /// The map's lumps in the classic order (without marker, REJECT, BLOCKMAP).
    pub fn encode(&self) -> Vec<Lump> {
        let mut lumps = vec![
            encode_all(&self.things),
            encode_all(&self.linedefs),
            encode_all(&self.sidedefs),
            encode_all(&self.vertexes),
        ];
        if let Some(bsp) = &self.bsp {
            lumps.push(encode_all(&bsp.segs));
            lumps.push(encode_all(&bsp.subsectors));
            lumps.push(encode_all(&bsp.nodes));
        }
        lumps.push(encode_all(&self.sectors));
        lumps
    }

    /// Writes the decoded lumps back over the same-named lumps of `entry`. Every
    /// lump `encode` yields was present when the map was read from there.
    pub fn store(&self, wad: &mut Wad, entry: &MapEntry) {
        for lump in self.encode() {
            let slot = wad.lumps[entry.marker + 1..entry.end]
                .iter_mut()
                .find(|l| l.name == lump.name)
                .expect("map lump present since the map was read from this entry");
            slot.data = lump.data;
        }
        self.refresh_glbsp_checksum(wad);
    }

    /// glBSP's `GL_<map>` marker carries `CHECKSUM=0x........`, the Adler-32 of
    /// VERTEXES then LINEDEFS, by which engines tell stale GL nodes. Linedef
    /// edits keep the GL nodes valid, so the checksum is brought up to date.
    fn refresh_glbsp_checksum(&self, wad: &mut Wad) {
        let marker = format!("GL_{}", self.name);
        if marker.len() > 8 {
            return;
        }
        let mut data = encode_all(&self.vertexes).data;
        data.extend_from_slice(&encode_all(&self.linedefs).data);
        let text = format!("CHECKSUM=0x{:08x}", adler32(&data));
        for lump in wad.lumps.iter_mut().filter(|l| l.name() == marker) {
            if let Some(at) = lump.data.windows(11).position(|w| w == b"CHECKSUM=0x") {
                if lump.data.len() >= at + text.len() {
                    lump.data[at..at + text.len()].copy_from_slice(text.as_bytes());
                }
            }
        }
    }

    fn validate(&self) -> Result<(), MapError> {
        let bad = |what: String| {
            Err(MapError::BadReference {
                map: self.name.clone(),
                what,
            })
        };
        let (nv, ns, nsec) = (self.vertexes.len(), self.sidedefs.len(), self.sectors.len());
        for (i, l) in self.linedefs.iter().enumerate() {
            if usize::from(l.v1) >= nv || usize::from(l.v2) >= nv {
                return bad(format!(
                    "linedef {i} uses vertex {} or {} of {nv}",
                    l.v1, l.v2
                ));
            }
            if l.sides[0] == NO_SIDE || usize::from(l.sides[0]) >= ns {
                return bad(format!(
                    "linedef {i} has front sidedef {} of {ns}",
                    l.sides[0]
                ));
            }
            if l.sides[1] != NO_SIDE && usize::from(l.sides[1]) >= ns {
                return bad(format!(
                    "linedef {i} has back sidedef {} of {ns}",
                    l.sides[1]
                ));
            }
        }
        for (i, s) in self.sidedefs.iter().enumerate() {
            if usize::from(s.sector) >= nsec {
                return bad(format!("sidedef {i} faces sector {} of {nsec}", s.sector));
            }
        }
        let Some(bsp) = &self.bsp else { return Ok(()) };
        let (nseg, nsub, nnode) = (bsp.segs.len(), bsp.subsectors.len(), bsp.nodes.len());
        for (i, s) in bsp.segs.iter().enumerate() {
            if usize::from(s.v1) >= nv
                || usize::from(s.v2) >= nv
                || usize::from(s.linedef) >= self.linedefs.len()
            {
                return bad(format!(
                    "seg {i} uses vertex {}/{} or linedef {}",
                    s.v1, s.v2, s.linedef
                ));
            }
        }
        for (i, s) in bsp.subsectors.iter().enumerate() {
            if s.seg_count == 0 || usize::from(s.first_seg) + usize::from(s.seg_count) > nseg {
                return bad(format!(
                    "subsector {i} spans segs {}+{} of {nseg}",
                    s.first_seg, s.seg_count
                ));
            }
        }
        for (i, n) in bsp.nodes.iter().enumerate() {
            for c in n.children {
                let ok = if c & SUBSECTOR_BIT != 0 {
                    usize::from(c & !SUBSECTOR_BIT) < nsub
                } else {
                    usize::from(c) < nnode
                };
                if !ok {
                    return bad(format!(
                        "node {i} has child {c:#06x} ({nnode} nodes, {nsub} subsectors)"
                    ));
                }
            }
        }
        Ok(())
    }
}

fn adler32(data: &[u8]) -> u32 {
    const MOD: u32 = 65521;
    let (mut a, mut b) = (1u32, 0u32);
    for &byte in data {
        a = (a + u32::from(byte)) % MOD;
        b = (b + a) % MOD;
    }
    (b << 16) | a
}

fn decode_all<R: Record>(map: &str, data: &[u8]) -> Result<Vec<R>, MapError> {
    if !data.len().is_multiple_of(R::SIZE) {
        return Err(MapError::BadLumpSize {
            map: map.to_string(),
            lump: R::LUMP,
            size: data.len(),
            record: R::SIZE,
        });
    }
    Ok(data.chunks_exact(R::SIZE).map(R::decode).collect())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::wad::WadKind;

    fn tex(name: &str) -> [u8; 8] {
        let mut t = [0u8; 8];
        t[..name.len()].copy_from_slice(name.as_bytes());
        t
    }

    /// A closed polygon with its sector's floor and ceiling heights.
    pub(crate) type Room<'a> = (&'a [(i16, i16)], i16, i16);

    /// Builds a map from closed polygons, each its own sector `(floor, ceiling)`.
    /// An edge shared by two polygons (listed in opposite directions) becomes one
    /// two-sided linedef. Polygons run clockwise so that sectors lie on the right.
    pub(crate) fn build_map(polys: &[Room], things: &[Thing]) -> Map {
        let mut map = Map {
            name: "MAP01".into(),
            things: things.to_vec(),
            linedefs: vec![],
            sidedefs: vec![],
            vertexes: vec![],
            sectors: vec![],
            bsp: None,
        };
        fn vertex(map: &mut Map, (x, y): (i16, i16)) -> u16 {
            if let Some(i) = map.vertexes.iter().position(|v| v.x == x && v.y == y) {
                return i as u16;
            }
            map.vertexes.push(Vertex { x, y });
            (map.vertexes.len() - 1) as u16
        }
        for (sector, (points, floor, ceiling)) in polys.iter().enumerate() {
            map.sectors.push(Sector {
                floor: *floor,
                ceiling: *ceiling,
                floor_tex: tex("FLOOR0_1"),
                ceiling_tex: tex("CEIL1_1"),
                light: 160,
                special: 0,
                tag: 0,
            });
            for i in 0..points.len() {
                let a = vertex(&mut map, points[i]);
                let b = vertex(&mut map, points[(i + 1) % points.len()]);
                map.sidedefs.push(Sidedef {
                    x_offset: 0,
                    y_offset: 0,
                    upper: tex("-"),
                    lower: tex("-"),
                    middle: tex("STARTAN2"),
                    sector: sector as u16,
                });
                let side = (map.sidedefs.len() - 1) as u16;
                if let Some(l) = map.linedefs.iter_mut().find(|l| l.v1 == b && l.v2 == a) {
                    l.sides[1] = side;
                    l.flags = 4;
                } else {
                    map.linedefs.push(Linedef {
                        v1: a,
                        v2: b,
                        flags: 1,
                        special: 0,
                        tag: 0,
                        sides: [side, NO_SIDE],
                    });
                }
            }
        }
        map
    }

    pub(crate) fn wad_with(map: &Map) -> Wad {
        let mut wad = Wad::new(WadKind::Pwad);
        wad.lumps.push(Lump::new(&map.name, vec![]));
        wad.lumps.extend(map.encode());
        wad
    }

    pub(crate) const SQUARE: &[(i16, i16)] = &[(0, 0), (0, 1024), (1024, 1024), (1024, 0)];

    fn thing(x: i16, y: i16, kind: u16) -> Thing {
        Thing {
            x,
            y,
            angle: 0,
            kind,
            flags: 7,
        }
    }

    #[test]
    fn map_round_trips_through_wad_bytes() {
        let mut map = build_map(
            &[(SQUARE, 0, 128)],
            &[thing(512, 512, 1), thing(100, 100, 3001)],
        );
        map.bsp = Some(Bsp {
            segs: vec![Seg {
                v1: 0,
                v2: 1,
                angle: 16384,
                linedef: 0,
                direction: 0,
                offset: 0,
            }],
            subsectors: vec![Subsector {
                seg_count: 1,
                first_seg: 0,
            }],
            nodes: vec![Node {
                x: 0,
                y: 0,
                dx: 0,
                dy: 1024,
                bbox: [[1024, 0, 0, 1024], [1024, 0, -5, 0]],
                children: [SUBSECTOR_BIT, SUBSECTOR_BIT],
            }],
        });
        let wad = wad_with(&map);
        let parsed = Wad::parse(&wad.to_bytes().unwrap()).unwrap();
        let entries = parsed.maps();
        assert_eq!(entries.len(), 1);
        let back = Map::read(&parsed, &entries[0]).unwrap();
        assert_eq!(back, map);
        assert_eq!(back.things[1].kind, 3001);
        assert_eq!(back.linedefs.len(), 4);
    }

    #[test]
    fn shared_edges_become_two_sided_lines() {
        let left: &[(i16, i16)] = &[(0, 0), (0, 256), (256, 256), (256, 0)];
        let right: &[(i16, i16)] = &[(256, 0), (256, 256), (512, 256), (512, 0)];
        let map = build_map(&[(left, 0, 128), (right, 0, 128)], &[]);
        assert_eq!(map.linedefs.len(), 7);
        assert_eq!(
            map.linedefs
                .iter()
                .filter(|l| l.sides[1] != NO_SIDE)
                .count(),
            1
        );
    }

    #[test]
    fn hexen_and_udmf_maps_are_refused_clearly() {
        let map = build_map(&[(SQUARE, 0, 128)], &[]);
        let mut wad = wad_with(&map);
        wad.lumps.push(Lump::new("BEHAVIOR", vec![0; 16]));
        let entry = &wad.maps()[0];
        assert_eq!(MapFormat::of(&wad, entry), MapFormat::Hexen);
        let err = Map::read(&wad, entry).unwrap_err();
        assert!(matches!(
            err,
            MapError::UnsupportedFormat {
                format: "Hexen/ZDoom",
                ..
            }
        ));
        assert!(err.to_string().contains("20-byte THINGS"), "{err}");

        let mut udmf = Wad::new(WadKind::Pwad);
        for name in ["MAP01", "TEXTMAP", "ENDMAP"] {
            udmf.lumps.push(Lump::new(name, vec![]));
        }
        let entry = &udmf.maps()[0];
        assert_eq!(entry.end, 3);
        assert!(matches!(
            Map::read(&udmf, entry),
            Err(MapError::UnsupportedFormat { format: "UDMF", .. })
        ));
    }

    #[test]
    fn bad_lumps_are_typed_errors() {
        let map = build_map(&[(SQUARE, 0, 128)], &[]);
        let mut wad = wad_with(&map);
        wad.lumps[1].data.push(0);
        let entry = wad.maps()[0].clone();
        assert!(matches!(
            Map::read(&wad, &entry),
            Err(MapError::BadLumpSize {
                lump: "THINGS",
                size: 1,
                record: 10,
                ..
            })
        ));

        let mut bad = map.clone();
        bad.sidedefs[0].sector = 9;
        let wad = wad_with(&bad);
        let err = Map::read(&wad, &wad.maps()[0]).unwrap_err();
        assert!(matches!(err, MapError::BadReference { .. }), "{err}");

        let mut wad = wad_with(&map);
        wad.lumps.retain(|l| l.name() != "SECTORS");
        let entry = wad.maps()[0].clone();
        assert!(matches!(
            Map::read(&wad, &entry),
            Err(MapError::MissingLump {
                lump: "SECTORS",
                ..
            })
        ));
    }

    #[test]
    fn store_refreshes_the_glbsp_checksum() {
        assert_eq!(adler32(b"Wikipedia"), 0x11E6_0398);
        let mut map = build_map(&[(SQUARE, 0, 128)], &[]);
        let mut wad = wad_with(&map);
        let text = b"LEVEL=MAP01\nCHECKSUM=0x00000000\n".to_vec();
        wad.lumps.push(Lump::new("GL_MAP01", text));
        let entry = wad.maps()[0].clone();
        map.linedefs[0].special = 11;
        map.store(&mut wad, &entry);
        let mut data = wad.lumps[4].data.clone();
        data.extend_from_slice(&wad.lumps[2].data);
        let expected = format!("LEVEL=MAP01\nCHECKSUM=0x{:08x}\n", adler32(&data));
        assert_eq!(wad.lumps.last().unwrap().data, expected.as_bytes());
    }

    #[test]
    fn extended_nodes_are_kept_raw() {
        let map = build_map(&[(SQUARE, 0, 128)], &[]);
        let mut wad = wad_with(&map);
        wad.lumps.push(Lump::new("SEGS", vec![]));
        wad.lumps.push(Lump::new("SSECTORS", vec![]));
        wad.lumps.push(Lump::new("NODES", b"ZNOD\x78\x9c".to_vec()));
        let entry = wad.maps()[0].clone();
        let read = Map::read(&wad, &entry).unwrap();
        assert!(read.bsp.is_none());
        read.store(&mut wad, &entry);
        assert_eq!(wad.lumps.last().unwrap().data, b"ZNOD\x78\x9c");
    }
}
