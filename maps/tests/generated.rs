//! The committed maps (maps/train, maps/test) against maps/MANIFEST: hashes,
//! deathmatch readiness, and exact re-encoding.

use std::path::Path;

use d2ah_maps::things::{self, Category};
use d2ah_maps::{make_deathmatch, DeathmatchOptions, Map, Wad, WadKind};
use sha2::{Digest, Sha256};

struct Row {
    file: String,
    starts: usize,
    sha256: String,
}

fn manifest() -> Vec<Row> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("MANIFEST")).expect("maps/MANIFEST");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| {
            let cols: Vec<&str> = l.split('\t').collect();
            assert_eq!(cols.len(), 5, "MANIFEST row {l:?}");
            Row {
                file: cols[0].to_string(),
                sha256: cols[2].to_string(),
                starts: cols[3].parse().expect("starts column"),
            }
        })
        .collect()
}

fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for &x in data {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    (b << 16) | a
}

#[test]
fn manifest_lists_twenty_training_and_three_test_maps() {
    let rows = manifest();
    let count = |dir: &str| rows.iter().filter(|r| r.file.starts_with(dir)).count();
    assert_eq!((count("train/"), count("test/"), rows.len()), (20, 3, 23));
}

#[test]
fn committed_maps_match_the_manifest_and_are_deathmatch_ready() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for row in manifest() {
        let bytes = std::fs::read(root.join(&row.file)).unwrap();
        let digest: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(digest, row.sha256, "{}: sha256", row.file);

        let wad = Wad::parse(&bytes).unwrap();
        assert_eq!(wad.kind, WadKind::Pwad);
        assert_eq!(
            wad.to_bytes().unwrap(),
            bytes,
            "{}: re-encodes byte for byte",
            row.file
        );
        let entries = wad.maps();
        assert_eq!(entries.len(), 1, "{}", row.file);
        let map = Map::read(&wad, &entries[0]).unwrap();
        assert_eq!(map.name, "MAP01");
        assert!(map.bsp.is_some(), "{}: classic nodes", row.file);

        let count = |c| {
            map.things
                .iter()
                .filter(|t| things::category(t.kind) == c)
                .count()
        };
        assert_eq!(count(Category::DeathmatchStart), row.starts, "{}", row.file);
        assert!(row.starts >= 8);
        assert_eq!(count(Category::Monster), 0, "{}", row.file);
        for c in [
            Category::Weapon,
            Category::Ammo,
            Category::Health,
            Category::Armor,
        ] {
            assert!(count(c) > 0, "{}: no {c:?}", row.file);
        }

        // glBSP's checksum still matches the map data.
        let lump = |name: &str| {
            &wad.lumps[entries[0].marker..]
                .iter()
                .find(|l| l.name() == name)
                .unwrap()
                .data
        };
        let mut data = lump("VERTEXES").clone();
        data.extend_from_slice(lump("LINEDEFS"));
        let gl = String::from_utf8_lossy(lump("GL_MAP01")).into_owned();
        assert!(
            gl.contains(&format!("CHECKSUM=0x{:08x}", adler32(&data))),
            "{}: {gl}",
            row.file
        );
        assert!(
            gl.contains("TIME=0000-00-00 00:00:00.0000"),
            "{}: {gl}",
            row.file
        );

        // Already ready: the pass finds nothing left to do.
        let mut again = map.clone();
        let report = make_deathmatch(&mut again, &DeathmatchOptions::default()).unwrap();
        assert_eq!(
            (
                report.monsters_removed,
                report.exits_disabled,
                report.added.len()
            ),
            (0, 0, 0)
        );
        assert_eq!(report.unreachable_pickups, 0, "{}", row.file);
        assert_eq!(again, map);
    }
}
