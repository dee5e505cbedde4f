//! The model contract: what an exported D2AH policy takes and gives, by name and shape.
//!
//! The trainer writes ONNX files to this contract and the bot refuses any file that
//! departs from it. A JSON [`ModelCard`] travels inside the file's `metadata_props`
//! under [`MODEL_CARD_KEY`].

use crate::actions::ActionSpace;
use crate::obs::HUD_VARIABLES;
use crate::options::Worker;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use vizdoom::ScreenFormat;

/// Version of this contract; bumped whenever a name, shape or meaning changes.
pub const CONTRACT_VERSION: u32 = 1;

/// Input: the screen, f32 `[N, 3, SCREEN_HEIGHT, SCREEN_WIDTH]`, RGB, values in [0, 1].
pub const INPUT_SCREEN: &str = "screen";
/// Input: HUD game variables a human sees, f32 `[N, HUD_DIM]`, normalised by `obs`.
pub const INPUT_HUD: &str = "hud";
/// Optional input, in models whose card has a [`FineScreen`]: a band of the engine's screen
/// at its full resolution, f32 `[N, 3, rows, width]` ([`FineScreen::shape`]), RGB in [0, 1],
/// which the column detector reads far enemies from.
pub const INPUT_FINE_SCREEN: &str = "fine_screen";

/// Output: controller logits over the four workers, `[N, WORKER_COUNT]`.
pub const OUTPUT_OPTION_LOGITS: &str = "option_logits";
/// Output: each worker's factorized action logits, `[N, WORKER_COUNT, A]`, where A is the
/// sum of the sub-space sizes of the action space in the model card; sub-space i takes
/// a contiguous slice in action-space order.
pub const OUTPUT_ACTION_LOGITS: &str = "action_logits";
/// Output: values, `[N, 1 + WORKER_COUNT]`: the controller's, then one per worker.
pub const OUTPUT_VALUES: &str = "values";
/// Output: the learned depth-detection mask m(s) in [0, 1], `[N, MASK_HEIGHT, MASK_WIDTH]`.
pub const OUTPUT_MASK: &str = "mask";
/// Output: pixel-derived auxiliary logits, `[N, aux_width(..)]`: the [`AuxHead`] flags in
/// order, then (in models that have them) the [`ENEMY_COLUMNS`] heads; the bot computes its
/// action masks from these at play time.
pub const OUTPUT_AUX_LOGITS: &str = "aux_logits";

/// Optional output, after the contract's [`OUTPUTS`]: resource-column logits, `[N,
/// RESOURCE_COLUMNS]`. With a fixed logit 0 for "none" they form one softmax: which column
/// holds the pickup (weapon, ammunition, health, armor) nearest the crosshair, if any. They
/// tell the Resources Collector where to go; models without them still play.
pub const OUTPUT_RESOURCE_LOGITS: &str = "resource_logits";

/// Resource columns: the twelfths of the screen the enemy columns are ([`ENEMY_COLUMNS`]).
pub const RESOURCE_COLUMNS: usize = ENEMY_COLUMNS;

/// Key of the JSON model card in the ONNX `metadata_props`.
pub const MODEL_CARD_KEY: &str = "d2ah.model_card";

pub const SCREEN_CHANNELS: usize = 3;
pub const SCREEN_HEIGHT: usize = 72;
pub const SCREEN_WIDTH: usize = 128;
pub const HUD_DIM: usize = 16;
/// Per-sample shape of one frame of the `screen` input.
pub const SCREEN_SHAPE: [usize; 3] = [SCREEN_CHANNELS, SCREEN_HEIGHT, SCREEN_WIDTH];
/// The most decisions' frames a `screen` input may stack ([`InputSpec::screen_frames`]).
pub const MAX_SCREEN_FRAMES: u32 = 2;

