//! Makes a map deathmatch-ready: monsters out, exits disabled, deathmatch starts in.
//!
//! Starts go on floor a player can walk to from player 1's start and back: the
//! sectors linked to its sector through passable two-sided linedefs, where each
//! crossing is a step up of at most 24 units with room to stand (lifts lowered
//! and doors opened). Candidate spots are the existing pickups and player starts
//! plus a grid over the map; a spot counts when the point lies in such a sector
//! (found with the linedefs, not the nodes) that is tall enough and harmless,
//! and no blocking line, ledge or solid decoration is within a player's reach of
//! it. Farthest-point sampling then spreads the starts out. Only things and line
//! specials change, neither of which the node lumps depend on.

use std::collections::HashSet;

use crate::map::{Linedef, Map, MapError, Thing, NO_SIDE};
use crate::things::{self, Category};

/// Doom's player: 16 units radius, 56 tall, climbs steps of up to 24.
const PLAYER_RADIUS: f64 = 16.0;
const PLAYER_HEIGHT: i32 = 56;
const MAX_STEP: i32 = 24;
/// Half-size of the square around a spot that no blocking line may cross.
const CLEARANCE: f64 = PLAYER_RADIUS + 8.0;
/// Distance kept from decorations, which can be solid with a radius of up to 32.
const OBSTACLE_CLEARANCE: f64 = PLAYER_RADIUS + 32.0;
const GRID_STEP: i32 = 32;
/// Starts closer than this would telefrag each other on simultaneous respawns.
const MIN_SEPARATION: f64 = 64.0;
/// Linedef flag: blocks players and monsters.
const ML_BLOCKING: u16 = 1;
/// Thing flags for a new start: present on every skill.
const ALL_SKILLS: u16 = 7;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeathmatchOptions {
    /// Deathmatch starts the map should have in total (existing ones count).
    pub starts: usize,
    /// Picks the first start when the map has none; the rest follow from it.
    pub seed: u64,
}

