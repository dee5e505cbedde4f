//! State-option demonstrations and the controller's pre-training (Eq 2 of the paper).
//!
//! `record`: the scripted demonstrator plays deathmatch against built-in bots with privileged
//! perception; at every step the scripted labeller names the sub-task that fits the state
//! (`label_option`) and the demonstrator acts as that worker would. Each step keeps the
//! pixels and HUD the policy sees, the option label, the demonstrator's joint action with
//! the masks in force, and the aux targets (enemy visible, obstacle ahead). With a
//! `student` model (DAgger) the student, playing as the bot plays (pixels, greedy), drives
//! for a share of the steps while the labels stay the demonstrator's, so the data covers
//! the states the student itself gets into.
//!
//! `pretrain`: fits the controller by negative log-likelihood of the labelled options,
//! `L(theta) = -sum log pi_c(o | s)`, with the aux heads alongside; optionally the workers
//! imitate the demonstrator's actions too. Held-out accuracy is reported against the
//! majority-option baseline.
use crate::envs::{deathmatch_arena, vector_env, ObsLayout};
use crate::kernels::{Adam, AdamConfig};
use crate::policy::{FineInput, Fit, Policy, PolicyConfig};
use crate::ppo;
use crate::write_atomically;
use anyhow::{ensure, Context, Result};
use candle_core::{DType, Device, Tensor, D};
use d2ah_agent::actions::{masked_sample, ActionSpace};
use d2ah_agent::contract::{
    self, aux_width, screen_shape, ScreenView, AUX_COUNT, HUD_DIM, RESOURCE_COLUMNS, WORKER_COUNT,
};
use d2ah_agent::contract::{FineScreen, ENEMY_COLUMNS, SCREEN_WIDTH};
use d2ah_agent::masks::{action_mask, MaskInfo, FIELD_OF_VIEW_DEGREES, MASKED_LOGIT};
use d2ah_agent::obs::{extend_mirrored, SCREEN_LEN};
use d2ah_agent::options::{label_option, Worker};
use d2ah_agent::perception::{
    aim_class, aim_column, aux_targets, mirror_aux, resource_targets, FrameInfo, Sighting,
};
use d2ah_agent::rng::SplitMix64;
use d2ah_agent::scripted::{scripted_action, Route};
use d2ah_bot::brain::{Aim, Brain, PixelView, Sampling, StyleChoice};
use indicatif::{ProgressBar, ProgressStyle};
use safetensors::tensor::{serialize_to_file, Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vizdoom::Button;

/// The dataset file inside a demos directory.
pub const DEMOS_FILE: &str = "demos.safetensors";
/// Its summary.
pub const SUMMARY_FILE: &str = "demos.json";
/// Beside them, the fine screens of a recording made with `--fine`.
pub const FINE_FILE: &str = "fine.safetensors";
/// The metadata key of the fine screens' [`FineScreen`].
const FINE_VIEW_KEY: &str = "view";
/// Held-out samples come in blocks this long, so neighbouring frames do not leak across.
const HOLDOUT_BLOCK: usize = 256;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoConfig {
    pub maps: Vec<String>,
    pub bots: usize,
    pub timelimit_minutes: f64,
    pub envs: usize,
    /// Steps (state-option pairs) to record.
    pub samples: usize,
    pub seed: u64,
    /// Chance per sub-space that the executed choice is a random allowed one instead of the
    /// demonstrator's, so the recorded states cover its mistakes too.
    pub explore: f32,
    pub bots_cfg: Option<PathBuf>,
    /// An ONNX policy that executes its own choices on `student_share` of the steps.
    #[serde(default)]
    pub student: Option<PathBuf>,
    #[serde(default)]
    pub student_share: f32,
    /// Parts of the demonstrator's perception taken from the student's pixel heads instead
    /// of the labels and depth: a probe of what the student's perception costs (the
    /// recorded choices are then the handicapped demonstrator's).
    #[serde(default)]
    pub student_perception: Vec<Percept>,
    /// What the driving student sees enemies with besides its heads (none: its heads
    /// alone, as the bot plays).
    #[serde(default)]
    pub student_eyes: Option<StudentEyes>,
    /// The demonstrator's [`Route`]: [`Route::Roam`] when set, else [`Route::Wander`], as in
    /// every recording before session 16 (the shipped recipes).
    #[serde(default)]
    pub roam: bool,
    /// The student aims between its enemy columns ([`Aim::Fine`]) whatever its card says.
    #[serde(default)]
    pub student_fine_aim: bool,
    /// The student fires only at an enemy seen on this many decisions in a row
    /// (`PlayStyle::fire_after`); unset, as its card says (1 in the cards and recordings
    /// from before it was a setting).
    #[serde(default)]
    pub student_fire_after: Option<u32>,
    /// The student hands the play to its Attacker whenever it sees an enemy
    /// (`PlayStyle::attack_on_sight`), as the demonstrator's labeller does.
    #[serde(default)]
    pub student_attack_on_sight: bool,
    /// The engine's screen, width and height, that the recorded screens are resized from
    /// (160x120, the model card's, in recordings from before it was a setting).
    #[serde(default = "training_screen")]
    pub screen: [u32; 2],
    /// The band of source rows the recorded screens, labels and D(s) show
    /// (`ScreenSource::rows`); none: the whole screen.
    #[serde(default)]
    pub rows: Option<[u32; 2]>,
    /// The fine screen recorded beside the screen (`ScreenSource::fine`): the engine then
    /// renders `scale` times finer, and the screens, labels and D(s) are of every
    /// `scale`-th pixel of it. None in recordings from before session 31.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fine: Option<FineScreen>,
    /// A probe of what a head of this many columns costs the aim: the demonstrator sees
    /// each labelled enemy at the centre of the column its bearing falls in (the recorded
    /// targets stay the labels'). None: the labels' own bearings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bearing_columns: Option<u32>,
    /// Only `demos.json` was written: the steps were played and counted, not kept.
    #[serde(default)]
    pub summary_only: bool,
    /// Whether the engine drew the player's weapon (`ScreenSource::weapon`; `demos
    /// --no-weapon` records without it).
    #[serde(default = "contract::yes")]
    pub weapon: bool,
}

fn training_screen() -> [u32; 2] {
    crate::train::TRAINING_SCREEN
}

/// A part of what the demonstrator perceives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Percept {
    /// The enemies in view and their bearings (the student tells no depth: the labelled
    /// target's is kept, so that only sight and aim are the student's).
    Enemies,
    /// Whether an enemy is in view, and nothing of where: a real one stays where the labels
    /// have it, a phantom is where the heads put it (`enemies` says both, and wins). What
    /// the student's detection costs, apart from its aim.
    Sight,
    /// The obstacle-ahead flag.
    Obstacle,
}

/// `frame` with the `parts` of `seen` (a student's reading of the same frame) in place of
/// the labelled ones.
pub(crate) fn perceived_with(
    mut frame: FrameInfo,
    seen: &FrameInfo,
    parts: &[Percept],
) -> FrameInfo {
    let depth = frame.target_enemy().map_or(u8::MAX, |e| e.depth);
    let students = |seen: &FrameInfo| -> Vec<Sighting> {
        seen.enemies
            .iter()
            .map(|e| Sighting { depth, ..*e })
            .collect()
    };
    if parts.contains(&Percept::Enemies) {
        frame.enemies = students(seen);
    } else if parts.contains(&Percept::Sight) {
        if seen.enemies.is_empty() {
            frame.enemies.clear();
        } else if frame.enemies.is_empty() {
            frame.enemies = students(seen);
        }
    }
    if parts.contains(&Percept::Obstacle) {
        frame.obstacle_ahead = seen.obstacle_ahead;
    }
    frame
}

/// What a driving student sees enemies with instead of its heads alone: the student-side
/// twin of [`Percept`], a probe of what better eyes would be worth to its policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum StudentEyes {
    /// The labels' enemies, where they are: perfect sight, the policy and rules its own.
    Labels,
    /// Its heads' sightings only while a labelled enemy is in view: its phantoms gone,
    /// its misses kept.
    NoPhantoms,
    /// Its heads' sightings, and the labels' enemies where the heads see none: its misses
    /// gone, its phantoms kept.
    NoMisses,
}

/// `view`, a student's pixel reading of a frame, with `eyes` applied from the frame's
/// `labelled` perception.
pub(crate) fn seen_with_eyes(
    mut view: PixelView,
    labelled: &FrameInfo,
    eyes: StudentEyes,
) -> PixelView {
    let labels = |view: &mut PixelView| {
        view.frame.enemies = labelled.enemies.clone();
        view.enemy_bearing = labelled.target_enemy().map(|e| e.bearing);
    };
    match eyes {
        StudentEyes::Labels => labels(&mut view),
        StudentEyes::NoPhantoms if labelled.enemies.is_empty() => labels(&mut view),
        StudentEyes::NoMisses if view.frame.enemies.is_empty() => labels(&mut view),
        StudentEyes::NoPhantoms | StudentEyes::NoMisses => {}
    }
    view
}

/// `frame` with each enemy's bearing moved to the centre of the one of `columns` equal
/// columns across the screen that it falls in, as a head of that many columns tells it.
pub(crate) fn snapped_to_columns(mut frame: FrameInfo, columns: u32) -> FrameInfo {
    let n = columns as f32;
    for enemy in &mut frame.enemies {
        let column = ((enemy.bearing + 0.5) * n).floor().clamp(0.0, n - 1.0);
        enemy.bearing = (column + 0.5) / n - 0.5;
    }
    frame
}

/// What `demos.json` says about a recording.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoSummary {
    pub config: DemoConfig,
    pub samples: usize,
    pub frames: u64,
    /// Samples per option, in worker order.
    pub option_counts: [usize; WORKER_COUNT],
    pub sub_spaces: Vec<String>,
    pub episodes: u64,
    /// The player's frags in each finished episode (demonstrator and student together).
    pub episode_frags: Vec<i32>,
    /// Steps on which the student's choices were executed (DAgger).
    #[serde(default)]
    pub student_steps: u64,
    /// How far the student's aim was off: over the steps on which it aimed and the labels
    /// saw an enemy, the distance in degrees from its bearing to the nearest labelled
    /// enemy's.
    #[serde(default)]
    pub student_aim: AimError,
    /// The steps on which the student fired, and of those the ones on which the labels saw
    /// no enemy: ammunition spent on what its heads took for one.
    #[serde(default)]
    pub student_fire: FireCount,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FireCount {
    pub steps: u64,
    pub at_no_enemy: u64,
}

/// Degrees between an aimed bearing and the nearest enemy the labels saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct AimError {
    pub steps: u64,
    pub mean_degrees: f64,
    pub median_degrees: f64,
    /// Share of the steps within 2 degrees: a player's half-width seen from 450 map units.
    pub within_2_degrees: f64,
    /// Share of the steps more than an enemy column's width (7.5 degrees) off: the aim at
    /// another place than the enemy's, not a column's rounding of it.
    #[serde(default)]
    pub beyond_a_column: f64,
}

impl AimError {
    /// Over each aim's distance in degrees.
    pub(crate) fn of(offs: &mut [f32]) -> AimError {
        if offs.is_empty() {
            return AimError::default();
        }
        offs.sort_by(f32::total_cmp);
        let steps = offs.len();
        let sum: f64 = offs.iter().map(|&o| f64::from(o)).sum();
        let share = |within: &dyn Fn(f32) -> bool| {
            offs.iter().filter(|&&o| within(o)).count() as f64 / steps as f64
        };
        AimError {
            steps: steps as u64,
            mean_degrees: sum / steps as f64,
            median_degrees: f64::from(offs[steps / 2]),
            within_2_degrees: share(&|o| o <= 2.0),
            beyond_a_column: share(&|o| o > FIELD_OF_VIEW_DEGREES / ENEMY_COLUMNS as f32),
        }
    }
}

/// How far an aim at bearing `aimed` is off the nearest of the labelled `bearings`
/// ([`Sighting::bearing`]; NaN, a recording's padding, is none), in degrees.
pub(crate) fn aim_off(aimed: f32, bearings: impl IntoIterator<Item = f32>) -> Option<f32> {
    bearings
        .into_iter()
        .filter(|b| !b.is_nan())
        .map(|b| ((aimed - b) * FIELD_OF_VIEW_DEGREES).abs())
        .min_by(f32::total_cmp)
}

