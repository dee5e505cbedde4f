//! Multiplayer the way the Visual Doom AI Competition ran it: a host with the
//! competition's server settings, players that join it by address, built-in bots.
use crate::{Error, Game, PlayerSlot, Result};
use std::time::Duration;

/// The default port of ZDoom multiplayer.
pub const DEFAULT_PORT: u16 = 5029;

/// A deathmatch host with the competition's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSettings {
    /// Players that join over the network, not counting the host or built-in bots.
    pub players: u32,
    pub port: u16,
    /// Match length in game minutes.
    pub timelimit_minutes: f64,
    /// Seconds a dead player waits before the forced respawn.
    pub respawn_delay_s: u32,
    /// The host only watches: it occupies a slot but does not play (as in 2017).
    pub spectator: bool,
    /// `+viz_nocheat 1`: no cheats, and depth/labels stay off for every player.
    pub nocheat: bool,
    /// Seconds the engine waits for the players to connect.
    pub connect_timeout_s: u32,
    /// Extra engine arguments, appended as given (e.g. `+sv_samelevel 1`).
    pub extra_args: Vec<String>,
}

impl Default for HostSettings {
    fn default() -> HostSettings {
        HostSettings {
            players: 1,
            port: DEFAULT_PORT,
            timelimit_minutes: 10.0,
            respawn_delay_s: 10,
            spectator: true,
            nocheat: true,
            connect_timeout_s: 60,
            extra_args: Vec::new(),
        }
    }
}

impl HostSettings {
    /// Engine arguments of the host, one setting each.
    pub fn args(&self) -> Vec<String> {
        // A spectating host still takes a slot in the server's player list.
        let slots = self.players + u32::from(self.spectator);
        let mut args: Vec<String> = [
            // players the server waits for, itself included
            format!("-host {slots}"),
            format!("-port {}", self.port),
            // every player against every other
            "-deathmatch".to_string(),
            format!("+timelimit {}", self.timelimit_minutes),
            // a dead player comes back without pressing a key
            "+sv_forcerespawn 1".to_string(),
            // aiming is the agent's job
            "+sv_noautoaim 1".to_string(),
            // a few invulnerable moments after respawn
            "+sv_respawnprotect 1".to_string(),
            // respawn far from the other players
            "+sv_spawnfarthest 1".to_string(),
            "+sv_nocrouch 1".to_string(),
            format!("+viz_respawn_delay {}", self.respawn_delay_s),
            format!("+viz_nocheat {}", u8::from(self.nocheat)),
            format!("+viz_connect_timeout {}", self.connect_timeout_s),
        ]
        .into_iter()
        .collect();
        if self.spectator {
            args.push("+viz_spectator 1".to_string());
        }
        args.extend(self.extra_args.iter().cloned());
        args
    }

    /// Applies these settings to a game before `init`.
    pub fn apply(&self, game: &mut Game) {
        game.add_game_args(&self.args().join(" "));
    }

    /// The wall time a host may wait in `init` for its players, plus slack.
    pub fn init_timeout(&self) -> Duration {
        Duration::from_secs(u64::from(self.connect_timeout_s) + 15)
    }
}

/// A player joining a host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JoinSettings {
    pub host: String,
    pub port: u16,
    pub name: String,
    /// Player colour, 0-7 in the competition.
    pub colorset: u32,
}

impl JoinSettings {
    /// Parses `HOST` or `HOST:PORT`.
    pub fn parse_address(address: &str) -> Result<(String, u16)> {
        match address.rsplit_once(':') {
            Some((host, port)) => {
                let port = port.parse().map_err(|_| {
                    Error::InvalidArgument(format!("bad port in address {address:?}"))
                })?;
                if host.is_empty() {
                    return Err(Error::InvalidArgument(format!(
                        "no host in address {address:?}"
                    )));
                }
                Ok((host.to_string(), port))
            }
            None if !address.is_empty() => Ok((address.to_string(), DEFAULT_PORT)),
            None => Err(Error::InvalidArgument("empty host address".into())),
        }
    }

    pub fn args(&self) -> Vec<String> {
        vec![
            format!("-join {}", self.host),
            format!("-port {}", self.port),
            format!("+name {}", self.name),
            format!("+colorset {}", self.colorset),
        ]
    }

