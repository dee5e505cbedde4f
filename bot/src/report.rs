//! The paper's Table I: Frag, F/D ratio, Kills, Suicides, Deaths per player, averaged over
//! the matches played, as a printed table, JSON and CSV.
use crate::host::HostedMatch;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write;
use vizdoom::multiplayer::PlayerRecord;

/// One player's row: integers for a match, means over matches in a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlayerRow {
    pub name: String,
    /// Kills minus suicides.
    pub frags: f64,
    /// Frags per death (deaths counted as at least one).
    pub fd_ratio: f64,
    pub kills: f64,
    pub suicides: f64,
    pub deaths: f64,
    /// Did not join, crashed, was killed or left early in at least one match.
    pub forfeit: bool,
    /// Matches this row averages over.
    #[serde(default = "one")]
    pub matches: usize,
    /// Standard deviation of frags over those matches.
    #[serde(default)]
    pub frags_std: f64,
    /// Suicides by obituary (see `PlayerRecord::suicide_causes`), summed over the matches.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub suicide_causes: BTreeMap<String, u32>,
}

fn one() -> usize {
    1
}

/// Frags per death as Table I computes it: mean frags over mean deaths.
pub fn fd_ratio(frags: f64, deaths: f64) -> f64 {
    frags / deaths.max(1.0)
}

/// The mean of `values` and their spread about it (the population standard deviation), as
/// the tables give them; `None` for no values.
pub fn mean_and_spread(values: &[f64]) -> Option<(f64, f64)> {
    let n = values.len() as f64;
    let mean = (!values.is_empty()).then(|| values.iter().sum::<f64>() / n)?;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

impl PlayerRow {
    pub fn from_record(name: &str, record: &PlayerRecord) -> PlayerRow {
        let frags = record.frags() as f64;
        let deaths = f64::from(record.deaths);
        PlayerRow {
            name: name.to_string(),
            frags,
            fd_ratio: fd_ratio(frags, deaths),
            kills: f64::from(record.kills),
            suicides: f64::from(record.suicides),
            deaths,
            forfeit: false,
            matches: 1,
            frags_std: 0.0,
            suicide_causes: record.suicide_causes.clone(),
        }
    }

    /// A player who never played (did not join).
    pub fn absent(name: &str) -> PlayerRow {
        PlayerRow {
            forfeit: true,
            ..PlayerRow::from_record(name, &PlayerRecord::default())
        }
    }
}

/// One match as the harness saw it: the host's view plus which players forfeited.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchReport {
    pub map: String,
    pub seed: Option<u32>,
    pub status: crate::host::MatchStatus,
    pub detail: String,
    pub tics: u32,
    pub timelimit_tics: u32,
    pub wall_s: f64,
    pub players: Vec<PlayerRow>,
    /// The engine's frag count per player (completed matches): a check on the rows.
    #[serde(default)]
    pub engine_frags: std::collections::BTreeMap<String, i32>,
    pub demo: Option<std::path::PathBuf>,
}

impl MatchReport {
    pub fn new(hosted: HostedMatch, wall_s: f64) -> MatchReport {
        MatchReport {
            map: hosted.map,
            seed: hosted.seed,
            status: hosted.status,
            detail: hosted.detail,
            tics: hosted.tics,
            timelimit_tics: hosted.timelimit_tics,
            wall_s,
            players: hosted.players,
            engine_frags: hosted.engine_frags,
            demo: hosted.demo,
        }
    }
}

/// Every match and the averaged table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub command: String,
    pub players: Vec<PlayerRow>,
    pub matches: Vec<MatchReport>,
}

impl Report {
    /// Averages each player's rows over the matches they appear in, best frags first.
    pub fn new(command: String, matches: Vec<MatchReport>) -> Report {
        let mut by_name: BTreeMap<&str, Vec<&PlayerRow>> = BTreeMap::new();
        for m in &matches {
            for row in &m.players {
                by_name.entry(row.name.as_str()).or_default().push(row);
            }
        }
        let mut players: Vec<PlayerRow> = by_name
            .into_iter()
            .map(|(name, rows)| {
                let n = rows.len() as f64;
                let mean = |f: fn(&PlayerRow) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / n;
                let frag_counts: Vec<f64> = rows.iter().map(|r| r.frags).collect();
                let (frags, frags_std) =
                    mean_and_spread(&frag_counts).expect("a player is in some match");
                let deaths = mean(|r| r.deaths);
                let mut suicide_causes = BTreeMap::new();
                for (cause, count) in rows.iter().flat_map(|r| &r.suicide_causes) {
                    *suicide_causes.entry(cause.clone()).or_default() += count;
                }
                PlayerRow {
                    name: name.to_string(),
                    frags,
                    fd_ratio: fd_ratio(frags, deaths),
                    kills: mean(|r| r.kills),
                    suicides: mean(|r| r.suicides),
                    deaths,
                    forfeit: rows.iter().any(|r| r.forfeit),
                    matches: rows.len(),
                    frags_std,
                    suicide_causes,
                }
            })
            .collect();
        players.sort_by(|a, b| b.frags.total_cmp(&a.frags).then(a.name.cmp(&b.name)));
        Report {
            command,
            players,
            matches,
        }
    }