/// Removes the file at `path`, if there is one.
fn remove_if_there(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("removing {}", path.display()))
        }
        _ => Ok(()),
    }
}

/// Labelled enemy bearings a recording keeps per step ([`Demos::enemy_bearings`]): more
/// than the built-in bots of a match are rarely in view at once.
pub const KEPT_BEARINGS: usize = 8;

/// A step's [`Demos::enemy_bearings`] row: the bearings of the `enemies`, the smallest
/// turn away first, NaN-padded to [`KEPT_BEARINGS`].
pub(crate) fn kept_bearings(enemies: &[Sighting]) -> [f32; KEPT_BEARINGS] {
    let mut nearest: Vec<f32> = enemies.iter().map(|e| e.bearing).collect();
    nearest.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let mut row = [f32::NAN; KEPT_BEARINGS];
    for (kept, bearing) in row.iter_mut().zip(nearest) {
        *kept = bearing;
    }
    row
}

/// Demonstrations in memory: screens quantised to bytes, one row per step.
pub struct Demos {
    pub screen: Vec<u8>,
    pub hud: Vec<f32>,
    pub option: Vec<u32>,
    pub joint: Vec<u32>,
    pub allowed: Vec<u8>,
    /// Aux targets, `aux_width` per row (`contract::aux_width`: recordings from before the
    /// enemy columns have the flags alone).
    pub aux: Vec<f32>,
    pub aux_width: usize,
    /// Resource-column targets ([`resource_targets`]), `RESOURCE_COLUMNS` per row;
    /// recordings from before them have none.
    pub resource: Option<Vec<f32>>,
    /// Per row, the source-screen pixels of the largest enemy in view (0 for none), so
    /// `perception` can tell which enemies the heads miss by their size; recordings from
    /// before session 26 have none.
    pub enemy_pixels: Option<Vec<u32>>,
    /// Per row, the bearings ([`Sighting::bearing`]) of up to [`KEPT_BEARINGS`] labelled
    /// enemies, the smallest turn away first, NaN where fewer are in view: so that
    /// `perception` can tell how far off the heads place the enemies they see. Recordings
    /// from before session 35 have none.
    pub enemy_bearings: Option<Vec<f32>>,
    /// The band of source rows the screens show (`ScreenSource::rows`); none: the whole
    /// screen. A model must see the same band to learn from or be measured on them.
    pub rows: Option<[u32; 2]>,
    /// Per row, the row of the decision before it in the same episode (its own at an
    /// episode's first decision), for models that see two frames. Recordings keep it;
    /// for older ones it is the row `envs` back ([`previous_rows`]), and none where
    /// `demos.json` does not give the envs.
    pub previous: Option<Vec<u32>>,
    /// The engine screen, width and height, the screens were resized from (`demos
    /// --screen`, kept in `demos.json`); none where that is unknown.
    pub screen_size: Option<[u32; 2]>,
    /// Whether the screens show the player's weapon (`demos.json`'s; recordings without
    /// one, and every one before session 35, do).
    pub weapon: bool,
    /// Per row, the fine screen (`demos --fine`), quantised to bytes as the screens are.
    pub fine: Option<FineRecording>,
    pub sub_spaces: usize,
    pub total: usize,
}

/// A recording's fine screens: which band of the source they show, at what scale, and
/// their bytes, `shape` per row.
#[derive(Debug, Clone, PartialEq)]
pub struct FineRecording {
    pub input: FineInput,
    pub screens: Vec<u8>,
}

impl FineRecording {
    fn len(&self) -> usize {
        self.input.shape.iter().product()
    }

    /// Writes the fine screens of `rows` steps to `path`, a safetensors file of one `fine`
    /// tensor (u8, `[rows, 3, h, w]`) whose metadata `view` is the [`FineScreen`] as JSON.
    fn save(&self, rows: usize, path: &Path) -> Result<()> {
        let [c, h, w] = self.input.shape;
        let tensor = TensorView::new(Dtype::U8, vec![rows, c, h, w], &self.screens)?;
        let view = HashMap::from([(
            FINE_VIEW_KEY.to_string(),
            serde_json::to_string(&self.input.screen)?,
        )]);
        write_atomically(path, |tmp| {
            Ok(serialize_to_file([("fine", tensor)], Some(view), tmp)?)
        })
    }

    /// Reads what [`FineRecording::save`] wrote for `rows` steps. The file's own bytes
    /// become the screens, so a recording of gigabytes is not held twice.
    fn load(path: &Path, rows: usize) -> Result<FineRecording> {
        let shown = path.display();
        let mut bytes = std::fs::read(path).with_context(|| format!("reading {shown}"))?;
        let (header, metadata) =
            SafeTensors::read_metadata(&bytes).with_context(|| format!("{shown}"))?;
        let tensors = metadata.tensors();
        let info = tensors
            .get("fine")
            .with_context(|| format!("{shown}: no `fine` tensor"))?;
        let view = metadata
            .metadata()
            .as_ref()
            .and_then(|m| m.get(FINE_VIEW_KEY))
            .with_context(|| format!("{shown}: no `{FINE_VIEW_KEY}` metadata"))?;
        let screen: FineScreen =
            serde_json::from_str(view).with_context(|| format!("{shown}: its view"))?;
        let shape = info.shape.as_slice();
        ensure!(
            info.dtype == Dtype::U8
                && shape.len() == 4
                && shape[0] == rows
                && shape[1..] == screen.shape((shape[3] as u32) / screen.scale.max(1)),
            "{shown}: fine screens of {:?} {shape:?}, where {rows} steps of bytes showing \
             fine {screen} were recorded",
            info.dtype
        );
        let input = FineInput {
            screen,
            shape: [shape[1], shape[2], shape[3]],
        };
        let (start, end) = info.data_offsets;
        let data = 8 + header;
        bytes.truncate(data + end);
        bytes.drain(..data + start);
        Ok(FineRecording {
            input,
            screens: bytes,
        })
    }

    pub fn row(&self, r: usize) -> &[u8] {
        let len = self.len();
        &self.screens[r * len..(r + 1) * len]
    }
}

impl Demos {
    pub fn len(&self) -> usize {
        self.option.len()
    }

    pub fn is_empty(&self) -> bool {
        self.option.is_empty()
    }

    /// What of the engine's screen the recording shows.
    pub fn view(&self) -> ScreenView {
        ScreenView {
            size: self.screen_size,
            rows: self.rows,
            fine: self.fine.as_ref().map(|f| f.input.screen),
            weapon: self.weapon,
        }
    }

    /// Appends `other`'s rows (aggregating DAgger rounds); both must share the action space.
    pub fn extend(&mut self, other: Demos) -> Result<()> {
        ensure!(
            (self.sub_spaces, self.total) == (other.sub_spaces, other.total),
            "demonstrations with different action spaces ({} sub-spaces / {} choices against {} / {})",
            self.sub_spaces,
            self.total,
            other.sub_spaces,
            other.total
        );
        ensure!(
            self.aux_width == other.aux_width,
            "demonstrations with different aux targets ({} against {} per step): recordings \
             from before the enemy columns cannot be pooled with newer ones",
            self.aux_width,
            other.aux_width
        );
        ensure!(
            self.view().agrees(&other.view()),
            "demonstrations of different views of the screen ({} against {}) cannot be pooled",
            self.view(),
            other.view()
        );
        self.screen_size = self.screen_size.or(other.screen_size);
        match (&mut self.resource, other.resource) {
            (Some(mine), Some(theirs)) => mine.extend(theirs),
            (None, None) => {}
            _ => anyhow::bail!(
                "demonstrations with and without resource-column targets cannot be pooled"
            ),
        }
        // The sizes only feed a report, so a pool with some rows unsized keeps none.
        self.enemy_pixels = match (self.enemy_pixels.take(), other.enemy_pixels) {
            (Some(mut mine), Some(theirs)) => {
                mine.extend(theirs);
                Some(mine)
            }
            _ => None,
        };
        self.enemy_bearings = match (self.enemy_bearings.take(), other.enemy_bearings) {
            (Some(mut mine), Some(theirs)) => {
                mine.extend(theirs);
                Some(mine)
            }
            _ => None,
        };
        let offset = self.len() as u32;
        self.previous = match (self.previous.take(), other.previous) {
            (Some(mut mine), Some(theirs)) => {
                mine.extend(theirs.iter().map(|&r| r + offset));
                Some(mine)
            }
            _ => None,
        };
        if let (Some(mine), Some(theirs)) = (&self.fine, &other.fine) {
            // Recordings of unknown screen sizes agree on the view alone.
            ensure!(
                mine.input == theirs.input,
                "fine screens of {:?} and {:?} per step cannot be pooled",
                mine.input.shape,
                theirs.input.shape
            );
        }
        if let (Some(mine), Some(theirs)) = (&mut self.fine, other.fine) {
            mine.screens.extend(theirs.screens);
        }
        self.screen.extend(other.screen);
        self.hud.extend(other.hud);
        self.option.extend(other.option);
        self.joint.extend(other.joint);
        self.allowed.extend(other.allowed);
        self.aux.extend(other.aux);
        Ok(())
    }

    fn save(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let dev = &Device::Cpu;
        let mut tensors = HashMap::from([
            (
                "screen".to_string(),
                Tensor::from_slice(&self.screen, (n, SCREEN_LEN), dev)?,
            ),
            (
                "hud".into(),
                Tensor::from_slice(&self.hud, (n, HUD_DIM), dev)?,
            ),
            ("option".into(), Tensor::from_slice(&self.option, n, dev)?),
            (
                "joint".into(),
                Tensor::from_slice(&self.joint, (n, self.sub_spaces), dev)?,
            ),
            (
                "allowed".into(),
                Tensor::from_slice(&self.allowed, (n, self.total), dev)?,
            ),
            (
                "aux".into(),
                Tensor::from_slice(&self.aux, (n, self.aux_width), dev)?,
            ),
        ]);
        if let Some(resource) = &self.resource {
            tensors.insert(
                "resource".into(),
                Tensor::from_slice(resource, (n, RESOURCE_COLUMNS), dev)?,
            );
        }
        if let Some(pixels) = &self.enemy_pixels {
            tensors.insert("enemy_pixels".into(), Tensor::from_slice(pixels, n, dev)?);
        }
        if let Some(bearings) = &self.enemy_bearings {
            tensors.insert(
                "enemy_bearings".into(),
                Tensor::from_slice(bearings, (n, KEPT_BEARINGS), dev)?,
            );
        }
        if let Some(rows) = &self.rows {
            tensors.insert("rows".into(), Tensor::from_slice(rows, 2, dev)?);
        }
        if let Some(previous) = &self.previous {
            tensors.insert("previous".into(), Tensor::from_slice(previous, n, dev)?);
        }
        // A fine file left from an earlier recording in the folder must not pass for this
        // one's.
        let fine_file = path.with_file_name(FINE_FILE);
        match &self.fine {
            Some(fine) => fine.save(n, &fine_file)?,
            None => remove_if_there(&fine_file)?,
        }
        write_atomically(path, |tmp| {
            Ok(candle_core::safetensors::save(&tensors, tmp)?)
        })
    }