    pub fn apply(&self, game: &mut Game) -> Result<()> {
        if self.name.contains(char::is_whitespace) || self.name.is_empty() {
            return Err(Error::InvalidArgument(format!(
                "player name must be one non-empty word: {:?}",
                self.name
            )));
        }
        game.add_game_args(&self.args().join(" "));
        Ok(())
    }
}

/// Replaces the built-in bots with `count` new ones; errors if the engine added fewer,
/// which is what happens silently when it cannot find `bots.cfg`.
pub fn add_bots(game: &mut Game, count: usize) -> Result<()> {
    let bots_cfg = game.runtime().bots_cfg();
    if !bots_cfg.exists() {
        return Err(Error::NoBots(format!("{} is missing", bots_cfg.display())));
    }
    let before = game.server_state()?.players.len();
    game.send_game_command("removebots")?;
    for _ in 0..count {
        game.send_game_command("addbot")?;
    }
    // Commands run on the next tic.
    game.advance_action(1, true)?;
    let bots = game.server_state()?.players.len().saturating_sub(before);
    if count > 0 && bots < count {
        return Err(Error::NoBots(format!(
            "asked for {count} bots, the engine added {bots} (is bots.cfg beside the engine?)"
        )));
    }
    Ok(())
}

/// One death, read from an obituary line such as "A was mutilated by B's missile." or
/// "A killed himself.".
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Obituary {
    pub victim: String,
    pub killer: Killer,
}

/// Who or what an obituary says killed its victim, which tells whose frag count the engine
/// moved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Killer {
    /// Another player, who gains a frag.
    Player(String),
    /// The victim's own hand or the world (falling, slime, crushing): the victim loses a frag.
    SelfOrWorld,
    /// One of the map's monsters ("... was killed by a zombie."): no frag moves.
    Monster,
    /// An exploding barrel ("... went boom."): the victim loses nothing and the player who
    /// set the barrel off, whom the obituary does not name, gains a frag (seen in 126 of
    /// 126 such deaths in session 16-19's match reports, against the engine's frag counts).
    Barrel,
}

/// What follows the victim's name in the obituaries of suicides and of deaths by the
/// world, for which the engine takes a frag (ZDoom's OB_SUICIDE, OB_FALLING, OB_CRUSH,
/// OB_EXIT, OB_WATER, OB_SLIME, OB_LAVA, OB_SPLASH, OB_R_SPLASH, OB_KILLEDSELF,
/// OB_DEFAULT). A death without a player killer, by no barrel ([`BARREL_DEATH`]) and none
/// of these is by a monster.
const WORLD_DEATHS: [&str; 11] = [
    "suicides",
    "fell too far",
    "was squished",
    "tried to leave",
    "can't swim",
    "mutated",
    "melted",
    "stood in the wrong spot",
    "should have stood back",
    "killed ",
    "died",
];

/// ZDoom's OB_BARREL after the victim's name.
const BARREL_DEATH: &str = "went boom";

/// The longest known name `text` starts with.
fn leading_name<'a>(text: &str, names: &'a [String]) -> Option<&'a String> {
    names
        .iter()
        .filter(|n| !n.is_empty() && text.starts_with(n.as_str()))
        .max_by_key(|n| n.len())
}

/// Reads an obituary: every ZDoom obituary begins with the victim's name; a killer is
/// another known name after it (the longest match, so "Bot" never shadows "Bot2").
pub fn parse_obituary(line: &str, names: &[String]) -> Option<Obituary> {
    let victim = leading_name(line, names)?;
    let rest = &line[victim.len()..];
    // Only obituaries: the first word after the victim is one of the verbs that open
    // ZDoom's English obituaries (the OB_* strings of vizdoom.pk3's language lump).
    const VERBS: [&str; 32] = [
        "almost",
        "bowed",
        "can't",
        "chewed",
        "choked",
        "couldn't",
        "died",
        "fell",
        "felt",
        "got",
        "gulped",
        "had",
        "killed",
        "let",
        "melted",
        "met",
        "mutated",
        "recieved",
        "received",
        "rode",
        "should",
        "stood",
        "succumbed",
        "suicides",
        "tasted",
        "thought",
        "took",
        "tried",
        "triggered",
        "was",
        "waved",
        "went",
    ];
    let first_word = rest.strip_prefix(' ')?.split([' ', '.']).next()?;
    if !VERBS.contains(&first_word) {
        return None;
    }
    let killer = match names
        .iter()
        .filter(|n| !n.is_empty() && *n != victim)
        .filter_map(|n| rest.find(n.as_str()).map(|at| (at, n)))
        .min_by_key(|(at, n)| (*at, usize::MAX - n.len()))
    {
        Some((_, name)) => Killer::Player(name.clone()),
        None if rest[1..].starts_with(BARREL_DEATH) => Killer::Barrel,
        None if WORLD_DEATHS
            .iter()
            .any(|words| rest[1..].starts_with(words)) =>
        {
            Killer::SelfOrWorld
        }
        None => Killer::Monster,
    };
    Some(Obituary {
        victim: victim.clone(),
        killer,
    })
}

