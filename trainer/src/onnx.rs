//! ONNX export of a [`Policy`] to the model contract, from the protobuf types tract-onnx
//! exposes (no protoc, no Python).
//!
//! The graph is laid out for tract's speed (see the measured facts): Conv nodes carry
//! their bias; the mask's 1x1 conv is exported with its one filter replicated to all 64
//! feature channels, so (1+m)⊙f is a scalar Add and a same-shape Mul instead of a
//! channel-broadcast Mul; the `mask` output is channel 0 of that map. Dense layers are
//! Gemm(transB=1) on candle's `[out, in]` weights. The projection g_psi is training-only and
//! not exported. A column detector is its convs from the screen, a ReduceMax down the rows,
//! a Gemm, and an Add onto the aux head's Gemm; the outputs stay the contract's. A detector
//! that reads the fine screen takes the optional `fine_screen` input instead. Resource
//! columns are two Gemms on the flattened gated maps, the optional `resource_logits`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;
use d2ah_agent::contract;
use prost::Message;
use tract_onnx::pb::{
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto, type_proto,
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

use crate::kernels::Activation;
use crate::policy::{
    Conv, Dense, FineInput, Policy, PolicyConfig, FEATURE_CHANNELS, RESOURCE_HEAD_PATH,
};

/// Default-domain opset of exported models.
pub const OPSET_VERSION: i64 = 17;
/// The IR version that goes with opset 17.
pub const IR_VERSION: i64 = 8;
/// Name of the symbolic batch dimension of every input and output.
pub const BATCH_DIM: &str = "N";

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("model card is not valid JSON: {0}")]
    Card(serde_json::Error),
    #[error("the contract fixes hud at {want} values; this policy takes {found}")]
    HudDim { found: usize, want: usize },
    #[error("{0}")]
    FineCard(String),
    #[error(
        "the policy reads a fine screen of {policy:?} per sample, the card's source gives {card:?}"
    )]
    FineShape {
        policy: [usize; 3],
        card: Option<[usize; 3]>,
    },
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not an ONNX model: {source}")]
    NotOnnx {
        path: String,
        source: prost::DecodeError,
    },
    #[error("{path} has no model card ({key} metadata): not a D2AH policy")]
    NoCard { path: String, key: &'static str },
    #[error("{path} lacks the weight `{name}`: not a model this trainer exported")]
    MissingWeight { path: String, name: String },
    #[error(transparent)]
    Weights(#[from] crate::policy::PolicyError),
    #[error("the model card of {path}: {source}")]
    BadCard {
        path: String,
        source: d2ah_agent::Error,
    },
}

/// A minimal model card for a policy when no real one is given.
pub fn minimal_card(config: &PolicyConfig) -> String {
    serde_json::json!({
        "contract_version": contract::CONTRACT_VERSION,
        "action_total": config.action_total,
        "hud_dim": config.hud_dim,
        "seed": config.seed,
        "producer": "d2ah-trainer",
    })
    .to_string()
}

/// The ONNX model of `policy`, with `card_json` under `contract::MODEL_CARD_KEY`.
pub fn export_model(policy: &Policy, card_json: &str) -> Result<ModelProto, ExportError> {
    serde_json::from_str::<serde_json::Value>(card_json).map_err(ExportError::Card)?;
    let cfg = policy.config();
    // The card says how many frames the graph's screen stacks and which fine screen it
    // reads, and the graph knows: a card copied from another model (`export --card`) is
    // made to say what this one sees.
    let card_json =
        &match contract::ModelCard::from_json(card_json) {
            Ok(mut card)
                if card.inputs.screen_frames != cfg.screen_frames
                    || card.inputs.screen_source.fine != cfg.fine.map(|f| f.screen) =>
            {
                card.set_screen_frames(cfg.screen_frames);
                card.set_fine_screen(cfg.fine.map(|f| f.screen));
                let bad = |source| ExportError::BadCard {
                    path: "the card to embed".into(),
                    source,
                };
                if let Some(fine) = cfg.fine {
                    card.validate().map_err(bad)?;
                    let given = card.inputs.screen_source.fine_shape();
                    if given != Some(fine.shape) {
                        return Err(ExportError::FineShape {
                            policy: fine.shape,
                            card: given,
                        });
                    }
                }
                card.to_json().map_err(bad)?
            }
            Err(_) if cfg.fine.is_some() => return Err(ExportError::FineCard(
                "the card to embed is not a model card, which a fine screen must be written into"
                    .into(),
            )),
            _ => card_json.to_string(),
        };
    if cfg.hud_dim != contract::HUD_DIM {
        return Err(ExportError::HudDim {
            found: cfg.hud_dim,
            want: contract::HUD_DIM,
        });
    }
    let mut g = Graph::default();
    let mut x = contract::INPUT_SCREEN.to_string();
    for conv in &policy.encoder {
        x = g.conv(conv, &conv.w, &conv.b, &x)?;
    }
    let features = x;
    let [hidden, to_mask] = &policy.mask_net;
    let m = g.conv(hidden, &hidden.w, &hidden.b, &features)?;
    // One filter, replicated to every feature channel: see the module docs.
    let w64 = to_mask.w.repeat((FEATURE_CHANNELS, 1, 1, 1))?;
    let b64 = to_mask.b.repeat(FEATURE_CHANNELS)?;
    let mask64 = g.conv(to_mask, &w64, &b64, &m)?;
    let zero = g.int64_init("mask.channel", &[], &[0]);
    g.node(
        "Gather",
        &[&mask64, &zero],
        contract::OUTPUT_MASK,
        vec![attr_int("axis", 1)],
    );
    let one = g.float_init("mask.one", &[], &[1.0]);
    let one_plus = g.node("Add", &[&mask64, &one], "mask.one_plus", vec![]);
    let gated = g.node("Mul", &[&features, &one_plus], "gated", vec![]);
    let flat = g.flatten(&gated, "gated.flat");
    let s = g.dense(&policy.screen_fc, &flat, None)?;
    let h = g.dense(&policy.hud_fc, contract::INPUT_HUD, None)?;
    let joined = g.node(
        "Concat",
        &[&s, &h],
        "torso.joined",
        vec![attr_int("axis", 1)],
    );
    let t = g.dense(&policy.trunk, &joined, None)?;
    g.dense(
        &policy.option_head,
        &t,
        Some(contract::OUTPUT_OPTION_LOGITS),
    )?;
    let flat_actions = g.dense(&policy.action_head, &t, None)?;
    let workers = contract::WORKER_COUNT;
    let action_shape = [-1, workers as i64, cfg.action_total as i64];
    let shape = g.int64_init("heads.action.shape", &[3], &action_shape);
    g.node(
        "Reshape",
        &[&flat_actions, &shape],
        contract::OUTPUT_ACTION_LOGITS,
        vec![],
    );
    g.dense(&policy.value_head, &t, Some(contract::OUTPUT_VALUES))?;
    match &policy.detector {
        None => {
            g.dense(&policy.aux_head, &t, Some(contract::OUTPUT_AUX_LOGITS))?;
        }
        Some(detector) => {
            let dense = g.dense(&policy.aux_head, &t, None)?;
            let mut cues = match cfg.fine {
                Some(_) => contract::INPUT_FINE_SCREEN,
                None => contract::INPUT_SCREEN,
            }
            .to_string();
            for conv in &detector.convs {
                cues = g.conv(conv, &conv.w, &conv.b, &cues)?;
            }
            let pooled = g.node(
                "ReduceMax",
                &[&cues],
                "detector.pooled",
                vec![attr_ints("axes", &[2]), attr_int("keepdims", 0)],
            );
            let flat = g.flatten(&pooled, "detector.flat");
            let seen = g.dense(&detector.mix, &flat, None)?;
            g.node("Add", &[&dense, &seen], contract::OUTPUT_AUX_LOGITS, vec![]);
        }
    }
    if let Some(head) = &policy.resource_head {
        let hidden = g.dense(&head.hidden, &flat, None)?;
        g.dense(&head.out, &hidden, Some(contract::OUTPUT_RESOURCE_LOGITS))?;
    }

    let screen = contract::screen_shape(cfg.screen_frames);
    let output_dims: [(&str, Vec<usize>); 5] = [
        (contract::OUTPUT_OPTION_LOGITS, vec![workers]),
        (
            contract::OUTPUT_ACTION_LOGITS,
            vec![workers, cfg.action_total],
        ),
        (contract::OUTPUT_VALUES, vec![1 + workers]),
        (
            contract::OUTPUT_MASK,
            vec![contract::MASK_HEIGHT, contract::MASK_WIDTH],
        ),
        (
            contract::OUTPUT_AUX_LOGITS,
            vec![contract::aux_width(cfg.enemy_columns)],
        ),
    ];
    debug_assert!(output_dims.iter().map(|o| o.0).eq(contract::OUTPUTS));
    let mut outputs: Vec<ValueInfoProto> = output_dims
        .iter()
        .map(|(n, d)| batched_value(n, d))
        .collect();
    if policy.resource_head.is_some() {
        outputs.push(batched_value(
            contract::OUTPUT_RESOURCE_LOGITS,
            &[contract::RESOURCE_COLUMNS],
        ));
    }
    let mut input = vec![
        batched_value(contract::INPUT_SCREEN, &screen),
        batched_value(contract::INPUT_HUD, &[contract::HUD_DIM]),
    ];
    if let Some(fine) = cfg.fine {
        input.push(batched_value(contract::INPUT_FINE_SCREEN, &fine.shape));
    }
    let graph = GraphProto {
        name: "d2ah_policy".into(),
        node: g.nodes,
        initializer: g.inits,
        input,
        output: outputs,
        ..Default::default()
    };
    Ok(ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET_VERSION,
        }],
        producer_name: "d2ah-trainer".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "D2AH-PPO policy (controller, four workers, depth-detection mask)".into(),
        graph: Some(graph),
        metadata_props: vec![StringStringEntryProto {
            key: contract::MODEL_CARD_KEY.into(),
            value: card_json.into(),
        }],
        ..Default::default()
    })
}