    /// Reads `dir/demos.safetensors` (or the file itself), checking every tensor's shape.
    pub fn load(path: &Path) -> Result<Demos> {
        let file = if path.is_dir() {
            path.join(DEMOS_FILE)
        } else {
            path.to_path_buf()
        };
        let recorded = recorded_config(&file.with_file_name(SUMMARY_FILE));
        let mut t = candle_core::safetensors::load(&file, &Device::Cpu)
            .with_context(|| format!("reading demonstrations {}", file.display()))?;
        let mut take = |name: &str| {
            t.remove(name).with_context(|| {
                format!("{}: no `{name}` tensor (not a demos file?)", file.display())
            })
        };
        let (screen, hud, option, joint, allowed, aux) = (
            take("screen")?,
            take("hud")?,
            take("option")?,
            take("joint")?,
            take("allowed")?,
            take("aux")?,
        );
        let n = option.dim(0)?;
        let resource = t.remove("resource");
        let enemy_pixels = t.remove("enemy_pixels");
        let enemy_bearings = t.remove("enemy_bearings");
        let previous: Option<Vec<u32>> = t
            .remove("previous")
            .map(|p| p.to_vec1())
            .transpose()
            .with_context(|| format!("{}: the decisions before", file.display()))?;
        ensure!(
            previous.as_ref().is_none_or(|p| p.len() == n
                && p.iter()
                    .enumerate()
                    .all(|(r, &before)| before as usize <= r)),
            "{}: the decisions before are not one earlier row per step",
            file.display()
        );
        let fine_file = file.with_file_name(FINE_FILE);
        let fine = if fine_file.exists() {
            Some(FineRecording::load(&fine_file, n)?)
        } else {
            None
        };
        // Where demos.json says how the recording was made, the fine screens must be those.
        if let Some(config) = &recorded {
            let want = config.fine.map(|f| FineInput::of(f, config.screen[0]));
            let found = fine.as_ref().map(|f| f.input);
            ensure!(
                found == want,
                "{}: recorded {}, and {} holds {}",
                file.display(),
                want.map_or("without --fine".to_string(), |f| format!(
                    "with fine {}",
                    f.screen
                )),
                fine_file.display(),
                found.map_or("nothing (it is missing)".to_string(), |f| format!(
                    "fine {} of {:?}",
                    f.screen, f.shape
                )),
            );
        }
        let rows = match t.remove("rows") {
            Some(rows) => {
                let rows: Vec<u32> = rows
                    .to_vec1()
                    .with_context(|| format!("{}: the screen band", file.display()))?;
                let band: [u32; 2] = rows.try_into().map_err(|rows: Vec<u32>| {
                    anyhow::anyhow!("{}: a screen band of {} values", file.display(), rows.len())
                })?;
                Some(band)
            }
            None => None,
        };
        ensure!(
            enemy_pixels.as_ref().is_none_or(|p| p.dims() == [n]),
            "{}: the enemy sizes are not one per step",
            file.display()
        );
        ensure!(
            enemy_bearings
                .as_ref()
                .is_none_or(|b| b.dims() == [n, KEPT_BEARINGS]),
            "{}: the enemy bearings are not {KEPT_BEARINGS} per step",
            file.display()
        );
        ensure!(
            resource
                .as_ref()
                .is_none_or(|r| r.dims() == [n, RESOURCE_COLUMNS]),
            "{}: the resource targets are not {RESOURCE_COLUMNS} per step",
            file.display()
        );
        ensure!(
            screen.dims() == [n, SCREEN_LEN]
                && hud.dims() == [n, HUD_DIM]
                && aux.dim(0)? == n
                && [aux_width(false), aux_width(true)].contains(&aux.dim(1)?)
                && joint.dim(0)? == n
                && allowed.dim(0)? == n,
            "{}: tensors disagree on the sample count or the policy's input sizes",
            file.display()
        );
        Ok(Demos {
            sub_spaces: joint.dim(1)?,
            total: allowed.dim(1)?,
            screen: screen.flatten_all()?.to_vec1()?,
            hud: hud.flatten_all()?.to_vec1()?,
            option: option.to_vec1()?,
            joint: joint.flatten_all()?.to_vec1()?,
            allowed: allowed.flatten_all()?.to_vec1()?,
            aux_width: aux.dim(1)?,
            aux: aux.flatten_all()?.to_vec1()?,
            resource: resource.map(|r| r.flatten_all()?.to_vec1()).transpose()?,
            enemy_pixels: enemy_pixels.map(|p| p.to_vec1()).transpose()?,
            enemy_bearings: enemy_bearings
                .map(|b| b.flatten_all()?.to_vec1())
                .transpose()?,
            rows,
            previous: previous.or_else(|| {
                recorded
                    .as_ref()
                    .filter(|c| c.envs > 0)
                    .map(|c| previous_rows(n, c.envs))
            }),
            screen_size: recorded.as_ref().map(|c| c.screen),
            weapon: recorded.is_none_or(|c| c.weapon),
            fine,
        })
    }

    /// The rows whose screens a model of `frames` frames sees at row `r`, this one's first:
    /// `r` and the decision before it.
    pub(crate) fn frames_of(&self, r: usize, frames: u32) -> Result<Vec<usize>> {
        if frames == 1 {
            return Ok(vec![r]);
        }
        Ok(vec![r, self.decisions_before()?[r] as usize])
    }

    /// Per row, the row of the decision before it, which a model of two frames needs.
    pub(crate) fn decisions_before(&self) -> Result<&[u32]> {
        self.previous.as_deref().context(
            "a model of two frames needs each step's decision before: recordings keep it, \
             and older ones take it from the envs in their demos.json, so keep that beside \
             demos.safetensors",
        )
    }

    /// The policy inputs and targets of `rows`, the Attacker's weighing `attacker_weight` in
    /// the losses, with the augmentations `augment` asks for, for a policy that sees
    /// `frames` decisions' frames (each augmented as its row is), and the fine screens
    /// where `fine` (mirrored as their rows are; recolouring refuses them).
    fn batch(
        &self,
        rows: &[usize],
        attacker_weight: f32,
        augment: &mut Augment,
        frames: u32,
        fine: bool,
    ) -> Result<DemoBatch> {
        let b = rows.len();
        let dev = &Device::Cpu;
        let fine = match (fine, &self.fine) {
            (false, _) => None,
            (true, Some(recorded)) => Some(recorded),
            (true, None) => anyhow::bail!("the policy reads a fine screen the recording lacks"),
        };
        ensure!(
            fine.is_none() || augment.recolour.is_none(),
            "fine screens are not recoloured: fit them without --recolour"
        );
        let mut fine_screens = Vec::with_capacity(fine.map_or(0, |f| b * f.len()));
        let mut screen = Vec::with_capacity(b * SCREEN_LEN * frames as usize);
        let mut flipped = Vec::with_capacity(SCREEN_LEN);
        let (w, s, t) = (self.aux_width, self.sub_spaces, self.total);
        let (mut aux, mut joint, mut allowed) = (
            Vec::with_capacity(b * w),
            Vec::with_capacity(b * s),
            Vec::with_capacity(b * t),
        );
        let mut resource = Vec::with_capacity(b * RESOURCE_COLUMNS);
        for &r in rows {
            aux.extend_from_slice(&self.aux[r * w..(r + 1) * w]);
            if let Some(all) = &self.resource {
                resource.extend_from_slice(&all[r * RESOURCE_COLUMNS..(r + 1) * RESOURCE_COLUMNS]);
            }
            joint.extend_from_slice(&self.joint[r * s..(r + 1) * s]);
            allowed.extend_from_slice(&self.allowed[r * t..(r + 1) * t]);
            let mut mirrored = false;
            if let Some((rng, mirror)) = augment.mirror.as_mut() {
                if rng.unit() < 0.5 {
                    mirrored = true;
                    // This row's labels, just appended, mirrored where they lie.
                    let at = aux.len() - w;
                    mirror_aux(&mut aux[at..]);
                    if self.resource.is_some() {
                        let at = resource.len() - RESOURCE_COLUMNS;
                        resource[at..].reverse();
                    }
                    let (at_joint, at_allowed) = (joint.len() - s, allowed.len() - t);
                    mirror_labels(&mut joint[at_joint..], &mut allowed[at_allowed..], mirror);
                }
            }
            if let Some(recorded) = fine {
                let bytes = recorded.row(r);
                if mirrored {
                    flipped.clear();
                    extend_mirrored(&mut flipped, bytes, recorded.input.shape[2]);
                    extend_screen(&mut fine_screens, &flipped);
                } else {
                    extend_screen(&mut fine_screens, bytes);
                }
            }
            // Every frame of a row gets the row's colours: each draws them from the same
            // state, which then moves on as for one frame.
            let colours = augment.recolour.clone();
            for f in self.frames_of(r, frames)? {
                let mut bytes = &self.screen[f * SCREEN_LEN..(f + 1) * SCREEN_LEN];
                if mirrored {
                    flipped.clear();
                    extend_mirrored(&mut flipped, bytes, SCREEN_WIDTH);
                    bytes = &flipped;
                }
                match colours.clone() {
                    Some(mut rng) => {
                        extend_recoloured(&mut screen, bytes, &mut rng);
                        augment.recolour = Some(rng);
                    }
                    None => extend_screen(&mut screen, bytes),
                }
            }
        }
        let bias: Vec<f32> = allowed
            .iter()
            .map(|&a| if a == 1 { 0.0 } else { MASKED_LOGIT })
            .collect();
        let pick = |data: &[f32], width: usize| -> Vec<f32> {
            rows.iter()
                .flat_map(|&r| data[r * width..(r + 1) * width].iter().copied())
                .collect()
        };
        let option: Vec<u32> = rows.iter().map(|&r| self.option[r]).collect();
        let weight: Vec<f32> = option
            .iter()
            .map(|&o| {
                if o == Worker::Attacker.index() as u32 {
                    attacker_weight
                } else {
                    1.0
                }
            })
            .collect();
        Ok(DemoBatch {
            weight: Tensor::from_vec(weight, b, dev)?,
            screen: Tensor::from_vec(
                screen,
                [b].into_iter()
                    .chain(screen_shape(frames))
                    .collect::<Vec<_>>(),
                dev,
            )?,
            fine: match fine {
                Some(recorded) => {
                    let [c, h, w] = recorded.input.shape;
                    Some(Tensor::from_vec(fine_screens, (b, c, h, w), dev)?)
                }
                None => None,
            },
            hud: Tensor::from_vec(pick(&self.hud, HUD_DIM), (b, HUD_DIM), dev)?,
            option: Tensor::from_vec(option, (b, 1), dev)?,
            joint: Tensor::from_vec(joint, (b, self.sub_spaces), dev)?,
            bias: Tensor::from_vec(bias, (b, self.total), dev)?,
            aim: self.aim_classes(&aux)?,
            aux: Tensor::from_vec(aux, (b, self.aux_width), dev)?,
            resource: match self.resource {
                Some(_) => {
                    let classes: Vec<u32> = resource
                        .chunks_exact(RESOURCE_COLUMNS)
                        .map(aim_class)
                        .collect();
                    Some(Tensor::from_vec(classes, (b, 1), dev)?)
                }
                None => None,
            },
        })
    }

    /// The aim class of each row of a batch's aux targets (`[B, 1]`), for recordings with
    /// enemy columns.
    fn aim_classes(&self, aux: &[f32]) -> Result<Option<Tensor>> {
        if self.aux_width != aux_width(true) {
            return Ok(None);
        }
        let classes: Vec<u32> = aux
            .chunks_exact(self.aux_width)
            .map(|row| aim_class(&row[AUX_COUNT..]))
            .collect();
        let b = classes.len();
        Ok(Some(Tensor::from_vec(classes, (b, 1), &Device::Cpu)?))
    }
}

/// A sample's action labels for its mirror image: each sub-space's pick and allowed
/// choices moved to their counterparts in `mirror` (`ActionSpace::mirror_choices`).
fn mirror_labels(picks: &mut [u32], allowed: &mut [u8], mirror: &[Vec<usize>]) {
    let unmirrored = allowed.to_vec();
    let mut at = 0;
    for (pick, choices) in picks.iter_mut().zip(mirror) {
        *pick = choices[*pick as usize] as u32;
        for (c, &m) in choices.iter().enumerate() {
            allowed[at + m] = unmirrored[at + c];
        }
        at += choices.len();
    }
}

/// The training-time augmentations of [`Demos::batch`], each with its own random stream.
#[derive(Default)]
struct Augment {
    /// Recolour each screen (`extend_recoloured`).
    recolour: Option<SplitMix64>,
    /// Mirror each sample with even odds, by `ActionSpace::mirror_choices`.
    mirror: Option<(SplitMix64, Vec<Vec<usize>>)>,
}