/// A player's match record, counted from obituaries: frags are kills minus suicides.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlayerRecord {
    pub kills: u32,
    pub suicides: u32,
    pub deaths: u32,
    /// Suicides by the obituary's words after the victim's name ("should have stood
    /// back.", "went boom.", "mutated."...): which of its own rockets, barrels and floors
    /// kill a player.
    pub suicide_causes: std::collections::BTreeMap<String, u32>,
}

impl PlayerRecord {
    pub fn frags(&self) -> i64 {
        i64::from(self.kills) - i64::from(self.suicides)
    }
}

/// Per-player records from the notifications of a whole match.
///
/// Feed it every state's notifications, empty ones included, with the buffer one tic longer
/// than a step ([`notification_tics`]): a buffer exactly a step long was seen to drop
/// messages (an obituary the engine's frag count had, and the join messages). The windows
/// then overlap by one tic, and what the previous state already showed (the longest tail of
/// its lines that opens this one) is not counted twice.
///
/// A barrel's kill ([`Killer::Barrel`]) goes to a player whose engine frag count, read with
/// the obituary, is ahead of the record's: the obituary names no one else.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FragLog {
    records: std::collections::BTreeMap<String, PlayerRecord>,
    previous: Vec<String>,
    /// Barrel deaths whose killer no frag count has shown yet.
    unclaimed_barrel_kills: u32,
}

/// The notifications buffer, in tics, for states `step` tics apart (see [`FragLog`]).
pub fn notification_tics(step: u32) -> u32 {
    step + 1
}

impl FragLog {
    /// Counts every obituary in `notifications` (one message per line) that the previous
    /// call did not already show, among `players` as the server shows them at that tic.
    pub fn record(&mut self, notifications: &str, players: &[PlayerSlot]) {
        let lines: Vec<String> = notifications
            .lines()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect();
        let prev = &self.previous;
        let overlap = (0..=lines.len().min(prev.len()))
            .rev()
            .find(|&k| prev[prev.len() - k..] == lines[..k])
            .unwrap_or(0);
        let fresh = &lines[overlap..];
        // Called every state, nearly always with nothing new: the names only when needed.
        let names: Vec<String> = match fresh {
            [] => Vec::new(),
            _ => players.iter().map(|p| p.name.clone()).collect(),
        };
        for line in fresh {
            let Some(obituary) = parse_obituary(line, &names) else {
                continue;
            };
            self.records
                .entry(obituary.victim.clone())
                .or_default()
                .deaths += 1;
            match obituary.killer {
                Killer::Player(killer) => self.records.entry(killer).or_default().kills += 1,
                Killer::Monster => {}
                Killer::Barrel => self.unclaimed_barrel_kills += 1,
                Killer::SelfOrWorld => {
                    let cause = line[obituary.victim.len()..].trim().to_string();
                    let record = self.records.entry(obituary.victim).or_default();
                    record.suicides += 1;
                    *record.suicide_causes.entry(cause).or_default() += 1;
                }
            }
        }
        self.previous = lines;
        for player in players {
            if self.unclaimed_barrel_kills == 0 {
                break;
            }
            let record = self.records.entry(player.name.clone()).or_default();
            let ahead = (i64::from(player.frags) - record.frags()).max(0) as u32;
            let claimed = ahead.min(self.unclaimed_barrel_kills);
            record.kills += claimed;
            self.unclaimed_barrel_kills -= claimed;
        }
    }

    pub fn get(&self, name: &str) -> PlayerRecord {
        self.records.get(name).cloned().unwrap_or_default()
    }
}

/// The skill fields of a built-in bot's entry in `bots.cfg` (0 to 100 each).
pub const BOT_SKILL_FIELDS: [&str; 4] = ["aiming", "perfection", "reaction", "isp"];