/// The encoded ONNX file of `policy`.
pub fn export_bytes(policy: &Policy, card_json: &str) -> Result<Vec<u8>, ExportError> {
    Ok(export_model(policy, card_json)?.encode_to_vec())
}

/// Writes the ONNX file of `policy` to `path`.
pub fn write_model(policy: &Policy, card_json: &str, path: &Path) -> Result<(), ExportError> {
    let bytes = export_bytes(policy, card_json)?;
    std::fs::write(path, bytes).map_err(|source| ExportError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// The play-time settings `retune` rewrites in a model card; each one left unset stays.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Retune {
    pub enemy_threshold: Option<f32>,
    pub fine_aim: Option<bool>,
    pub fire_after: Option<u32>,
    pub run: Option<bool>,
}

/// The bytes of the ONNX file at `path` with its model card's play-time settings changed as
/// `retune` says; the network and the rest of the card stay as they were.
pub fn retuned_bytes(path: &Path, retune: Retune) -> Result<Vec<u8>, ExportError> {
    let shown = path.display().to_string();
    let mut model = read_model(path)?;
    let entry = card_entry(&mut model, &shown)?;
    let bad_card = |source| ExportError::BadCard {
        path: shown.clone(),
        source,
    };
    let mut card = contract::ModelCard::from_json(&entry.value).map_err(bad_card)?;
    card.enemy_threshold = retune.enemy_threshold.unwrap_or(card.enemy_threshold);
    card.play.fine_aim = retune.fine_aim.unwrap_or(card.play.fine_aim);
    card.play.fire_after = retune.fire_after.unwrap_or(card.play.fire_after);
    card.play.run = retune.run.unwrap_or(card.play.run);
    entry.value = card.to_json().map_err(bad_card)?;
    Ok(model.encode_to_vec())
}

/// The ONNX model in `path`.
fn read_model(path: &Path) -> Result<ModelProto, ExportError> {
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ExportError::Read {
        path: shown.clone(),
        source,
    })?;
    ModelProto::decode(bytes.as_slice()).map_err(|source| ExportError::NotOnnx {
        path: shown,
        source,
    })
}

