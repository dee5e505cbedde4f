//! The D2AH policy network in candle.
//!
//! Encoder f(s): conv 32 8x8/4, conv 64 4x4/2, conv 64 3x3/1 (ReLU) on the 3x72x128 screen
//! gives 64x5x12 feature maps. The mask net m(s) (conv 3x3 + ReLU, then a 1x1 conv and a
//! sigmoid) gives one [0,1] map of the same 5x12, and the rest of the policy sees
//! (1+m) ⊙ f (paper IV-B). Then dense 512 (ReLU) on the flattened maps, concatenated with a
//! HUD embedding (dense 64, ReLU), a dense trunk (ReLU), and linear heads. The projection
//! g_psi (paper Eq 4, 7) maps feature maps to feature maps; it is used in training only.
//! A policy may also have a column detector ([`ColumnDetector`]), a conv branch from the
//! screen whose output adds to the aux logits, and resource columns ([`ResourceHead`]): a
//! small head on the gated feature maps whose logits say which column holds the pickup
//! nearest the crosshair.
//!
//! Parameter names are the `VarBuilder` paths (`encoder.conv1.weight`, ...); checkpoints
//! and the exported ONNX initializers use the same names.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{bail, DType, Device, Shape, Tensor, Var};
use candle_nn::{Init, VarBuilder, VarMap};
use d2ah_agent::contract::{self, FineScreen};
use serde::{Deserialize, Serialize};

use crate::kernels::{self, Activation, ConvParams};
use d2ah_agent::rng::SplitMix64;

/// Safetensors metadata key holding the [`PolicyConfig`] JSON of a checkpoint.
pub const CONFIG_METADATA_KEY: &str = "d2ah.policy_config";

/// Channels of the encoder's last feature maps.
pub const FEATURE_CHANNELS: usize = 64;

/// Sizes and seed of a policy; stored in every checkpoint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// A: the sum of the action sub-space sizes (24 for the deathmatch space).
    pub action_total: usize,
    pub hud_dim: usize,
    /// Seed of the initial weights.
    pub seed: u64,
    pub screen_hidden: usize,
    pub hud_hidden: usize,
    pub trunk_hidden: usize,
    /// Channels of the mask net's hidden conv.
    pub mask_hidden: usize,
    /// Whether the aux head has the enemy-column heads after its flags
    /// (`contract::ENEMY_COLUMNS`); checkpoints from before them have not.
    #[serde(default)]
    pub enemy_columns: bool,
    /// Whether the policy has the column detector ([`ColumnDetector`]), whose logits add to
    /// the aux head's; checkpoints from before it have not.
    #[serde(default)]
    pub column_detector: bool,
    /// Channels of the column detector's wider convs (half as many in its first).
    #[serde(default = "default_detector_channels")]
    pub detector_channels: usize,
    /// Whether the policy has the resource columns (`contract::OUTPUT_RESOURCE_LOGITS`,
    /// [`ResourceHead`]); checkpoints from before them have not.
    #[serde(default)]
    pub resource_columns: bool,
    /// Decisions' frames the screen input stacks (`contract::screen_shape`); checkpoints
    /// from before session 29 see one.
    #[serde(default = "one_frame")]
    pub screen_frames: u32,
    /// The fine screen the column detector reads instead of the screen (`fine_screen`);
    /// checkpoints from before session 31 have none.
    #[serde(default)]
    pub fine: Option<FineInput>,
}

fn one_frame() -> u32 {
    1
}

/// A fine screen as a policy takes it: the card's view of it, and its per-sample shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FineInput {
    pub screen: FineScreen,
    pub shape: [usize; 3],
}

impl FineInput {
    /// The fine screen of a source `width` wide.
    pub fn of(screen: FineScreen, width: u32) -> FineInput {
        FineInput {
            screen,
            shape: screen.shape(width),
        }
    }
}

impl PolicyConfig {
    /// The default sizes for an action space of `action_total` logits.
    pub fn new(action_total: usize, seed: u64) -> Self {
        Self {
            action_total,
            hud_dim: contract::HUD_DIM,
            seed,
            screen_hidden: 512,
            hud_hidden: 64,
            trunk_hidden: 512,
            mask_hidden: 32,
            enemy_columns: true,
            column_detector: false,
            detector_channels: DETECTOR_CHANNELS,
            resource_columns: false,
            screen_frames: 1,
            fine: None,
        }
    }

    /// Channels of the screen input: three per frame.
    pub fn screen_channels(&self) -> usize {
        contract::screen_shape(self.screen_frames)[0]
    }
}

pub(crate) fn default_detector_channels() -> usize {
    DETECTOR_CHANNELS
}

/// Which implementation runs the layers: this crate's kernels, or candle's stock ops (the
/// benchmark's baseline and the tests' reference). Both compute the same function.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Kernels,
    Stock,
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {source}")]
    Safetensors {
        path: String,
        source: safetensors::SafeTensorError,
    },
    #[error("checkpoint {path} has no `{CONFIG_METADATA_KEY}` metadata")]
    MissingConfig { path: String },
    #[error("checkpoint {path}: bad policy config: {source}")]
    BadConfig {
        path: String,
        source: serde_json::Error,
    },
    #[error("checkpoint {path} lacks tensor `{name}`")]
    MissingTensor { path: String, name: String },
    #[error(
        "checkpoint {path}: tensor `{name}` has shape {found:?}, the policy wants {expected:?}"
    )]
    ShapeMismatch {
        path: String,
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("checkpoint {path}: tensor `{name}` is {found:?}, the policy wants f32")]
    WrongDType {
        path: String,
        name: String,
        found: DType,
    },
    #[error("checkpoint {path} has tensor `{name}`, which the policy does not")]
    UnexpectedTensor { path: String, name: String },
}

/// Everything one forward pass gives; shapes as in `contract`, plus the features.
#[derive(Debug, Clone)]
pub struct PolicyOutput {
    /// `[N, WORKER_COUNT]`
    pub option_logits: Tensor,
    /// `[N, WORKER_COUNT, A]`
    pub action_logits: Tensor,
    /// `[N, 1 + WORKER_COUNT]`
    pub values: Tensor,
    /// m(s), `[N, MASK_HEIGHT, MASK_WIDTH]` in [0, 1] (`unsqueeze(1)` to gate features).
    pub mask: Tensor,
    /// `[N, contract::aux_width(enemy_columns)]`
    pub aux_logits: Tensor,
    /// `[N, contract::RESOURCE_COLUMNS]`, with resource columns.
    pub resource_logits: Option<Tensor>,
    /// f(s), `[N, FEATURE_CHANNELS, MASK_HEIGHT, MASK_WIDTH]`, before the mask.
    pub features: Tensor,
}

