//! The committed deathmatch maps (maps/train, maps/test) in the real engine.
//!
//! What is checked, and how:
//! - The MANIFEST: one row per committed WAD (20 training, 3 test maps), each WAD's
//!   sha256 equal to its row (hashed here with a SHA-256 written for this test), the
//!   row's deathmatch-start count equal to the number of deathmatch starts in the WAD.
//! - Deathmatch starts, from the WAD's THINGS (read with `d2ah-maps`): at least 8, on
//!   pairwise distinct spots farther apart than a player is wide, so 8 players have 8
//!   places to spawn. The engine API exposes no objects list (only the labels of what
//!   is on screen), so the engine cannot show us every player's spawn. What the engine
//!   does show, and is checked: the host spawns exactly on one of the WAD's starts, at
//!   the start and on every respawn (it respawns about 8 times a match); any other
//!   player on the host's screen on arrival stands on a start (often none is in view).
//!   Bots added in the same tic can arrive on the same start and telefrag each other
//!   (on every map), so "8 distinct starts" is checked for the starts themselves, not
//!   for each arrival.
//! - Pickups: the WAD holds weapon and health things that spawn in a deathmatch at the
//!   config's skill. Weapons, in the engine: before the bots come, the host is put on
//!   every weapon thing (`warp` cheat) and picks it up: its WEAPONn count grows, so the
//!   engine spawned each weapon where the WAD says. Health, in the engine: the host
//!   turns and walks for the whole match and must see at least one health pickup in
//!   the labels list. Every weapon or health label seen must lie on a WAD thing of its
//!   type.
//! - Play: each map hosts `-deathmatch +timelimit 1` with 7 built-in bots (8 players),
//!   runs the 1-minute match to its end in sync mode, and the bots kill each other
//!   after arriving (obituaries of the first second, the arrival telefrags, are left
//!   out). Kills and suicides counted from obituaries must give exactly the frags the
//!   server reports for every player, and the host's deaths its DEATHCOUNT.
use d2ah_maps::things::{self, Category};
use d2ah_maps::{Map, Wad};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;
use vizdoom::multiplayer::{add_bots, parse_obituary, FragLog, Killer};
use vizdoom::{Button, Game, GameVariable, Mode};

/// The host and 7 built-in bots.
const PLAYERS: usize = 8;
const BOTS: usize = PLAYERS - 1;
const HOST: &str = "D2AH";
/// Obituaries up to this tic are arrival telefrags, not play.
const ARRIVAL_TICS: u32 = 35;
/// Tics per step of the host.
const CHUNK: u32 = 4;
/// One game minute.
const MATCH_TICS: u32 = 60 * 35;
/// The skill of maps/deathmatch.cfg (`doom_skill = 3`) spawns things with this flag.
const SKILL_3_FLAG: u16 = 0x2;
/// Boom's "not in deathmatch" flag.
const NOT_IN_DEATHMATCH_FLAG: u16 = 0x20;
/// Doom players are 32 units wide: starts closer than this overlap.
const PLAYER_WIDTH: f64 = 32.0;

/// Engine class names of the weapon and health pickups, with their Doom thing types.
const PICKUP_CLASSES: &[(&str, u16)] = &[
    ("Chainsaw", 2005),
    ("Shotgun", 2001),
    ("SuperShotgun", 82),
    ("Chaingun", 2002),
    ("RocketLauncher", 2003),
    ("PlasmaRifle", 2004),
    ("BFG9000", 2006),
    ("Stimpack", 2011),
    ("Medikit", 2012),
    ("HealthBonus", 2014),
    ("Soulsphere", 2013),
    ("Megasphere", 83),
];

fn maps_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .join("maps")
}

/// The WADs in maps/<folder>, sorted.
fn wads(folder: &str) -> Vec<PathBuf> {
    let dir = maps_dir().join(folder);
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "wad"))
        .collect();
    found.sort();
    found
}

fn map_name(wad: &Path) -> String {
    wad.file_stem().unwrap().to_string_lossy().into_owned()
}