struct DemoBatch {
    /// Each sample's weight in the losses, `[B]`.
    weight: Tensor,
    screen: Tensor,
    /// The fine screens, for a policy that reads them.
    fine: Option<Tensor>,
    hud: Tensor,
    option: Tensor,
    joint: Tensor,
    bias: Tensor,
    aux: Tensor,
    /// [`aim_class`]es `[B, 1]`, with enemy columns.
    aim: Option<Tensor>,
    /// The resource columns' classes `[B, 1]` (0 none, `1 + c` a pickup in column `c`), in
    /// recordings with them.
    resource: Option<Tensor>,
}

/// Records demonstrations into `out_dir` (`demos.safetensors`, `demos.json`).
pub fn record(config: &DemoConfig, out_dir: &Path, stop: Arc<AtomicBool>) -> Result<DemoSummary> {
    ensure!(config.samples > 0, "--samples must be at least 1");
    ensure!(config.envs > 0, "--envs must be at least 1");
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let space = ActionSpace::deathmatch();
    let total = space.total();
    let mut card = crate::train::model_card(space.clone(), config.maps.clone(), config.seed, "", 0);
    [
        card.inputs.screen_source.width,
        card.inputs.screen_source.height,
    ] = config.screen;
    card.inputs.screen_source.rows = config.rows;
    card.inputs.screen_source.weapon = config.weapon;
    card.set_fine_screen(config.fine);
    card.validate().with_context(|| {
        format!(
            "--screen {}x{} with --rows and --fine",
            config.screen[0], config.screen[1]
        )
    })?;
    let arena = deathmatch_arena(
        &config.maps,
        config.bots,
        config.timelimit_minutes,
        config.bots_cfg.clone(),
    )?;
    ensure!(
        (0.0..=1.0).contains(&config.student_share),
        "--student-share must lie in [0, 1], got {}",
        config.student_share
    );
    ensure!(
        config.student_perception.is_empty() || config.student.is_some(),
        "--student-perception needs a --student whose heads to see with"
    );
    ensure!(
        config.student_eyes.is_none() || config.student_share > 0.0,
        "--student-eyes changes only what a driving student sees; give --student-share above 0"
    );
    let mut students = match &config.student {
        Some(path) => (0..config.envs)
            .map(|_| {
                let policy = d2ah_bot::policy::Policy::load(path)?;
                ensure!(
                    policy.card().action_space == space,
                    "student {}: its action space is not the deathmatch space",
                    path.display()
                );
                let sees = policy.card().inputs.screen_source.screen_view();
                let shows = ScreenView {
                    size: Some(config.screen),
                    rows: config.rows,
                    fine: config.fine,
                    weapon: config.weapon,
                };
                ensure!(
                    shows.feeds(&sees),
                    "student {} sees {sees}, the recording {shows} (--screen, --rows, --fine, \
                     --no-weapon)",
                    path.display(),
                );
                let mut brain = Brain::new(policy, Sampling::Greedy, true);
                let asked = StyleChoice {
                    aim: config.student_fine_aim.then_some(Aim::Fine),
                    fire_after: config.student_fire_after,
                    attack_on_sight: config.student_attack_on_sight,
                    ..StyleChoice::default()
                };
                brain.set_style(asked.over(brain.style()));
                Ok(brain)
            })
            .collect::<Result<Vec<_>>>()?,
        None => Vec::new(),
    };
    let mut env = vector_env(&card, &arena, config.envs, true, false, config.seed as u32)?;
    let layout = ObsLayout::of(&card, true);
    let mut rng = SplitMix64::new(config.seed ^ 0xd3e0);
    let route = if config.roam {
        Route::Roam
    } else {
        Route::Wander
    };
    let kept_screens = if config.summary_only {
        0
    } else {
        config.samples
    };
    let mut demos = Demos {
        screen: Vec::with_capacity(kept_screens * SCREEN_LEN),
        hud: Vec::new(),
        option: Vec::new(),
        joint: Vec::new(),
        allowed: Vec::new(),
        aux: Vec::new(),
        aux_width: aux_width(true),
        resource: Some(Vec::new()),
        enemy_pixels: Some(Vec::new()),
        enemy_bearings: Some(Vec::new()),
        rows: config.rows,
        previous: Some(Vec::new()),
        screen_size: Some(config.screen),
        weapon: config.weapon,
        fine: config.fine.map(|screen| FineRecording {
            input: FineInput::of(screen, config.screen[0]),
            screens: Vec::with_capacity(kept_screens * layout.fine),
        }),
        sub_spaces: space.sub_spaces.len(),
        total,
    };
    let mut counts = [0usize; WORKER_COUNT];
    let mut before = DecisionBefore::new(config.envs);
    let mut frames = 0u64;
    let mut episode_frags = Vec::new();
    let mut student_steps = 0u64;
    let mut aim_offs = Vec::new();
    let mut student_fire = FireCount::default();
    let attack_at = space.button_index(Button::Attack);
    let bar = ProgressBar::new(config.samples as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} demonstration steps  {msg}").unwrap(),
    );
    while demos.len() < config.samples && !stop.load(Ordering::SeqCst) {
        let obs = env.obs().to_vec();
        let extras = env.extras().to_vec();
        let mut actions = Vec::with_capacity(config.envs);
        for (i, extra) in extras.iter().enumerate() {
            let labelled = extra.frame.clone().unwrap_or_default();
            let base = i * layout.per_env();
            let hud_features = &obs[base + ObsLayout::HUD..base + ObsLayout::HUD + HUD_DIM];
            let fine = &obs[base + layout.fine_at()..base + layout.per_env()];
            // The student decides every step, so its options run their course.
            let decision = match students.get_mut(i) {
                Some(brain) => {
                    // A student without a fine screen sees the screen alone.
                    let sees = if brain.policy().fine_len() > 0 {
                        fine
                    } else {
                        &[]
                    };
                    let screen = &obs[base..base + SCREEN_LEN];
                    let eyes = |view| match config.student_eyes {
                        Some(eyes) => seen_with_eyes(view, &labelled, eyes),
                        None => view,
                    };
                    Some(brain.decide_seeing(screen, sees, hud_features, extra.hud, eyes)?)
                }
                None => None,
            };
            // The targets are the labels' whatever the demonstrator was made to see.
            let targets = aux_targets(&labelled, true);
            let resource_targets = resource_targets(&labelled);
            let enemy_pixels = labelled.enemies.iter().map(|e| e.pixels).max().unwrap_or(0);
            let enemy_bearings = kept_bearings(&labelled.enemies);
            if let Some(aimed) = decision.as_ref().and_then(|d| d.seen.target_enemy()) {
                aim_offs.extend(aim_off(
                    aimed.bearing,
                    labelled.enemies.iter().map(|e| e.bearing),
                ));
            }
            if let (Some(d), Some(at)) = (&decision, attack_at) {
                if d.buttons[at] > 0.0 {
                    student_fire.steps += 1;
                    student_fire.at_no_enemy += u64::from(labelled.enemies.is_empty());
                }
            }
            let frame = match &decision {
                Some(d) => perceived_with(labelled, &d.seen, &config.student_perception),
                None => labelled,
            };
            let frame = match config.bearing_columns {
                Some(columns) => snapped_to_columns(frame, columns),
                None => frame,
            };
            let worker = label_option(&frame, &extra.hud);
            let allowed = action_mask(&space, worker, &MaskInfo::privileged(&frame, extra.hud));
            let expert = scripted_action(&space, worker, &frame, &extra.hud, rng.unit(), route);
            // The student drives with its own buttons, which aim finer than its choices.
            let student = decision.and_then(|d| {
                let drives = rng.unit() < config.student_share;
                student_steps += u64::from(drives);
                drives.then_some(d.buttons)
            });
            let buttons = match student {
                Some(buttons) => buttons,
                None => {
                    let buttons = space.decode(&explored(
                        &space,
                        &expert,
                        &allowed,
                        config.explore,
                        &mut rng,
                    ))?;
                    if let Some(brain) = students.get_mut(i) {
                        brain.drove_instead(&buttons);
                    }
                    buttons
                }
            };
            if demos.len() < config.samples {
                // The screens are the bulk of a recording, and a summary needs none.
                if !config.summary_only {
                    demos
                        .screen
                        .extend(quantised(&obs[base..base + SCREEN_LEN]));
                    if let Some(recorded) = demos.fine.as_mut() {
                        recorded.screens.extend(quantised(fine));
                    }
                }
                demos.hud.extend_from_slice(hud_features);
                demos.option.push(worker.index() as u32);
                demos.joint.extend(expert.iter().map(|&c| c as u32));
                demos.allowed.extend(allowed.iter().map(|&a| u8::from(a)));
                demos.aux.extend(targets);
                if let Some(resource) = demos.resource.as_mut() {
                    resource.extend(resource_targets);
                }
                if let Some(pixels) = demos.enemy_pixels.as_mut() {
                    pixels.push(enemy_pixels as u32);
                }
                if let Some(bearings) = demos.enemy_bearings.as_mut() {
                    bearings.extend(enemy_bearings);
                }
                let row = demos.option.len() as u32 - 1;
                if let Some(previous) = demos.previous.as_mut() {
                    previous.push(before.record(i, row));
                }
                counts[worker.index()] += 1;
            }
            actions.push(buttons);
        }
        let steps = env.step(&actions)?;
        for (i, (step, extra)) in steps.iter().zip(&extras).enumerate() {
            if step.done && !step.restarted {
                episode_frags.push(extra.hud.frags);
                crate::announce(
                    &bar,
                    format!(
                        "episode {} (env {i}): {} frags; {} of {} steps recorded",
                        episode_frags.len(),
                        extra.hud.frags,
                        demos.len(),
                        config.samples
                    ),
                );
            }
            if step.done {
                before.episode_ended(i);
                if let Some(brain) = students.get_mut(i) {
                    brain.reset();
                }
            }
        }
        let episodes = episode_frags.len();
        frames += u64::from(card.inputs.frame_skip) * config.envs as u64;
        bar.set_position(demos.len() as u64);
        bar.set_message(format!("{episodes} episodes, frags {episode_frags:?}"));
    }
    bar.finish_and_clear();
    ensure!(!demos.is_empty(), "stopped before any step was recorded");
    if config.summary_only {
        // Tensors left from an earlier recording in the folder must not pass for this one's.
        for stale in [DEMOS_FILE, FINE_FILE] {
            remove_if_there(&out_dir.join(stale))?;
        }
    } else {
        demos.save(&out_dir.join(DEMOS_FILE))?;
    }
    let summary = DemoSummary {
        config: config.clone(),
        samples: demos.len(),
        frames,
        option_counts: counts,
        sub_spaces: space.sub_spaces.iter().map(|s| s.name.clone()).collect(),
        episodes: episode_frags.len() as u64,
        episode_frags,
        student_steps,
        student_aim: AimError::of(&mut aim_offs),
        student_fire,
    };
    d2ah_bot::write_json(&out_dir.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// The demonstrator's choices as executed: in each sub-space, with chance `explore`, a
/// random allowed choice instead (the recorded label stays the demonstrator's).
pub(crate) fn explored(
    space: &ActionSpace,
    expert: &[usize],
    allowed: &[bool],
    explore: f32,
    rng: &mut SplitMix64,
) -> Vec<usize> {
    expert
        .iter()
        .zip(space.offsets())
        .zip(&space.sub_spaces)
        .map(|((&pick, start), sub)| {
            if rng.unit() < explore {
                let end = start + sub.choices.len();
                let uniform = vec![0f32; sub.choices.len()];
                masked_sample(&uniform, &allowed[start..end], rng.unit())
            } else {
                pick
            }
        })
        .collect()
}

/// `d2ah-train pretrain`'s settings; also recorded in the report.
#[derive(Debug, Clone, Serialize, Deserialize, clap::Args)]
pub struct PretrainConfig {
    #[arg(long, default_value_t = 4)]
    pub epochs: usize,
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    /// Share of the samples held out for the accuracy report (in blocks of 256 steps).
    #[arg(long, default_value_t = 0.1)]
    pub holdout: f32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also fit the workers' heads to the demonstrator's actions (imitation start).
    #[arg(long)]
    pub workers: bool,
    /// Weight of the aux heads' loss (enemy-visible and obstacle-ahead flags, enemy columns).
    #[arg(long, default_value_t = 0.5)]
    pub aux_coef: f64,
    /// Weight, in every loss, of the samples labelled Attacker (an enemy in view) against
    /// 1 for the rest: they are a fifth of the states and the ones that decide the frags.
    #[serde(default = "unit_weight")]
    #[arg(long, default_value_t = 1.0)]
    pub attacker_weight: f32,
    /// Start from these weights (a round before, to go on fitting) instead of fresh ones: a
    /// checkpoint, or an exported model (`.onnx`, a shipped one, say); its aux heads must
    /// match the demonstrations'.
    #[serde(default)]
    #[arg(long)]
    pub init_from: Option<std::path::PathBuf>,
    /// Recolour every training screen at random (`extend_recoloured`: the colour channels shuffled,
    /// each scaled, the whole made brighter or darker), so the encoder learns enemies by
    /// shape rather than by the colours of the training maps' walls. Held-out samples are
    /// never recoloured.
    #[serde(default)]
    #[arg(long)]
    pub recolour: bool,
    /// Train on each sample's mirror image half of the time: the screen flipped left to
    /// right, the enemy columns and the demonstrator's left and right choices swapped
    /// (`ActionSpace::mirror_choices`), so every view the recording holds is also seen as
    /// it would be the other way round. Held-out samples are never mirrored.
    #[serde(default)]
    #[arg(long)]
    pub mirror: bool,
    /// Give the policy a column detector (`policy::ColumnDetector`) if it has none: a conv
    /// branch from the screen that adds to the aux logits, starting at zero.
    #[serde(default)]
    #[arg(long)]
    pub column_detector: bool,
    /// Fit the column detector alone, to the aux targets; every other weight stays as it
    /// was, so the controller and the workers decide as before on what they see.
    #[serde(default)]
    #[arg(long, requires = "column_detector")]
    pub detector_only: bool,
    /// Channels of a detector that --column-detector adds (its first conv has half).
    #[serde(default = "crate::policy::default_detector_channels")]
    #[arg(long, default_value_t = crate::policy::DETECTOR_CHANNELS, requires = "column_detector", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..=512))]
    pub detector_channels: usize,
    /// Give the policy resource columns (`Policy::with_resource_columns`) if it has none: a
    /// small head on the gated feature maps that says which column holds the pickup nearest
    /// the crosshair, starting at "none". Needs a recording with resource targets.
    #[serde(default)]
    #[arg(long)]
    pub resource_columns: bool,
    /// Fit the resource columns alone, to the recording's resource targets; every other
    /// weight stays as it was, so the policy's other outputs are unchanged.
    #[serde(default)]
    #[arg(long, requires = "resource_columns", conflicts_with = "detector_only")]
    pub resources_only: bool,
    /// Decisions' frames the policy sees at once: 2 stacks each step's frame with the one
    /// before, so an enemy's move shows where a wall stays still. A one-frame
    /// `--init-from` grows to two with zero weights for the frame before
    /// (`Policy::with_screen_frames`). Unset: the `--init-from` policy's, or one.
    #[serde(default)]
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=contract::MAX_SCREEN_FRAMES as i64))]
    pub screen_frames: Option<u32>,
    /// The detector that --column-detector adds reads the recording's fine screens
    /// (`demos --fine`) instead of the screen: far enemies at the engine's full resolution.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    #[arg(long, requires = "column_detector")]
    pub fine_detector: bool,
    /// With --detector-only: how the detector is fitted beside the aux head (unset:
    /// `joint`, on top of the head's logits).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[arg(long, value_enum, requires = "detector_only")]
    pub detector_fit: Option<DetectorFit>,
}

