//! How well an exported policy's pixel heads see what the labels buffer saw: the bot's own
//! reading of the heads ([`pixel_view`]) on every step of a recording, against the
//! recording's privileged targets. Run it on a recording of the held-out maps to measure
//! what the bot will see there.
use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use d2ah_agent::contract::{
    AuxHead, AUX_COUNT, ENEMY_COLUMNS, HUD_DIM, SCREEN_HEIGHT, SCREEN_WIDTH,
};
use d2ah_agent::perception::{aim_column, enemy_column};
use d2ah_bot::brain::{pixel_view, Aim};
use d2ah_bot::policy::Policy;
use image::{Rgb, RgbImage};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use d2ah_agent::obs::SCREEN_LEN;

use crate::demos::{aim_off, extend_screen, AimError, Demos, KEPT_BEARINGS};
use crate::metrics::BinSeries;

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

/// The false-alarm rate at which [`PerceptionReport::enemy_by_size`] also reads the recall.
pub const SIZE_FALSE_ALARMS: f64 = 0.05;

/// False-alarm rates at which [`PerceptionReport::enemy_curve`] reads the recall.
pub const CURVE_FALSE_ALARMS: [f64; 4] = [0.03, SIZE_FALSE_ALARMS, 0.10, 0.15];

/// One point of a detection curve: the recall when the threshold lets `false_alarms` of the
/// steps without an enemy through.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecallAt {
    pub false_alarms: f64,
    /// The score above which a step counts as a sighting there.
    pub threshold: f32,
    pub recall: f64,
}

/// The recall at each of `rates` false alarms, from the scores of the steps with the thing
/// present and without it: a comparison of two models that no choice of threshold sways,
/// where one operating point can make a model that only sees more, and more phantoms, look
/// better. Empty when either kind of step is missing.
pub fn recall_at_false_alarms(present: &[f32], absent: &[f32], rates: &[f64]) -> Vec<RecallAt> {
    if present.is_empty() || absent.is_empty() {
        return Vec::new();
    }
    let mut absent = absent.to_vec();
    absent.sort_by(|a, b| b.total_cmp(a));
    rates
        .iter()
        .map(|&rate| {
            // The score of the first absent step kept out: those above it are the alarms.
            let kept_out = ((rate * absent.len() as f64) as usize).min(absent.len() - 1);
            let threshold = absent[kept_out];
            let hits = present.iter().filter(|&&s| s > threshold).count();
            RecallAt {
                false_alarms: rate,
                threshold,
                recall: hits as f64 / present.len() as f64,
            }
        })
        .collect()
}

/// Lower bounds, in source-screen pixels, of the enemy sizes [`PerceptionReport::enemy_by_size`]
/// reads the recall over; each bin doubles, from the smallest enemy the labels count
/// (`min_enemy_pixels`, 20 at 160x120).
pub const SIZE_BINS: [usize; 6] = [20, 40, 80, 160, 320, 640];

/// The recall over the steps whose largest enemy in view covers `min_pixels` up to the next
/// bin's bound: at the threshold the heads were read with, and at 5% false alarms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SizeRecall {
    pub min_pixels: usize,
    /// The next bin's lower bound; `None` for the last bin.
    pub below_pixels: Option<usize>,
    pub steps: usize,
    pub recall: f64,
    pub recall_at_5_percent: f64,
}

/// [`SizeRecall`] per [`SIZE_BINS`] bin from each enemy step's (pixels, said, score), the
/// score compared with `threshold_at_5`; bins without steps are left out. The first bin
/// also takes any smaller enemy, which the labels of a source coarser than 160x120 count
/// (their floor is a share of the screen).
pub fn recall_by_size(steps: &[(u32, bool, f32)], threshold_at_5: f32) -> Vec<SizeRecall> {
    SIZE_BINS
        .iter()
        .enumerate()
        .filter_map(|(i, &min)| {
            let below = SIZE_BINS.get(i + 1).copied();
            let bin: Vec<_> = steps.iter().filter(|(p, ..)| size_bin(*p) == i).collect();
            let share = |hit: &dyn Fn(&(u32, bool, f32)) -> bool| {
                bin.iter().filter(|s| hit(s)).count() as f64 / bin.len() as f64
            };
            (!bin.is_empty()).then(|| SizeRecall {
                min_pixels: min,
                below_pixels: below,
                steps: bin.len(),
                recall: share(&|s| s.1),
                recall_at_5_percent: share(&|s| s.2 > threshold_at_5),
            })
        })
        .collect()
}