impl Default for DeathmatchOptions {
    fn default() -> Self {
        DeathmatchOptions { starts: 8, seed: 0 }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct DeathmatchReport {
    pub monsters_removed: usize,
    /// Exit lines whose special was cleared.
    pub exits_disabled: usize,
    /// Pickups outside the reachable sectors (secrets, scenery, or a sign that
    /// reachability missed a way in).
    pub unreachable_pickups: usize,
    pub starts_before: usize,
    pub added: Vec<Thing>,
    pub reachable_sectors: usize,
    pub sectors: usize,
    pub candidate_spots: usize,
    /// Smallest distance between two deathmatch starts afterwards.
    pub min_separation: f64,
}

/// Changes the map only on success.
pub fn make_deathmatch(
    map: &mut Map,
    opts: &DeathmatchOptions,
) -> Result<DeathmatchReport, MapError> {
    let p1 = map
        .things
        .iter()
        .find(|t| t.kind == things::PLAYER1_START)
        .copied()
        .ok_or_else(|| MapError::NoPlayerStart {
            map: map.name.clone(),
        })?;
    // Neither monsters nor exit specials bear on the geometry, so everything is
    // worked out on the map as it is and the changes made at the end.
    let geo = Geometry::new(map);
    let home = geo
        .sector_at(f64::from(p1.x), f64::from(p1.y))
        .ok_or_else(|| MapError::StartOutsideMap {
            map: map.name.clone(),
            x: p1.x,
            y: p1.y,
        })?;
    let reachable = geo.reachable_from(home);
    let candidates = geo.candidates(&reachable);
    let unreachable_pickups = map
        .things
        .iter()
        .filter(|t| things::is_pickup(t.kind))
        .filter(|t| {
            geo.sector_at(f64::from(t.x), f64::from(t.y))
                .is_none_or(|s| !reachable[s])
        })
        .count();
    let existing: Vec<(f64, f64)> = map
        .things
        .iter()
        .filter(|t| t.kind == things::DEATHMATCH_START)
        .map(|t| (f64::from(t.x), f64::from(t.y)))
        .collect();
    let picked = farthest_points(&candidates, &existing, opts);
    if existing.len() + picked.len() < opts.starts {
        return Err(MapError::NotEnoughSpots {
            map: map.name.clone(),
            wanted: opts.starts,
            found: existing.len() + picked.len(),
        });
    }

    let n = candidates.len().max(1) as f64;
    let centre = candidates
        .iter()
        .fold((0.0, 0.0), |acc, c| (acc.0 + c.0 / n, acc.1 + c.1 / n));
    let added: Vec<Thing> = picked
        .iter()
        .map(|&i| {
            let (x, y) = candidates[i];
            Thing {
                x: x as i16,
                y: y as i16,
                angle: facing((x, y), centre),
                kind: things::DEATHMATCH_START,
                flags: ALL_SKILLS,
            }
        })
        .collect();
    let all: Vec<(f64, f64)> = existing
        .iter()
        .copied()
        .chain(added.iter().map(|t| (f64::from(t.x), f64::from(t.y))))
        .collect();
    let min_separation = all
        .iter()
        .enumerate()
        .flat_map(|(i, a)| all[i + 1..].iter().map(move |b| dist(*a, *b)))
        .fold(f64::INFINITY, f64::min);
    let reachable_sectors = reachable.iter().filter(|&&r| r).count();

    let before = map.things.len();
    map.things.retain(|t| !things::is_monster(t.kind));
    let monsters_removed = before - map.things.len();
    map.things.extend_from_slice(&added);
    let exits_disabled = map
        .linedefs
        .iter_mut()
        .filter(|l| EXITS.contains(&l.special))
        .map(|l| l.special = 0)
        .count();
    Ok(DeathmatchReport {
        monsters_removed,
        exits_disabled,
        unreachable_pickups,
        starts_before: existing.len(),
        added,
        reachable_sectors,
        sectors: map.sectors.len(),
        candidate_spots: candidates.len(),
        min_separation,
    })
}

/// Indices of the candidates to add. Stops early, returning fewer than needed,
/// when no candidate is `MIN_SEPARATION` away from every start so far.
fn farthest_points(
    candidates: &[(f64, f64)],
    existing: &[(f64, f64)],
    opts: &DeathmatchOptions,
) -> Vec<usize> {
    let wanted = opts.starts.saturating_sub(existing.len());
    let mut nearest: Vec<f64> = candidates
        .iter()
        .map(|c| {
            existing
                .iter()
                .map(|e| dist(*c, *e))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let mut picked = Vec::with_capacity(wanted);
    while picked.len() < wanted && !candidates.is_empty() {
        let best = if existing.is_empty() && picked.is_empty() {
            (splitmix64(opts.seed) % candidates.len() as u64) as usize
        } else {
            // Strictly greater: ties go to the lower index, so the result
            // depends only on the input.
            let mut best = 0;
            for (i, &d) in nearest.iter().enumerate() {
                if d > nearest[best] {
                    best = i;
                }
            }
            if nearest[best] < MIN_SEPARATION {
                break;
            }
            best
        };
        picked.push(best);
        for (n, c) in nearest.iter_mut().zip(candidates) {
            *n = n.min(dist(*c, candidates[best]));
        }
    }
    picked
}

/// Degrees toward `to`, rounded to the 45-degree steps Doom's renderer shows.
fn facing(from: (f64, f64), to: (f64, f64)) -> u16 {
    let deg = (to.1 - from.1).atan2(to.0 - from.0).to_degrees();
    ((deg / 45.0).round() * 45.0).rem_euclid(360.0) as u16
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

fn splitmix64(seed: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Manual doors (opening the sector behind the line) and tagged doors that open.
const MANUAL_DOORS: &[u16] = &[1, 26, 27, 28, 31, 32, 33, 34, 117, 118];
const TAGGED_DOORS: &[u16] = &[
    2, 4, 29, 46, 61, 63, 86, 90, 99, 103, 105, 106, 108, 109, 111, 112, 114, 115, 133, 134, 135,
    136, 137,
];
/// Lifts: the tagged sector lowers to its lowest neighbouring floor.
const LIFTS: &[u16] = &[10, 21, 62, 88, 120, 121, 122, 123];
/// Exit switches and lines: one use would end the match for everyone.
const EXITS: &[u16] = &[11, 51, 52, 124, 197, 198];

/// How far a sector's surfaces can move: floor between `floor_lo` and
/// `floor_hi` (lifts), ceiling up to `ceiling_hi` (doors).
#[derive(Clone, Copy)]
struct Span {
    floor_lo: i32,
    floor_hi: i32,
    ceiling_hi: i32,
}

/// Strongly connected components (Kosaraju) of the sectors reachable from
/// `start` along `out`; `into` holds the same edges reversed. Sectors not
/// reachable get `None`. Iterative, since maps have thousands of sectors.
fn components(start: usize, out: &[Vec<usize>], into: &[Vec<usize>]) -> Vec<Option<usize>> {
    let n = out.len();
    let mut seen = vec![false; n];
    let mut finished = Vec::with_capacity(n);
    let mut stack = vec![(start, 0)];
    seen[start] = true;
    while let Some((s, next)) = stack.last_mut() {
        if let Some(&t) = out[*s].get(*next) {
            *next += 1;
            if !seen[t] {
                seen[t] = true;
                stack.push((t, 0));
            }
        } else {
            finished.push(*s);
            stack.pop();
        }
    }
    let mut component = vec![None; n];
    let mut count = 0;
    for &root in finished.iter().rev() {
        if component[root].is_some() {
            continue;
        }
        component[root] = Some(count);
        let mut todo = vec![root];
        while let Some(s) = todo.pop() {
            for &t in &into[s] {
                if seen[t] && component[t].is_none() {
                    component[t] = Some(count);
                    todo.push(t);
                }
            }
        }
        count += 1;
    }
    component
}

struct Geometry<'a> {
    map: &'a Map,
    spans: Vec<Span>,
}

impl<'a> Geometry<'a> {
    fn new(map: &'a Map) -> Geometry<'a> {
        let side_sector = |side: u16| {
            (side != NO_SIDE).then(|| usize::from(map.sidedefs[usize::from(side)].sector))
        };
        let n = map.sectors.len();
        let mut neighbours = vec![Vec::new(); n];
        for l in &map.linedefs {
            if let (Some(a), Some(b)) = (side_sector(l.sides[0]), side_sector(l.sides[1])) {
                neighbours[a].push(b);
                neighbours[b].push(a);
            }
        }
        let floor = |s: usize| i32::from(map.sectors[s].floor);
        let ceiling = |s: usize| i32::from(map.sectors[s].ceiling);
        let mut spans: Vec<Span> = (0..n)
            .map(|s| Span {
                floor_lo: floor(s),
                floor_hi: floor(s),
                ceiling_hi: ceiling(s),
            })
            .collect();
        let tagged = |tag: u16| (0..n).filter(move |&s| tag != 0 && map.sectors[s].tag == tag);
        for l in &map.linedefs {
            let targets: Vec<usize> = if MANUAL_DOORS.contains(&l.special) {
                side_sector(l.sides[1]).into_iter().collect()
            } else if TAGGED_DOORS.contains(&l.special) || LIFTS.contains(&l.special) {
                tagged(l.tag).collect()
            } else {
                continue;
            };
            for s in targets {
                let around = neighbours[s].iter().copied();
                if LIFTS.contains(&l.special) {
                    let lowest = around
                        .map(floor)
                        .chain([floor(s)])
                        .min()
                        .unwrap_or(floor(s));
                    spans[s].floor_lo = spans[s].floor_lo.min(lowest);
                } else if let Some(lowest) = around.map(ceiling).min() {
                    // Doom opens a door to 4 below the lowest surrounding ceiling.
                    spans[s].ceiling_hi = spans[s].ceiling_hi.max(lowest - 4);
                }
            }
        }
        Geometry { map, spans }
    }

    fn ends(&self, l: &Linedef) -> ((f64, f64), (f64, f64)) {
        let v = |i: u16| {
            let v = self.map.vertexes[usize::from(i)];
            (f64::from(v.x), f64::from(v.y))
        };
        (v(l.v1), v(l.v2))
    }

    fn side_sector(&self, side: u16) -> Option<usize> {
        (side != NO_SIDE).then(|| usize::from(self.map.sidedefs[usize::from(side)].sector))
    }

    /// The sector containing a point: cast a ray east and take the side of the
    /// nearest linedef it crosses that faces the point; a missing side is the
    /// void outside the map. The ray runs half a unit above the point so that it
    /// never passes through a vertex (vertices have integer coordinates).
    fn sector_at(&self, x: f64, y: f64) -> Option<usize> {
        let y = y + 0.5;
        let mut nearest: Option<(f64, &Linedef)> = None;
        for l in &self.map.linedefs {
            let (a, b) = self.ends(l);
            if (a.1 > y) == (b.1 > y) {
                continue;
            }
            let xi = a.0 + (y - a.1) / (b.1 - a.1) * (b.0 - a.0);
            if xi >= x && nearest.is_none_or(|(d, _)| xi - x < d) {
                nearest = Some((xi - x, l));
            }
        }
        let (_, l) = nearest?;
        let (a, b) = self.ends(l);
        // Negative cross product: the point is on the right, the front side.
        let cross = (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
        self.side_sector(if cross < 0.0 { l.sides[0] } else { l.sides[1] })
    }

    fn passable(&self, l: &Linedef) -> Option<(usize, usize)> {
        if l.flags & ML_BLOCKING != 0 {
            return None;
        }
        Some((self.side_sector(l.sides[0])?, self.side_sector(l.sides[1])?))
    }

    /// Whether a player can cross from sector `a` into `b` at some point: a step
    /// up of at most 24 (any drop) and room to stand, with lifts down and doors open.
    fn can_walk(&self, a: usize, b: usize) -> bool {
        let (a, b) = (self.spans[a], self.spans[b]);
        b.floor_lo - a.floor_hi <= MAX_STEP
            && a.ceiling_hi.min(b.ceiling_hi) - a.floor_lo.max(b.floor_lo) >= PLAYER_HEIGHT
    }

    /// The play area: of the sector groups a player can reach from `home`
    /// within which every sector can be walked to from every other, the one
    /// with the largest floor area (the start may sit on a pedestal it cannot be
    /// climbed back onto; pits and ledges are left out too). Ties go to the
    /// group found first, the one holding `home`.
    fn reachable_from(&self, home: usize) -> Vec<bool> {
        let n = self.map.sectors.len();
        let (mut out, mut into) = (vec![Vec::new(); n], vec![Vec::new(); n]);
        for (a, b) in self.map.linedefs.iter().filter_map(|l| self.passable(l)) {
            for (from, to) in [(a, b), (b, a)] {
                if self.can_walk(from, to) {
                    out[from].push(to);
                    into[to].push(from);
                }
            }
        }
        let component = components(home, &out, &into);
        let areas = self.sector_areas();
        let mut totals: Vec<f64> = Vec::new();
        for (c, area) in component.iter().zip(&areas) {
            if let Some(c) = *c {
                if totals.len() <= c {
                    totals.resize(c + 1, 0.0);
                }
                totals[c] += area;
            }
        }
        let mut best = 0;
        for (c, &t) in totals.iter().enumerate() {
            if t > totals[best] {
                best = c;
            }
        }
        component.iter().map(|&c| c == Some(best)).collect()
    }

    /// Floor area of each sector by the shoelace formula over its linedefs: a
    /// line adds its edge with the sector on the right (front), subtracts it with
    /// the sector on the left, so holes such as pillars come out.
    fn sector_areas(&self) -> Vec<f64> {
        let mut twice = vec![0.0; self.map.sectors.len()];
        for l in &self.map.linedefs {
            let (a, b) = self.ends(l);
            let cross = a.0 * b.1 - b.0 * a.1;
            if let Some(s) = self.side_sector(l.sides[0]) {
                twice[s] -= cross;
            }
            if let Some(s) = self.side_sector(l.sides[1]) {
                twice[s] += cross;
            }
        }
        twice.iter().map(|t| t.abs() / 2.0).collect()
    }

    /// Tall enough for a player and not hurting one.
    fn standable(&self, sector: usize) -> bool {
        let s = &self.map.sectors[sector];
        // Classic damaging specials, then Boom's generalized damage bits.
        let damaging = matches!(s.special, 4 | 5 | 7 | 11 | 16) || s.special & 0x60 != 0;
        i32::from(s.ceiling) - i32::from(s.floor) >= PLAYER_HEIGHT && !damaging
    }

    /// Whether a player standing next to the line is stopped by it (or would
    /// fall off a ledge across it) as the map is at the start.
    fn blocks_player(&self, l: &Linedef) -> bool {
        let Some((a, b)) = self.passable(l) else {
            return true;
        };
        let (a, b) = (&self.map.sectors[a], &self.map.sectors[b]);
        let step = (i32::from(a.floor) - i32::from(b.floor)).abs();
        let gap = i32::from(a.ceiling.min(b.ceiling)) - i32::from(a.floor.max(b.floor));
        step > MAX_STEP || gap < PLAYER_HEIGHT
    }

    fn spot_ok(&self, x: f64, y: f64, reachable: &[bool], obstacles: &[(f64, f64)]) -> bool {
        let Some(s) = self.sector_at(x, y) else {
            return false;
        };
        if !reachable[s] || !self.standable(s) {
            return false;
        }
        let bx = (x - CLEARANCE, y - CLEARANCE, x + CLEARANCE, y + CLEARANCE);
        let walls = self.map.linedefs.iter().any(|l| {
            let (a, b) = self.ends(l);
            segment_hits_box(a, b, bx) && self.blocks_player(l)
        });
        !walls
            && obstacles
                .iter()
                .all(|o| dist(*o, (x, y)) >= OBSTACLE_CLEARANCE)
    }

    /// Good spots: open-spot things first (in map order), then a grid.
    fn candidates(&self, reachable: &[bool]) -> Vec<(f64, f64)> {
        let obstacles: Vec<(f64, f64)> = self
            .map
            .things
            .iter()
            .filter(|t| {
                matches!(
                    things::category(t.kind),
                    Category::Other | Category::Teleport
                )
            })
            .map(|t| (f64::from(t.x), f64::from(t.y)))
            .collect();
        let spots = self
            .map
            .things
            .iter()
            .filter(|t| things::is_open_spot(t.kind) && t.kind != things::DEATHMATCH_START)
            .map(|t| (i32::from(t.x), i32::from(t.y)));
        let (xs, ys): (Vec<i32>, Vec<i32>) = self
            .map
            .vertexes
            .iter()
            .map(|v| (i32::from(v.x), i32::from(v.y)))
            .unzip();
        let (x0, x1) = (
            xs.iter().min().copied().unwrap_or(0),
            xs.iter().max().copied().unwrap_or(0),
        );
        let (y0, y1) = (
            ys.iter().min().copied().unwrap_or(0),
            ys.iter().max().copied().unwrap_or(0),
        );
        let grid = (y0 / GRID_STEP..=y1 / GRID_STEP)
            .flat_map(|gy| {
                (x0 / GRID_STEP..=x1 / GRID_STEP).map(move |gx| (gx * GRID_STEP, gy * GRID_STEP))
            })
            .filter(|&(x, y)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y));
        let mut tried = HashSet::new();
        spots
            .chain(grid)
            .filter(|&p| tried.insert(p))
            .map(|(x, y)| (f64::from(x), f64::from(y)))
            .filter(|p| self.spot_ok(p.0, p.1, reachable, &obstacles))
            .collect()
    }
}

/// Liang-Barsky: does segment a-b touch the box (min x, min y, max x, max y)?
fn segment_hits_box(a: (f64, f64), b: (f64, f64), bx: (f64, f64, f64, f64)) -> bool {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - bx.0),
        (dx, bx.2 - a.0),
        (-dy, a.1 - bx.1),
        (dy, bx.3 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::tests::{build_map, wad_with, SQUARE};
    use crate::map::Map;
    use crate::wad::Wad;

    fn thing(x: i16, y: i16, kind: u16) -> Thing {
        Thing {
            x,
            y,
            angle: 0,
            kind,
            flags: 7,
        }
    }

    fn starts(map: &Map) -> Vec<(f64, f64)> {
        map.things
            .iter()
            .filter(|t| t.kind == things::DEATHMATCH_START)
            .map(|t| (f64::from(t.x), f64::from(t.y)))
            .collect()
    }

    #[test]
    fn square_room_gets_eight_spread_starts_inside() {
        let mut map = build_map(
            &[(SQUARE, 0, 128)],
            &[thing(512, 512, 1), thing(300, 700, 2012)],
        );
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.added.len(), 8);
        assert_eq!(report.starts_before, 0);
        assert_eq!(report.reachable_sectors, 1);
        let starts = starts(&map);
        assert_eq!(starts.len(), 8);
        for &(x, y) in &starts {
            assert!(
                (CLEARANCE..=1024.0 - CLEARANCE).contains(&x),
                "x {x} in the wall"
            );
            assert!(
                (CLEARANCE..=1024.0 - CLEARANCE).contains(&y),
                "y {y} in the wall"
            );
        }
        // Eight points spread over a 1024 square are far apart: corners and edges.
        assert!(report.min_separation >= 300.0, "{}", report.min_separation);

        // The result survives a WAD round trip, and the original things are kept.
        let wad = Wad::parse(&wad_with(&map).to_bytes().unwrap()).unwrap();
        let back = Map::read(&wad, &wad.maps()[0]).unwrap();
        assert_eq!(back.things, map.things);
        assert_eq!(
            back.things[..2],
            [thing(512, 512, 1), thing(300, 700, 2012)]
        );
    }

    #[test]
    fn seed_changes_the_first_pick_and_is_deterministic() {
        let base = build_map(&[(SQUARE, 0, 128)], &[thing(512, 512, 1)]);
        let run = |seed| {
            let mut m = base.clone();
            make_deathmatch(&mut m, &DeathmatchOptions { starts: 8, seed })
                .unwrap()
                .added
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn monsters_are_removed_and_the_rest_kept() {
        let kept = [
            thing(512, 512, 1),
            thing(600, 600, 2001),
            thing(50, 50, 2035),
            thing(700, 200, 2012),
        ];
        let monsters = [
            thing(100, 100, 3001),
            thing(200, 900, 9),
            thing(900, 900, 9057),
            thing(400, 400, 16),
        ];
        let mut all = kept.to_vec();
        all.extend_from_slice(&monsters);
        let mut map = build_map(&[(SQUARE, 0, 128)], &all);
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.monsters_removed, 4);
        assert!(map.things.iter().all(|t| !things::is_monster(t.kind)));
        assert_eq!(map.things[..4], kept);
        // No start next to the barrel (a possibly solid decoration).
        assert!(starts(&map)
            .iter()
            .all(|&s| dist(s, (50.0, 50.0)) >= OBSTACLE_CLEARANCE));
    }

    /// Turns sector `inner` (built as its own polygon inside sector 0) into an
    /// island of sector 0: its edges get back sides facing the room around it.
    fn make_island(map: &mut Map, inner: u16) {
        for l in &mut map.linedefs {
            if map.sidedefs[l.sides[0] as usize].sector == inner && l.sides[1] == NO_SIDE {
                map.sidedefs.push(map.sidedefs[l.sides[0] as usize]);
                map.sidedefs.last_mut().unwrap().sector = 0;
                l.sides[1] = (map.sidedefs.len() - 1) as u16;
                l.flags = 4;
            }
        }
    }

    const PILLAR: &[(i16, i16)] = &[(384, 384), (384, 640), (640, 640), (640, 384)];

    #[test]
    fn starts_avoid_pillars_and_sealed_rooms() {
        // A room with a solid pillar (floor = ceiling) in the middle, and a second
        // room with no passable line to the first.
        let sealed: &[(i16, i16)] = &[(2048, 0), (2048, 1024), (3072, 1024), (3072, 0)];
        let mut map = build_map(
            &[(SQUARE, 0, 128), (PILLAR, 0, 0), (sealed, 0, 128)],
            &[thing(100, 100, 1), thing(2500, 500, 2012)],
        );
        make_island(&mut map, 1);
        let geo = Geometry::new(&map);
        assert_eq!(geo.sector_at(100.0, 100.0), Some(0));
        assert_eq!(geo.sector_at(512.0, 512.0), Some(1));
        assert_eq!(geo.sector_at(2500.0, 500.0), Some(2));
        assert_eq!(
            geo.sector_at(1500.0, 500.0),
            None,
            "between the rooms is void"
        );
        assert_eq!(geo.sector_at(-10.0, 500.0), None);
        assert_eq!(
            geo.sector_areas(),
            vec![
                1024.0 * 1024.0 - 256.0 * 256.0,
                256.0 * 256.0,
                1024.0 * 1024.0
            ]
        );

        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(
            report.reachable_sectors, 1,
            "the room: the pillar is solid, the other room sealed"
        );
        assert_eq!(
            report.unreachable_pickups, 1,
            "the medikit in the sealed room"
        );
        for (x, y) in starts(&map) {
            assert!(x < 1024.0, "start at ({x}, {y}) outside the first room");
            let in_pillar = (384.0 - CLEARANCE..=640.0 + CLEARANCE).contains(&x)
                && (384.0 - CLEARANCE..=640.0 + CLEARANCE).contains(&y);
            assert!(!in_pillar, "start at ({x}, {y}) in or against the pillar");
        }
    }

    #[test]
    fn a_start_on_a_pedestal_still_finds_the_room() {
        // Player 1 stands on a block 48 high: it can jump down, not climb back.
        let mut map = build_map(
            &[(SQUARE, 0, 256), (PILLAR, 48, 256)],
            &[thing(512, 512, 1)],
        );
        make_island(&mut map, 1);
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!((report.reachable_sectors, report.added.len()), (1, 8));
        let geo = Geometry::new(&map);
        assert!(starts(&map)
            .iter()
            .all(|s| geo.sector_at(s.0, s.1) == Some(0)));
    }

    const EAST: &[(i16, i16)] = &[(1024, 0), (1024, 1024), (2048, 1024), (2048, 0)];

    fn in_east(map: &Map) -> usize {
        starts(map).iter().filter(|s| s.0 > 1024.0).count()
    }

    #[test]
    fn cliffs_lifts_and_doors_decide_reachability() {
        // East room 200 units up: a cliff, scenery only.
        let mut map = build_map(&[(SQUARE, 0, 256), (EAST, 200, 400)], &[thing(100, 100, 1)]);
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!((report.reachable_sectors, in_east(&map)), (1, 0));

        // A smaller west room 200 units down: players drop in, cannot climb back.
        let west: &[(i16, i16)] = &[(-512, 0), (-512, 1024), (0, 1024), (0, 0)];
        let mut map = build_map(&[(SQUARE, 200, 456), (west, 0, 456)], &[thing(900, 900, 1)]);
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.reachable_sectors, 1);
        assert!(starts(&map).iter().all(|s| s.0 > 0.0));

        // The same cliff as a lift (tagged from a west wall) is reachable.
        let mut map = build_map(&[(SQUARE, 0, 256), (EAST, 128, 400)], &[thing(100, 100, 1)]);
        map.sectors[1].tag = 5;
        map.linedefs[0].special = 62;
        map.linedefs[0].tag = 5;
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.reachable_sectors, 2);
        assert!(in_east(&map) > 0);

        // A closed door sector between two rooms: reachable once it is a door.
        let door: &[(i16, i16)] = &[(1024, 0), (1024, 1024), (1040, 1024), (1040, 0)];
        let far: &[(i16, i16)] = &[(1040, 0), (1040, 1024), (2048, 1024), (2048, 0)];
        let closed = build_map(
            &[(SQUARE, 0, 256), (door, 0, 0), (far, 0, 256)],
            &[thing(100, 100, 1)],
        );
        let mut map = closed.clone();
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!((report.reachable_sectors, in_east(&map)), (1, 0));
        let mut map = closed;
        let line = map
            .linedefs
            .iter()
            .position(|l| l.sides[1] != NO_SIDE)
            .unwrap();
        assert_eq!(
            map.sidedefs[map.linedefs[line].sides[1] as usize].sector, 1,
            "door behind the line"
        );
        map.linedefs[line].special = 1;
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.reachable_sectors, 3);
        assert!(in_east(&map) > 0);
    }

    #[test]
    fn exits_are_disabled() {
        let mut map = build_map(&[(SQUARE, 0, 128)], &[thing(512, 512, 1)]);
        map.linedefs[2].special = 11;
        map.linedefs[3].special = 48;
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!(report.exits_disabled, 1);
        assert_eq!((map.linedefs[2].special, map.linedefs[3].special), (0, 48));
    }

    #[test]
    fn missing_player_start_or_room_is_an_error() {
        let mut map = build_map(&[(SQUARE, 0, 128)], &[thing(10, 10, 2012)]);
        assert!(matches!(
            make_deathmatch(&mut map, &DeathmatchOptions::default()),
            Err(MapError::NoPlayerStart { .. })
        ));
        let mut map = build_map(&[(SQUARE, 0, 128)], &[thing(2000, 10, 1)]);
        assert!(matches!(
            make_deathmatch(&mut map, &DeathmatchOptions::default()),
            Err(MapError::StartOutsideMap { .. })
        ));
        let tiny: &[(i16, i16)] = &[(0, 0), (0, 128), (128, 128), (128, 0)];
        let mut map = build_map(&[(tiny, 0, 128)], &[thing(64, 64, 1), thing(32, 32, 3001)]);
        let original = map.clone();
        let err = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap_err();
        assert_eq!(map, original, "a failed pass leaves the map as it was");
        // A 128-unit room fits at most four starts 64 units apart.
        assert!(
            matches!(
                err,
                MapError::NotEnoughSpots {
                    wanted: 8,
                    found: 1..=4,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn existing_starts_count_toward_the_total() {
        let mut map = build_map(
            &[(SQUARE, 0, 128)],
            &[thing(512, 512, 1), thing(100, 100, 11)],
        );
        let report = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert_eq!((report.starts_before, report.added.len()), (1, 7));
        let again = make_deathmatch(&mut map, &DeathmatchOptions::default()).unwrap();
        assert!(again.added.is_empty());
    }

    #[test]
    fn box_and_facing_helpers() {
        let bx = (0.0, 0.0, 10.0, 10.0);
        assert!(segment_hits_box((-5.0, 5.0), (15.0, 5.0), bx));
        assert!(segment_hits_box((5.0, 5.0), (6.0, 6.0), bx), "inside");
        assert!(!segment_hits_box((-5.0, 20.0), (15.0, 20.0), bx));
        assert!(!segment_hits_box((-5.0, 12.0), (12.0, -5.0 + 30.0), bx));
        assert_eq!(facing((0.0, 0.0), (10.0, 0.0)), 0);
        assert_eq!(facing((0.0, 0.0), (0.0, 10.0)), 90);
        assert_eq!(facing((0.0, 0.0), (-10.0, -9.0)), 225);
    }
}