/// How `pretrain --detector-only` fits the detector beside the aux head, which keeps its
/// weights in every case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DetectorFit {
    /// To what the head's logits miss: the model's aux logits are their sum.
    #[default]
    Joint,
    /// With the head silenced (its logits set to zero) for good, so the detector alone
    /// gives the aux logits, the enemy flag, the enemy columns and the obstacle flag: what
    /// its input lets it see by itself.
    Alone,
    /// As `alone`, then the head gets its weights back, so the model's aux logits are the
    /// two detectors' sum, each fitted apart from the other (the epochs' held-out numbers
    /// are the detector's alone; `with_head_restored` in the report is the sum's).
    Apart,
}

impl PretrainConfig {
    /// What the fit trains.
    fn fit(&self) -> Fit {
        if self.detector_only {
            Fit::DetectorOnly
        } else if self.resources_only {
            Fit::ResourcesOnly
        } else {
            Fit::All
        }
    }
}

fn unit_weight() -> f32 {
    1.0
}

/// `sum(w * x) / sum(w)` over a batch of per-sample values `[B]` and weights `[B]`.
fn weighted_mean(per_sample: &Tensor, weights: &Tensor) -> candle_core::Result<Tensor> {
    (per_sample * weights)?.sum_all()? / f64::from(weights.sum_all()?.to_scalar::<f32>()?)
}

/// Held-out numbers after one epoch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpochReport {
    pub epoch: usize,
    pub train_loss: f32,
    /// Mean -log pi_c(o|s) on the held-out samples (Eq 2's loss per sample).
    pub heldout_nll: f32,
    pub heldout_accuracy: f32,
    /// Over the enemy-visible and obstacle-ahead flags.
    pub heldout_aux_accuracy: f32,
    /// Share of the held-out samples with an enemy in view where the enemy columns point at
    /// the labelled target's column ([`aim_column`]); absent without enemy columns or enemies.
    #[serde(default)]
    pub heldout_aim_accuracy: Option<f32>,
    /// Share of sub-space choices where the labelled worker's most likely allowed choice is
    /// the demonstrator's (only with `workers`).
    pub heldout_action_accuracy: Option<f32>,
    /// Share of the held-out samples with a pickup in view where the resource columns point
    /// at its column; absent without resource columns or targets.
    #[serde(default)]
    pub heldout_resource_accuracy: Option<f32>,
    /// Share of the held-out samples with no pickup in view where a resource column is lit.
    #[serde(default)]
    pub heldout_resource_false_alarms: Option<f32>,
}