/// The [`SIZE_BINS`] bin of an enemy of `pixels` source pixels; the first also takes any
/// smaller one.
fn size_bin(pixels: u32) -> usize {
    SIZE_BINS
        .iter()
        .rposition(|&min| pixels as usize >= min)
        .unwrap_or(0)
}

/// How far off the bot's aim was over the steps whose largest enemy in view is of one
/// [`SIZE_BINS`] bin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SizeAim {
    pub min_pixels: usize,
    /// The next bin's lower bound; `None` for the last bin.
    pub below_pixels: Option<usize>,
    pub aim: AimError,
}

/// [`SizeAim`] per [`SIZE_BINS`] bin from each aimed step's (pixels, degrees off); bins
/// without steps are left out.
pub fn aim_by_size(steps: &[(u32, f32)]) -> Vec<SizeAim> {
    SIZE_BINS
        .iter()
        .enumerate()
        .filter_map(|(i, &min)| {
            let mut offs: Vec<f32> = steps
                .iter()
                .filter(|(p, _)| size_bin(*p) == i)
                .map(|&(_, off)| off)
                .collect();
            (!offs.is_empty()).then(|| SizeAim {
                min_pixels: min,
                below_pixels: SIZE_BINS.get(i + 1).copied(),
                aim: AimError::of(&mut offs),
            })
        })
        .collect()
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
    /// The enemy recall at [`CURVE_FALSE_ALARMS`], whatever the threshold, from each step's
    /// enemy score: the highest of the enemy flag and column logits, which is what the bot
    /// compares with its threshold.
    pub enemy_curve: Vec<RecallAt>,
    /// The enemy recall by the size of the largest enemy in view: which enemies the heads
    /// miss. `None` for recordings that keep no sizes (`demos` keeps them since session 26).
    pub enemy_by_size: Option<Vec<SizeRecall>>,
    /// How far from the nearest labelled enemy the bot aims, with its card's aim, over the
    /// steps on which it saw an enemy and the labels had one in view (an enemy seen by the
    /// flag alone is aimed at straight ahead); what costs the demonstrator most in `demos
    /// --student-perception enemies` (session 34). `None` for recordings that keep no
    /// bearings (`demos` keeps them since session 35).
    pub aim_degrees: Option<AimError>,
    /// [`PerceptionReport::aim_degrees`] by the size of the largest enemy in view.
    pub aim_degrees_by_size: Option<Vec<SizeAim>>,
    /// Of the steps on which the bot saw an enemy that was there, those it saw by the
    /// enemy flag alone, with no column lit.
    pub seen_by_the_flag_alone: usize,
}

/// Pictures of what the heads made of the enemies: up to `per_kind` steps of each
/// [`EnemyCall`], written to `dir`.
#[derive(Debug, Clone)]
pub struct Pictures<'a> {
    pub dir: &'a Path,
    pub per_kind: usize,
}

/// How a step's enemy reading went, against its labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnemyCall {
    /// A labelled enemy the bot did not see.
    Missed,
    /// A labelled enemy the bot saw.
    Seen,
    /// An enemy the bot saw where the labels have none.
    FalseAlarm,
}

impl EnemyCall {
    pub const ALL: [EnemyCall; 3] = [EnemyCall::Missed, EnemyCall::Seen, EnemyCall::FalseAlarm];

    fn of(truth: bool, said: bool) -> Option<EnemyCall> {
        match (truth, said) {
            (true, false) => Some(EnemyCall::Missed),
            (true, true) => Some(EnemyCall::Seen),
            (false, true) => Some(EnemyCall::FalseAlarm),
            (false, false) => None,
        }
    }

    /// The picture's file name.
    pub fn file_name(self) -> &'static str {
        match self {
            EnemyCall::Missed => "missed.png",
            EnemyCall::Seen => "seen.png",
            EnemyCall::FalseAlarm => "false_alarms.png",
        }
    }
}

/// Screens across a picture, and how much each is scaled up.
const PICTURE_COLUMNS: usize = 4;
const PICTURE_SCALE: u32 = 3;
/// Height of each of the two bars over a screen, and the gap between screens.
const BAR: u32 = 6;
const PICTURE_GAP: u32 = 4;