/// A thing of the WAD that the engine spawns in a deathmatch at the config's skill.
#[derive(Debug, Clone, Copy)]
struct Spot {
    kind: u16,
    x: f64,
    y: f64,
}

/// What the WAD's MAP01 holds: deathmatch starts and the pickups a deathmatch spawns.
struct Layout {
    starts: Vec<Spot>,
    pickups: Vec<Spot>,
}

fn layout(wad: &Path) -> Layout {
    let parsed = Wad::read(wad).unwrap_or_else(|e| panic!("{}: {e}", wad.display()));
    let entries = parsed.maps();
    assert_eq!(entries.len(), 1, "{}: one map per WAD", wad.display());
    assert_eq!(entries[0].name, "MAP01", "{}", wad.display());
    let map = Map::read(&parsed, &entries[0]).unwrap_or_else(|e| panic!("{}: {e}", wad.display()));
    let spot = |t: &d2ah_maps::Thing| Spot {
        kind: t.kind,
        x: f64::from(t.x),
        y: f64::from(t.y),
    };
    let starts = map
        .things
        .iter()
        .filter(|t| t.kind == things::DEATHMATCH_START)
        .map(spot)
        .collect();
    let pickups = map
        .things
        .iter()
        .filter(|t| t.flags & SKILL_3_FLAG != 0 && t.flags & NOT_IN_DEATHMATCH_FLAG == 0)
        .filter(|t| {
            matches!(
                things::category(t.kind),
                Category::Weapon | Category::Health
            )
        })
        .map(spot)
        .collect();
    Layout { starts, pickups }
}

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The start at `at` (within `slack` units), if any.
fn start_at(starts: &[Spot], at: (f64, f64), slack: f64) -> Option<usize> {
    starts
        .iter()
        .position(|s| distance((s.x, s.y), at) <= slack)
}

/// SHA-256 (FIPS 180-4), lower-case hex.
fn sha256_hex(data: &[u8]) -> String {
    let mut k = [0u32; 64];
    // The round constants: the first 32 bits of the fractional parts of the cube roots
    // of the first 64 primes, computed exactly in integers below.
    let primes: Vec<u64> = (2u64..)
        .filter(|n| (2..*n).all(|d| n % d != 0))
        .take(64)
        .collect();
    for (slot, p) in k.iter_mut().zip(&primes) {
        *slot = frac_bits(*p, 3);
    }
    let mut h = [0u32; 8];
    for (slot, p) in h.iter_mut().zip(&primes) {
        *slot = frac_bits(*p, 2);
    }
    let mut message = data.to_vec();
    message.push(0x80);
    while message.len() % 64 != 56 {
        message.push(0);
    }
    message.extend_from_slice(&((data.len() as u64) * 8).to_be_bytes());
    for block in message.chunks_exact(64) {
        let mut w = [0u32; 64];
        for (i, word) in block.chunks_exact(4).enumerate() {
            w[i] = u32::from_be_bytes(word.try_into().unwrap());
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16]
                .wrapping_add(s0)
                .wrapping_add(w[i - 7])
                .wrapping_add(s1);
        }
        let [mut a, mut b, mut c, mut d, mut e, mut f, mut g, mut hh] = h;
        for (ki, wi) in k.iter().zip(&w) {
            let s1 = e.rotate_right(6) ^ e.rotate_right(11) ^ e.rotate_right(25);
            let choice = (e & f) ^ (!e & g);
            let t1 = hh
                .wrapping_add(s1)
                .wrapping_add(choice)
                .wrapping_add(*ki)
                .wrapping_add(*wi);
            let s0 = a.rotate_right(2) ^ a.rotate_right(13) ^ a.rotate_right(22);
            let majority = (a & b) ^ (a & c) ^ (b & c);
            let t2 = s0.wrapping_add(majority);
            hh = g;
            g = f;
            f = e;
            e = d.wrapping_add(t1);
            d = c;
            c = b;
            b = a;
            a = t1.wrapping_add(t2);
        }
        for (slot, v) in h.iter_mut().zip([a, b, c, d, e, f, g, hh]) {
            *slot = slot.wrapping_add(v);
        }
    }
    h.iter().map(|v| format!("{v:08x}")).collect()
}