impl EpochReport {
    /// The enemy heads' held-out numbers as one line: "aux accuracy A[, aim accuracy B]".
    fn detection_summary(&self) -> String {
        let aim = self
            .heldout_aim_accuracy
            .map(|a| format!(", aim accuracy {a:.3}"))
            .unwrap_or_default();
        format!("aux accuracy {:.3}{aim}", self.heldout_aux_accuracy)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PretrainReport {
    pub config: PretrainConfig,
    pub train_samples: usize,
    pub heldout_samples: usize,
    /// Accuracy of always answering the most frequent option of the training split.
    pub majority_baseline_accuracy: f32,
    pub epochs: Vec<EpochReport>,
    /// With `--detector-fit apart`: the held-out numbers of the head and the detector summed,
    /// after the last epoch (whose epoch number and train loss it repeats).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub with_head_restored: Option<EpochReport>,
}

/// Which samples are held out: whole blocks of [`HOLDOUT_BLOCK`], spread evenly through the
/// recording (with `holdout` 0.2, blocks 4, 9, 14...). Spread, not leading: a short
/// recording's first blocks are the start of one game, which the rest may not resemble.
pub fn holdout_split(n: usize, holdout: f32) -> (Vec<usize>, Vec<usize>) {
    let share = f64::from(holdout.clamp(0.0, 1.0));
    let held = |block: usize| ((block + 1) as f64 * share).floor() > (block as f64 * share).floor();
    (0..n).partition(|&i| !held(i / HOLDOUT_BLOCK))
}

/// Fits a fresh policy to `demos`; saves the weights to `out` (a
/// checkpoint that `d2ah-train d2ah --init-from` starts from) and `out.json` (the report).
pub fn pretrain(
    demos: &Demos,
    config: &PretrainConfig,
    out: &Path,
    stop: Arc<AtomicBool>,
) -> Result<PretrainReport> {
    ensure!(
        config.batch > 0 && config.epochs > 0,
        "--batch and --epochs must be at least 1"
    );
    let space = ActionSpace::deathmatch();
    ensure!(
        demos.total == space.total() && demos.sub_spaces == space.sub_spaces.len(),
        "the demonstrations use another action space ({} choices in {} sub-spaces, the \
         deathmatch space has {} in {})",
        demos.total,
        demos.sub_spaces,
        space.total(),
        space.sub_spaces.len()
    );
    let (train, heldout) = holdout_split(demos.len(), config.holdout);
    ensure!(
        !train.is_empty() && !heldout.is_empty(),
        "{} samples leave no training or no held-out split at --holdout {}",
        demos.len(),
        config.holdout
    );
    let mut counts = [0usize; WORKER_COUNT];
    for &r in &train {
        counts[demos.option[r] as usize] += 1;
    }
    let majority = (0..WORKER_COUNT).max_by_key(|&w| counts[w]).unwrap_or(0) as u32;
    let majority_baseline_accuracy = heldout
        .iter()
        .filter(|&&r| demos.option[r] == majority)
        .count() as f32
        / heldout.len() as f32;

    // Recordings from before the enemy columns train a policy without them.
    let enemy_columns = demos.aux_width == aux_width(true);
    let policy = match &config.init_from {
        Some(path) => {
            let (policy, _) = crate::onnx::load_policy(path)
                .with_context(|| format!("--init-from {}", path.display()))?;
            let cfg = policy.config();
            ensure!(
                cfg.action_total == space.total() && cfg.enemy_columns == enemy_columns,
                "--init-from {}: a policy with {} action logits and {} enemy columns cannot \
                 fit demonstrations with {} and {}",
                path.display(),
                cfg.action_total,
                if cfg.enemy_columns { "" } else { "no" },
                space.total(),
                if enemy_columns {
                    "enemy columns"
                } else {
                    "none"
                }
            );
            policy
        }
        None => Policy::new(PolicyConfig {
            enemy_columns,
            screen_frames: config.screen_frames.unwrap_or(1),
            ..PolicyConfig::new(space.total(), config.seed)
        })?,
    };
    let policy = match config.screen_frames {
        Some(frames) if frames != policy.config().screen_frames => {
            ensure!(
                policy.config().screen_frames == 1,
                "--screen-frames {frames}: the --init-from policy sees {} frames, and only a \
                 one-frame policy grows",
                policy.config().screen_frames
            );
            policy.with_screen_frames(frames)?
        }
        _ => policy,
    };
    let frames = policy.config().screen_frames;
    if frames > 1 {
        // Refused here, before the first epoch, rather than at its first batch.
        demos.decisions_before()?;
    }
    let policy = if config.column_detector && !policy.config().column_detector {
        ensure!(
            enemy_columns,
            "--column-detector needs a recording with enemy columns"
        );
        match (config.fine_detector, &demos.fine) {
            (false, _) => policy.with_column_detector(config.detector_channels)?,
            (true, Some(recorded)) => {
                policy.with_fine_detector(config.detector_channels, recorded.input)?
            }
            (true, None) => anyhow::bail!(
                "--fine-detector needs a recording with fine screens (`demos --fine`)"
            ),
        }
    } else {
        policy
    };
    ensure!(
        !config.fine_detector || policy.config().fine.is_some(),
        "--fine-detector: the --init-from policy has a column detector of the screen already"
    );
    if let Some(want) = policy.config().fine {
        let shows = demos.fine.as_ref().map(|f| f.input);
        ensure!(
            shows == Some(want),
            "the policy reads fine {}, the recording shows {}",
            want.screen,
            shows.map_or("no fine screen".to_string(), |f| format!(
                "fine {}",
                f.screen
            ))
        );
    }
    let fine = policy.config().fine.is_some();
    ensure!(
        !(fine && config.recolour),
        "fine screens are not recoloured: fit a policy of the fine screen without --recolour"
    );
    let policy = if config.resource_columns {
        ensure!(
            demos.resource.is_some(),
            "--resource-columns needs a recording with resource targets (recorded since \
             session 20)"
        );
        if policy.config().resource_columns {
            policy
        } else {
            policy.with_resource_columns()?
        }
    } else {
        policy
    };
    let detector_fit = config.detector_fit.unwrap_or_default();
    let held_head = match detector_fit {
        DetectorFit::Joint => None,
        DetectorFit::Alone | DetectorFit::Apart => Some(policy.silence_aux_head()?),
    };
    let trained = policy.fitted_vars(config.fit());
    let mut adam = Adam::new(
        trained,
        AdamConfig {
            lr: config.lr,
            max_grad_norm: Some(4.0),
            ..AdamConfig::default()
        },
    )?;
    let offsets = space.offsets();
    let mut rng = SplitMix64::new(config.seed ^ 0x9e7a);
    let mut augment = Augment {
        recolour: config
            .recolour
            .then(|| SplitMix64::for_name(config.seed, "recolour")),
        mirror: config.mirror.then(|| {
            (
                SplitMix64::for_name(config.seed, "mirror"),
                space.mirror_choices(),
            )
        }),
    };
    let mut report = PretrainReport {
        config: config.clone(),
        train_samples: train.len(),
        heldout_samples: heldout.len(),
        majority_baseline_accuracy,
        epochs: Vec::new(),
        with_head_restored: None,
    };
    let steps = config.epochs * train.len().div_ceil(config.batch);
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}").unwrap());
    for epoch in 1..=config.epochs {
        let mut order = train.clone();
        rng.shuffle(&mut order);
        let (mut loss_sum, mut batches) = (0f32, 0usize);
        for rows in order.chunks(config.batch) {
            if stop.load(Ordering::SeqCst) {
                break;
            }
            let batch = demos.batch(rows, config.attacker_weight, &mut augment, frames, fine)?;
            let losses = batch_losses(&policy, &batch, &offsets, space.total(), config)?;
            let loss = losses.total()?;
            loss_sum += loss.to_scalar::<f32>()?;
            batches += 1;
            adam.step(&loss.backward()?)?;
            bar.inc(1);
        }
        let epoch_report = evaluate(&policy, demos, &heldout, &offsets, config, epoch, {
            loss_sum / batches.max(1) as f32
        })?;
        bar.set_message(format!(
            "epoch {epoch}: held-out accuracy {:.3} (majority {:.3})",
            epoch_report.heldout_accuracy, majority_baseline_accuracy
        ));
        crate::announce(
            &bar,
            format!(
                "epoch {epoch}: train loss {:.4}, held-out NLL {:.4}, option accuracy {:.3} \
             (majority baseline {:.3}), {}{}",
                epoch_report.train_loss,
                epoch_report.heldout_nll,
                epoch_report.heldout_accuracy,
                majority_baseline_accuracy,
                epoch_report.detection_summary(),
                epoch_report
                    .heldout_action_accuracy
                    .map(|a| format!(", action accuracy {a:.3}"))
                    .unwrap_or_default()
                    + &epoch_report
                        .heldout_resource_accuracy
                        .zip(epoch_report.heldout_resource_false_alarms)
                        .map(|(a, f)| {
                            format!(", resource accuracy {a:.3} at {f:.3} false alarms")
                        })
                        .unwrap_or_default()
            ),
        );
        report.epochs.push(epoch_report);
        if stop.load(Ordering::SeqCst) {
            break;
        }
    }
    bar.finish_and_clear();
    if let Some(held) = held_head.filter(|_| detector_fit == DetectorFit::Apart) {
        policy.restore_aux_head(held)?;
        let last = report
            .epochs
            .last()
            .map_or((0, 0.0), |e| (e.epoch, e.train_loss));
        let summed = evaluate(&policy, demos, &heldout, &offsets, config, last.0, last.1)?;
        eprintln!("with the aux head restored: {}", summed.detection_summary());
        report.with_head_restored = Some(summed);
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    write_atomically(out, |tmp| Ok(policy.save(tmp)?))?;
    d2ah_bot::write_json(&out.with_extension("json"), &report)?;
    Ok(report)
}

struct Losses {
    /// Eq 2: mean -log pi_c(o|s).
    controller: Tensor,
    aux: Tensor,
    workers: Option<Tensor>,
    /// The resource columns' loss, where the policy has them and the recording their
    /// targets.
    resource: Option<Tensor>,
    aux_coef: f64,
    /// Which losses train.
    fit: Fit,
    option_logits: Tensor,
    aux_logits: Tensor,
    resource_logits: Option<Tensor>,
    worker_logits: Tensor,
}

impl Losses {
    fn total(&self) -> Result<Tensor> {
        let loss = match self.fit {
            Fit::DetectorOnly => (&self.aux * self.aux_coef)?,
            Fit::ResourcesOnly => self
                .resource
                .clone()
                .context("fitting the resource columns needs their targets")?,
            Fit::All => {
                let mut loss = (&self.controller + (&self.aux * self.aux_coef)?)?;
                if let Some(w) = &self.workers {
                    loss = (loss + w)?;
                }
                if let Some(r) = &self.resource {
                    loss = (loss + (r * self.aux_coef)?)?;
                }
                loss
            }
        };
        Ok(loss)
    }
}

fn batch_losses(
    policy: &Policy,
    batch: &DemoBatch,
    offsets: &[usize],
    total: usize,
    config: &PretrainConfig,
) -> Result<Losses> {
    let b = batch.option.dim(0)?;
    let fit = config.fit();
    let out = policy.forward_for(&batch.screen, batch.fine.as_ref(), &batch.hud, fit)?;
    let resource = match (&out.resource_logits, &batch.resource) {
        (Some(logits), Some(class)) => Some(weighted_mean(
            &ppo::column_nll_each(logits, class)?,
            &batch.weight,
        )?),
        _ => None,
    };
    let no_mask = Tensor::zeros((b, WORKER_COUNT), DType::F32, &Device::Cpu)?;
    let (lp, _) = ppo::factorized_log_prob(
        &out.option_logits,
        &no_mask,
        &batch.option,
        &[0],
        WORKER_COUNT,
    )?;
    let controller = weighted_mean(&lp.flatten_all()?, &batch.weight)?.neg()?;
    let aux_each = ppo::aux_loss_each(&out.aux_logits, &batch.aux, batch.aim.as_ref())?;
    let aux = weighted_mean(&aux_each, &batch.weight)?;
    let pick = batch
        .option
        .unsqueeze(2)?
        .broadcast_as((b, 1, total))?
        .contiguous()?;
    let worker_logits = out.action_logits.gather(&pick, 1)?.squeeze(1)?;
    let workers = if config.workers {
        let (lp, _) =
            ppo::factorized_log_prob(&worker_logits, &batch.bias, &batch.joint, offsets, total)?;
        Some(weighted_mean(&lp.flatten_all()?, &batch.weight)?.neg()?)
    } else {
        None
    };
    Ok(Losses {
        controller,
        aux,
        workers,
        resource,
        aux_coef: config.aux_coef,
        fit,
        option_logits: out.option_logits,
        aux_logits: out.aux_logits,
        resource_logits: out.resource_logits,
        worker_logits,
    })
}

fn evaluate(
    policy: &Policy,
    demos: &Demos,
    heldout: &[usize],
    offsets: &[usize],
    config: &PretrainConfig,
    epoch: usize,
    train_loss: f32,
) -> Result<EpochReport> {
    let total = demos.total;
    let (mut nll, mut right, mut aux_right, mut action_right, mut action_count) =
        (0f64, 0usize, 0usize, 0usize, 0usize);
    let (mut aim_right, mut aim_count) = (0usize, 0usize);
    let (mut resource_right, mut resource_count, mut resource_phantoms) = (0usize, 0usize, 0usize);
    for rows in heldout.chunks(config.batch) {
        // Unweighted: the held-out NLL stays the plain mean, comparable across runs.
        let (frames, fine) = (
            policy.config().screen_frames,
            policy.config().fine.is_some(),
        );
        let batch = demos.batch(rows, 1.0, &mut Augment::default(), frames, fine)?;
        let losses = batch_losses(policy, &batch, offsets, total, config)?;
        nll += f64::from(losses.controller.to_scalar::<f32>()?) * rows.len() as f64;
        let predicted = losses.option_logits.argmax(D::Minus1)?.to_vec1::<u32>()?;
        right += predicted
            .iter()
            .zip(rows)
            .filter(|(p, &r)| **p == demos.option[r])
            .count();
        let aux = losses.aux_logits.to_vec2::<f32>()?;
        let targets = batch.aux.to_vec2::<f32>()?;
        for (a, t) in aux.iter().zip(&targets) {
            aux_right += a[..AUX_COUNT]
                .iter()
                .zip(&t[..AUX_COUNT])
                .filter(|(logit, target)| (**logit > 0.0) == (**target > 0.5))
                .count();
            if let Some(column) = aim_column(&t[AUX_COUNT..], 0.5) {
                aim_count += 1;
                aim_right += usize::from(aim_column(&a[AUX_COUNT..], 0.0) == Some(column));
            }
        }
        if let (Some(logits), Some(all)) = (&losses.resource_logits, &demos.resource) {
            for (logits, &r) in logits.to_vec2::<f32>()?.iter().zip(rows) {
                let said = aim_column(logits, 0.0);
                let targets = &all[r * RESOURCE_COLUMNS..(r + 1) * RESOURCE_COLUMNS];
                match aim_column(targets, 0.5) {
                    Some(column) => {
                        resource_count += 1;
                        resource_right += usize::from(said == Some(column));
                    }
                    None => resource_phantoms += usize::from(said.is_some()),
                }
            }
        }
        if config.workers {
            let logits = (losses.worker_logits + &batch.bias)?.to_vec2::<f32>()?;
            let joint = batch.joint.to_vec2::<u32>()?;
            for (l, j) in logits.iter().zip(&joint) {
                for (s, &start) in offsets.iter().enumerate() {
                    let end = offsets.get(s + 1).copied().unwrap_or(total);
                    let best = (start..end)
                        .max_by(|&a, &b| l[a].total_cmp(&l[b]))
                        .unwrap_or(start);
                    action_right += usize::from(best - start == j[s] as usize);
                    action_count += 1;
                }
            }
        }
    }
    let n = heldout.len() as f32;
    Ok(EpochReport {
        epoch,
        train_loss,
        heldout_nll: (nll / f64::from(n)) as f32,
        heldout_accuracy: right as f32 / n,
        heldout_aux_accuracy: aux_right as f32 / (n * AUX_COUNT as f32),
        heldout_aim_accuracy: (aim_count > 0).then(|| aim_right as f32 / aim_count as f32),
        heldout_action_accuracy: config
            .workers
            .then(|| action_right as f32 / action_count.max(1) as f32),
        heldout_resource_accuracy: (resource_count > 0)
            .then(|| resource_right as f32 / resource_count as f32),
        heldout_resource_false_alarms: (policy.config().resource_columns
            && demos.resource.is_some()
            && heldout.len() > resource_count)
            .then(|| resource_phantoms as f32 / (heldout.len() - resource_count) as f32),
    })
}

/// How a recording was made, from its summary (`demos.json`); none without a readable one.
fn recorded_config(summary: &Path) -> Option<DemoConfig> {
    #[derive(Deserialize)]
    struct Summary {
        config: DemoConfig,
    }
    let text = std::fs::read_to_string(summary).ok()?;
    serde_json::from_str::<Summary>(&text)
        .ok()
        .map(|s| s.config)
}

/// Per env of a recording, the row of its last decision in the episode under way, so that
/// each row knows the one before it; an episode's first decision is its own, as the bot's
/// first sees its own frame twice (`obs::ScreenStack`).
struct DecisionBefore {
    last: Vec<Option<u32>>,
}

impl DecisionBefore {
    fn new(envs: usize) -> Self {
        DecisionBefore {
            last: vec![None; envs],
        }
    }

    /// Env `env` recorded `row`: the row of its decision before.
    fn record(&mut self, env: usize, row: u32) -> u32 {
        self.last[env].replace(row).unwrap_or(row)
    }

    fn episode_ended(&mut self, env: usize) {
        self.last[env] = None;
    }
}

/// Per row of a recording of `n` steps that interleaves `envs` games, the row of the same
/// game's decision before (row `r` is env `r % envs`'s step `r / envs`; a game's first
/// decisions are their own), for recordings from before they kept it. They keep no
/// episode ends, so a new episode's first decision gets the last of the episode before:
/// one step in about 1,300 of a 3-minute game.
pub fn previous_rows(n: usize, envs: usize) -> Vec<u32> {
    (0..n)
        .map(|r| r.checked_sub(envs).unwrap_or(r) as u32)
        .collect()
}

/// A screen in [0, 1] as the bytes a recording keeps.
fn quantised(screen: &[f32]) -> impl Iterator<Item = u8> + '_ {
    screen
        .iter()
        .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
}

/// Appends one recorded byte screen to `out` as the policy's values in [0, 1].
pub fn extend_screen(out: &mut Vec<f32>, screen: &[u8]) {
    out.extend(screen.iter().map(|&v| f32::from(v) / 255.0));
}

/// Appends one CHW byte screen to `out` as values in [0, 1], recoloured: its colour
/// channels in a random order, each scaled by a gain in [0.8, 1.2], then all by a
/// brightness in [0.7, 1.3], clamped. The geometry (where walls and enemies are) is
/// untouched, so every target still holds.
pub fn extend_recoloured(out: &mut Vec<f32>, screen: &[u8], rng: &mut SplitMix64) {
    let plane = screen.len() / 3;
    let mut order = [0usize, 1, 2];
    rng.shuffle(&mut order);
    let brightness = 1.0 + rng.symmetric(0.3);
    let gains = [(); 3].map(|_| brightness * (1.0 + rng.symmetric(0.2)));
    for (&from, gain) in order.iter().zip(gains) {
        let scale = gain / 255.0;
        out.extend(
            screen[from * plane..(from + 1) * plane]
                .iter()
                .map(|&v| (f32::from(v) * scale).min(1.0)),
        );
    }
}

/// The worker a labelled option names (for reports).
pub fn option_name(index: usize) -> &'static str {
    Worker::from_index(index).map_or("?", Worker::name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use d2ah_agent::perception::ObjectClass;

    fn enemy(bearing: f32, depth: u8) -> Sighting {
        Sighting {
            object_id: 3,
            class: ObjectClass::Enemy,
            crosshair_distance: bearing.abs(),
            bearing,
            depth,
            pixels: 40,
        }
    }

    /// `n` steps of an all-zero recording that shows the band `rows`.
    fn blank(n: usize, rows: Option<[u32; 2]>) -> Demos {
        let space = ActionSpace::deathmatch();
        Demos {
            screen: vec![0; n * SCREEN_LEN],
            hud: vec![0.0; n * HUD_DIM],
            option: vec![0; n],
            joint: vec![0; n * space.sub_spaces.len()],
            allowed: vec![1; n * space.total()],
            aux: vec![0.0; n * aux_width(true)],
            aux_width: aux_width(true),
            resource: None,
            enemy_pixels: None,
            enemy_bearings: None,
            rows,
            previous: None,
            screen_size: None,
            weapon: true,
            fine: None,
            sub_spaces: space.sub_spaces.len(),
            total: space.total(),
        }
    }

    #[test]
    fn each_step_sees_its_own_games_step_before_and_pools_keep_them_apart() {
        assert_eq!(previous_rows(5, 2), [0, 1, 0, 1, 2]);
        assert_eq!(previous_rows(3, 1), [0, 0, 1]);
        let (mut a, mut b) = (blank(4, None), blank(3, None));
        a.previous = Some(previous_rows(4, 2));
        b.previous = Some(previous_rows(3, 1));
        // Distinct screens, so the stacked input shows which row each frame came from.
        for (r, v) in a.screen.chunks_exact_mut(SCREEN_LEN).enumerate() {
            v.fill(r as u8);
        }
        for (r, v) in b.screen.chunks_exact_mut(SCREEN_LEN).enumerate() {
            v.fill(10 + r as u8);
        }
        a.extend(b).unwrap();
        assert_eq!(a.previous.as_deref(), Some(&[0, 1, 0, 1, 4, 4, 5][..]));
        let batch = a
            .batch(&[3, 6], 1.0, &mut Augment::default(), 2, false)
            .unwrap();
        assert_eq!(batch.screen.dims(), [2, 6, 72, 128]);
        let firsts: Vec<f32> = (0..2)
            .flat_map(|i| [0, 3].map(|c| batch.screen.get(i).unwrap().get(c).unwrap()))
            .map(|plane| {
                plane
                    .flatten_all()
                    .unwrap()
                    .get(0)
                    .unwrap()
                    .to_scalar()
                    .unwrap()
            })
            .collect();
        let byte = |v: u8| f32::from(v) / 255.0;
        assert_eq!(firsts, [byte(3), byte(1), byte(12), byte(11)]);
        // Unknown games give a model of two frames nothing to see.
        let mut unknown = blank(2, None);
        assert!(unknown
            .batch(&[1], 1.0, &mut Augment::default(), 2, false)
            .is_err());
        unknown.previous = Some(previous_rows(2, 2));
        assert!(unknown
            .batch(&[1], 1.0, &mut Augment::default(), 1, false)
            .is_ok());
        // A recoloured row's two frames get the same colours: a first decision's twice
        // over is one picture twice.
        for (r, v) in unknown.screen.chunks_exact_mut(SCREEN_LEN).enumerate() {
            v.iter_mut()
                .enumerate()
                .for_each(|(i, b)| *b = (i * 7 + r) as u8);
        }
        let mut recolour = Augment {
            recolour: Some(SplitMix64::new(9)),
            mirror: None,
        };
        let batch = unknown
            .batch(&[0, 1], 1.0, &mut recolour, 2, false)
            .unwrap();
        let frame = |i: usize, at: usize| {
            let row = batch.screen.get(i).unwrap();
            row.narrow(0, at, 3).unwrap().flatten_all().unwrap()
        };
        for i in 0..2 {
            let unchanged = frame(i, 0).eq(&frame(i, 3)).unwrap().min(0).unwrap();
            assert_eq!(unchanged.to_scalar::<u8>().unwrap(), 1, "row {i}");
        }
        // The colours did change the picture.
        let mut plain = Vec::new();
        extend_screen(&mut plain, &unknown.screen[..SCREEN_LEN]);
        assert_ne!(frame(0, 0).to_vec1::<f32>().unwrap(), plain);
    }

    #[test]
    fn a_recording_keeps_each_decisions_one_before_and_an_episodes_first_is_its_own() {
        let mut before = DecisionBefore::new(2);
        // Two envs interleaved; env 1's episode ends after its second decision (row 3).
        let mut previous = vec![before.record(0, 0), before.record(1, 1)];
        previous.extend([before.record(0, 2), before.record(1, 3)]);
        before.episode_ended(1);
        previous.extend([
            before.record(0, 4),
            before.record(1, 5),
            before.record(1, 6),
        ]);
        assert_eq!(previous, [0, 1, 0, 1, 2, 5, 5]);

        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join(DEMOS_FILE);
        let mut demos = blank(7, None);
        demos.previous = Some(previous.clone());
        demos.save(&file).unwrap();
        assert_eq!(Demos::load(&file).unwrap().previous, Some(previous));
        // A decision before cannot come after its own.
        demos.previous = Some(vec![0, 1, 0, 1, 2, 6, 5]);
        demos.save(&file).unwrap();
        let err = Demos::load(&file).err().unwrap().to_string();
        assert!(err.contains("not one earlier row per step"), "{err}");
    }

    #[test]
    fn a_recording_keeps_its_screen_band_and_pools_only_with_the_same_band() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join(DEMOS_FILE);
        blank(3, Some([24, 96])).save(&file).unwrap();
        let back = Demos::load(&file).unwrap();
        assert_eq!((back.rows, back.len()), (Some([24, 96]), 3));
        blank(2, None).save(&file).unwrap();
        assert_eq!(Demos::load(&file).unwrap().rows, None);

        let mut band = blank(2, Some([24, 96]));
        band.extend(blank(1, Some([24, 96]))).unwrap();
        assert_eq!(band.len(), 3);
        let refused = band.extend(blank(1, None)).unwrap_err().to_string();
        assert!(
            refused.contains("(rows 24:96 against the whole screen)"),
            "{refused}"
        );
        assert_eq!(band.len(), 3, "a refused pool adds nothing");
        // The same band of screens of two sizes does not pool either; of one size, or
        // of one unknown, it does.
        band.screen_size = Some([160, 120]);
        let mut finer = blank(1, Some([24, 96]));
        finer.screen_size = Some([320, 240]);
        let refused = band.extend(finer).unwrap_err().to_string();
        assert!(
            refused.contains("(rows 24:96 of 160x120 against rows 24:96 of 320x240)"),
            "{refused}"
        );
        band.extend(blank(1, Some([24, 96]))).unwrap();
        assert_eq!((band.len(), band.screen_size), (4, Some([160, 120])));
    }