/// Per-sample shape of a `screen` input stacking `frames` decisions' frames along its
/// channels, this decision's first: a moving enemy differs between them where a wall does
/// not.
pub fn screen_shape(frames: u32) -> [usize; 3] {
    [
        SCREEN_CHANNELS * frames as usize,
        SCREEN_HEIGHT,
        SCREEN_WIDTH,
    ]
}
pub const WORKER_COUNT: usize = 4;
/// Spatial size of the encoder's last feature maps (and so of the mask): conv 32 8x8/4,
/// 64 4x4/2, 64 3x3/1 on 72x128 give 64 x 5 x 12.
pub const MASK_HEIGHT: usize = 5;
pub const MASK_WIDTH: usize = 12;

/// The pixel-derived heads, in output order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuxHead {
    /// An enemy is on screen.
    EnemyVisible = 0,
    /// A wall or obstacle is directly ahead, too close to walk into.
    ObstacleAhead = 1,
}

pub const AUX_COUNT: usize = 2;
/// Every head, in output order.
pub const AUX_HEADS: [AuxHead; AUX_COUNT] = [AuxHead::EnemyVisible, AuxHead::ObstacleAhead];

/// Enemy-column logits: column `c` is the `c`-th twelfth of the screen from the left (7.5
/// degrees of the 90 degree view), one per feature-map column. With a fixed logit 0 for
/// "no enemy" they form one softmax: which column holds the centre of the enemy to aim at
/// (the one nearest the crosshair), if any. They tell the bot where to aim.
pub const ENEMY_COLUMNS: usize = MASK_WIDTH;

/// Width of `aux_logits`: the [`AUX_COUNT`] flags, then the enemy columns if the model has
/// them. Models from before the columns have the flags alone, and still play.
pub fn aux_width(enemy_columns: bool) -> usize {
    AUX_COUNT + if enemy_columns { ENEMY_COLUMNS } else { 0 }
}

impl AuxHead {
    /// Its name in logs and traces.
    pub fn name(self) -> &'static str {
        match self {
            AuxHead::EnemyVisible => "enemy_visible",
            AuxHead::ObstacleAhead => "obstacle_ahead",
        }
    }
}

/// Every input name the bot accepts; a model asking for anything else (depth, labels,
/// automap) is refused, since the bot plays from pixels and HUD variables only.
pub const ALLOWED_INPUTS: [&str; 3] = [INPUT_SCREEN, INPUT_HUD, INPUT_FINE_SCREEN];

/// Every output a conforming model has, in this order.
pub const OUTPUTS: [&str; 5] = [
    OUTPUT_OPTION_LOGITS,
    OUTPUT_ACTION_LOGITS,
    OUTPUT_VALUES,
    OUTPUT_MASK,
    OUTPUT_AUX_LOGITS,
];

/// The JSON card stored in every exported model: how to feed it and how to read its outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub contract_version: u32,
    /// Version of the `d2ah-agent` crate that wrote the card.
    pub version: String,
    pub inputs: InputSpec,
    /// Decodes `action_logits`; the bot sets the game's available buttons from it.
    pub action_space: ActionSpace,
    /// Worker names in `option_logits` order.
    pub workers: Vec<String>,
    /// Game variable names in `hud` input order.
    pub hud_variables: Vec<String>,
    pub training: TrainingRun,
    /// Whether the controller's `option_logits` pick the worker. A flat policy (trained by
    /// plain PPO) has `false`: its first worker, the Attacker, always acts.
    #[serde(default = "yes")]
    pub controller: bool,
    /// Whether the rule-based action masks apply at play time (from the aux heads and the
    /// HUD). Off for policies trained without masks, whose aux heads never learned.
    #[serde(default = "yes")]
    pub action_masks: bool,
    /// The logit above which the bot takes an enemy column (or the enemy flag) to hold an
    /// enemy. Below 0 it sees more enemies and more phantoms; in measured play a missed
    /// enemy cost far more frags than a phantom one (`models/README.md`).
    #[serde(default)]
    pub enemy_threshold: f32,
    /// How the bot aims and fires with this model unless `play` is told otherwise: the
    /// play its results were measured with. Cards from before session 21 have none, which
    /// is the coarse aim that fires at once.
    #[serde(default)]
    pub play: CardPlay,
}

