//! The exported policy, loaded with tract and checked against the model contract.
use crate::{BotError, Result};
use d2ah_agent::contract::{
    aux_width, ModelCard, HUD_DIM, INPUT_FINE_SCREEN, INPUT_HUD, INPUT_SCREEN, MODEL_CARD_KEY,
    OUTPUTS, OUTPUT_RESOURCE_LOGITS, RESOURCE_COLUMNS, WORKER_COUNT,
};
use std::path::Path;
use tract_onnx::prelude::*;

/// What the policy says about one observation (batch of one).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyOutput {
    pub option_logits: Vec<f32>,
    /// `[WORKER_COUNT * A]`, worker-major.
    pub action_logits: Vec<f32>,
    pub values: Vec<f32>,
    pub mask: Vec<f32>,
    pub aux_logits: Vec<f32>,
    /// `[RESOURCE_COLUMNS]`, from a model with the optional resource columns.
    pub resource_logits: Option<Vec<f32>>,
}

/// A loaded, optimised policy for batch-1 decisions.
pub struct Policy {
    plan: std::sync::Arc<TypedRunnableModel>,
    card: ModelCard,
    action_total: usize,
    enemy_columns: bool,
    resource_columns: bool,
    /// The `fine_screen` input's shape, in models whose card has a fine screen.
    fine_shape: Option<[usize; 3]>,
}

impl Policy {
    /// Loads `path`, refusing anything that is not a D2AH policy this build can play.
    pub fn load(path: &Path) -> Result<Policy> {
        let bad = |why: String| BotError::Model {
            path: path.to_path_buf(),
            why,
        };
        let bytes = std::fs::read(path).map_err(|e| bad(format!("cannot read: {e}")))?;
        let proto = tract_onnx::onnx()
            .proto_model_for_read(&mut bytes.as_slice())
            .map_err(|e| bad(format!("not a readable ONNX file ({})", root_cause(&e))))?;
        let card_json = proto
            .metadata_props
            .iter()
            .find(|p| p.key == MODEL_CARD_KEY)
            .map(|p| p.value.clone())
            .ok_or_else(|| {
                bad(format!(
                    "no model card ({MODEL_CARD_KEY} metadata): not a D2AH policy"
                ))
            })?;
        let card = ModelCard::from_json(&card_json).map_err(|e| bad(format!("model card: {e}")))?;
        card.validate().map_err(|e| bad(e.to_string()))?;

        let graph = proto
            .graph
            .as_ref()
            .ok_or_else(|| bad("the file has no graph".into()))?;
        let inputs: Vec<&str> = graph
            .input
            .iter()
            .map(|i| i.name.as_str())
            .filter(|name| !graph.initializer.iter().any(|t| t.name == *name))
            .collect();
        let fine_shape = card.inputs.screen_source.fine_shape();
        let wanted: &[&str] = match fine_shape {
            Some(_) => &[INPUT_SCREEN, INPUT_HUD, INPUT_FINE_SCREEN],
            None => &[INPUT_SCREEN, INPUT_HUD],
        };
        if inputs != wanted {
            return Err(bad(format!(
                "inputs are {inputs:?}; the bot feeds only {wanted:?} (pixels and HUD), as \
                 its card says"
            )));
        }
        let outputs: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
        let resource_columns =
            outputs.len() == OUTPUTS.len() + 1 && outputs[OUTPUTS.len()] == OUTPUT_RESOURCE_LOGITS;
        if outputs[..outputs.len().min(OUTPUTS.len())] != OUTPUTS
            || (outputs.len() != OUTPUTS.len() && !resource_columns)
        {
            return Err(bad(format!(
                "outputs are {outputs:?}, the contract says {OUTPUTS:?}, optionally followed \
                 by {OUTPUT_RESOURCE_LOGITS:?}"
            )));
        }

        let [c, h, w] = card.screen_shape();
        let plan = tract_onnx::onnx()
            .model_for_proto_model(&proto)
            .and_then(|m| m.with_input_fact(0, f32::fact([1, c, h, w]).into()))
            .and_then(|m| m.with_input_fact(1, f32::fact([1, HUD_DIM]).into()))
            .and_then(|m| match fine_shape {
                Some([fc, fh, fw]) => m.with_input_fact(2, f32::fact([1, fc, fh, fw]).into()),
                None => Ok(m),
            })
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| {
                bad(format!(
                    "graph does not fit the contract ({})",
                    root_cause(&e)
                ))
            })?;
        let action_total = card.action_space.total();
        let mut policy = Policy {
            plan,
            card,
            action_total,
            enemy_columns: false,
            resource_columns,
            fine_shape,
        };
        // One dry run proves every output has its contract shape; the aux width tells
        // whether the model has enemy columns.
        let probe = policy
            .run(
                &vec![0.0; c * h * w],
                &vec![0.0; policy.fine_len()],
                &[0.0; HUD_DIM],
            )
            .map_err(|e| bad(format!("dry run failed: {e}")))?;
        policy.enemy_columns = probe.aux_logits.len() == aux_width(true);
        policy.check_shapes(&probe).map_err(bad)?;
        Ok(policy)
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Whether `aux_logits` carries the enemy-column heads after the flags.
    pub fn enemy_columns(&self) -> bool {
        self.enemy_columns
    }