    #[test]
    fn fine_screens_are_kept_beside_the_recording_mirrored_with_their_rows_and_pool_alike() {
        let fine_view = FineScreen {
            scale: 2,
            rows: [59, 61],
        };
        let input = FineInput::of(fine_view, 160);
        assert_eq!(input.shape, [3, 4, 320]);
        let with_fine = |n: usize| {
            let len: usize = input.shape.iter().product();
            Demos {
                fine: Some(FineRecording {
                    input,
                    // Each row's bytes count up from its row number, left to right.
                    screens: (0..n * len)
                        .map(|i| ((i / len) * 10 + i % 320 % 7) as u8)
                        .collect(),
                }),
                ..blank(n, Some([24, 96]))
            }
        };
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join(DEMOS_FILE);
        let recording = with_fine(3);
        recording.save(&file).unwrap();
        assert!(dir.path().join(FINE_FILE).exists());
        let back = Demos::load(&file).unwrap();
        assert_eq!(back.fine, recording.fine);
        assert_eq!(back.view().fine, Some(fine_view));

        // A batch for a fine policy carries each row's fine screen, mirrored with its row.
        let mut augment = Augment {
            recolour: None,
            mirror: Some((
                SplitMix64::new(1),
                ActionSpace::deathmatch().mirror_choices(),
            )),
        };
        let batch = back
            .batch(&[2, 1, 0, 2], 1.0, &mut augment, 1, true)
            .unwrap();
        let fine = batch.fine.unwrap();
        assert_eq!(fine.dims(), [4, 3, 4, 320]);
        let sample = |i: usize| {
            let one = fine.get(i).unwrap().flatten_all().unwrap();
            one.to_vec1::<f32>().unwrap()
        };
        let mut plain = Vec::new();
        extend_screen(&mut plain, back.fine.as_ref().unwrap().row(2));
        let mut flipped = Vec::new();
        extend_mirrored(&mut flipped, &plain, 320);
        assert_ne!(plain, flipped);
        for i in [0, 3] {
            assert!(sample(i) == plain || sample(i) == flipped, "sample {i}");
        }
        // Recolouring leaves the fine screens out, so it refuses them.
        let mut recolour = Augment {
            recolour: Some(SplitMix64::new(2)),
            mirror: None,
        };
        assert!(back.batch(&[0], 1.0, &mut recolour, 1, true).is_err());
        // A policy without a fine screen gets none; a recording without any has none to give.
        assert!(back
            .batch(&[0], 1.0, &mut Augment::default(), 1, false)
            .unwrap()
            .fine
            .is_none());
        assert!(blank(1, Some([24, 96]))
            .batch(&[0], 1.0, &mut Augment::default(), 1, true)
            .is_err());

        // Pools: fine with fine of the same view, never with a recording without.
        let mut pool = with_fine(2);
        pool.extend(with_fine(1)).unwrap();
        assert_eq!(pool.fine.as_ref().unwrap().screens.len(), 3 * 3 * 4 * 320);
        assert_eq!(
            pool.fine.as_ref().unwrap().row(2),
            recording.fine.as_ref().unwrap().row(0)
        );
        let refused = pool
            .extend(blank(1, Some([24, 96])))
            .unwrap_err()
            .to_string();
        assert!(refused.contains("fine rows 59:61 at x2"), "{refused}");
        // Fine screens of another width do not pool, though their views agree.
        let mut narrow = with_fine(1);
        let fine = narrow.fine.as_mut().unwrap();
        fine.input = FineInput::of(fine_view, 80);
        fine.screens.truncate(3 * 4 * 160);
        let refused = with_fine(1).extend(narrow).unwrap_err().to_string();
        assert!(refused.contains("cannot be pooled"), "{refused}");
        // A fine file of another length than the recording's is refused by name.
        with_fine(2)
            .fine
            .unwrap()
            .save(2, &dir.path().join(FINE_FILE))
            .unwrap();
        let refused = Demos::load(&file).err().unwrap().to_string();
        assert!(refused.contains(FINE_FILE), "{refused}");
        // A recording saved without fine screens leaves no earlier one's beside it.
        blank(3, Some([24, 96])).save(&file).unwrap();
        assert!(!dir.path().join(FINE_FILE).exists());
        assert!(Demos::load(&file).unwrap().fine.is_none());
    }

