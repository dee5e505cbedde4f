//! Paired comparison of match reports: a base and a probe (one change of model or play)
//! that played the same maps with the same seeds. Pairing by map and seed cancels most of
//! what the map and the built-in bots' luck put into one match, which is why a gain of 0.7
//! frags that 18-match averages could not show stood out over 96 pairs (session 21).
use crate::host::MatchStatus;
use crate::report::{fd_ratio, mean_and_spread, MatchReport};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Why two sets of reports cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CompareError {
    #[error("the {side} reports hold {map} with seed {seed} twice: a pair needs one match per map and seed")]
    Duplicate {
        side: &'static str,
        map: String,
        seed: u32,
    },
    #[error("no match pairs up: the base and the probe share no completed match (same map and seed) that {player} finished")]
    NoPairs { player: String },
}

/// One player's result in one match, and where it placed them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Standing {
    pub frags: f64,
    pub kills: f64,
    pub suicides: f64,
    pub deaths: f64,
    /// 1 for the most frags; players level on frags share the better place.
    pub place: usize,
}

/// `player`'s standing in `report`, if the match ran to its end and they played it all.
pub fn standing(report: &MatchReport, player: &str) -> Option<Standing> {
    if report.status != MatchStatus::Completed {
        return None;
    }
    let row = report
        .players
        .iter()
        .find(|r| r.name == player && !r.forfeit)?;
    let ahead = report
        .players
        .iter()
        .filter(|r| r.frags > row.frags)
        .count();
    Some(Standing {
        frags: row.frags,
        kills: row.kills,
        suicides: row.suicides,
        deaths: row.deaths,
        place: ahead + 1,
    })
}

/// One side's means over the paired matches.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SideSummary {
    pub frags: f64,
    /// Spread of frags over the matches (not an error of the mean).
    pub frags_std: f64,
    pub kills: f64,
    pub suicides: f64,
    pub deaths: f64,
    pub fd_ratio: f64,
    pub place: f64,
    /// Matches in which the player was first (alone or level).
    pub firsts: usize,
}

impl SideSummary {
    fn of(standings: &[Standing]) -> SideSummary {
        let n = standings.len() as f64;
        let mean = |f: fn(&Standing) -> f64| standings.iter().map(f).sum::<f64>() / n;
        let frag_counts: Vec<f64> = standings.iter().map(|s| s.frags).collect();
        let (frags, frags_std) = mean_and_spread(&frag_counts).expect("a side has pairs");
        let deaths = mean(|s| s.deaths);
        SideSummary {
            frags,
            frags_std,
            kills: mean(|s| s.kills),
            suicides: mean(|s| s.suicides),
            deaths,
            fd_ratio: fd_ratio(frags, deaths),
            place: mean(|s| s.place as f64),
            firsts: standings.iter().filter(|s| s.place == 1).count(),
        }
    }
}

/// The paired frags on one map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapDifference {
    pub map: String,
    pub pairs: usize,
    pub base: f64,
    pub probe: f64,
}

/// What the probe changed, over the pairs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub player: String,
    pub pairs: usize,
    /// Matches of each side left out: no partner on the other side, no seed, not completed,
    /// or the player forfeited.
    pub unpaired_base: usize,
    pub unpaired_probe: usize,
    pub base: SideSummary,
    pub probe: SideSummary,
    /// Mean of the probe's frags minus the base's, pair by pair.
    pub difference: f64,
    /// The standard error of that mean; none for a single pair.
    pub standard_error: Option<f64>,
    /// Pairs in which the probe made more frags, fewer, as many.
    pub better: usize,
    pub worse: usize,
    pub tied: usize,
    pub maps: Vec<MapDifference>,
}

/// A side's standings by map and seed.
type ByMapAndSeed<'a> = BTreeMap<(&'a str, u32), Standing>;