/// A convolution with bias and activation.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    pub(crate) name: String,
    pub(crate) w: Tensor,
    pub(crate) b: Tensor,
    pub(crate) params: ConvParams,
    pub(crate) act: Activation,
}

/// A dense layer with bias and activation; weight `[out, in]`.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    pub(crate) name: String,
    pub(crate) w: Tensor,
    pub(crate) b: Tensor,
    pub(crate) act: Activation,
}

/// Uniform bound for a weight of fan-in `fan_in` feeding `act`: He for ReLU, LeCun
/// otherwise, times `gain` (small for the policy heads, so the first policy is near uniform).
fn init_bound(fan_in: usize, act: Activation, gain: f64) -> f64 {
    let var_scale = if act == Activation::Relu { 6.0 } else { 3.0 };
    gain * (var_scale / fan_in as f64).sqrt()
}

fn uniform(bound: f64) -> Init {
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

impl Conv {
    fn new(
        vb: &VarBuilder,
        (cin, cout, k): (usize, usize, usize),
        stride: usize,
        padding: usize,
        act: Activation,
    ) -> candle_core::Result<Self> {
        let bound = init_bound(cin * k * k, act, 1.0);
        Ok(Self {
            name: vb.prefix(),
            w: vb.get_with_hints((cout, cin, k, k), "weight", uniform(bound))?,
            b: vb.get_with_hints(cout, "bias", Init::Const(0.0))?,
            params: ConvParams { stride, padding },
            act,
        })
    }

    fn forward(&self, x: &Tensor, backend: Backend) -> candle_core::Result<Tensor> {
        match backend {
            Backend::Kernels => kernels::conv2d(x, &self.w, &self.b, self.params, self.act),
            Backend::Stock => kernels::stock::conv2d(x, &self.w, &self.b, self.params, self.act),
        }
    }
}

impl Dense {
    fn new(
        vb: &VarBuilder,
        (fan_in, out): (usize, usize),
        act: Activation,
        gain: f64,
    ) -> candle_core::Result<Self> {
        Ok(Self {
            name: vb.prefix(),
            w: vb.get_with_hints(
                (out, fan_in),
                "weight",
                uniform(init_bound(fan_in, act, gain)),
            )?,
            b: vb.get_with_hints(out, "bias", Init::Const(0.0))?,
            act,
        })
    }

    fn forward(&self, x: &Tensor, backend: Backend) -> candle_core::Result<Tensor> {
        match backend {
            Backend::Kernels => kernels::linear(x, &self.w, &self.b, self.act),
            Backend::Stock => kernels::stock::linear(x, &self.w, &self.b, self.act),
        }
    }
}

/// A `VarMap` backend whose fresh variables are drawn from a generator seeded by the
/// policy seed and the variable's name, so initial weights do not depend on creation order
/// (candle's own CPU init is not seedable).
struct SeededVars {
    map: VarMap,
    seed: u64,
}

impl candle_nn::var_builder::SimpleBackend for SeededVars {
    fn get(
        &self,
        s: Shape,
        name: &str,
        init: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut data = self.map.data().lock().expect("var map lock");
        if let Some(v) = data.get(name) {
            bail!(
                "parameter {name} created twice (shape {s:?}, existing {:?})",
                v.shape()
            )
        }
        let n = s.elem_count();
        let values = match init {
            Init::Const(c) => vec![c as f32; n],
            Init::Uniform { lo, up } => {
                let mut rng = SplitMix64::for_name(self.seed, name);
                (0..n)
                    .map(|_| lo as f32 + (up - lo) as f32 * rng.unit())
                    .collect()
            }
            Init::Randn { .. } | Init::Kaiming { .. } => {
                bail!("parameter {name}: only uniform and constant init are seeded")
            }
        };
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        let t = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        bail!("parameter {name} requested without a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .expect("var map lock")
            .contains_key(name)
    }
}

/// The policy and its training-only projection, with their variables.
pub struct Policy {
    config: PolicyConfig,
    varmap: VarMap,
    backend: Backend,
    pub(crate) encoder: [Conv; 3],
    pub(crate) mask_net: [Conv; 2],
    pub(crate) screen_fc: Dense,
    pub(crate) hud_fc: Dense,
    pub(crate) trunk: Dense,
    pub(crate) option_head: Dense,
    pub(crate) action_head: Dense,
    pub(crate) value_head: Dense,
    pub(crate) aux_head: Dense,
    pub(crate) detector: Option<ColumnDetector>,
    pub(crate) resource_head: Option<ResourceHead>,
    pub(crate) projection: [Conv; 2],
}

/// Where the column detector's variables sit (`detector.conv1.weight`, ...).
const DETECTOR_PATH: &str = "detector";
/// Where the resource columns' variables sit (`resource_head.hidden.weight`, ...).
pub(crate) const RESOURCE_HEAD_PATH: &str = "resource_head";
/// Units of the resource head's hidden layer.
pub const RESOURCE_HIDDEN: usize = 256;

/// The resource columns: a dense layer ([`RESOURCE_HIDDEN`], ReLU) on the flattened gated
/// feature maps (1+m)*f(s), which the mask net learnt to light where D(s) has pickups, then
/// a linear layer to the [`contract::RESOURCE_COLUMNS`] logits. The encoder's features are
/// fitted already, so the head learns from them in an epoch or two, where a conv branch of
/// its own from the screen (as [`ColumnDetector`]) learnt slowly from fresh weights. Its
/// output layer starts at zero, "none" in the columns' softmax.
pub(crate) struct ResourceHead {
    pub(crate) hidden: Dense,
    pub(crate) out: Dense,
}

impl ResourceHead {
    fn new(vb: &VarBuilder) -> candle_core::Result<Self> {
        let flat = FEATURE_CHANNELS * contract::MASK_HEIGHT * contract::MASK_WIDTH;
        Ok(Self {
            hidden: Dense::new(
                &vb.pp("hidden"),
                (flat, RESOURCE_HIDDEN),
                Activation::Relu,
                1.0,
            )?,
            out: Dense::new(
                &vb.pp("out"),
                (RESOURCE_HIDDEN, contract::RESOURCE_COLUMNS),
                Activation::Identity,
                0.0,
            )?,
        })
    }

    /// `[N, RESOURCE_COLUMNS]` logits from the flattened gated feature maps.
    fn forward(&self, gated_flat: &Tensor, backend: Backend) -> candle_core::Result<Tensor> {
        self.out
            .forward(&self.hidden.forward(gated_flat, backend)?, backend)
    }
}
/// The column detector's channels unless asked for more (every detector before session 21).
pub const DETECTOR_CHANNELS: usize = 32;
/// Cues the column detector pools over each screen column.
pub const DETECTOR_CUES: usize = 8;

/// A branch for enemies a few pixels large, from the screen itself: a 5x5 conv at stride 2
/// and a 3x3 at stride 2 keep a place every 4 screen pixels (18 x 32), with their own
/// filters rather than the encoder's, and no dense trunk between them and the columns; a
/// 3x3 and a 1x1 then give [`DETECTOR_CUES`] cues per place. Each cue's highest value down
/// every column, wherever the enemy stands, feeds a dense layer to the aux logits, which it
/// adds to. That dense layer starts at zero, so a policy given a detector starts as it was.
pub(crate) struct ColumnDetector {
    pub(crate) convs: [Conv; 4],
    pub(crate) mix: Dense,
}

impl ColumnDetector {
    /// A detector giving `width` logits from screens of `input_channels` x `input_width`.
    fn new(
        vb: &VarBuilder,
        width: usize,
        channels: usize,
        (input_channels, input_width): (usize, usize),
    ) -> candle_core::Result<Self> {
        let (relu, id) = (Activation::Relu, Activation::Identity);
        let c = channels;
        let convs = [
            Conv::new(&vb.pp("conv1"), (input_channels, c / 2, 5), 2, 2, relu)?,
            Conv::new(&vb.pp("conv2"), (c / 2, c, 3), 2, 1, relu)?,
            Conv::new(&vb.pp("conv3"), (c, c, 3), 1, 1, relu)?,
            Conv::new(&vb.pp("conv4"), (c, DETECTOR_CUES, 1), 1, 0, id)?,
        ];
        let pooled = DETECTOR_CUES * detector_width(input_width);
        let mix = Dense::new(&vb.pp("mix"), (pooled, width), id, 0.0)?;
        Ok(Self { convs, mix })
    }

    /// `[N, width]` logits from a screen batch (`[N, 3, 72, 128]` for one frame, or the
    /// fine screen's).
    fn forward(&self, screen: &Tensor, backend: Backend) -> candle_core::Result<Tensor> {
        let cues = self
            .convs
            .iter()
            .try_fold(screen.clone(), |x, conv| conv.forward(&x, backend))?;
        self.mix.forward(&cues.max(2)?.flatten_from(1)?, backend)
    }
}

/// Columns of the detector's maps from an input `width` pixels wide: one every 4 of them,
/// as its two strided convs leave.
pub fn detector_width(width: usize) -> usize {
    let strided = |w: usize, k: usize, pad: usize| (w + 2 * pad - k) / 2 + 1;
    strided(strided(width, 5, 2), 3, 1)
}

/// The aux head's weights as [`Policy::silence_aux_head`] found them.
#[derive(Debug)]
pub struct SilencedHead(Vec<(String, Tensor)>);

/// Which weights a forward pass will be trained through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fit {
    /// Every weight.
    All,
    /// The column detector alone: the rest of the aux logits is detached, so the backward
    /// pass runs through the detector only.
    DetectorOnly,
    /// The resource columns alone: the feature maps they read are detached.
    ResourcesOnly,
}

impl Policy {
    /// A freshly initialised policy (seeded by `config.seed`), on the kernels backend.
    pub fn new(config: PolicyConfig) -> candle_core::Result<Self> {
        if config.action_total == 0 || config.hud_dim == 0 {
            bail!("policy config needs action_total > 0 and hud_dim > 0: {config:?}")
        }
        let varmap = VarMap::new();
        let backend = SeededVars {
            map: varmap.clone(),
            seed: config.seed,
        };
        let vb = VarBuilder::from_backend(Box::new(backend), DType::F32, Device::Cpu);
        let (relu, id, sig) = (Activation::Relu, Activation::Identity, Activation::Sigmoid);
        let c = FEATURE_CHANNELS;
        let enc = vb.pp("encoder");
        let encoder = [
            Conv::new(
                &enc.pp("conv1"),
                (config.screen_channels(), 32, 8),
                4,
                0,
                relu,
            )?,
            Conv::new(&enc.pp("conv2"), (32, 64, 4), 2, 0, relu)?,
            Conv::new(&enc.pp("conv3"), (64, c, 3), 1, 0, relu)?,
        ];
        let mvb = vb.pp("mask");
        let mask_net = [
            Conv::new(&mvb.pp("conv1"), (c, config.mask_hidden, 3), 1, 1, relu)?,
            Conv::new(&mvb.pp("conv2"), (config.mask_hidden, 1, 1), 1, 0, sig)?,
        ];
        let flat = c * contract::MASK_HEIGHT * contract::MASK_WIDTH;
        let tvb = vb.pp("torso");
        let screen_fc = Dense::new(&tvb.pp("screen"), (flat, config.screen_hidden), relu, 1.0)?;
        let hud_fc = Dense::new(
            &tvb.pp("hud"),
            (config.hud_dim, config.hud_hidden),
            relu,
            1.0,
        )?;
        let joined = config.screen_hidden + config.hud_hidden;
        let trunk = Dense::new(&tvb.pp("trunk"), (joined, config.trunk_hidden), relu, 1.0)?;
        let hvb = vb.pp("heads");
        let t = config.trunk_hidden;
        let workers = contract::WORKER_COUNT;
        let option_head = Dense::new(&hvb.pp("option"), (t, workers), id, 0.01)?;
        let action_head = Dense::new(
            &hvb.pp("action"),
            (t, workers * config.action_total),
            id,
            0.01,
        )?;
        let value_head = Dense::new(&hvb.pp("value"), (t, 1 + workers), id, 1.0)?;
        let aux_width = contract::aux_width(config.enemy_columns);
        let aux_head = Dense::new(&hvb.pp("aux"), (t, aux_width), id, 1.0)?;
        let detector = config
            .column_detector
            .then(|| {
                ColumnDetector::new(
                    &vb.pp(DETECTOR_PATH),
                    aux_width,
                    config.detector_channels,
                    match config.fine {
                        Some(fine) => (fine.shape[0], fine.shape[2]),
                        None => (config.screen_channels(), contract::SCREEN_WIDTH),
                    },
                )
            })
            .transpose()?;
        let resource_head = config
            .resource_columns
            .then(|| ResourceHead::new(&vb.pp(RESOURCE_HEAD_PATH)))
            .transpose()?;
        let pvb = vb.pp("projection");
        let projection = [
            Conv::new(&pvb.pp("conv1"), (c, c, 3), 1, 1, relu)?,
            Conv::new(&pvb.pp("conv2"), (c, c, 3), 1, 1, id)?,
        ];
        Ok(Self {
            config,
            varmap,
            backend: Backend::Kernels,
            encoder,
            mask_net,
            screen_fc,
            hud_fc,
            trunk,
            option_head,
            action_head,
            value_head,
            aux_head,
            detector,
            resource_head,
            projection,
        })
    }

    /// This policy with a fresh column detector of `channels` added (seeded by its seed):
    /// every weight it had is copied, and the detector's output starts at zero, so it
    /// computes the same.
    pub fn with_column_detector(&self, channels: usize) -> Result<Policy, PolicyError> {
        self.grown(PolicyConfig {
            column_detector: true,
            detector_channels: channels,
            ..self.config.clone()
        })
    }

    /// This policy with a fresh column detector of `channels` that reads the fine screen
    /// `fine` added, as [`with_column_detector`](Self::with_column_detector) adds one that
    /// reads the screen.
    pub fn with_fine_detector(
        &self,
        channels: usize,
        fine: FineInput,
    ) -> Result<Policy, PolicyError> {
        if self.config.column_detector || self.config.screen_frames != 1 {
            return Err(candle_core::Error::Msg(
                "a fine detector goes only to a one-frame policy without a column detector".into(),
            )
            .into());
        }
        self.grown(PolicyConfig {
            column_detector: true,
            detector_channels: channels,
            fine: Some(fine),
            ..self.config.clone()
        })
    }

    /// Silences the aux head's own logits (its weights and bias set to zero), so that a
    /// column detector alone gives the aux logits: what it sees by itself, once fitted
    /// with [`Fit::DetectorOnly`], which leaves the head at zero. Returns what the head
    /// held, for [`restore_aux_head`](Self::restore_aux_head).
    pub fn silence_aux_head(&self) -> Result<SilencedHead, PolicyError> {
        if !self.config.column_detector {
            return Err(candle_core::Error::Msg(
                "without a column detector, a silent aux head would leave no aux logits".into(),
            )
            .into());
        }
        let mut held = Vec::new();
        for (name, var) in self.named_vars() {
            if name == "heads.aux.weight" || name == "heads.aux.bias" {
                held.push((name, var.as_tensor().copy()?));
                var.set(&var.as_tensor().zeros_like()?)?;
            }
        }
        Ok(SilencedHead(held))
    }

    /// Gives the aux head back what [`silence_aux_head`](Self::silence_aux_head) took, so
    /// the aux logits are the head's and the detector's summed again: two detectors fitted
    /// apart, read together.
    pub fn restore_aux_head(&self, held: SilencedHead) -> Result<(), PolicyError> {
        let vars: HashMap<String, Var> = self.named_vars().into_iter().collect();
        for (name, tensor) in held.0 {
            vars[&name].set(&tensor)?;
        }
        Ok(())
    }

    /// This policy with fresh resource columns added (seeded by its seed): every weight it
    /// had is copied, so its other outputs are the same; the new logits start at zero, which
    /// is "none" in their softmax.
    pub fn with_resource_columns(&self) -> Result<Policy, PolicyError> {
        self.grown(PolicyConfig {
            resource_columns: true,
            ..self.config.clone()
        })
    }

    /// This one-frame policy made to see `frames` decisions' frames: the filters that read
    /// the screen (the encoder's first conv, and the detector's if it has one) get zero
    /// weights for the frames before, and every other weight is copied, so it computes the
    /// same until training finds a use for them.
    pub fn with_screen_frames(&self, frames: u32) -> Result<Policy, PolicyError> {
        if self.config.screen_frames != 1 {
            return Err(candle_core::Error::Msg(format!(
                "the policy sees {} frames already; only a one-frame policy is grown",
                self.config.screen_frames
            ))
            .into());
        }
        if self.config.fine.is_some() {
            return Err(candle_core::Error::Msg(
                "the policy reads a fine screen, which goes beside one frame only".into(),
            )
            .into());
        }
        self.grown(PolicyConfig {
            screen_frames: frames,
            ..self.config.clone()
        })
    }

    /// A policy of `config`, a superset of this one's parts, with this one's weights; a
    /// screen filter of more channels keeps this one's in its first channels and zeros in
    /// the rest.
    fn grown(&self, config: PolicyConfig) -> Result<Policy, PolicyError> {
        let policy = Policy::new(config)?;
        let mut tensors: HashMap<String, Tensor> = policy
            .named_vars()
            .into_iter()
            .map(|(name, var)| var.as_tensor().copy().map(|t| (name, t)))
            .collect::<candle_core::Result<_>>()?;
        for (name, var) in self.named_vars() {
            let mine = var.as_tensor();
            let theirs = &tensors[&name];
            let tensor = if mine.rank() == 4 && mine.dim(1)? < theirs.dim(1)? {
                let extra = theirs.dim(1)? - mine.dim(1)?;
                let (out, _, kh, kw) = mine.dims4()?;
                let zeros = Tensor::zeros((out, extra, kh, kw), DType::F32, &Device::Cpu)?;
                Tensor::cat(&[mine, &zeros], 1)?
            } else {
                mine.clone()
            };
            tensors.insert(name, tensor);
        }
        policy.set_tensors("the policy before it grew", tensors)?;
        Ok(policy)
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    pub fn set_backend(&mut self, backend: Backend) {
        self.backend = backend;
    }

    /// Every variable with its name, sorted by name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("var map lock");
        let mut vars: Vec<(String, Var)> =
            data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Every variable, sorted by name.
    pub fn vars(&self) -> Vec<Var> {
        self.named_vars().into_iter().map(|(_, v)| v).collect()
    }

    /// The variables `fit` trains, sorted by name: all of them, or a detector's alone (none
    /// without one).
    pub fn fitted_vars(&self, fit: Fit) -> Vec<Var> {
        let under = match fit {
            Fit::All => return self.vars(),
            Fit::DetectorOnly => DETECTOR_PATH,
            Fit::ResourcesOnly => RESOURCE_HEAD_PATH,
        };
        self.named_vars()
            .into_iter()
            .filter(|(name, _)| name.starts_with(&format!("{under}.")))
            .map(|(_, v)| v)
            .collect()
    }

    /// f(s): the encoder's feature maps of a screen batch (`[N, 3, 72, 128]` for one frame,
    /// three more channels for each frame before).
    pub fn features(&self, screen: &Tensor) -> candle_core::Result<Tensor> {
        let want = contract::screen_shape(self.config.screen_frames);
        if screen.rank() != 4 || screen.dims()[1..] != want {
            bail!("screen must be [N, {want:?}], got {:?}", screen.dims())
        }
        self.encoder
            .iter()
            .try_fold(screen.clone(), |x, conv| conv.forward(&x, self.backend))
    }

    /// m(s) from f(s): `[N, 1, MASK_HEIGHT, MASK_WIDTH]` in [0, 1].
    pub fn mask(&self, features: &Tensor) -> candle_core::Result<Tensor> {
        self.mask_net
            .iter()
            .try_fold(features.clone(), |x, conv| conv.forward(&x, self.backend))
    }

    /// g_psi: feature maps to feature maps of the same shape (training only).
    pub fn project(&self, feature_maps: &Tensor) -> candle_core::Result<Tensor> {
        self.projection
            .iter()
            .try_fold(feature_maps.clone(), |x, conv| {
                conv.forward(&x, self.backend)
            })
    }

    /// A forward pass of a policy without a fine screen.
    pub fn forward(&self, screen: &Tensor, hud: &Tensor) -> candle_core::Result<PolicyOutput> {
        self.forward_for(screen, None, hud, Fit::All)
    }

    /// [`forward`](Self::forward) with the fine screen batch of a policy that reads one,
    /// and the graph cut for what `fit` trains.
    pub fn forward_for(
        &self,
        screen: &Tensor,
        fine: Option<&Tensor>,
        hud: &Tensor,
        fit: Fit,
    ) -> candle_core::Result<PolicyOutput> {
        let n = screen.dim(0)?;
        if hud.dims() != [n, self.config.hud_dim] {
            bail!(
                "hud must be [{n}, {}], got {:?}",
                self.config.hud_dim,
                hud.dims()
            )
        }
        let detector_input = match (self.config.fine, fine) {
            (None, None) => screen,
            (Some(want), Some(fine)) if fine.dims() == [[n].as_slice(), &want.shape].concat() => {
                fine
            }
            (Some(want), Some(fine)) => bail!(
                "the fine screen must be [{n}, {:?}], got {:?}",
                want.shape,
                fine.dims()
            ),
            (Some(want), None) => bail!(
                "the policy reads a fine screen ({}), and none was given",
                want.screen
            ),
            (None, Some(_)) => bail!("a fine screen for a policy without one"),
        };
        let features = self.features(screen)?;
        let mask = self.mask(&features)?;
        let gated = match self.backend {
            Backend::Kernels => kernels::mask_gate(&features, &mask)?,
            Backend::Stock => kernels::stock::mask_gate(&features, &mask)?,
        };
        let b = self.backend;
        let gated_flat = gated.flatten_from(1)?;
        let s = self.screen_fc.forward(&gated_flat, b)?;
        let h = self.hud_fc.forward(hud, b)?;
        let t = self.trunk.forward(&Tensor::cat(&[s, h], 1)?, b)?;
        let shape = (n, contract::WORKER_COUNT, self.config.action_total);
        let mut aux_logits = self.aux_head.forward(&t, b)?;
        if let Some(detector) = &self.detector {
            let dense = match fit {
                Fit::DetectorOnly => aux_logits.detach(),
                Fit::All | Fit::ResourcesOnly => aux_logits,
            };
            aux_logits = (dense + detector.forward(detector_input, b)?)?;
        }
        let resource_logits = match (&self.resource_head, fit) {
            (None, _) => None,
            (Some(head), Fit::ResourcesOnly) => Some(head.forward(&gated_flat.detach(), b)?),
            (Some(head), _) => Some(head.forward(&gated_flat, b)?),
        };
        Ok(PolicyOutput {
            option_logits: self.option_head.forward(&t, b)?,
            action_logits: self.action_head.forward(&t, b)?.reshape(shape)?,
            values: self.value_head.forward(&t, b)?,
            mask: mask.squeeze(1)?,
            aux_logits,
            resource_logits,
            features,
        })
    }

    /// Writes every variable, and the config as metadata, to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let p = path.display().to_string();
        let vars = self.named_vars();
        let tensors: Vec<(String, Tensor)> = vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let config =
            serde_json::to_string(&self.config).map_err(|source| PolicyError::BadConfig {
                path: p.clone(),
                source,
            })?;
        let meta = HashMap::from([(CONFIG_METADATA_KEY.to_string(), config)]);
        safetensors::serialize_to_file(tensors, Some(meta), path)
            .map_err(|source| PolicyError::Safetensors { path: p, source })
    }

    /// A policy built from a checkpoint's config and loaded with its weights.
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let p = path.display().to_string();
        let data = std::fs::read(path).map_err(|source| PolicyError::Io {
            path: p.clone(),
            source,
        })?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&data).map_err(|source| {
            PolicyError::Safetensors {
                path: p.clone(),
                source,
            }
        })?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(CONFIG_METADATA_KEY))
            .ok_or_else(|| PolicyError::MissingConfig { path: p.clone() })?;
        let config = serde_json::from_str(json).map_err(|source| PolicyError::BadConfig {
            path: p.clone(),
            source,
        })?;
        let policy = Self::new(config)?;
        policy.set_weights(&p, &data)?;
        Ok(policy)
    }

    /// Replaces every variable with the checkpoint's tensor of the same name; the file must
    /// hold exactly this policy's tensors, with the same shapes.
    pub fn load_weights(&self, path: &Path) -> Result<(), PolicyError> {
        let p = path.display().to_string();
        let data = std::fs::read(path).map_err(|source| PolicyError::Io {
            path: p.clone(),
            source,
        })?;
        self.set_weights(&p, &data)
    }

    fn set_weights(&self, path: &str, data: &[u8]) -> Result<(), PolicyError> {
        let tensors = candle_core::safetensors::load_buffer(data, &Device::Cpu)?;
        self.set_tensors(path, tensors)
    }

    /// Replaces every variable with `other`'s of the same name (a policy imported from an
    /// exported model, say); `source` names where `other` came from in errors.
    pub fn copy_weights_from(&self, source: &str, other: &Policy) -> Result<(), PolicyError> {
        let tensors = other
            .named_vars()
            .into_iter()
            .map(|(name, var)| (name, var.as_tensor().clone()))
            .collect();
        self.set_tensors(source, tensors)
    }

    /// Replaces every variable with the tensor of the same name in `tensors`, which must hold
    /// exactly this policy's, with the same shapes; `path` names their source in errors.
    pub(crate) fn set_tensors(
        &self,
        path: &str,
        mut tensors: HashMap<String, Tensor>,
    ) -> Result<(), PolicyError> {
        let vars = self.named_vars();
        // Check everything before writing anything, so a bad file leaves the policy as it was.
        for (name, var) in &vars {
            let path = path.to_string();
            let t = tensors
                .get(name)
                .ok_or_else(|| PolicyError::MissingTensor {
                    path: path.clone(),
                    name: name.clone(),
                })?;
            if t.dims() != var.dims() {
                return Err(PolicyError::ShapeMismatch {
                    path,
                    name: name.clone(),
                    expected: var.dims().to_vec(),
                    found: t.dims().to_vec(),
                });
            }
            if t.dtype() != DType::F32 {
                return Err(PolicyError::WrongDType {
                    path,
                    name: name.clone(),
                    found: t.dtype(),
                });
            }
        }
        let mut extra: Vec<&String> = tensors
            .keys()
            .filter(|k| !vars.iter().any(|(n, _)| n == *k))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(PolicyError::UnexpectedTensor {
                path: path.to_string(),
                name: name.to_string(),
            });
        }
        for (name, var) in &vars {
            var.set(&tensors.remove(name).expect("checked above"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::{sample_inputs, with_live_detectors};

    /// The gradients of the sum of `t`'s squares.
    fn squares_backward(t: &Tensor) -> candle_core::backprop::GradStore {
        t.sqr().unwrap().sum_all().unwrap().backward().unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let d = (a - b).unwrap().abs().unwrap().flatten_all().unwrap();
        d.max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn shapes_follow_the_contract() {
        let policy = Policy::new(PolicyConfig::new(24, 1)).unwrap();
        let (screen, hud) = sample_inputs(3, contract::HUD_DIM, 2).unwrap();
        let out = policy.forward(&screen, &hud).unwrap();
        let (h, w) = (contract::MASK_HEIGHT, contract::MASK_WIDTH);
        assert_eq!(out.option_logits.dims(), [3, contract::WORKER_COUNT]);
        assert_eq!(out.action_logits.dims(), [3, contract::WORKER_COUNT, 24]);
        assert_eq!(out.values.dims(), [3, 1 + contract::WORKER_COUNT]);
        assert_eq!(out.mask.dims(), [3, h, w]);
        let aux = contract::AUX_COUNT + contract::ENEMY_COLUMNS;
        assert_eq!(out.aux_logits.dims(), [3, aux]);
        assert_eq!(out.features.dims(), [3, FEATURE_CHANNELS, h, w]);
        assert_eq!(
            policy.project(&out.features).unwrap().dims(),
            out.features.dims()
        );
        let m = out.mask.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(m.iter().all(|&x| (0.0..=1.0).contains(&x)));
        assert!(policy
            .forward(&screen, &hud.narrow(1, 0, 4).unwrap())
            .is_err());
    }

    #[test]
    fn names_and_seeding() {
        let a = Policy::new(PolicyConfig::new(6, 7)).unwrap();
        let names: Vec<String> = a.named_vars().into_iter().map(|(n, _)| n).collect();
        for want in [
            "encoder.conv1.weight",
            "encoder.conv3.bias",
            "mask.conv2.weight",
            "torso.screen.weight",
            "torso.hud.bias",
            "torso.trunk.weight",
            "heads.option.weight",
            "heads.action.weight",
            "heads.value.bias",
            "heads.aux.weight",
            "projection.conv2.weight",
        ] {
            assert!(
                names.iter().any(|n| n == want),
                "{want} missing from {names:?}"
            );
        }
        assert_eq!(names.len(), 2 * (3 + 2 + 3 + 4 + 2));
        let b = Policy::new(PolicyConfig::new(6, 7)).unwrap();
        let c = Policy::new(PolicyConfig::new(6, 8)).unwrap();
        let w = |p: &Policy| p.encoder[0].w.clone();
        assert_eq!(max_diff(&w(&a), &w(&b)), 0.0);
        assert!(max_diff(&w(&a), &w(&c)) > 0.0);
    }

    #[test]
    fn a_policy_grown_to_two_frames_starts_as_it_was_and_learns_from_the_frame_before() {
        let one = Policy::new(PolicyConfig::new(24, 3))
            .unwrap()
            .with_column_detector(DETECTOR_CHANNELS)
            .unwrap();
        let two = one.with_screen_frames(2).unwrap();
        assert_eq!(two.config().screen_frames, 2);
        assert_eq!(two.encoder[0].w.dims(), [32, 6, 8, 8]);
        let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 5).unwrap();
        let (before, _) = sample_inputs(2, contract::HUD_DIM, 6).unwrap();
        let stacked = Tensor::cat(&[&screen, &before], 1).unwrap();
        let (a, b) = (
            one.forward(&screen, &hud).unwrap(),
            two.forward(&stacked, &hud).unwrap(),
        );
        // The frame before does not count until training finds a use for it.
        assert!(max_diff(&a.aux_logits, &b.aux_logits) < 1e-5);
        assert!(max_diff(&a.action_logits, &b.action_logits) < 1e-5);
        // One frame is not what the grown policy reads, and it grows only once.
        assert!(two.forward(&screen, &hud).is_err());
        assert!(two.with_screen_frames(2).is_err());
        // Its zero weights for the frame before get a gradient.
        let grads = squares_backward(&b.aux_logits);
        let g = grads.get(&two.encoder[0].w).unwrap();
        let later = g.narrow(1, 3, 3).unwrap().abs().unwrap().sum_all().unwrap();
        assert!(later.to_scalar::<f32>().unwrap() > 0.0);
    }

    /// The kernels backend computes the same outputs and gradients as candle's stock ops.
    #[test]
    fn a_column_detector_starts_as_the_policy_was_and_fits_alone() {
        let policy = Policy::new(PolicyConfig::new(24, 3)).unwrap();
        let with = policy.with_column_detector(DETECTOR_CHANNELS).unwrap();
        assert!(with.config().column_detector && !policy.config().column_detector);
        let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 5).unwrap();
        let (a, b) = (
            policy.forward(&screen, &hud).unwrap(),
            with.forward(&screen, &hud).unwrap(),
        );
        assert_eq!(max_diff(&a.aux_logits, &b.aux_logits), 0.0);
        assert_eq!(max_diff(&a.action_logits, &b.action_logits), 0.0);

        let live = with_live_detectors(PolicyConfig::new(24, 3), 1).unwrap();
        let out = live
            .forward_for(&screen, None, &hud, Fit::DetectorOnly)
            .unwrap();
        assert!(max_diff(&out.aux_logits, &a.aux_logits) > 0.0);
        assert_eq!(max_diff(&out.option_logits, &a.option_logits), 0.0);
        let grads = squares_backward(&out.aux_logits);
        let detector: Vec<String> = live
            .named_vars()
            .into_iter()
            .filter(|(_, v)| {
                live.fitted_vars(Fit::DetectorOnly)
                    .iter()
                    .any(|d| d.as_tensor().id() == v.as_tensor().id())
            })
            .map(|(n, _)| n)
            .collect();
        assert_eq!(detector.len(), 2 * 5, "{detector:?}");
        for (name, var) in live.named_vars() {
            let grad = grads.get(var.as_tensor());
            if detector.contains(&name) {
                let g = grad.unwrap_or_else(|| panic!("no gradient for {name}"));
                assert!(
                    g.abs()
                        .unwrap()
                        .sum_all()
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap()
                        > 0.0,
                    "{name}"
                );
            } else {
                assert!(grad.is_none(), "{name} would train with the detector alone");
            }
        }
    }

    #[test]
    fn a_silenced_aux_head_leaves_the_aux_logits_to_the_detector_alone_until_restored() {
        let plain = Policy::new(PolicyConfig::new(24, 3)).unwrap();
        assert!(plain.silence_aux_head().is_err());
        let live = with_live_detectors(PolicyConfig::new(24, 3), 1).unwrap();
        let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 5).unwrap();
        let before = live.forward(&screen, &hud).unwrap();
        let held = live.silence_aux_head().unwrap();
        let after = live.forward(&screen, &hud).unwrap();
        let detector = live.detector.as_ref().unwrap();
        let alone = detector.forward(&screen, live.backend()).unwrap();
        assert_eq!(max_diff(&after.aux_logits, &alone), 0.0);
        assert!(max_diff(&before.aux_logits, &after.aux_logits) > 0.0);
        // Nothing else moves.
        assert_eq!(max_diff(&before.option_logits, &after.option_logits), 0.0);
        assert_eq!(max_diff(&before.action_logits, &after.action_logits), 0.0);
        live.restore_aux_head(held).unwrap();
        let restored = live.forward(&screen, &hud).unwrap();
        assert_eq!(max_diff(&before.aux_logits, &restored.aux_logits), 0.0);
    }

    #[test]
    fn a_fine_detector_reads_the_fine_screen_and_starts_as_the_policy_was() {
        assert_eq!(detector_width(contract::SCREEN_WIDTH), 32);
        assert_eq!(detector_width(320), 80);
        let policy = Policy::new(PolicyConfig::new(24, 3)).unwrap();
        let fine = FineInput::of(
            FineScreen {
                scale: 2,
                rows: [56, 64],
            },
            160,
        );
        assert_eq!(fine.shape, [3, 16, 320]);
        let with = policy.with_fine_detector(16, fine).unwrap();
        assert_eq!(with.config().fine, Some(fine));
        let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 5).unwrap();
        let mut rng = SplitMix64::new(9);
        let fine_batch = Tensor::from_vec(
            rng.fill_symmetric(2 * 3 * 16 * 320, 1.0),
            (2, 3, 16, 320),
            &Device::Cpu,
        )
        .unwrap();
        let (a, b) = (
            policy.forward(&screen, &hud).unwrap(),
            with.forward_for(&screen, Some(&fine_batch), &hud, Fit::All)
                .unwrap(),
        );
        assert_eq!(max_diff(&a.aux_logits, &b.aux_logits), 0.0);
        // It needs the fine screen, of its shape; a policy without one takes none.
        assert!(with.forward(&screen, &hud).is_err());
        assert!(with
            .forward_for(&screen, Some(&screen), &hud, Fit::All)
            .is_err());
        assert!(policy
            .forward_for(&screen, Some(&fine_batch), &hud, Fit::All)
            .is_err());
        assert!(with.with_fine_detector(16, fine).is_err());
        // Once its output is live, the aux logits follow the fine screen alone.
        for (name, var) in with.named_vars() {
            if name == "detector.mix.weight" {
                let n = var.elem_count();
                var.set(
                    &Tensor::from_vec(rng.fill_symmetric(n, 0.1), var.dims(), &Device::Cpu)
                        .unwrap(),
                )
                .unwrap();
            }
        }
        let dimmer = (&fine_batch * 0.5).unwrap();
        let (c, d) = (
            with.forward_for(&screen, Some(&fine_batch), &hud, Fit::DetectorOnly)
                .unwrap(),
            with.forward_for(&screen, Some(&dimmer), &hud, Fit::DetectorOnly)
                .unwrap(),
        );
        assert!(max_diff(&c.aux_logits, &d.aux_logits) > 0.0);
        assert_eq!(max_diff(&c.option_logits, &d.option_logits), 0.0);
        assert_eq!(max_diff(&c.option_logits, &a.option_logits), 0.0);
    }

    #[test]
    fn resource_columns_start_at_none_and_fit_alone() {
        let policy = Policy::new(PolicyConfig::new(24, 3)).unwrap();
        let with = policy.with_resource_columns().unwrap();
        let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 5).unwrap();
        let (a, b) = (
            policy.forward(&screen, &hud).unwrap(),
            with.forward(&screen, &hud).unwrap(),
        );
        assert!(a.resource_logits.is_none());
        assert_eq!(max_diff(&a.aux_logits, &b.aux_logits), 0.0);
        assert_eq!(max_diff(&a.action_logits, &b.action_logits), 0.0);
        let fresh = b.resource_logits.unwrap();
        assert_eq!(fresh.dims(), [2, contract::RESOURCE_COLUMNS]);
        assert_eq!(
            fresh
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap(),
            0.0
        );

        let live = with_live_detectors(PolicyConfig::new(24, 3), 1).unwrap();
        let out = live
            .forward_for(&screen, None, &hud, Fit::ResourcesOnly)
            .unwrap();
        let loss = out
            .resource_logits
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        let fitted = live.fitted_vars(Fit::ResourcesOnly);
        assert_eq!(fitted.len(), 2 * 2);
        for (name, var) in live.named_vars() {
            let trains = fitted
                .iter()
                .any(|f| f.as_tensor().id() == var.as_tensor().id());
            assert_eq!(
                grads.get(var.as_tensor()).is_some(),
                trains,
                "{name}: a gradient exactly where the resource columns are"
            );
            assert_eq!(trains, name.starts_with("resource_head."), "{name}");
        }
    }

    #[test]
    fn kernels_backend_matches_stock() {
        let mut policy = with_live_detectors(PolicyConfig::new(10, 3), 2).unwrap();
        let (screen, hud) = sample_inputs(4, contract::HUD_DIM, 4).unwrap();
        let mut run = |backend| {
            policy.set_backend(backend);
            let out = policy.forward(&screen, &hud).unwrap();
            let proj = policy.project(&out.features).unwrap();
            let mut loss = proj.sqr().unwrap().mean_all().unwrap();
            for (i, t) in [
                &out.option_logits,
                &out.action_logits,
                &out.values,
                &out.mask,
                &out.aux_logits,
                out.resource_logits.as_ref().unwrap(),
            ]
            .into_iter()
            .enumerate()
            {
                let term = (t.sqr().unwrap().mean_all().unwrap() * (i + 1) as f64).unwrap();
                loss = (loss + term).unwrap();
            }
            let grads = loss.backward().unwrap();
            let g: Vec<Tensor> = policy
                .vars()
                .iter()
                .map(|v| grads.get(v.as_tensor()).unwrap().clone())
                .collect();
            (out, g)
        };
        let (ours, g1) = run(Backend::Kernels);
        let (stock, g2) = run(Backend::Stock);
        for (a, b) in [
            (&ours.option_logits, &stock.option_logits),
            (&ours.action_logits, &stock.action_logits),
            (&ours.values, &stock.values),
            (&ours.mask, &stock.mask),
            (&ours.aux_logits, &stock.aux_logits),
            (
                ours.resource_logits.as_ref().unwrap(),
                stock.resource_logits.as_ref().unwrap(),
            ),
            (&ours.features, &stock.features),
        ] {
            assert!(max_diff(a, b) < 1e-5);
        }
        for (a, b) in g1.iter().zip(&g2) {
            let scale = b
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(max_diff(a, b) <= 1e-4 * scale.max(1e-3), "{:?}", a.dims());
        }
    }

    #[test]
    fn checkpoint_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.safetensors");
        let a = Policy::new(PolicyConfig::new(5, 11)).unwrap();
        a.save(&path).unwrap();
        let b = Policy::load(&path).unwrap();
        assert_eq!(b.config(), a.config());
        for ((na, va), (nb, vb)) in a.named_vars().iter().zip(b.named_vars().iter()) {
            assert_eq!(na, nb);
            assert_eq!(max_diff(va.as_tensor(), vb.as_tensor()), 0.0);
        }

        // A differently seeded policy takes the weights.
        let c = Policy::new(PolicyConfig::new(5, 12)).unwrap();
        c.load_weights(&path).unwrap();
        assert_eq!(max_diff(&c.encoder[0].w, &a.encoder[0].w), 0.0);

        // Wrong shape: a policy with another action total.
        let d = Policy::new(PolicyConfig::new(6, 12)).unwrap();
        let err = d.load_weights(&path).unwrap_err();
        assert!(
            matches!(&err, PolicyError::ShapeMismatch { name, .. } if name == "heads.action.bias"),
            "{err}"
        );
        assert!(err.to_string().contains("heads.action"), "{err}");

        // Missing tensor.
        let partial = dir.path().join("partial.safetensors");
        let tensors: Vec<(String, Tensor)> = a
            .named_vars()
            .into_iter()
            .filter(|(n, _)| n != "torso.hud.weight")
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect();
        candle_core::safetensors::save(&tensors.into_iter().collect::<HashMap<_, _>>(), &partial)
            .unwrap();
        let err = c.load_weights(&partial).unwrap_err();
        assert!(
            matches!(&err, PolicyError::MissingTensor { name, .. } if name == "torso.hud.weight"),
            "{err}"
        );
        // ...and no config metadata.
        assert!(matches!(
            Policy::load(&partial),
            Err(PolicyError::MissingConfig { .. })
        ));
        // A failed load leaves the weights as they were.
        let fresh = Policy::new(PolicyConfig::new(6, 12)).unwrap();
        assert_eq!(max_diff(&d.encoder[0].w, &fresh.encoder[0].w), 0.0);
    }
}