/// The play-time aim, fire and movement settings a model card carries (`play --fine-aim`,
/// `--fire-after`, `--run`; `d2ah-train retune` sets them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct CardPlay {
    /// Aim between enemy columns as their scores split, and turn onto a near enemy in one
    /// decision.
    pub fine_aim: bool,
    /// Fire only at an enemy seen on this many decisions in a row (1: at once).
    pub fire_after: u32,
    /// Always run (the engine's `cl_run`): every move and strafe at twice the walking
    /// speed, as ZDoom's built-in bots move. The demonstrations were recorded walking.
    pub run: bool,
}

impl Default for CardPlay {
    fn default() -> CardPlay {
        CardPlay {
            fine_aim: false,
            fire_after: 1,
            run: false,
        }
    }
}

/// `true`, for serde's `default` of a setting that was on before it was written down.
pub fn yes() -> bool {
    true
}

/// The model's inputs and the engine settings its screen input was made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSpec {
    pub tensors: Vec<TensorSpec>,
    pub screen_source: ScreenSource,
    /// Tics per agent step.
    pub frame_skip: u32,
    /// How many decisions' frames the `screen` input stacks, this one's first, then the
    /// one before ([`screen_shape`]); every model before session 29 sees one.
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub screen_frames: u32,
}

fn one_frame() -> u32 {
    1
}

fn is_one_frame(frames: &u32) -> bool {
    *frames == 1
}

/// One input tensor: its name and per-sample shape (the batch dimension N comes first in
/// the file and is left out here).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
}

/// The engine screen used in training, resized by `obs::screen_to_input`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScreenSource {
    pub width: u32,
    pub height: u32,
    /// The engine's format name, e.g. `RGB24`.
    pub format: String,
    /// The source rows the policy sees, `[top, bottom)`, resized to the input: a band
    /// about the horizon gives each enemy more input rows than the whole, squeezed screen
    /// does. None: the whole screen (every model before session 27).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rows: Option<[u32; 2]>,
    /// A finer screen beside it: the engine renders `fine.scale` times as wide and tall,
    /// the `screen` input is made from every `scale`-th pixel of that render (what a
    /// `width x height` engine shows), and the `fine_screen` input is the band
    /// `fine.rows` of it at full resolution. None: no `fine_screen` (every model before
    /// session 31).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fine: Option<FineScreen>,
    /// Whether the engine draws the player's weapon, and with it the muzzle flash. The
    /// demonstrator fires at enemies, so in its recordings a flash means an enemy ahead,
    /// and heads that learnt so take the bot's own shots for enemies (session 35). False:
    /// the view alone. True in every model before session 35.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub weapon: bool,
}

fn is_true(on: &bool) -> bool {
    *on
}

/// The band of the source's rows, `[top, bottom)` in `width x height` rows, that the
/// `fine_screen` input shows `scale` times as finely.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FineScreen {
    pub scale: u32,
    pub rows: [u32; 2],
}

/// The finest a fine screen may be: ViZDoom's largest 4:3 resolutions are four times
/// 160x120 and more.
pub const MAX_FINE_SCALE: u32 = 4;

impl FineScreen {
    /// The per-sample shape of the `fine_screen` input of a source `width` wide.
    pub fn shape(&self, width: u32) -> [usize; 3] {
        let [top, bottom] = self.rows;
        let s = self.scale as usize;
        [
            SCREEN_CHANNELS,
            bottom.saturating_sub(top) as usize * s,
            width as usize * s,
        ]
    }

    /// The engine rows it shows, as the first and the count.
    pub fn engine_view(&self) -> (usize, usize) {
        let [top, bottom] = self.rows;
        let s = self.scale as usize;
        (top as usize * s, bottom.saturating_sub(top) as usize * s)
    }
}

/// As the CLI writes it: `rows 38:82 at x2`.
impl std::fmt::Display for FineScreen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [top, bottom] = self.rows;
        write!(f, "rows {top}:{bottom} at x{}", self.scale)
    }
}

