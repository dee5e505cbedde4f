//! How well an exported policy's pixel heads see what the labels buffer saw: the bot's own
//! reading of the heads ([`pixel_view`]) on every step of a recording, against the
//! recording's privileged targets. Run it on a recording of the held-out maps to measure
//! what the bot will see there.
use std::path::Path;

use anyhow::{ensure, Result};
use d2ah_agent::contract::{AuxHead, AUX_COUNT, HUD_DIM};
use d2ah_agent::perception::{aim_column, enemy_column};
use d2ah_bot::brain::{pixel_view, Aim};
use d2ah_bot::policy::Policy;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use d2ah_agent::obs::SCREEN_LEN;

use crate::demos::{extend_screen, Demos};

/// Counts behind a hit rate and a false-alarm rate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Detection {
    /// Steps where the labels say yes, and of those the ones the model also says yes.
    pub present: usize,
    pub hits: usize,
    /// Steps where the labels say no, and of those the ones the model says yes.
    pub absent: usize,
    pub false_alarms: usize,
}

impl Detection {
    fn add(&mut self, truth: bool, said: bool) {
        if truth {
            self.present += 1;
            self.hits += usize::from(said);
        } else {
            self.absent += 1;
            self.false_alarms += usize::from(said);
        }
    }

    pub fn recall(&self) -> f64 {
        self.hits as f64 / self.present.max(1) as f64
    }

    pub fn false_alarm_rate(&self) -> f64 {
        self.false_alarms as f64 / self.absent.max(1) as f64
    }
}

/// What `d2ah-train perception` measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PerceptionReport {
    pub model: String,
    pub demos: String,
    /// The enemy threshold the heads were read with ([`pixel_view`]).
    pub enemy_threshold: f32,
    pub samples: usize,
    /// An enemy in view, as the bot reads it: a lit enemy column, or the enemy flag.
    pub enemy: Detection,
    pub obstacle: Detection,
    /// Of the steps with a labelled enemy column to aim at: the bot aims at that column,
    /// or at most one column off. Zero without enemy columns in the model or the recording.
    pub aim_steps: usize,
    pub aim_exact: usize,
    pub aim_within_one: usize,
}

/// Runs `model` on every step of the recording at `demos` (the bot's inference path, one
/// step at a time) and counts what its heads got right, reading them with
/// `enemy_threshold` (the model card's if `None`).
pub fn measure(
    model: &Path,
    demos: &Path,
    enemy_threshold: Option<f32>,
) -> Result<PerceptionReport> {
    let policy = Policy::load(model)?;
    let enemy_threshold = enemy_threshold.unwrap_or(policy.card().enemy_threshold);
    let recording = Demos::load(demos)?;
    ensure!(!recording.is_empty(), "{}: no steps", demos.display());
    let width = recording.aux_width;
    let mut report = PerceptionReport {
        model: model.display().to_string(),
        demos: demos.display().to_string(),
        enemy_threshold,
        samples: recording.len(),
        ..PerceptionReport::default()
    };
    let bar = ProgressBar::new(recording.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} steps").unwrap());
    let mut screen = Vec::with_capacity(SCREEN_LEN);
    for row in 0..recording.len() {
        screen.clear();
        extend_screen(
            &mut screen,
            &recording.screen[row * SCREEN_LEN..(row + 1) * SCREEN_LEN],
        );
        let hud = &recording.hud[row * HUD_DIM..(row + 1) * HUD_DIM];
        let out = policy.run(&screen, hud)?;
        let view = pixel_view(&out.aux_logits, enemy_threshold, Aim::Coarse);
        let targets = &recording.aux[row * width..(row + 1) * width];
        report.enemy.add(
            targets[AuxHead::EnemyVisible as usize] > 0.5,
            view.frame.enemy_visible(),
        );
        report.obstacle.add(
            targets[AuxHead::ObstacleAhead as usize] > 0.5,
            view.frame.obstacle_ahead,
        );
        let has_columns = out.aux_logits.len() > AUX_COUNT;
        if let Some(wanted) = aim_column(&targets[AUX_COUNT..], 0.5).filter(|_| has_columns) {
            report.aim_steps += 1;
            let aimed = view.enemy_bearing.map(enemy_column);
            report.aim_exact += usize::from(aimed == Some(wanted));
            report.aim_within_one += usize::from(aimed.is_some_and(|c| c.abs_diff(wanted) <= 1));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(report)
}

impl PerceptionReport {
    /// The report as a few lines for a person.
    pub fn summary(&self) -> String {
        let share = |n: usize| n as f64 / self.samples.max(1) as f64;
        let aim = |n: usize| n as f64 / self.aim_steps.max(1) as f64;
        let mut lines = vec![
            format!(
                "{} on {} ({} steps), enemy threshold {}",
                self.model, self.demos, self.samples, self.enemy_threshold
            ),
            format!(
                "enemy in view: {:.1}% of steps; recall {:.3}, false alarms {:.3}",
                100.0 * share(self.enemy.present),
                self.enemy.recall(),
                self.enemy.false_alarm_rate()
            ),
            format!(
                "obstacle ahead: {:.1}% of steps; recall {:.3}, false alarms {:.3}",
                100.0 * share(self.obstacle.present),
                self.obstacle.recall(),
                self.obstacle.false_alarm_rate()
            ),
        ];
        if self.aim_steps > 0 {
            lines.push(format!(
                "aim column: exact {:.3}, within one column {:.3} ({} steps)",
                aim(self.aim_exact),
                aim(self.aim_within_one),
                self.aim_steps
            ));
        }
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_rates_count_hits_and_false_alarms_apart() {
        let mut d = Detection::default();
        for (truth, said) in [(true, true), (true, false), (false, true), (false, false)] {
            d.add(truth, said);
        }
        d.add(false, false);
        assert_eq!((d.present, d.hits, d.absent, d.false_alarms), (2, 1, 3, 1));
        assert!((d.recall() - 0.5).abs() < 1e-12);
        assert!((d.false_alarm_rate() - 1.0 / 3.0).abs() < 1e-12);
        // No steps of a kind: a rate of 0, not NaN.
        assert_eq!(Detection::default().recall(), 0.0);
    }
}