    #[test]
    fn mirrored_labels_turn_and_strafe_the_other_way_under_the_mirrored_masks() {
        let space = ActionSpace::deathmatch();
        let mirror = space.mirror_choices();
        let index = |sub: &str, choice: &str| {
            let s = space.sub_spaces.iter().position(|s| s.name == sub).unwrap();
            let c = space.sub_spaces[s]
                .choices
                .iter()
                .position(|c| c.name == choice);
            (s, c.unwrap())
        };
        let offsets = space.offsets();
        let (turn, left_fast) = index("turn", "left_fast");
        let (_, right_fast) = index("turn", "right_fast");
        let (strafe, left) = index("strafe", "left");
        let (_, right) = index("strafe", "right");
        let (attack, fire) = index("attack", "fire");
        let mut picks = vec![0u32; space.sub_spaces.len()];
        picks[turn] = left_fast as u32;
        picks[strafe] = right as u32;
        picks[attack] = fire as u32;
        // Everything allowed but turning right fast.
        let mut allowed = vec![1u8; space.total()];
        allowed[offsets[turn] + right_fast] = 0;
        let (before_picks, before_allowed) = (picks.clone(), allowed.clone());
        mirror_labels(&mut picks, &mut allowed, &mirror);
        assert_eq!(picks[turn], right_fast as u32);
        assert_eq!(picks[strafe], left as u32);
        assert_eq!(picks[attack], fire as u32);
        assert_eq!(allowed[offsets[turn] + left_fast], 0);
        assert_eq!(allowed.iter().filter(|&&a| a == 0).count(), 1);
        mirror_labels(&mut picks, &mut allowed, &mirror);
        assert_eq!((picks, allowed), (before_picks, before_allowed));
    }

    #[test]
    fn the_aim_error_is_to_the_nearest_labelled_enemy() {
        let enemies = [enemy(0.3, 40), enemy(-0.05, 20)];
        let bearings = kept_bearings(&enemies);
        assert_eq!(bearings[..2], [-0.05, 0.3], "the smallest turn away first");
        assert!(bearings[2..].iter().all(|b| b.is_nan()), "padded with NaN");
        // 0.0 is 4.5 degrees from the enemy at -0.05, 27 from the other.
        assert!((aim_off(0.0, bearings).unwrap() - 4.5).abs() < 1e-4);
        assert_eq!(aim_off(0.0, kept_bearings(&[])), None, "no enemy, no error");
        let mut offs = vec![4.5, 0.5, 1.0, 30.0];
        let error = AimError::of(&mut offs);
        assert_eq!(error.steps, 4);
        assert_eq!(error.mean_degrees, 9.0);
        assert_eq!(
            error.median_degrees, 4.5,
            "the upper median of an even count"
        );
        assert_eq!(error.within_2_degrees, 0.5);
        assert_eq!(error.beyond_a_column, 0.25, "30 degrees is beyond 7.5");
        assert_eq!(AimError::of(&mut []), AimError::default());
    }

    #[test]
    fn the_demonstrator_can_see_with_the_students_heads_part_by_part() {
        let labelled = FrameInfo {
            enemies: vec![enemy(0.3, 40), enemy(-0.05, 20)],
            ..FrameInfo::default()
        };
        let seen = FrameInfo {
            enemies: vec![enemy(0.125, 0)],
            obstacle_ahead: true,
            ..FrameInfo::default()
        };
        let both = perceived_with(
            labelled.clone(),
            &seen,
            &[Percept::Enemies, Percept::Obstacle],
        );
        assert!(both.obstacle_ahead);
        // The student's bearing, with the depth of the labelled target (nearest the
        // crosshair), as the student tells none.
        assert_eq!(both.enemies.len(), 1);
        assert_eq!(
            (both.enemies[0].bearing, both.enemies[0].depth),
            (0.125, 20)
        );
        let walls_only = perceived_with(labelled.clone(), &seen, &[Percept::Obstacle]);
        assert!(walls_only.obstacle_ahead);
        assert_eq!(walls_only.enemies, labelled.enemies);
        // A student that sees no enemy leaves the demonstrator blind to them.
        let blind = FrameInfo::default();
        assert!(
            perceived_with(labelled.clone(), &blind, &[Percept::Enemies])
                .enemies
                .is_empty()
        );
        assert_eq!(perceived_with(labelled.clone(), &blind, &[]), labelled);
        // Sight alone: a hit keeps the labels' enemies and bearings, a miss blinds, and a
        // phantom is where the heads put it.
        let sight = [Percept::Sight];
        assert_eq!(perceived_with(labelled.clone(), &seen, &sight), labelled);
        assert!(perceived_with(labelled.clone(), &blind, &sight)
            .enemies
            .is_empty());
        let phantom = perceived_with(FrameInfo::default(), &seen, &sight);
        assert_eq!(phantom.enemies.len(), 1);
        assert_eq!(
            (phantom.enemies[0].bearing, phantom.enemies[0].depth),
            (0.125, u8::MAX)
        );
        // With the enemies asked for too, the student's bearings are taken.
        let both = perceived_with(labelled.clone(), &seen, &[Percept::Sight, Percept::Enemies]);
        assert_eq!(both.enemies[0].bearing, 0.125);
    }

    #[test]
    fn student_eyes_take_the_labels_where_the_probe_says() {
        let labelled = FrameInfo {
            enemies: vec![enemy(-0.2, 30), enemy(0.05, 20)],
            ..FrameInfo::default()
        };
        let view = |bearing: Option<f32>| PixelView {
            frame: FrameInfo {
                enemies: bearing.map(|b| enemy(b, 0)).into_iter().collect(),
                obstacle_ahead: true,
                ..FrameInfo::default()
            },
            enemy_bearing: bearing,
            resource_bearing: None,
        };
        let none = FrameInfo::default();
        let phantom = view(Some(0.3));
        // Perfect eyes: the labels' enemies, aimed at the one nearest the crosshair; the
        // rest of the reading (walls) stays the heads'.
        let perfect = seen_with_eyes(phantom.clone(), &labelled, StudentEyes::Labels);
        assert_eq!(perfect.frame.enemies, labelled.enemies);
        assert_eq!(perfect.enemy_bearing, Some(0.05));
        assert!(perfect.frame.obstacle_ahead);
        assert_eq!(
            seen_with_eyes(phantom.clone(), &none, StudentEyes::Labels).enemy_bearing,
            None
        );
        // No phantoms: a sighting with nothing labelled goes; one with an enemy in view,
        // wherever the heads put it, stays.
        let cleared = seen_with_eyes(phantom.clone(), &none, StudentEyes::NoPhantoms);
        assert!(cleared.frame.enemies.is_empty() && cleared.enemy_bearing.is_none());
        assert_eq!(
            seen_with_eyes(phantom.clone(), &labelled, StudentEyes::NoPhantoms),
            phantom
        );
        // No misses: a miss takes the labels, a sighting (even a phantom) stays.
        let filled = seen_with_eyes(view(None), &labelled, StudentEyes::NoMisses);
        assert_eq!(filled.enemy_bearing, Some(0.05));
        assert_eq!(
            seen_with_eyes(phantom.clone(), &none, StudentEyes::NoMisses),
            phantom
        );
        assert_eq!(
            seen_with_eyes(view(None), &none, StudentEyes::NoMisses),
            view(None)
        );
    }

    #[test]
    fn snapped_bearings_sit_at_their_column_centres() {
        let frame = FrameInfo {
            enemies: vec![
                enemy(0.01, 9),
                enemy(-0.5, 9),
                enemy(0.5, 9),
                enemy(-0.3, 9),
            ],
            ..FrameInfo::default()
        };
        let bearings: Vec<f32> = snapped_to_columns(frame, 12)
            .enemies
            .iter()
            .map(|e| e.bearing)
            .collect();
        // 12 columns of 1/12: the crosshair is a column edge, the screen's edges stay in
        // the outer columns.
        let want = [
            0.5 / 12.0,
            0.5 / 12.0 - 0.5,
            0.5 - 0.5 / 12.0,
            2.5 / 12.0 - 0.5,
        ];
        for (got, want) in bearings.iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{bearings:?}");
        }
    }

    #[test]
    fn recolour_moves_whole_channels_and_keeps_the_picture() {
        // Three planes of 4 pixels: each channel a distinct pattern.
        let bytes: Vec<u8> = (0..12).map(|i| (i + 1) * 12).collect();
        let original: Vec<f32> = bytes.iter().map(|&v| f32::from(v) / 255.0).collect();
        let mut seen_shuffled = false;
        for seed in 0..20 {
            let mut screen = vec![0.5];
            extend_recoloured(&mut screen, &bytes, &mut SplitMix64::new(seed));
            assert_eq!(screen.remove(0), 0.5, "appended after what was there");
            assert_eq!(screen.len(), bytes.len());
            assert!(screen.iter().all(|v| (0.0..=1.0).contains(v)));
            for c in 0..3 {
                let out = &screen[c * 4..(c + 1) * 4];
                // Each output plane is one input plane times one gain (0.56..1.56).
                let from = (0..3)
                    .find(|&k| {
                        let src = &original[k * 4..(k + 1) * 4];
                        let gain = out[0] / src[0];
                        (0.55..1.57).contains(&gain)
                            && out
                                .iter()
                                .zip(src)
                                .all(|(o, s)| (o - s * gain).abs() < 1e-5)
                    })
                    .expect("a plane that is not a scaled input plane");
                seen_shuffled |= from != c;
            }
        }
        assert!(seen_shuffled, "20 seeds never moved a channel");
    }

    #[test]
    fn weighted_mean_weighs_each_sample() {
        let dev = &Device::Cpu;
        let values = Tensor::new(&[1f32, 3.0], dev).unwrap();
        let weights = Tensor::new(&[1f32, 3.0], dev).unwrap();
        let mean = weighted_mean(&values, &weights).unwrap();
        assert!((mean.to_scalar::<f32>().unwrap() - 2.5).abs() < 1e-6);
        let even = Tensor::new(&[1f32, 1.0], dev).unwrap();
        let plain = weighted_mean(&values, &even).unwrap();
        assert!((plain.to_scalar::<f32>().unwrap() - 2.0).abs() < 1e-6);
    }

    #[test]
    fn holdout_takes_whole_blocks() {
        let (train, held) = holdout_split(10 * HOLDOUT_BLOCK, 0.1);
        assert_eq!(
            held,
            (9 * HOLDOUT_BLOCK..10 * HOLDOUT_BLOCK).collect::<Vec<_>>()
        );
        assert_eq!(train.len(), 9 * HOLDOUT_BLOCK);
        let (train, held) = holdout_split(25 * HOLDOUT_BLOCK, 0.2);
        // Blocks 4, 9, 14, 19, 24 are held out.
        assert_eq!(held.len(), 5 * HOLDOUT_BLOCK);
        for block in [4, 9, 14, 19, 24] {
            assert!(held.contains(&(block * HOLDOUT_BLOCK)), "{block}");
            assert!(held.contains(&((block + 1) * HOLDOUT_BLOCK - 1)), "{block}");
        }
        assert!(!held.contains(&(5 * HOLDOUT_BLOCK)));
        assert_eq!(train.len() + held.len(), 25 * HOLDOUT_BLOCK);
        // A share of 0 holds nothing out, 1 everything.
        assert!(holdout_split(1000, 0.0).1.is_empty());
        assert!(holdout_split(1000, 1.0).0.is_empty());
    }
}