/// One step's screen scaled up, under two bars split in the enemy columns: red where the
/// labels put an enemy, green where the heads lit a column.
fn tile(screen: &[u8], labelled: &[bool], lit: &[bool]) -> RgbImage {
    let (w, h) = (SCREEN_WIDTH as u32, SCREEN_HEIGHT as u32);
    let mut img = RgbImage::new(w * PICTURE_SCALE, 2 * BAR + h * PICTURE_SCALE);
    let plane = SCREEN_WIDTH * SCREEN_HEIGHT;
    for x in 0..img.width() {
        let column = (x as usize * ENEMY_COLUMNS) / img.width() as usize;
        for y in 0..BAR {
            if labelled[column] {
                img.put_pixel(x, y, Rgb([230, 30, 30]));
            }
            if lit[column] {
                img.put_pixel(x, BAR + y, Rgb([30, 210, 30]));
            }
        }
        for y in 0..h * PICTURE_SCALE {
            let at = (y / PICTURE_SCALE) as usize * SCREEN_WIDTH + (x / PICTURE_SCALE) as usize;
            let rgb = Rgb([screen[at], screen[plane + at], screen[2 * plane + at]]);
            img.put_pixel(x, 2 * BAR + y, rgb);
        }
    }
    img
}

/// Tiles in rows of [`PICTURE_COLUMNS`] on white.
fn grid(tiles: &[RgbImage]) -> RgbImage {
    let (tw, th) = (tiles[0].width(), tiles[0].height());
    let across = tiles.len().min(PICTURE_COLUMNS) as u32;
    let down = tiles.len().div_ceil(PICTURE_COLUMNS) as u32;
    let mut img = RgbImage::from_pixel(
        across * tw + (across - 1) * PICTURE_GAP,
        down * th + (down - 1) * PICTURE_GAP,
        Rgb([255, 255, 255]),
    );
    for (i, t) in tiles.iter().enumerate() {
        let (col, row) = ((i % PICTURE_COLUMNS) as u32, (i / PICTURE_COLUMNS) as u32);
        image::imageops::replace(
            &mut img,
            t,
            i64::from(col * (tw + PICTURE_GAP)),
            i64::from(row * (th + PICTURE_GAP)),
        );
    }
    img
}

/// `count` indices spread evenly over `0..len` (all of them when `len <= count`).
fn spread(len: usize, count: usize) -> Vec<usize> {
    let count = count.min(len);
    (0..count).map(|i| i * len / count).collect()
}