    /// The table as Table I prints it.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{:<16} {:>8} {:>9} {:>8} {:>9} {:>8} {:>8}",
            "Player", "Frag", "F/D ratio", "Kills", "Suicides", "Deaths", "Matches"
        );
        for p in &self.players {
            let _ = writeln!(
                out,
                "{:<16} {:>8.1} {:>9.2} {:>8.1} {:>9.1} {:>8.1} {:>8}{}",
                p.name,
                p.frags,
                p.fd_ratio,
                p.kills,
                p.suicides,
                p.deaths,
                p.matches,
                if p.forfeit { "  forfeit" } else { "" }
            );
        }
        out
    }

    pub fn csv(&self) -> String {
        let mut out =
            String::from("name,frags,fd_ratio,kills,suicides,deaths,forfeit,matches,frags_std\n");
        for p in &self.players {
            let _ = writeln!(
                out,
                "{},{:.3},{:.3},{:.3},{:.3},{:.3},{},{},{:.3}",
                p.name.replace(',', " "),
                p.frags,
                p.fd_ratio,
                p.kills,
                p.suicides,
                p.deaths,
                p.forfeit,
                p.matches,
                p.frags_std
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::MatchStatus;

    #[test]
    fn mean_and_spread_is_the_population_standard_deviation() {
        assert_eq!(mean_and_spread(&[]), None);
        assert_eq!(mean_and_spread(&[3.0]), Some((3.0, 0.0)));
        let (mean, spread) = mean_and_spread(&[1.0, 2.0, 6.0]).unwrap();
        assert!((mean - 3.0).abs() < 1e-12);
        assert!((spread - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
    }

    fn row(name: &str, kills: u32, suicides: u32, deaths: u32) -> PlayerRow {
        PlayerRow::from_record(
            name,
            &PlayerRecord {
                kills,
                suicides,
                deaths,
                suicide_causes: [("killed himself.".to_string(), suicides)]
                    .into_iter()
                    .filter(|(_, n)| *n > 0)
                    .collect(),
            },
        )
    }

    fn game(map: &str, players: Vec<PlayerRow>) -> MatchReport {
        MatchReport {
            map: map.into(),
            seed: Some(1),
            status: MatchStatus::Completed,
            detail: String::new(),
            tics: 100,
            timelimit_tics: 100,
            wall_s: 1.0,
            players,
            engine_frags: Default::default(),
            demo: None,
        }
    }

    #[test]
    fn rows_average_over_maps_like_table_one() {
        // F1's Table I row: 55.0 frags over 17.0 deaths is an F/D of 3.24.
        assert!((fd_ratio(55.0, 17.0) - 3.235).abs() < 1e-3);
        let report = Report::new(
            "test".into(),
            vec![
                game("a", vec![row("D2AH", 10, 1, 4), row("Rambo", 3, 0, 6)]),
                game("b", vec![row("D2AH", 6, 1, 2), row("Rambo", 5, 2, 5)]),
            ],
        );
        let d2ah = &report.players[0];
        assert_eq!(d2ah.name, "D2AH");
        assert_eq!(
            (d2ah.frags, d2ah.kills, d2ah.suicides, d2ah.deaths),
            (7.0, 8.0, 1.0, 3.0)
        );
        assert!((d2ah.fd_ratio - 7.0 / 3.0).abs() < 1e-9);
        assert_eq!(d2ah.matches, 2);
        assert!((d2ah.frags_std - 2.0).abs() < 1e-9);
        // Causes are totals, not means: 1 suicide in each match.
        assert_eq!(d2ah.suicide_causes, [("killed himself.".into(), 2)].into());
        assert!(report.players[1].suicide_causes.values().eq([&2]));
        assert_eq!(report.players[1].frags, 3.0);
        assert!(report.table().contains("D2AH"));
        assert!(report
            .csv()
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("D2AH,7.000,2.333,8.000"));
    }

    #[test]
    fn deathless_players_divide_by_one_and_forfeits_carry() {
        let mut absent = PlayerRow::absent("Ghost");
        assert!(absent.forfeit && absent.frags == 0.0);
        absent.matches = 1;
        let report = Report::new(
            "t".into(),
            vec![game("a", vec![row("Ace", 4, 0, 0), absent])],
        );
        assert_eq!(report.players[0].fd_ratio, 4.0);
        assert!(report.players[1].forfeit);
    }
}