impl ScreenSource {
    /// The screen's size and the band of it the policy sees.
    pub fn screen_view(&self) -> ScreenView {
        ScreenView {
            size: Some([self.width, self.height]),
            rows: self.rows,
            fine: self.fine,
            weapon: self.weapon,
        }
    }

    /// The resolution the engine renders: the source's, or `fine.scale` times it.
    pub fn engine_size(&self) -> [u32; 2] {
        let s = self.fine.map_or(1, |f| f.scale);
        [self.width * s, self.height * s]
    }

    /// The `fine_screen` input's per-sample shape, in models with one.
    pub fn fine_shape(&self) -> Option<[usize; 3]> {
        self.fine.map(|f| f.shape(self.width))
    }

    /// The rows the policy sees, as the first and the count.
    pub fn view(&self) -> (usize, usize) {
        match self.rows {
            Some([top, bottom]) => (top as usize, bottom.saturating_sub(top) as usize),
            None => (0, self.height as usize),
        }
    }
}

/// What a model or a recording sees of the engine's screen: the screen's size, where it is
/// known (a recording without its `demos.json` does not say), the band of its rows, and
/// the fine screen beside it, if any.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScreenView {
    pub size: Option<[u32; 2]>,
    pub rows: Option<[u32; 2]>,
    pub fine: Option<FineScreen>,
    /// Whether the player's weapon is drawn ([`ScreenSource::weapon`]).
    pub weapon: bool,
}

impl ScreenView {
    /// Whether the two show the same: one band, of screens of one size where both are
    /// known, and the same fine screen or none. Recordings pool only so.
    pub fn agrees(&self, other: &ScreenView) -> bool {
        self.fine == other.fine && self.feeds(other)
    }

    /// Whether a recording (or engine) showing this feeds a model that sees `model`: the
    /// same band of screens of one size, with the weapon drawn or not as the model saw it,
    /// and the model's fine screen if it has one. A model without one reads a fine
    /// recording's `screen` alone, which is what its engine shows.
    pub fn feeds(&self, model: &ScreenView) -> bool {
        self.rows == model.rows
            && self.weapon == model.weapon
            && (self.size.is_none() || model.size.is_none() || self.size == model.size)
            && (model.fine.is_none() || model.fine == self.fine)
    }
}

/// As the CLI writes it: `rows 24:96 of 160x120`, `the whole 320x240 screen`, `rows 24:96
/// of 160x120, fine rows 38:82 at x2`.
impl std::fmt::Display for ScreenView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.size, self.rows) {
            (Some([w, h]), None) => write!(f, "the whole {w}x{h} screen")?,
            (Some([w, h]), rows) => write!(f, "{} of {w}x{h}", describe_rows(rows))?,
            (None, rows) => f.write_str(&describe_rows(rows))?,
        }
        if !self.weapon {
            f.write_str(", no weapon drawn")?;
        }
        match self.fine {
            Some(fine) => write!(f, ", fine {fine}"),
            None => Ok(()),
        }
    }
}

/// A band of source rows as the CLI writes it (`rows 24:96`), or `the whole screen`: for
/// errors that name two views that differ.
pub fn describe_rows(rows: Option<[u32; 2]>) -> String {
    match rows {
        Some([top, bottom]) => format!("rows {top}:{bottom}"),
        None => "the whole screen".into(),
    }
}

/// Where the model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingRun {
    pub command: String,
    pub frames: u64,
    pub seed: u64,
    pub maps: Vec<String>,
    pub commit: String,
    /// When training finished, as the trainer wrote it (RFC 3339).
    pub created: String,
}