/// Each completed, seeded match `player` finished, by map and seed; the count of the rest.
fn keyed<'a>(
    side: &'static str,
    reports: &'a [MatchReport],
    player: &str,
) -> Result<(ByMapAndSeed<'a>, usize), CompareError> {
    let mut by_key = BTreeMap::new();
    let mut left_out = 0;
    for report in reports {
        let (Some(seed), Some(standing)) = (report.seed, standing(report, player)) else {
            left_out += 1;
            continue;
        };
        if by_key
            .insert((report.map.as_str(), seed), standing)
            .is_some()
        {
            return Err(CompareError::Duplicate {
                side,
                map: report.map.clone(),
                seed,
            });
        }
    }
    Ok((by_key, left_out))
}

/// Pairs `base` and `probe` matches by map and seed and compares `player`'s results.
pub fn compare(
    base: &[MatchReport],
    probe: &[MatchReport],
    player: &str,
) -> Result<Comparison, CompareError> {
    let (base, mut unpaired_base) = keyed("base", base, player)?;
    let (probe, mut unpaired_probe) = keyed("probe", probe, player)?;
    let pairs: Vec<(&str, Standing, Standing)> = base
        .iter()
        .filter_map(|(key, b)| probe.get(key).map(|p| (key.0, *b, *p)))
        .collect();
    unpaired_base += base.len() - pairs.len();
    unpaired_probe += probe.len() - pairs.len();
    if pairs.is_empty() {
        return Err(CompareError::NoPairs {
            player: player.to_string(),
        });
    }
    let n = pairs.len();
    let differences: Vec<f64> = pairs.iter().map(|(_, b, p)| p.frags - b.frags).collect();
    let difference = differences.iter().sum::<f64>() / n as f64;
    let standard_error = (n > 1).then(|| {
        let var = differences
            .iter()
            .map(|d| (d - difference).powi(2))
            .sum::<f64>()
            / (n - 1) as f64;
        (var / n as f64).sqrt()
    });
    let mut per_map: BTreeMap<&str, (usize, f64, f64)> = BTreeMap::new();
    for (map, b, p) in &pairs {
        let entry = per_map.entry(map).or_default();
        entry.0 += 1;
        entry.1 += b.frags;
        entry.2 += p.frags;
    }
    let sides = |pick: fn(&(&str, Standing, Standing)) -> Standing| {
        SideSummary::of(&pairs.iter().map(pick).collect::<Vec<_>>())
    };
    Ok(Comparison {
        player: player.to_string(),
        pairs: n,
        unpaired_base,
        unpaired_probe,
        base: sides(|pair| pair.1),
        probe: sides(|pair| pair.2),
        difference,
        standard_error,
        better: differences.iter().filter(|&&d| d > 0.0).count(),
        worse: differences.iter().filter(|&&d| d < 0.0).count(),
        tied: differences.iter().filter(|&&d| d == 0.0).count(),
        maps: per_map
            .into_iter()
            .map(|(map, (pairs, base, probe))| MapDifference {
                map: map.to_string(),
                pairs,
                base: base / pairs as f64,
                probe: probe / pairs as f64,
            })
            .collect(),
    })
}