/// Runs `model` on every step of the recording at `demos` (the bot's inference path, one
/// step at a time) and counts what its heads got right, reading them with
/// `enemy_threshold` (the model card's if `None`). With `pictures`, also writes what the
/// heads made of the enemies, one picture per [`EnemyCall`] that happened, and returns
/// their paths.
pub fn measure(
    model: &Path,
    demos: &Path,
    enemy_threshold: Option<f32>,
    pictures: Option<Pictures>,
) -> Result<(PerceptionReport, Vec<PathBuf>)> {
    let policy = Policy::load(model)?;
    let enemy_threshold = enemy_threshold.unwrap_or(policy.card().enemy_threshold);
    let aim = Aim::fine_if(policy.card().play.fine_aim);
    let recording = Demos::load(demos)?;
    ensure!(!recording.is_empty(), "{}: no steps", demos.display());
    let sees = policy.card().inputs.screen_source.screen_view();
    ensure!(
        recording.view().feeds(&sees),
        "{} sees {sees}, the recording {} shows {}",
        model.display(),
        demos.display(),
        recording.view()
    );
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
    // Per call: the steps, with the columns the heads lit on each.
    let mut calls: Vec<Vec<(usize, Vec<bool>)>> = vec![Vec::new(); EnemyCall::ALL.len()];
    let (mut scores_present, mut scores_absent) = (Vec::new(), Vec::new());
    let mut sized = Vec::new();
    let (mut offs, mut sized_offs) = (Vec::new(), Vec::new());
    let frames = policy.card().inputs.screen_frames;
    let reads_fine = policy.fine_len() > 0;
    let mut fine = Vec::with_capacity(policy.fine_len());
    for row in 0..recording.len() {
        screen.clear();
        for f in recording
            .frames_of(row, frames)
            .with_context(|| format!("{}", demos.display()))?
        {
            extend_screen(
                &mut screen,
                &recording.screen[f * SCREEN_LEN..(f + 1) * SCREEN_LEN],
            );
        }
        let hud = &recording.hud[row * HUD_DIM..(row + 1) * HUD_DIM];
        fine.clear();
        if let (true, Some(recorded)) = (reads_fine, &recording.fine) {
            extend_screen(&mut fine, recorded.row(row));
        }
        let out = policy.run(&screen, &fine, hud)?;
        let view = pixel_view(&out.aux_logits, None, enemy_threshold, Aim::Coarse);
        let targets = &recording.aux[row * width..(row + 1) * width];
        let (truth, said) = (
            targets[AuxHead::EnemyVisible as usize] > 0.5,
            view.frame.enemy_visible(),
        );
        report.enemy.add(truth, said);
        let score = out.aux_logits[AuxHead::EnemyVisible as usize].max(
            out.aux_logits[AUX_COUNT..]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max),
        );
        match truth {
            true => scores_present.push(score),
            false => scores_absent.push(score),
        }
        if let Some(pixels) = recording.enemy_pixels.as_ref().filter(|_| truth) {
            sized.push((pixels[row], said, score));
        }
        report.seen_by_the_flag_alone += usize::from(truth && said && view.enemy_bearing.is_none());
        let aimed = pixel_view(&out.aux_logits, None, enemy_threshold, aim)
            .frame
            .target_enemy()
            .map(|e| e.bearing);
        if let (Some(bearings), Some(aimed)) = (&recording.enemy_bearings, aimed) {
            let labelled = &bearings[row * KEPT_BEARINGS..(row + 1) * KEPT_BEARINGS];
            if let Some(off) = aim_off(aimed, labelled.iter().copied()) {
                offs.push(off);
                if let Some(pixels) = &recording.enemy_pixels {
                    sized_offs.push((pixels[row], off));
                }
            }
        }
        if let Some(call) = EnemyCall::of(truth, said).filter(|_| pictures.is_some()) {
            let lit = (0..ENEMY_COLUMNS)
                .map(|c| {
                    out.aux_logits
                        .get(AUX_COUNT + c)
                        .is_some_and(|&l| l > enemy_threshold)
                })
                .collect();
            calls[call as usize].push((row, lit));
        }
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
    report.enemy_curve =
        recall_at_false_alarms(&scores_present, &scores_absent, &CURVE_FALSE_ALARMS);
    if recording.enemy_pixels.is_some() {
        // Without steps of both kinds there is no curve, so no 5% threshold to bin by.
        let at_5 = report
            .enemy_curve
            .iter()
            .find(|p| p.false_alarms == SIZE_FALSE_ALARMS);
        report.enemy_by_size =
            Some(at_5.map_or_else(Vec::new, |at| recall_by_size(&sized, at.threshold)));
    }
    if recording.enemy_bearings.is_some() {
        report.aim_degrees = Some(AimError::of(&mut offs));
        report.aim_degrees_by_size = Some(aim_by_size(&sized_offs));
    }
    let mut written = Vec::new();
    if let Some(Pictures { dir, per_kind }) = pictures {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--pictures: creating {}", dir.display()))?;
        for call in EnemyCall::ALL {
            let steps = &calls[call as usize];
            let tiles: Vec<RgbImage> = spread(steps.len(), per_kind)
                .into_iter()
                .map(|i| {
                    let (row, lit) = &steps[i];
                    let labelled: Vec<bool> = recording.aux[row * width..(row + 1) * width]
                        .get(AUX_COUNT..)
                        .map_or(vec![false; ENEMY_COLUMNS], |t| {
                            t.iter().map(|&v| v > 0.5).collect()
                        });
                    tile(
                        &recording.screen[row * SCREEN_LEN..(row + 1) * SCREEN_LEN],
                        &labelled,
                        lit,
                    )
                })
                .collect();
            if tiles.is_empty() {
                continue;
            }
            let path = dir.join(call.file_name());
            grid(&tiles)
                .save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            written.push(path);
        }
    }
    Ok((report, written))
}