impl ModelCard {
    /// A card for this contract: `screen` and `hud` inputs, the four workers, the HUD
    /// variables of `obs`.
    pub fn new(
        action_space: ActionSpace,
        screen_source: ScreenSource,
        frame_skip: u32,
        training: TrainingRun,
    ) -> ModelCard {
        ModelCard {
            contract_version: CONTRACT_VERSION,
            version: env!("CARGO_PKG_VERSION").to_string(),
            inputs: InputSpec {
                tensors: vec![
                    TensorSpec {
                        name: INPUT_SCREEN.to_string(),
                        shape: SCREEN_SHAPE.to_vec(),
                    },
                    TensorSpec {
                        name: INPUT_HUD.to_string(),
                        shape: vec![HUD_DIM],
                    },
                ],
                screen_source,
                frame_skip,
                screen_frames: 1,
            },
            action_space,
            workers: Worker::ALL.iter().map(|w| w.name().to_string()).collect(),
            hud_variables: HUD_VARIABLES.iter().map(|v| v.name().to_string()).collect(),
            training,
            controller: true,
            action_masks: true,
            enemy_threshold: 0.0,
            play: CardPlay::default(),
        }
    }

    /// The card of the same model fed `frames` decisions' frames: the count and the
    /// `screen` input's shape, which must agree.
    pub fn set_screen_frames(&mut self, frames: u32) {
        self.inputs.screen_frames = frames;
        for tensor in &mut self.inputs.tensors {
            if tensor.name == INPUT_SCREEN {
                tensor.shape = screen_shape(frames).to_vec();
            }
        }
    }

    /// The card of the same model given a fine screen (or none): the source's and the
    /// `fine_screen` input's, which must agree.
    pub fn set_fine_screen(&mut self, fine: Option<FineScreen>) {
        self.inputs.screen_source.fine = fine;
        self.inputs.tensors.retain(|t| t.name != INPUT_FINE_SCREEN);
        if let Some(shape) = self.inputs.screen_source.fine_shape() {
            self.inputs.tensors.push(TensorSpec {
                name: INPUT_FINE_SCREEN.to_string(),
                shape: shape.to_vec(),
            });
        }
    }

    /// The per-sample shape of its `screen` input.
    pub fn screen_shape(&self) -> [usize; 3] {
        screen_shape(self.inputs.screen_frames)
    }

    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Parses a card; call [`ModelCard::validate`] before trusting it.
    pub fn from_json(json: &str) -> Result<ModelCard> {
        Ok(serde_json::from_str(json)?)
    }

