use std::collections::BTreeMap;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use d2ah_maps::things::{self, Category};
use d2ah_maps::{make_deathmatch, DeathmatchOptions, Map, MapError, Wad};

#[derive(Parser)]
#[command(
    name = "d2ah-maps",
    about = "Inspect Doom WADs and make their maps deathmatch-ready"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the maps of a WAD with thing counts by type and deathmatch starts.
    Info { wad: PathBuf },
    /// Remove monsters and add deathmatch starts to every map of a WAD.
    Deathmatch {
        input: PathBuf,
        output: PathBuf,
        /// Deathmatch starts each map should have in total.
        #[arg(long, default_value_t = 8)]
        starts: usize,
        /// Chooses the first start; the others follow by farthest-point sampling.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Zero glBSP's build time in GL node markers so equal input gives equal bytes.
        #[arg(long)]
        reproducible: bool,
    },
}

fn main() -> Result<()> {
    let mut out = io::stdout().lock();
    let result = match Cli::parse().command {
        Command::Info { wad } => info(&wad, &mut out),
        Command::Deathmatch {
            input,
            output,
            starts,
            seed,
            reproducible,
        } => deathmatch(
            &input,
            &output,
            &DeathmatchOptions { starts, seed },
            reproducible,
            &mut out,
        ),
    };
    match result {
        // A reader that stops early (`| head`) is not an error.
        Err(e)
            if e.downcast_ref::<io::Error>()
                .is_some_and(|e| e.kind() == io::ErrorKind::BrokenPipe) =>
        {
            Ok(())
        }
        other => other,
    }
}

fn info(path: &Path, out: &mut impl Write) -> Result<()> {
    let wad = Wad::read(path)?;
    let maps = wad.maps();
    writeln!(
        out,
        "{}: {:?}, {} lumps, {} map(s)",
        path.display(),
        wad.kind,
        wad.lumps.len(),
        maps.len()
    )?;
    for entry in &maps {
        let map = match Map::read(&wad, entry) {
            Ok(map) => map,
            Err(e @ MapError::UnsupportedFormat { .. }) => {
                writeln!(out, "{e}")?;
                continue;
            }
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let bsp =
            map.bsp
                .as_ref()
                .map_or("not decoded (absent or extended format)".to_string(), |b| {
                    format!(
                        "{} nodes, {} subsectors, {} segs",
                        b.nodes.len(),
                        b.subsectors.len(),
                        b.segs.len()
                    )
                });
        writeln!(
            out,
            "{} (Doom format): {} vertexes, {} linedefs, {} sidedefs, {} sectors; nodes: {bsp}",
            map.name,
            map.vertexes.len(),
            map.linedefs.len(),
            map.sidedefs.len(),
            map.sectors.len()
        )?;
        let mut by_type: BTreeMap<u16, usize> = BTreeMap::new();
        let mut by_category: BTreeMap<Category, usize> = BTreeMap::new();
        for t in &map.things {
            *by_type.entry(t.kind).or_default() += 1;
            *by_category.entry(things::category(t.kind)).or_default() += 1;
        }
        let count = |c| by_category.get(&c).copied().unwrap_or(0);
        writeln!(
    out,
            "  things: {} (deathmatch starts {}, player starts {}, monsters {}, weapons {}, ammo {}, health {}, armor {}, powerups {})",
            map.things.len(),
            count(Category::DeathmatchStart),
            count(Category::PlayerStart),
            count(Category::Monster),
            count(Category::Weapon),
            count(Category::Ammo),
            count(Category::Health),
            count(Category::Armor),
            count(Category::Powerup),
        )?;
        for (kind, n) in by_type {
            writeln!(
                out,
                "  {n:5}  {kind:5}  {}",
                things::name(kind).unwrap_or("(decoration or unknown)")
            )?;
        }
    }
    Ok(())
}

fn deathmatch(
    input: &Path,
    output: &Path,
    opts: &DeathmatchOptions,
    reproducible: bool,
    out: &mut impl Write,
) -> Result<()> {
    let mut wad = Wad::read(input)?;
    let maps = wad.maps();
    if maps.is_empty() {
        return Err(MapError::NoMaps).with_context(|| input.display().to_string());
    }
    let mut reports = Vec::with_capacity(maps.len());
    for entry in &maps {
        let mut map =
            Map::read(&wad, entry).with_context(|| format!("reading {}", input.display()))?;
        reports.push((map.name.clone(), make_deathmatch(&mut map, opts)?));
        map.store(&mut wad, entry);
    }
    if reproducible {
        wad.clear_glbsp_time();
    }
    // Write before reporting, so that a closed stdout cannot lose the output.
    wad.write(output)?;
    for (name, r) in reports {
        writeln!(
    out,
            "{name}: removed {} monsters, disabled {} exits; deathmatch starts {} + {} = {} \
             (min separation {:.0}); reachable sectors {}/{}, unreachable pickups {}; candidate spots {}",
            r.monsters_removed,
            r.exits_disabled,
            r.starts_before,
            r.added.len(),
            r.starts_before + r.added.len(),
            r.min_separation,
            r.reachable_sectors,
            r.sectors,
            r.unreachable_pickups,
            r.candidate_spots
        )?;
        for t in &r.added {
            writeln!(out, "  start at ({}, {}) facing {}", t.x, t.y, t.angle)?;
        }
    }
    Ok(())
}