impl Comparison {
    /// The two sides as rows, the paired difference and the per-map means, for a terminal.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{:<6} {:>7} {:>8} {:>7} {:>9} {:>7} {:>6} {:>6} {:>7}",
            "Side", "Frag", "± std", "Kills", "Suicides", "Deaths", "F/D", "Place", "Firsts"
        );
        for (name, side) in [("base", &self.base), ("probe", &self.probe)] {
            let _ = writeln!(
                out,
                "{:<6} {:>7.2} {:>8.2} {:>7.2} {:>9.2} {:>7.2} {:>6.2} {:>6.2} {:>7}",
                name,
                side.frags,
                side.frags_std,
                side.kills,
                side.suicides,
                side.deaths,
                side.fd_ratio,
                side.place,
                side.firsts
            );
        }
        let error = self
            .standard_error
            .map_or("(one pair: no error)".to_string(), |se| {
                format!("± {se:.2}")
            });
        let _ = writeln!(
            out,
            "{} pairs ({} base and {} probe matches unpaired): probe - base = {:+.2} {} frags; better in {}, worse in {}, tied in {}",
            self.pairs,
            self.unpaired_base,
            self.unpaired_probe,
            self.difference,
            error,
            self.better,
            self.worse,
            self.tied
        );
        for map in &self.maps {
            let _ = writeln!(
                out,
                "  {:<24} {:>3} pairs: {:.2} -> {:.2}",
                map.map, map.pairs, map.base, map.probe
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::PlayerRow;
    use vizdoom::multiplayer::PlayerRecord;

    fn played(map: &str, seed: Option<u32>, ours: u32, theirs: u32) -> MatchReport {
        let row = |name: &str, kills: u32| {
            PlayerRow::from_record(
                name,
                &PlayerRecord {
                    kills,
                    deaths: 3,
                    ..PlayerRecord::default()
                },
            )
        };
        MatchReport {
            map: map.into(),
            seed,
            status: MatchStatus::Completed,
            detail: String::new(),
            tics: 100,
            timelimit_tics: 100,
            wall_s: 1.0,
            players: vec![row("D2AH", ours), row("Rambo", theirs), row("Ripley", 4)],
            engine_frags: Default::default(),
            demo: None,
        }
    }

    #[test]
    fn pairs_by_map_and_seed_and_takes_the_paired_difference() {
        let base = [
            played("a", Some(1), 2, 5),
            played("a", Some(2), 3, 5),
            played("b", Some(1), 1, 5),
            played("b", Some(9), 7, 5),
        ];
        let probe = [
            played("b", Some(1), 6, 5),
            played("a", Some(2), 3, 1),
            played("a", Some(1), 5, 5),
            played("a", None, 9, 0),
        ];
        let c = compare(&base, &probe, "D2AH").unwrap();
        assert_eq!((c.pairs, c.unpaired_base, c.unpaired_probe), (3, 1, 1));
        // Differences 3, 0, 5: mean 8/3, sample variance 19/3.
        assert!((c.difference - 8.0 / 3.0).abs() < 1e-9);
        let se = c.standard_error.unwrap();
        assert!((se - (19.0f64 / 3.0 / 3.0).sqrt()).abs() < 1e-9);
        assert_eq!((c.better, c.worse, c.tied), (2, 0, 1));
        assert!((c.base.frags - 2.0).abs() < 1e-9);
        // Places: base 3rd, 3rd, 3rd; probe 1st (level with Rambo), 2nd, 1st.
        assert!((c.base.place - 3.0).abs() < 1e-9);
        assert!((c.probe.place - 4.0 / 3.0).abs() < 1e-9);
        assert_eq!((c.base.firsts, c.probe.firsts), (0, 2));
        assert_eq!(c.maps.len(), 2);
        assert_eq!((c.maps[0].map.as_str(), c.maps[0].pairs), ("a", 2));
        assert!((c.maps[0].base - 2.5).abs() < 1e-9 && (c.maps[0].probe - 4.0).abs() < 1e-9);
        let table = c.table();
        assert!(
            table.contains("3 pairs") && table.contains("+2.67"),
            "{table}"
        );
    }

    #[test]
    fn unfinished_matches_and_forfeits_do_not_pair() {
        let mut aborted = played("a", Some(1), 9, 0);
        aborted.status = MatchStatus::Aborted;
        let mut forfeit = played("a", Some(2), 9, 0);
        forfeit.players[0].forfeit = true;
        let base = [played("a", Some(1), 1, 0), played("a", Some(2), 1, 0)];
        assert_eq!(
            compare(&base, &[aborted, forfeit], "D2AH"),
            Err(CompareError::NoPairs {
                player: "D2AH".into()
            })
        );
        let one = compare(&base, &[played("a", Some(2), 4, 0)], "D2AH").unwrap();
        assert_eq!((one.pairs, one.standard_error), (1, None));
        assert!(one.table().contains("one pair"));
        // A player neither side has is no pair either.
        assert!(compare(&base, &base, "Nobody").is_err());
    }

    #[test]
    fn a_repeated_map_and_seed_is_refused_by_name() {
        let twice = [played("a", Some(3), 1, 0), played("a", Some(3), 2, 0)];
        let err = compare(&twice, &twice, "D2AH").unwrap_err();
        assert_eq!(
            err,
            CompareError::Duplicate {
                side: "base",
                map: "a".into(),
                seed: 3
            }
        );
        assert!(err.to_string().contains("a with seed 3 twice"));
    }
}