/// The first 32 bits of the fractional part of `p`'s `root`-th root (root 2 or 3),
/// exactly: the largest r with r^root <= p * 2^(32*root), taken modulo 2^32.
fn frac_bits(p: u64, root: u32) -> u32 {
    let target = u128::from(p) << (32 * root);
    let (mut lo, mut hi) = (0u128, 1u128 << 40);
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if mid.pow(root) <= target {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    lo as u32
}

#[test]
fn sha256_matches_known_answers() {
    assert_eq!(
        sha256_hex(b""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        sha256_hex(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert_eq!(
        sha256_hex(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
    );
}

#[test]
fn manifest_hashes_starts_and_pickups_match_the_committed_maps() {
    let (train, test) = (wads("train"), wads("test"));
    assert_eq!((train.len(), test.len()), (20, 3), "{train:?} {test:?}");
    let manifest = std::fs::read_to_string(maps_dir().join("MANIFEST")).unwrap();
    let rows: Vec<Vec<&str>> = manifest
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split('\t').collect())
        .collect();
    let listed: BTreeSet<&str> = rows.iter().map(|r| r[0]).collect();
    let committed: BTreeSet<String> = train
        .iter()
        .chain(&test)
        .map(|p| {
            p.strip_prefix(maps_dir())
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(
        listed,
        committed.iter().map(String::as_str).collect(),
        "MANIFEST rows and committed WADs"
    );
    for row in &rows {
        assert_eq!(row.len(), 5, "MANIFEST row {row:?}");
        let wad = maps_dir().join(row[0]);
        let bytes = std::fs::read(&wad).unwrap();
        assert_eq!(sha256_hex(&bytes), row[2], "{}: sha256", row[0]);

        let map = layout(&wad);
        let starts: usize = row[3].parse().expect("deathmatch_starts column");
        assert_eq!(map.starts.len(), starts, "{}: deathmatch starts", row[0]);
        assert!(
            starts >= PLAYERS,
            "{}: {starts} starts for {PLAYERS} players",
            row[0]
        );
        for (i, a) in map.starts.iter().enumerate() {
            for b in &map.starts[i + 1..] {
                let gap = distance((a.x, a.y), (b.x, b.y));
                assert!(
                    gap > PLAYER_WIDTH,
                    "{}: starts {a:?} and {b:?} overlap",
                    row[0]
                );
            }
        }
        let count = |category| {
            map.pickups
                .iter()
                .filter(|p| things::category(p.kind) == category)
                .count()
        };
        assert!(
            count(Category::Weapon) > 0,
            "{}: no weapon spawns in deathmatch",
            row[0]
        );
        assert!(
            count(Category::Health) > 0,
            "{}: no health spawns in deathmatch",
            row[0]
        );
    }
}

/// What one match on one map showed.
#[derive(Debug, Default)]
struct MatchReport {
    map: String,
    players: Vec<String>,
    /// The tic of the last state, and of the first state with the bots in.
    tics: u32,
    arrival_tic: u32,
    /// Host spawns (first, respawns), and the distinct starts they were on.
    host_spawns: usize,
    host_starts: BTreeSet<usize>,
    /// Other living players on the host's screen on arrival (each on a start).
    seen_on_arrival: usize,
    arrival_obituaries: usize,
    /// Obituaries after arrival: kills by bots in combat, telefrags (a respawn on an
    /// occupied start), suicides of bots.
    kills: u32,
    telefrags: u32,
    suicides: u32,
    weapons_picked: BTreeSet<String>,
    weapons_seen: BTreeSet<String>,
    health_seen: BTreeSet<String>,
    seconds: f64,
    failures: Vec<String>,
}

impl std::fmt::Display for MatchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} players, {} tics, {} kills, {} telefrags and {} bot suicides after \
             arrival ({} obituaries on arrival), host spawned {} times on {} distinct starts, \
             {} players seen on starts on arrival, weapons picked up {:?}, \
             weapons seen {:?}, health seen {:?}; {:.1} s",
            self.map,
            self.players.len(),
            self.tics,
            self.kills,
            self.telefrags,
            self.suicides,
            self.arrival_obituaries,
            self.host_spawns,
            self.host_starts.len(),
            self.seen_on_arrival,
            self.weapons_picked,
            self.weapons_seen,
            self.health_seen,
            self.seconds,
        )
    }
}

/// The game variables the host reads, in this order.
const VARIABLES: [GameVariable; 13] = [
    GameVariable::PositionX,
    GameVariable::PositionY,
    GameVariable::Deathcount,
    GameVariable::Weapon0,
    GameVariable::Weapon1,
    GameVariable::Weapon2,
    GameVariable::Weapon3,
    GameVariable::Weapon4,
    GameVariable::Weapon5,
    GameVariable::Weapon6,
    GameVariable::Weapon7,
    GameVariable::Weapon8,
    GameVariable::Weapon9,
];
/// Index of WEAPON0 in `VARIABLES`.
const WEAPON_VARS: usize = 3;

/// Doom 2's weapon slot of a weapon thing type (WEAPONn counts the weapons held in n).
fn weapon_slot(kind: u16) -> usize {
    match kind {
        2005 => 1,
        2001 | 82 => 3,
        2002 => 4,
        2003 => 5,
        2004 => 6,
        2006 => 7,
        _ => panic!("thing type {kind} is not a weapon"),
    }
}

/// The host's game variables now.
fn variables(game: &mut Game) -> Vec<f64> {
    let state = game.state().unwrap().expect("a state while the match runs");
    state.game_variables.to_vec()
}

fn position(vars: &[f64]) -> (f64, f64) {
    (vars[0], vars[1])
}

/// The class name the engine gives a Doom thing type.
fn class_of(kind: u16) -> &'static str {
    PICKUP_CLASSES
        .iter()
        .find(|c| c.1 == kind)
        .map(|c| c.0)
        .expect("a pickup type")
}

/// Steps `tics` tics without input.
fn idle(game: &mut Game, tics: u32) {
    game.make_action(&[0.0, 0.0], tics).unwrap();
}

/// Before the bots come, the host visits every weapon thing of the WAD (the `warp`
/// cheat puts it on the spot, a step onto it picks the weapon up) and its WEAPONn
/// count must grow: the engine spawned that weapon there. Commands and input reach a
/// netgame a few tics late, so each move is waited for.
fn pick_up_every_weapon(game: &mut Game, layout: &Layout, report: &mut MatchReport) {
    let mut expected: Vec<f64> = variables(game)[WEAPON_VARS..].to_vec();
    let mut kinds = BTreeSet::new();
    for weapon in layout
        .pickups
        .iter()
        .filter(|p| things::category(p.kind) == Category::Weapon)
    {
        let slot = weapon_slot(weapon.kind);
        let target = (weapon.x, weapon.y);
        game.send_game_command(&format!("warp {} {}", weapon.x, weapon.y))
            .unwrap();
        let mut waited = 0;
        while distance(position(&variables(game)), target) > 1.0 && waited < 35 {
            idle(game, 1);
            waited += 1;
        }
        if distance(position(&variables(game)), target) > 1.0 {
            let at = position(&variables(game));
            report
                .failures
                .push(format!("warp to {weapon:?} left the host at {at:?}"));
            continue;
        }
        if kinds.insert(weapon.kind) {
            expected[slot] += 1.0;
        }
        // A step of one tic onto the weapon (a few units: still on it), until it counts.
        let mut held = variables(game)[WEAPON_VARS + slot];
        for _ in 0..3 {
            if held == expected[slot] {
                break;
            }
            game.make_action(&[1.0, 0.0], 1).unwrap();
            idle(game, 6);
            held = variables(game)[WEAPON_VARS + slot];
        }
        if held == expected[slot] {
            report
                .weapons_picked
                .insert(class_of(weapon.kind).to_string());
        } else {
            report.failures.push(format!(
                "no {} to pick up at ({}, {}): WEAPON{slot} is {held}, not {}",
                class_of(weapon.kind),
                weapon.x,
                weapon.y,
                expected[slot]
            ));
        }
    }
}

/// Hosts the 1-minute bot match on `wad` and reports what it saw; `failures` lists
/// every check that did not hold.
fn play(wad: &Path) -> MatchReport {
    let start_time = Instant::now();
    let layout = layout(wad);
    let mut report = MatchReport {
        map: map_name(wad),
        ..Default::default()
    };

    let mut game = Game::new().expect("runtime from make setup");
    game.load_config(maps_dir().join("deathmatch.cfg")).unwrap();
    game.set_doom_scenario_path(wad).unwrap();
    game.set_doom_map("MAP01").unwrap();
    game.set_mode(Mode::Player).unwrap();
    game.set_seed(1).unwrap();
    game.set_labels_buffer_enabled(true).unwrap();
    // A message stays in the buffer for this many tics: each step sees it once.
    game.set_notifications_buffer(true, CHUNK).unwrap();
    game.set_available_buttons(&[Button::MoveForward, Button::TurnLeftRightDelta])
        .unwrap();
    game.set_available_game_variables(&VARIABLES).unwrap();
    // The config's settings (its game_args are replaced by these), with a port of our
    // own, cheats for `warp`, and a short respawn delay so the host sees more.
    game.add_game_args(&format!(
        "-host 1 -port {} -deathmatch +timelimit 1 +sv_forcerespawn 1 +sv_noautoaim 1 \
         +sv_respawnprotect 1 +sv_spawnfarthest 1 +sv_nocrouch 1 +viz_respawn_delay 1 \
         +viz_nocheat 0 +sv_cheats 1 +name {HOST}",
        d2ah_e2e::free_port()
    ));
    game.init()
        .unwrap_or_else(|e| panic!("{}: init: {e}", report.map));

    let note_spawn = |report: &mut MatchReport, at: (f64, f64), when: &str| {
        report.host_spawns += 1;
        match start_at(&layout.starts, at, 1.0) {
            Some(i) => {
                report.host_starts.insert(i);
            }
            None => report
                .failures
                .push(format!("host spawned off the starts at {at:?} ({when})")),
        }
    };
    let first = position(&variables(&mut game));
    note_spawn(&mut report, first, "first spawn");
    pick_up_every_weapon(&mut game, &layout, &mut report);

    add_bots(&mut game, BOTS).unwrap_or_else(|e| panic!("{}: {e}", report.map));
    let server = game.server_state().unwrap();
    report.players = server.players.iter().map(|p| p.name.clone()).collect();
    let distinct: BTreeSet<&String> = report.players.iter().collect();
    if report.players.len() != PLAYERS || distinct.len() != PLAYERS {
        report
            .failures
            .push(format!("server players {:?}", report.players));
    }
    let names = report.players.clone();
    let mut players = server.players;

    let mut log = FragLog::default();
    let mut was_dead = false;
    let mut alive_since = 0;
    let mut steps = 0u32;
    while !game.is_episode_finished().unwrap() {
        let dead = game.is_player_dead().unwrap();
        let Some(state) = game.state().unwrap() else {
            break;
        };
        let tic = state.tic;
        if steps == 0 {
            report.arrival_tic = tic;
            for player in state
                .labels
                .iter()
                .filter(|l| l.object_name == "DoomPlayer")
            {
                report.seen_on_arrival += 1;
                let at = (player.position[0], player.position[1]);
                if start_at(&layout.starts, at, 8.0).is_none() {
                    report
                        .failures
                        .push(format!("a player arrived off the starts at {at:?}"));
                }
            }
        }
        report.tics = tic;
        let notes = state.notifications.to_string();
        for line in notes.lines() {
            let Some(obituary) = parse_obituary(line.trim(), &names) else {
                continue;
            };
            if tic <= report.arrival_tic + ARRIVAL_TICS {
                report.arrival_obituaries += 1;
            } else if line.contains("teleporting") || line.contains("telefrag") {
                report.telefrags += 1;
            } else if matches!(&obituary.killer, Killer::Player(k) if k != HOST) {
                report.kills += 1;
            } else if obituary.killer == Killer::SelfOrWorld && obituary.victim != HOST {
                report.suicides += 1;
            }
        }
        for seen in &state.labels {
            let Some(kind) = PICKUP_CLASSES
                .iter()
                .find(|c| c.0 == seen.object_name)
                .map(|c| c.1)
            else {
                continue;
            };
            let at = (seen.position[0], seen.position[1]);
            let on_thing = layout
                .pickups
                .iter()
                .any(|p| p.kind == kind && distance((p.x, p.y), at) <= 1.0);
            if !on_thing {
                let what = format!(
                    "{} at {at:?} is not on a WAD thing of its type",
                    seen.object_name
                );
                report.failures.push(what);
                continue;
            }
            let seen_of_kind = if things::category(kind) == Category::Weapon {
                &mut report.weapons_seen
            } else {
                &mut report.health_seen
            };
            seen_of_kind.insert(seen.object_name.clone());
        }
        let at = (state.game_variables[0], state.game_variables[1]);
        // Frag counts with the obituaries, for a barrel's unnamed killer.
        if !notes.is_empty() {
            players = game.server_state().unwrap().players;
        }
        log.record(&notes, &players);
        // Dead: no input, so the forced respawn leaves the host standing on its start.
        if dead {
            was_dead = true;
            game.make_action(&[0.0, 0.0], CHUNK).unwrap();
            steps += 1;
            continue;
        }
        if was_dead {
            was_dead = false;
            alive_since = tic;
            note_spawn(&mut report, at, "respawn");
        }
        // Turn on the spot for a second (12 degrees a tic: a full turn), walk for a
        // second bending a little, and after 6 seconds alive respawn elsewhere.
        let alive_for = tic - alive_since.max(report.arrival_tic);
        if alive_for >= 6 * 35 {
            game.send_game_command("kill").unwrap();
        }
        let action = if (alive_for / 35) % 2 == 0 {
            [0.0, 12.0]
        } else {
            [1.0, 2.0]
        };
        game.make_action(&action, CHUNK).unwrap();
        steps += 1;
    }
    let server = game.server_state().unwrap();
    for player in &server.players {
        let record = log.get(&player.name);
        if record.frags() != i64::from(player.frags) {
            report.failures.push(format!(
                "{}: server frags {} but obituaries give {} kills, {} suicides",
                player.name, player.frags, record.kills, record.suicides
            ));
        }
    }
    let deaths = game.game_variable(GameVariable::Deathcount).unwrap();
    if f64::from(log.get(HOST).deaths) != deaths {
        let what = format!(
            "host DEATHCOUNT {deaths}, obituaries {}",
            log.get(HOST).deaths
        );
        report.failures.push(what);
    }
    if !(MATCH_TICS - 2 * CHUNK..=MATCH_TICS + 2 * CHUNK).contains(&report.tics) {
        report
            .failures
            .push(format!("the match ended at tic {}", report.tics));
    }
    if report.kills == 0 {
        report
            .failures
            .push("no kills in combat after arrival in a minute".into());
    }
    if report.health_seen.is_empty() {
        report.failures.push("no health pickup seen".into());
    }
    report.seconds = start_time.elapsed().as_secs_f64();
    report
}

fn check_folder(folder: &str, expected: usize) {
    let wads = wads(folder);
    assert_eq!(wads.len(), expected, "maps/{folder}: {wads:?}");
    let reports: Vec<MatchReport> = wads.iter().map(PathBuf::as_path).map(play).collect();
    for report in &reports {
        eprintln!("{report}");
    }
    let failed: Vec<String> = reports
        .iter()
        .filter(|r| !r.failures.is_empty())
        .map(|r| format!("{}: {}", r.map, r.failures.join("; ")))
        .collect();
    assert!(
        failed.is_empty(),
        "maps that failed:\n{}",
        failed.join("\n")
    );
}

#[test]
fn training_maps_host_a_playable_eight_player_bot_deathmatch() {
    check_folder("train", 20);
}

#[test]
fn test_maps_host_a_playable_eight_player_bot_deathmatch() {
    check_folder("test", 3);
}