    /// Refuses a card this build cannot play: another contract version, an input outside
    /// [`ALLOWED_INPUTS`] (depth, labels, automap), wrong input shapes, a screen format
    /// `obs` cannot read, a zero frame skip, an invalid action space, or workers and HUD
    /// variables other than this build's, in this build's order.
    pub fn validate(&self) -> Result<()> {
        if self.contract_version != CONTRACT_VERSION {
            return Err(Error::ContractVersion {
                found: self.contract_version,
                expected: CONTRACT_VERSION,
            });
        }
        let bad = |why: String| Err(Error::BadCard(why));
        let mut seen = Vec::new();
        for tensor in &self.inputs.tensors {
            let expected = match tensor.name.as_str() {
                INPUT_SCREEN => screen_shape(self.inputs.screen_frames).to_vec(),
                INPUT_HUD => vec![HUD_DIM],
                INPUT_FINE_SCREEN => match self.inputs.screen_source.fine_shape() {
                    Some(shape) => shape.to_vec(),
                    None => {
                        return bad(format!(
                            "input `{INPUT_FINE_SCREEN}` without a fine screen source"
                        ))
                    }
                },
                other => return Err(Error::ForbiddenInput(other.to_string())),
            };
            if seen.contains(&tensor.name.as_str()) {
                return bad(format!("input `{}` listed twice", tensor.name));
            }
            seen.push(tensor.name.as_str());
            if tensor.shape != expected {
                return bad(format!(
                    "input `{}` has shape {:?}, the contract says {expected:?}",
                    tensor.name, tensor.shape
                ));
            }
        }
        if !seen.contains(&INPUT_SCREEN) {
            return bad(format!("no `{INPUT_SCREEN}` input"));
        }
        let source = &self.inputs.screen_source;
        if source.width == 0 || source.height == 0 {
            return bad(format!("screen source {}x{}", source.width, source.height));
        }
        if let Some([top, bottom]) = source.rows {
            if top >= bottom || bottom > source.height {
                return bad(format!(
                    "{} are not a band of the {} source rows",
                    describe_rows(source.rows),
                    source.height
                ));
            }
        }
        if let Some(fine) = source.fine {
            let [top, bottom] = fine.rows;
            if !(2..=MAX_FINE_SCALE).contains(&fine.scale) {
                return bad(format!(
                    "a fine screen at x{}, where it is x2 to x{MAX_FINE_SCALE}",
                    fine.scale
                ));
            }
            if top >= bottom || bottom > source.height {
                return bad(format!(
                    "fine {fine} is not a band of the {} source rows",
                    source.height
                ));
            }
            if !seen.contains(&INPUT_FINE_SCREEN) {
                return bad(format!(
                    "a fine screen source and no `{INPUT_FINE_SCREEN}` input"
                ));
            }
            if self.inputs.screen_frames != 1 {
                return bad("a fine screen beside more than one frame".to_string());
            }
        }
        match ScreenFormat::from_name(&source.format) {
            Some(ScreenFormat::Rgb24 | ScreenFormat::Bgr24 | ScreenFormat::Gray8) => {}
            _ => return bad(format!("screen format `{}` is not readable", source.format)),
        }
        if self.inputs.frame_skip == 0 {
            return bad("frame skip 0".to_string());
        }
        if !(1..=MAX_SCREEN_FRAMES).contains(&self.inputs.screen_frames) {
            return bad(format!(
                "{} screen frames, where a model sees 1 to {MAX_SCREEN_FRAMES}",
                self.inputs.screen_frames
            ));
        }
        if self.play.fire_after == 0 {
            return bad("fire after 0 sightings".to_string());
        }
        self.action_space.validate()?;
        let workers: Vec<&str> = Worker::ALL.iter().map(|w| w.name()).collect();
        if self.workers != workers {
            return bad(format!("workers {:?}, expected {workers:?}", self.workers));
        }
        let hud: Vec<&str> = HUD_VARIABLES.iter().map(|v| v.name()).collect();
        if self.hud_variables != hud {
            return bad(format!(
                "HUD variables {:?}, expected {hud:?}",
                self.hud_variables
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_band_is_described_as_the_cli_writes_it() {
        assert_eq!(describe_rows(Some([24, 96])), "rows 24:96");
        assert_eq!(describe_rows(None), "the whole screen");
        let view = |size, rows| ScreenView {
            size,
            rows,
            fine: None,
            weapon: true,
        };
        let (small, big) = (Some([160, 120]), Some([320, 240]));
        assert_eq!(view(small, None).to_string(), "the whole 160x120 screen");
        assert_eq!(
            view(big, Some([72, 168])).to_string(),
            "rows 72:168 of 320x240"
        );
        assert_eq!(view(None, Some([24, 96])).to_string(), "rows 24:96");
        // A view agrees with one of the same band, of the same screen or of one unknown.
        assert!(view(small, Some([24, 96])).agrees(&view(None, Some([24, 96]))));
        assert!(!view(small, Some([24, 96])).agrees(&view(big, Some([24, 96]))));
        assert!(!view(small, None).agrees(&view(small, Some([24, 96]))));
        // A screen without the weapon drawn feeds only models that saw none.
        let bare = ScreenView {
            weapon: false,
            ..view(small, Some([24, 96]))
        };
        assert_eq!(bare.to_string(), "rows 24:96 of 160x120, no weapon drawn");
        assert!(!bare.feeds(&view(small, Some([24, 96]))));
        assert!(!view(small, Some([24, 96])).feeds(&bare));
        assert!(bare.feeds(&bare));
    }

    #[test]
    fn a_fine_screen_feeds_its_own_models_and_leaves_the_others_their_screen() {
        let fine = FineScreen {
            scale: 2,
            rows: [38, 82],
        };
        let band = ScreenView {
            size: Some([160, 120]),
            rows: Some([24, 96]),
            fine: None,
            weapon: true,
        };
        let with_fine = ScreenView {
            fine: Some(fine),
            ..band
        };
        assert_eq!(
            with_fine.to_string(),
            "rows 24:96 of 160x120, fine rows 38:82 at x2"
        );
        // A fine recording feeds a model of its band without one, not the other way.
        assert!(with_fine.feeds(&band));
        assert!(!band.feeds(&with_fine));
        assert!(with_fine.feeds(&with_fine));
        // It pools only with recordings of the same fine screen.
        assert!(!with_fine.agrees(&band));
        let other = ScreenView {
            fine: Some(FineScreen {
                scale: 2,
                rows: [40, 80],
            }),
            ..band
        };
        assert!(!other.feeds(&with_fine));
        assert_eq!(fine.shape(160), [3, 88, 320]);
        assert_eq!(fine.engine_view(), (76, 88));
    }

    #[test]
    fn a_card_with_a_fine_screen_needs_its_input_and_a_band_of_the_source() {
        let mut card = card();
        card.set_fine_screen(Some(FineScreen {
            scale: 2,
            rows: [38, 82],
        }));
        card.validate().unwrap();
        assert_eq!(card.inputs.screen_source.engine_size(), [320, 240]);
        let fine = card
            .inputs
            .tensors
            .iter()
            .find(|t| t.name == INPUT_FINE_SCREEN)
            .unwrap();
        assert_eq!(fine.shape, vec![3, 88, 320]);
        let round = ModelCard::from_json(&card.to_json().unwrap()).unwrap();
        assert_eq!(round, card);
        let refused = |card: &ModelCard, says: &str| {
            let why = card.validate().unwrap_err().to_string();
            assert!(why.contains(says), "{why}");
        };
        let mut no_input = card.clone();
        no_input
            .inputs
            .tensors
            .retain(|t| t.name != INPUT_FINE_SCREEN);
        refused(&no_input, "no `fine_screen` input");
        let mut outside = card.clone();
        outside.set_fine_screen(Some(FineScreen {
            scale: 2,
            rows: [100, 130],
        }));
        refused(&outside, "not a band of the 120 source rows");
        let mut coarse = card.clone();
        coarse.set_fine_screen(Some(FineScreen {
            scale: 1,
            rows: [38, 82],
        }));
        refused(&coarse, "x1");
        let mut stacked = card.clone();
        stacked.set_screen_frames(2);
        refused(&stacked, "more than one frame");
        let mut orphan = card.clone();
        orphan.inputs.screen_source.fine = None;
        refused(&orphan, "without a fine screen source");
    }

    fn card() -> ModelCard {
        ModelCard::new(
            ActionSpace::deathmatch(),
            ScreenSource {
                width: 160,
                height: 120,
                format: "RGB24".to_string(),
                rows: None,
                fine: None,
                weapon: true,
            },
            4,
            TrainingRun {
                command: "trainer train --frames 1000".to_string(),
                frames: 1000,
                seed: 7,
                maps: vec!["MAP01".to_string()],
                commit: "abc123".to_string(),
                created: "2025-01-01T00:00:00Z".to_string(),
            },
        )
    }

    #[test]
    fn a_fresh_card_is_valid_and_round_trips() {
        let card = card();
        card.validate().unwrap();
        assert_eq!(card.workers[3], "tools_user");
        assert_eq!(card.hud_variables[0], "HEALTH");
        let json = card.to_json().unwrap();
        assert!(json.contains("\"contract_version\": 1"));
        let back = ModelCard::from_json(&json).unwrap();
        assert_eq!(back, card);
        back.validate().unwrap();
        assert!(ModelCard::from_json("{\"contract_version\": 1}").is_err());
        // A card from before the play settings reads as the coarse aim that fires at once.
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value.as_object_mut().unwrap().remove("play").unwrap();
        let old = ModelCard::from_json(&value.to_string()).unwrap();
        assert_eq!(old.play, CardPlay::default());
        assert_eq!((old.play.fine_aim, old.play.fire_after), (false, 1));
        // A card without rows sees the whole screen; one with a band sees that band.
        assert!(!json.contains("\"rows\""));
        assert_eq!(old.inputs.screen_source.view(), (0, 120));
        let mut band = card.clone();
        band.inputs.screen_source.rows = Some([24, 96]);
        band.validate().unwrap();
        assert_eq!(band.inputs.screen_source.view(), (24, 72));
        assert_eq!(
            ModelCard::from_json(&band.to_json().unwrap()).unwrap(),
            band
        );
        // Every card before session 35 saw the weapon drawn and says nothing of it; one
        // without says so.
        assert!(!json.contains("\"weapon\":"));
        assert!(old.inputs.screen_source.weapon);
        let mut bare = card.clone();
        bare.inputs.screen_source.weapon = false;
        let bare_json = bare.to_json().unwrap();
        assert!(bare_json.contains("\"weapon\": false"), "{bare_json}");
        assert_eq!(ModelCard::from_json(&bare_json).unwrap(), bare);
        // A card of one frame says nothing of frames; one of two says so, and its shape.
        assert!(!json.contains("screen_frames"));
        assert_eq!(old.inputs.screen_frames, 1);
        let mut two = card.clone();
        two.set_screen_frames(2);
        two.validate().unwrap();
        assert_eq!(two.inputs.tensors[0].shape, [6, 72, 128]);
        assert_eq!(ModelCard::from_json(&two.to_json().unwrap()).unwrap(), two);
    }

    #[test]
    fn privileged_inputs_are_refused() {
        for name in ["depth", "labels", "automap"] {
            let mut c = card();
            c.inputs.tensors.push(TensorSpec {
                name: name.to_string(),
                shape: vec![1, 72, 128],
            });
            assert!(matches!(c.validate(), Err(Error::ForbiddenInput(n)) if n == name));
        }
    }

    #[test]
    fn departures_from_the_contract_are_refused() {
        let mut old = card();
        old.contract_version = 0;
        assert!(matches!(
            old.validate(),
            Err(Error::ContractVersion { found: 0, .. })
        ));

        let mut shape = card();
        shape.inputs.tensors[0].shape = vec![3, 120, 160];
        assert!(matches!(shape.validate(), Err(Error::BadCard(_))));

        let mut twice = card();
        twice.inputs.tensors.push(twice.inputs.tensors[1].clone());
        assert!(matches!(twice.validate(), Err(Error::BadCard(_))));

        let mut blind = card();
        blind.inputs.tensors.remove(0);
        assert!(matches!(blind.validate(), Err(Error::BadCard(_))));

        let mut format = card();
        format.inputs.screen_source.format = "RGBA32".to_string();
        assert!(matches!(format.validate(), Err(Error::BadCard(_))));

        for rows in [[60, 60], [24, 121], [96, 24]] {
            let mut band = card();
            band.inputs.screen_source.rows = Some(rows);
            assert!(
                matches!(band.validate(), Err(Error::BadCard(_))),
                "{rows:?}"
            );
        }

        let mut skip = card();
        skip.inputs.frame_skip = 0;
        assert!(matches!(skip.validate(), Err(Error::BadCard(_))));

        let mut stacked = card();
        stacked.inputs.screen_frames = 2;
        assert!(
            matches!(stacked.validate(), Err(Error::BadCard(_))),
            "two frames with a one-frame shape"
        );
        let mut three = card();
        three.set_screen_frames(3);
        assert!(matches!(three.validate(), Err(Error::BadCard(_))));

        let mut never = card();
        never.play.fire_after = 0;
        assert!(matches!(never.validate(), Err(Error::BadCard(_))));

        let mut workers = card();
        workers.workers.swap(0, 1);
        assert!(matches!(workers.validate(), Err(Error::BadCard(_))));

        let mut hud = card();
        hud.hud_variables.pop();
        assert!(matches!(hud.validate(), Err(Error::BadCard(_))));

        let mut actions = card();
        actions.action_space.sub_spaces[0].choices.clear();
        assert!(matches!(actions.validate(), Err(Error::EmptySubSpace(_))));
    }
}