/// Draws [`PerceptionReport::enemy_by_size`]: each bin's share of the enemy steps as bars,
/// the recall at the report's threshold and at 5% false alarms as lines.
pub fn size_chart(report: &PerceptionReport, out: &Path) -> Result<()> {
    let Some(bins) = &report.enemy_by_size else {
        anyhow::bail!(
            "--size-chart: {} keeps no enemy sizes (recordings from before session 26 have \
             none; record it again with `demos`)",
            report.demos
        );
    };
    ensure!(
        !bins.is_empty(),
        "--size-chart: {} has no step with an enemy in view (and one without) to chart",
        report.demos
    );
    let steps: usize = bins.iter().map(|b| b.steps).sum();
    let names: Vec<String> = bins.iter().map(SizeRecall::range).collect();
    let threshold = format!("recall at the threshold, {}", report.enemy_threshold);
    crate::metrics::plot_bins(
        out,
        &format!("enemy recall by the size of the largest enemy in view ({steps} steps)"),
        "pixels of the source screen",
        &names,
        &BinSeries {
            label: "share of the enemy steps",
            values: bins.iter().map(|b| b.steps as f64 / steps as f64).collect(),
        },
        &[
            BinSeries {
                label: &threshold,
                values: bins.iter().map(|b| b.recall).collect(),
            },
            BinSeries {
                label: "recall at 5% false alarms",
                values: bins.iter().map(|b| b.recall_at_5_percent).collect(),
            },
        ],
    )?;
    Ok(())
}

/// A size bin's pixels as `20-39`, or `640+` for the last.
fn bin_range(min_pixels: usize, below_pixels: Option<usize>) -> String {
    match below_pixels {
        Some(below) => format!("{min_pixels}-{}", below - 1),
        None => format!("{min_pixels}+"),
    }
}

impl SizeRecall {
    pub fn range(&self) -> String {
        bin_range(self.min_pixels, self.below_pixels)
    }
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
        if !self.enemy_curve.is_empty() {
            let points: Vec<String> = self
                .enemy_curve
                .iter()
                .map(|p| format!("{:.3} at {:.0}%", p.recall, 100.0 * p.false_alarms))
                .collect();
            lines.push(format!(
                "enemy recall at fixed false alarms: {}",
                points.join(", ")
            ));
        }
        for bin in self.enemy_by_size.iter().flatten() {
            lines.push(format!(
                "enemies of {} source pixels: {} steps, recall {:.3}, at 5% false alarms {:.3}",
                bin.range(),
                bin.steps,
                bin.recall,
                bin.recall_at_5_percent
            ));
        }
        if self.aim_steps > 0 {
            lines.push(format!(
                "aim column: exact {:.3}, within one column {:.3} ({} steps)",
                aim(self.aim_exact),
                aim(self.aim_within_one),
                self.aim_steps
            ));
        }
        let degrees = |e: &AimError| {
            format!(
                "mean {:.1}, median {:.1} degrees, {:.0}% within 2, {:.0}% beyond a column ({} steps)",
                e.mean_degrees,
                e.median_degrees,
                100.0 * e.within_2_degrees,
                100.0 * e.beyond_a_column,
                e.steps
            )
        };
        if let Some(aim) = &self.aim_degrees {
            lines.push(format!(
                "aim off the nearest enemy: {}; {} seen by the flag alone",
                degrees(aim),
                self.seen_by_the_flag_alone
            ));
        }
        for bin in self.aim_degrees_by_size.iter().flatten() {
            lines.push(format!(
                "aim at enemies of {} source pixels: {}",
                bin_range(bin.min_pixels, bin.below_pixels),
                degrees(&bin.aim)
            ));
        }
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pictures_spread_their_steps_and_mark_the_columns() {
        assert_eq!(spread(3, 16), vec![0, 1, 2]);
        assert_eq!(spread(100, 4), vec![0, 25, 50, 75]);
        assert!(spread(0, 4).is_empty());
        let screen = vec![200u8; SCREEN_LEN];
        let mut labelled = vec![false; ENEMY_COLUMNS];
        labelled[0] = true;
        let mut lit = vec![false; ENEMY_COLUMNS];
        lit[ENEMY_COLUMNS - 1] = true;
        let t = tile(&screen, &labelled, &lit);
        let (w, h) = (
            SCREEN_WIDTH as u32 * PICTURE_SCALE,
            SCREEN_HEIGHT as u32 * PICTURE_SCALE,
        );
        assert_eq!((t.width(), t.height()), (w, h + 2 * BAR));
        // Red over the first column, green under the last, the screen below.
        assert_eq!(t.get_pixel(0, 0), &Rgb([230, 30, 30]));
        assert_eq!(t.get_pixel(w - 1, 0), &Rgb([0, 0, 0]));
        assert_eq!(t.get_pixel(w - 1, BAR), &Rgb([30, 210, 30]));
        assert_eq!(t.get_pixel(0, BAR), &Rgb([0, 0, 0]));
        assert_eq!(t.get_pixel(5, 2 * BAR + 5), &Rgb([200, 200, 200]));
        let five = grid(&vec![t; 5]);
        assert_eq!(five.width(), 4 * w + 3 * PICTURE_GAP);
        assert_eq!(five.height(), 2 * (h + 2 * BAR) + PICTURE_GAP);
    }