/// The model card entry of `model` (read from `shown`), which every D2AH policy has.
fn card_entry<'a>(
    model: &'a mut ModelProto,
    shown: &str,
) -> Result<&'a mut StringStringEntryProto, ExportError> {
    model
        .metadata_props
        .iter_mut()
        .find(|p| p.key == contract::MODEL_CARD_KEY)
        .ok_or_else(|| ExportError::NoCard {
            path: shown.to_string(),
            key: contract::MODEL_CARD_KEY,
        })
}

/// A policy rebuilt from an ONNX file this module exported: its sizes read off the
/// initializers' shapes, every exported weight loaded (the mask's 1x1 conv from its first
/// replicated filter). The training-only projection g_psi is not in the file; it starts
/// fresh, seeded by the card's training seed, as in a new run. Returns the model's card
/// with it, so a caller reads the file once.
pub fn import_policy(path: &Path) -> Result<(Policy, contract::ModelCard), ExportError> {
    let shown = path.display().to_string();
    let mut model = read_model(path)?;
    let card = contract::ModelCard::from_json(&card_entry(&mut model, &shown)?.value).map_err(
        |source| ExportError::BadCard {
            path: shown.clone(),
            source,
        },
    )?;
    let source = &card.inputs.screen_source;
    let fine = source.fine.map(|fine| FineInput::of(fine, source.width));
    let seed = card.training.seed;
    let graph = model.graph.unwrap_or_default();
    let mut found: HashMap<String, Tensor> = HashMap::new();
    for init in &graph.initializer {
        if init.data_type != DataType::Float as i32 {
            continue;
        }
        let dims: Vec<usize> = init.dims.iter().map(|&d| d as usize).collect();
        let values: Vec<f32> = init
            .raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let tensor = Tensor::from_vec(values, dims, &candle_core::Device::Cpu)?;
        found.insert(init.name.clone(), tensor);
    }
    let dim = |name: &str, axis: usize| -> Result<usize, ExportError> {
        found
            .get(name)
            .and_then(|t| t.dims().get(axis).copied())
            .ok_or_else(|| ExportError::MissingWeight {
                path: shown.clone(),
                name: name.to_string(),
            })
    };
    let aux = dim("heads.aux.weight", 0)?;
    let column_detector = found.contains_key("detector.mix.weight");
    let config = PolicyConfig {
        action_total: dim("heads.action.weight", 0)? / contract::WORKER_COUNT,
        hud_dim: dim("torso.hud.weight", 1)?,
        seed,
        screen_hidden: dim("torso.screen.weight", 0)?,
        hud_hidden: dim("torso.hud.weight", 0)?,
        trunk_hidden: dim("torso.trunk.weight", 0)?,
        mask_hidden: dim("mask.conv1.weight", 0)?,
        enemy_columns: aux == contract::aux_width(true),
        column_detector,
        detector_channels: match column_detector {
            true => dim("detector.conv2.weight", 0)?,
            false => crate::policy::DETECTOR_CHANNELS,
        },
        resource_columns: found.contains_key(&format!("{RESOURCE_HEAD_PATH}.out.weight")),
        screen_frames: (dim("encoder.conv1.weight", 1)? / contract::SCREEN_CHANNELS) as u32,
        fine,
    };
    let policy = Policy::new(config)?;
    let mut tensors = HashMap::new();
    for (name, var) in policy.named_vars() {
        let tensor = if name.starts_with("projection.") {
            // A copy: a variable cannot be set to its own storage.
            var.as_tensor().copy()?
        } else if let Some(t) = found.remove(&name) {
            t
        } else if let Some(t) = found.remove(&format!("{name}.replicated")) {
            // Every replicated filter is the same one: keep the first.
            t.narrow(0, 0, var.dims()[0])?
        } else {
            return Err(ExportError::MissingWeight { path: shown, name });
        };
        tensors.insert(name, tensor);
    }
    policy.set_tensors(&shown, tensors)?;
    Ok((policy, card))
}