/// `bots.cfg` text with every bot's skill fields multiplied by `factor` (rounded, kept in
/// 0..=100); everything else, comments included, stays as it was. A curriculum against
/// weaker bots (as F1 trained) writes such copies and points `+viz_bots_path` at them.
pub fn scale_bot_skills(bots_cfg: &str, factor: f64) -> String {
    let mut out = String::with_capacity(bots_cfg.len());
    for line in bots_cfg.lines() {
        let mut words = line.split_whitespace();
        let (key, value) = (words.next(), words.next());
        let scaled = match (key, value.and_then(|v| v.parse::<f64>().ok())) {
            (Some(key), Some(v)) if BOT_SKILL_FIELDS.contains(&key) && words.next().is_none() => {
                let indent = &line[..line.len() - line.trim_start().len()];
                Some(format!(
                    "{indent}{key} {}",
                    (v * factor).round().clamp(0.0, 100.0)
                ))
            }
            _ => None,
        };
        out.push_str(scaled.as_deref().unwrap_or(line));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn bot_skills_scale_and_nothing_else_changes() {
        let cfg = "{\n    name        Rambo\n    aiming      67\n    reaction    70\n    \
                   //weaponpref    012385678\n    color       \"40 cf 00\"\n}\n";
        let half = super::scale_bot_skills(cfg, 0.5);
        assert!(half.contains("    aiming 34\n"), "{half}");
        assert!(half.contains("    reaction 35\n"), "{half}");
        assert!(half.contains("name        Rambo"));
        assert!(half.contains("//weaponpref    012385678"));
        assert!(half.contains("color       \"40 cf 00\""));
        assert!(super::scale_bot_skills(cfg, 3.0).contains("aiming 100\n"));
        assert_eq!(
            super::scale_bot_skills(cfg, 1.0).lines().count(),
            cfg.lines().count()
        );
    }

    use super::*;

    #[test]
    fn host_args_carry_the_competition_settings() {
        let host = HostSettings {
            players: 2,
            port: 5100,
            timelimit_minutes: 2.0,
            ..Default::default()
        };
        let args = host.args().join(" ");
        for expected in [
            "-host 3",
            "-port 5100",
            "-deathmatch",
            "+timelimit 2",
            "+sv_forcerespawn 1",
            "+sv_noautoaim 1",
            "+sv_respawnprotect 1",
            "+sv_spawnfarthest 1",
            "+sv_nocrouch 1",
            "+viz_respawn_delay 10",
            "+viz_nocheat 1",
            "+viz_spectator 1",
        ] {
            assert!(args.contains(expected), "{expected} missing from {args}");
        }
        let playing = HostSettings {
            players: 2,
            spectator: false,
            ..Default::default()
        };
        assert!(playing.args().join(" ").contains("-host 2"));
        assert!(!playing.args().join(" ").contains("viz_spectator"));
    }

    fn names() -> Vec<String> {
        ["Bot", "Bot2", "Rambo", "D2AH"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// The players of [`names`] with these frag counts.
    fn players(frags: [i32; 4]) -> Vec<PlayerSlot> {
        names()
            .into_iter()
            .zip(frags)
            .enumerate()
            .map(|(slot, (name, frags))| PlayerSlot {
                slot,
                name,
                frags,
                afk: false,
            })
            .collect()
    }

    #[test]
    fn obituaries_name_victims_and_killers() {
        let n = names();
        let kill = parse_obituary("Rambo was mutilated by Bot2's missile.", &n).unwrap();
        assert_eq!(
            kill,
            Obituary {
                victim: "Rambo".into(),
                killer: Killer::Player("Bot2".into()),
            }
        );
        let suicide = parse_obituary("Bot2 killed himself.", &n).unwrap();
        assert_eq!(
            suicide,
            Obituary {
                victim: "Bot2".into(),
                killer: Killer::SelfOrWorld,
            }
        );
        // A monster's kill is a death, not a suicide; the world's is a suicide.
        for (line, killer) in [
            ("D2AH fell too far.", Killer::SelfOrWorld),
            ("D2AH was squished.", Killer::SelfOrWorld),
            ("D2AH died.", Killer::SelfOrWorld),
            ("D2AH was killed by a zombie.", Killer::Monster),
            ("D2AH went boom.", Killer::Barrel),
        ] {
            assert_eq!(parse_obituary(line, &n).unwrap().killer, killer, "{line}");
        }
        let mut log = FragLog::default();
        log.record(
            "D2AH was perforated by a shotgun zombie.\nD2AH should have stood back.",
            &players([0; 4]),
        );
        assert_eq!(
            log.get("D2AH"),
            PlayerRecord {
                kills: 0,
                suicides: 1,
                deaths: 2,
                suicide_causes: [("should have stood back.".to_string(), 1)].into(),
            }
        );
        assert!(parse_obituary("Rambo picked up a shotgun.", &n).is_none());
        assert!(parse_obituary("You got the rocket launcher!", &n).is_none());
    }

    #[test]
    fn overlapping_notification_windows_count_each_obituary_once() {
        let n = players([0, 0, 0, 0]);
        let mut log = FragLog::default();
        let a = "Rambo was mutilated by D2AH's missile.";
        let b = "D2AH killed himself.";
        // Windows two tics long, states one tic apart: each message shows twice.
        for notes in [
            a.to_string(),
            format!("{a}\n{b}"),
            b.to_string(),
            String::new(),
        ] {
            log.record(&notes, &n);
        }
        // The same words again later are a new death.
        log.record(b, &n);
        log.record(b, &n);
        assert_eq!(
            log.get("D2AH"),
            PlayerRecord {
                kills: 1,
                suicides: 2,
                deaths: 2,
                suicide_causes: [("killed himself.".to_string(), 2)].into(),
            }
        );
        assert_eq!(log.get("Rambo").deaths, 1);
        assert_eq!(super::notification_tics(4), 5);
    }

    #[test]
    fn frag_log_counts_kills_suicides_and_deaths() {
        let n = players([0, 0, 0, 0]);
        let mut log = FragLog::default();
        log.record(
            "Rambo was mutilated by D2AH's missile.\nD2AH killed himself.\n",
            &n,
        );
        log.record("", &n);
        log.record("Bot was splattered by D2AH's rocket.\n", &n);
        let d2ah = log.get("D2AH");
        assert_eq!(
            d2ah,
            PlayerRecord {
                kills: 2,
                suicides: 1,
                deaths: 1,
                suicide_causes: [("killed himself.".to_string(), 1)].into(),
            }
        );
        assert_eq!(d2ah.frags(), 1);
        assert_eq!(
            log.get("Rambo"),
            PlayerRecord {
                deaths: 1,
                ..PlayerRecord::default()
            }
        );
        assert_eq!(log.get("Nobody"), PlayerRecord::default());
    }

    #[test]
    fn a_barrels_kill_goes_to_the_player_the_engine_credits() {
        let mut log = FragLog::default();
        // Bot2 set the barrel off: its frag count is one ahead of its record.
        log.record("Rambo went boom.", &players([0, 1, 0, 0]));
        assert_eq!(log.get("Bot2").kills, 1);
        assert_eq!(
            log.get("Rambo"),
            PlayerRecord {
                deaths: 1,
                ..PlayerRecord::default()
            }
        );
        // A barrel death no frag count shows yet waits for the one that does.
        log.record("D2AH went boom.", &players([0, 1, 0, 0]));
        assert_eq!(log.get("Rambo").kills, 0);
        log.record("", &players([0, 1, 1, 0]));
        assert_eq!(log.get("Rambo").kills, 1);
        assert_eq!((log.get("D2AH").deaths, log.get("D2AH").suicides), (1, 0));
        // A frag count ahead with no barrel death to explain it takes nothing.
        log.record("", &players([1, 1, 1, 0]));
        assert_eq!(log.get("Bot").kills, 0);
    }

    #[test]
    fn join_args_and_addresses() {
        let join = JoinSettings {
            host: "127.0.0.1".into(),
            port: 5101,
            name: "D2AH".into(),
            colorset: 3,
        };
        assert_eq!(
            join.args().join(" "),
            "-join 127.0.0.1 -port 5101 +name D2AH +colorset 3"
        );
        assert_eq!(
            JoinSettings::parse_address("127.0.0.1:6000").unwrap(),
            ("127.0.0.1".into(), 6000)
        );
        assert_eq!(
            JoinSettings::parse_address("localhost").unwrap(),
            ("localhost".into(), DEFAULT_PORT)
        );
        assert!(JoinSettings::parse_address("host:port").is_err());
        assert!(JoinSettings::parse_address(":5029").is_err());
        assert!(JoinSettings::parse_address("").is_err());
    }
}