    /// Values of its `fine_screen` input: 0 for a model without one.
    pub fn fine_len(&self) -> usize {
        self.fine_shape.map_or(0, |s| s.iter().product())
    }

    /// Whether the model has the optional `resource_logits` output.
    pub fn resource_columns(&self) -> bool {
        self.resource_columns
    }

    fn check_shapes(&self, out: &PolicyOutput) -> std::result::Result<(), String> {
        let expect = [
            ("option_logits", out.option_logits.len(), WORKER_COUNT),
            (
                "action_logits",
                out.action_logits.len(),
                WORKER_COUNT * self.action_total,
            ),
            ("values", out.values.len(), 1 + WORKER_COUNT),
        ];
        for (name, got, want) in expect {
            if got != want {
                return Err(format!(
                    "output {name} has {got} values, the model card's action space implies {want}"
                ));
            }
        }
        if let Some(resources) = &out.resource_logits {
            if resources.len() != RESOURCE_COLUMNS {
                return Err(format!(
                    "output {OUTPUT_RESOURCE_LOGITS} has {} values, the contract says \
                     {RESOURCE_COLUMNS}",
                    resources.len()
                ));
            }
        }
        if out.aux_logits.len() != aux_width(self.enemy_columns) {
            return Err(format!(
                "output aux_logits has {} values, the contract allows {} (flags) or {} (flags \
                 and enemy columns)",
                out.aux_logits.len(),
                aux_width(false),
                aux_width(true)
            ));
        }
        Ok(())
    }

    /// One decision's forward pass: `screen` is the card's screen shape in [0, 1]
    /// (`[3, 72, 128]`, or the frames of [`obs::ScreenStack`](d2ah_agent::obs::ScreenStack)
    /// for a model that sees more than one), `fine` its `fine_screen` input (empty for a
    /// model without one, [`obs::ScreenReader`](d2ah_agent::obs::ScreenReader) writes it),
    /// `hud` the normalised HUD features.
    pub fn run(&self, screen: &[f32], fine: &[f32], hud: &[f32]) -> Result<PolicyOutput> {
        let [c, h, w] = self.card.screen_shape();
        let screen = Tensor::from_shape(&[1, c, h, w], screen).map_err(inference)?;
        let hud = Tensor::from_shape(&[1, HUD_DIM], hud).map_err(inference)?;
        let mut inputs = tvec!(screen.into(), hud.into());
        match self.fine_shape {
            Some([fc, fh, fw]) => {
                let fine = Tensor::from_shape(&[1, fc, fh, fw], fine).map_err(inference)?;
                inputs.push(fine.into());
            }
            None if fine.is_empty() => {}
            None => {
                return Err(BotError::Inference(format!(
                    "a fine screen of {} values for a model without one",
                    fine.len()
                )))
            }
        }
        let outs = self.plan.run(inputs).map_err(inference)?;
        let flat = |i: usize| -> Result<Vec<f32>> {
            Ok(outs[i]
                .try_as_plain_ram()
                .map_err(inference)?
                .as_slice::<f32>()
                .map_err(inference)?
                .to_vec())
        };
        Ok(PolicyOutput {
            option_logits: flat(0)?,
            action_logits: flat(1)?,
            values: flat(2)?,
            mask: flat(3)?,
            aux_logits: flat(4)?,
            resource_logits: self
                .resource_columns
                .then(|| flat(OUTPUTS.len()))
                .transpose()?,
        })
    }
}

fn inference(e: impl std::fmt::Display) -> BotError {
    BotError::Inference(e.to_string())
}

/// The innermost message of an error chain: tract wraps the useful part deep inside.
fn root_cause(e: &TractError) -> String {
    e.root_cause().to_string()
}