/// Whether `path` names an exported model rather than a training checkpoint.
fn is_exported(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "onnx")
}

/// The policy in `path`: a training checkpoint (safetensors), or an exported model
/// (`.onnx`, [`import_policy`]) with its card, which a checkpoint does not have.
pub fn load_policy(path: &Path) -> anyhow::Result<(Policy, Option<contract::ModelCard>)> {
    if is_exported(path) {
        let (policy, card) = import_policy(path)?;
        Ok((policy, Some(card)))
    } else {
        Ok((Policy::load(path)?, None))
    }
}

fn batched_value(name: &str, dims: &[usize]) -> ValueInfoProto {
    use tensor_shape_proto::{dimension::Value, Dimension};
    let dim = |value| Dimension {
        value: Some(value),
        ..Default::default()
    };
    let mut shape = vec![dim(Value::DimParam(BATCH_DIM.into()))];
    shape.extend(dims.iter().map(|&d| dim(Value::DimValue(d as i64))));
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(TensorShapeProto { dim: shape }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: ints.to_vec(),
        ..Default::default()
    }
}

#[derive(Default)]
struct Graph {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
}

impl Graph {
    fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        output: &str,
        attribute: Vec<AttributeProto>,
    ) -> String {
        self.nodes.push(NodeProto {
            name: format!("{output}.{op}"),
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            attribute,
            ..Default::default()
        });
        output.into()
    }

    fn raw_init(
        &mut self,
        name: &str,
        dims: &[usize],
        data_type: DataType,
        raw_data: Vec<u8>,
    ) -> String {
        self.inits.push(TensorProto {
            name: name.into(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: data_type as i32,
            raw_data,
            ..Default::default()
        });
        name.into()
    }

    fn float_init(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw_init(name, dims, DataType::Float, raw)
    }

    fn int64_init(&mut self, name: &str, dims: &[usize], values: &[i64]) -> String {
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw_init(name, dims, DataType::Int64, raw)
    }

    fn tensor_init(&mut self, name: &str, t: &Tensor) -> Result<String, ExportError> {
        let values = t.flatten_all()?.to_vec1::<f32>()?;
        Ok(self.float_init(name, t.dims(), &values))
    }

    fn activation(&mut self, act: Activation, x: String, name: &str) -> String {
        match act {
            Activation::Identity => x,
            Activation::Relu => self.node("Relu", &[&x], &format!("{name}.relu"), vec![]),
            Activation::Sigmoid => self.node("Sigmoid", &[&x], &format!("{name}.sigmoid"), vec![]),
        }
    }

    /// Conv (with bias) and its activation, with the given weights (the layer's own, or
    /// derived ones: their initializer names then say so).
    fn conv(
        &mut self,
        conv: &Conv,
        w: &Tensor,
        b: &Tensor,
        x: &str,
    ) -> Result<String, ExportError> {
        let derived = if w.dims() == conv.w.dims() {
            ""
        } else {
            ".replicated"
        };
        let wn = self.tensor_init(&format!("{}.weight{derived}", conv.name), w)?;
        let bn = self.tensor_init(&format!("{}.bias{derived}", conv.name), b)?;
        let (kh, kw) = (w.dims()[2] as i64, w.dims()[3] as i64);
        let (s, p) = (conv.params.stride as i64, conv.params.padding as i64);
        let attrs = vec![
            attr_ints("kernel_shape", &[kh, kw]),
            attr_ints("strides", &[s, s]),
            attr_ints("pads", &[p, p, p, p]),
            attr_ints("dilations", &[1, 1]),
            attr_int("group", 1),
        ];
        let y = self.node(
            "Conv",
            &[x, &wn, &bn],
            &format!("{}.conv", conv.name),
            attrs,
        );
        Ok(self.activation(conv.act, y, &conv.name))
    }

    /// `x` flattened to `[N, rest]`.
    fn flatten(&mut self, x: &str, name: &str) -> String {
        self.node("Flatten", &[x], name, vec![attr_int("axis", 1)])
    }

    /// Gemm(transB=1) and its activation; `output` names the result when it is a graph
    /// output (heads have no activation).
    fn dense(&mut self, d: &Dense, x: &str, output: Option<&str>) -> Result<String, ExportError> {
        debug_assert!(output.is_none() || d.act == Activation::Identity);
        let wn = self.tensor_init(&format!("{}.weight", d.name), &d.w)?;
        let bn = self.tensor_init(&format!("{}.bias", d.name), &d.b)?;
        let name = output.map_or_else(|| format!("{}.gemm", d.name), str::to_string);
        let y = self.node("Gemm", &[x, &wn, &bn], &name, vec![attr_int("transB", 1)]);
        Ok(self.activation(d.act, y, &d.name))
    }
}