    #[test]
    fn recall_by_size_bins_each_enemy_step_by_its_largest_enemy() {
        let steps = [
            (20, true, 1.0),
            (39, false, -1.0),
            (40, true, 0.5),
            (700, true, 3.0),
            (5000, false, 2.0),
        ];
        let bins = recall_by_size(&steps, 1.5);
        let got: Vec<_> = bins
            .iter()
            .map(|b| (b.min_pixels, b.below_pixels, b.steps))
            .collect();
        assert_eq!(
            got,
            vec![(20, Some(40), 2), (40, Some(80), 1), (640, None, 2)]
        );
        assert_eq!(bins[0].recall, 0.5);
        assert_eq!(bins[0].recall_at_5_percent, 0.0);
        assert_eq!(bins[2].recall, 0.5);
        assert_eq!(bins[2].recall_at_5_percent, 1.0);
        assert!(recall_by_size(&[], 0.0).is_empty());
    }

    #[test]
    fn the_aim_error_is_binned_by_the_largest_enemy_a_smaller_one_in_the_first_bin() {
        let steps = [(12, 1.0), (30, 3.0), (100, 0.5), (150, 20.0), (90, 1.5)];
        let bins = aim_by_size(&steps);
        let got: Vec<_> = bins
            .iter()
            .map(|b| (b.min_pixels, b.below_pixels, b.aim.steps))
            .collect();
        assert_eq!(got, vec![(20, Some(40), 2), (80, Some(160), 3)]);
        assert_eq!(bins[0].aim.mean_degrees, 2.0);
        assert_eq!(bins[1].aim.median_degrees, 1.5);
        assert_eq!(bins[1].aim.beyond_a_column, 1.0 / 3.0);
        assert!(aim_by_size(&[]).is_empty());
    }

    #[test]
    fn a_size_chart_needs_a_recording_that_kept_the_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("sizes.png");
        let mut report = PerceptionReport {
            demos: "runs/old".into(),
            ..PerceptionReport::default()
        };
        let err = size_chart(&report, &png).unwrap_err().to_string();
        assert!(err.contains("runs/old keeps no enemy sizes"), "{err}");
        assert!(!png.exists());
        report.enemy_by_size = Some(Vec::new());
        let err = size_chart(&report, &png).unwrap_err().to_string();
        assert!(err.contains("no step with an enemy in view"), "{err}");
        let bins = recall_by_size(&[(30, true, 1.0), (900, false, 0.0)], 0.5);
        assert_eq!(bins[0].range(), "20-39");
        assert_eq!(bins[1].range(), "640+");
        report.enemy_by_size = Some(bins);
        size_chart(&report, &png).unwrap();
        assert!(image::open(&png).unwrap().width() > 0);
    }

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

    #[test]
    fn recall_at_false_alarms_sets_the_threshold_on_the_absent_scores() {
        // Ten steps without an enemy scored 0..9, four with one.
        let absent: Vec<f32> = (0..10).map(|i| i as f32).collect();
        let present = [9.5, 8.5, 4.5, -1.0];
        let curve = recall_at_false_alarms(&present, &absent, &[0.0, 0.1, 0.5]);
        // No alarm: only scores above the highest absent one (9) count, 1 of 4.
        assert_eq!((curve[0].threshold, curve[0].recall), (9.0, 0.25));
        // One alarm in ten lets the 9 through: above 8, 2 of 4.
        assert_eq!((curve[1].threshold, curve[1].recall), (8.0, 0.5));
        // Half: above 4, 3 of 4.
        assert_eq!((curve[2].threshold, curve[2].recall), (4.0, 0.75));
        // Every score shifted alike, as by a branch that only sees more and more phantoms: the
        // same curve.
        let shift = |v: &[f32]| v.iter().map(|s| s - 3.0).collect::<Vec<_>>();
        let moved = recall_at_false_alarms(&shift(&present), &shift(&absent), &[0.1, 0.5]);
        assert_eq!((moved[0].recall, moved[1].recall), (0.5, 0.75));
        assert!(recall_at_false_alarms(&[], &absent, &[0.1]).is_empty());
    }
}
