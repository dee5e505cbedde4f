//! The exported ONNX file, run by tract, gives what the candle policy gives.
use candle_core::Tensor;
use d2ah_agent::contract;
use d2ah_agent::contract::FineScreen;
use d2ah_trainer::bench::{sample_inputs, with_live_detectors};
use d2ah_trainer::onnx;
use d2ah_trainer::policy::{FineInput, Fit, Policy, PolicyConfig, PolicyOutput};
use prost::Message;
use tract_onnx::prelude::*;

/// Candle's outputs in contract order, with their names: the optional resource columns
/// last, where the policy has them.
fn candle_outputs(out: &PolicyOutput) -> Vec<(&str, &Tensor)> {
    let mut outputs: Vec<(&str, &Tensor)> = contract::OUTPUTS
        .into_iter()
        .zip([
            &out.option_logits,
            &out.action_logits,
            &out.values,
            &out.mask,
            &out.aux_logits,
        ])
        .collect();
    if let Some(resources) = &out.resource_logits {
        outputs.push((contract::OUTPUT_RESOURCE_LOGITS, resources));
    }
    outputs
}

fn to_tract(t: &Tensor) -> tract_onnx::prelude::Tensor {
    let data = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    tract_onnx::prelude::Tensor::from_shape(t.dims(), &data).unwrap()
}

fn argmax(xs: &[f32]) -> usize {
    xs.iter()
        .enumerate()
        .fold(0, |best, (i, &x)| if x > xs[best] { i } else { best })
}

/// A random fine screen batch in [0, 1) of `shape` per sample.
fn fine_batch(n: usize, shape: [usize; 3], seed: u64) -> Tensor {
    let mut rng = d2ah_agent::rng::SplitMix64::new(seed);
    let len = n * shape.iter().product::<usize>();
    let dims = [n, shape[0], shape[1], shape[2]];
    Tensor::from_vec(
        (0..len).map(|_| rng.unit()).collect(),
        &dims,
        &candle_core::Device::Cpu,
    )
    .unwrap()
}

/// A policy whose live column detector reads a fine screen of rows 58:62 of 160 at x2.
fn with_live_fine_detector(seed: u64) -> Policy {
    let fine = FineInput::of(
        FineScreen {
            scale: 2,
            rows: [58, 62],
        },
        160,
    );
    let policy = Policy::new(PolicyConfig::new(24, 42))
        .unwrap()
        .with_fine_detector(8, fine)
        .unwrap();
    let mut rng = d2ah_agent::rng::SplitMix64::new(seed);
    for (name, var) in policy.named_vars() {
        if name == "detector.mix.weight" {
            let values = rng.fill_symmetric(var.elem_count(), 0.1);
            let live = Tensor::from_vec(values, var.dims(), &candle_core::Device::Cpu).unwrap();
            var.set(&live).unwrap();
        }
    }
    policy
}

/// The trainer's card for a deathmatch model of the band of rows 24:96.
fn deathmatch_card() -> contract::ModelCard {
    let mut card = d2ah_trainer::train::model_card(
        d2ah_agent::actions::ActionSpace::deathmatch(),
        Vec::new(),
        42,
        "test",
        0,
    );
    card.inputs.screen_source.rows = Some([24, 96]);
    card
}

fn check_policy(action_total: usize, subspaces: &[usize]) {
    check_exported(
        Policy::new(PolicyConfig::new(action_total, 42)).unwrap(),
        subspaces,
    );
}

fn check_exported(policy: Policy, subspaces: &[usize]) {
    let action_total = policy.config().action_total;
    assert_eq!(subspaces.iter().sum::<usize>(), action_total);
    // A fine screen is written into a model card, which the minimal card is not.
    let card = match policy.config().fine {
        Some(_) => deathmatch_card().to_json().unwrap(),
        None => onnx::minimal_card(policy.config()),
    };
    let bytes = onnx::export_bytes(&policy, &card).unwrap();
    let model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    for n in [1, 3] {
        let (screen, hud) = sample_inputs(n, contract::HUD_DIM, 7 + n as u64).unwrap();
        let fine = policy
            .config()
            .fine
            .map(|f| fine_batch(n, f.shape, n as u64));
        let out = policy
            .forward_for(&screen, fine.as_ref(), &hud, Fit::All)
            .unwrap();
        let mut inputs = tvec!(to_tract(&screen).into(), to_tract(&hud).into());
        if let Some(fine) = &fine {
            inputs.push(to_tract(fine).into());
        }
        let got = model.run(inputs).unwrap();
        let wanted = candle_outputs(&out);
        assert_eq!(got.len(), wanted.len());
        for ((name, want), got) in wanted.into_iter().zip(&got) {
            assert_eq!(got.shape(), want.dims(), "{name} shape, batch {n}");
            let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let got: Vec<f32> = got
                .to_plain_array_view::<f32>()
                .unwrap()
                .iter()
                .copied()
                .collect();
            let diff = want
                .iter()
                .zip(&got)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            println!("A={action_total} batch {n} {name}: max abs diff {diff:e}");
            assert!(diff <= 1e-5, "{name}, batch {n}: max abs diff {diff}");
            // Same decision in every sub-space (and for the controller, the heads' rows).
            let row = want.len() / n;
            let sizes: Vec<usize> = if name == contract::OUTPUT_ACTION_LOGITS {
                subspaces.repeat(contract::WORKER_COUNT)
            } else {
                vec![row]
            };
            let mut at = 0;
            for _ in 0..n {
                for &len in &sizes {
                    let (w, g) = (&want[at..at + len], &got[at..at + len]);
                    assert_eq!(argmax(w), argmax(g), "{name} argmax at {at}");
                    at += len;
                }
            }
        }
    }
}

#[test]
fn tract_matches_candle_deathmatch_space() {
    check_policy(24, &[3, 3, 3, 3, 2, 2, 8]);
}

#[test]
fn tract_matches_candle_small_space() {
    check_policy(5, &[3, 2]);
}

#[test]
fn tract_matches_candle_with_a_column_detector_and_resource_columns() {
    let policy = with_live_detectors(PolicyConfig::new(24, 42), 3).unwrap();
    let plain = Policy::new(PolicyConfig::new(24, 42)).unwrap();
    let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 9).unwrap();
    let (with, without) = (
        policy.forward(&screen, &hud).unwrap().aux_logits,
        plain.forward(&screen, &hud).unwrap().aux_logits,
    );
    let gap = (with - without).unwrap().abs().unwrap().max_all().unwrap();
    assert!(
        gap.to_scalar::<f32>().unwrap() > 1e-3,
        "the detector adds nothing"
    );
    check_exported(policy, &[3, 3, 3, 3, 2, 2, 8]);
}

#[test]
fn tract_matches_candle_with_a_detector_of_the_fine_screen() {
    let policy = with_live_fine_detector(3);
    let fine = policy.config().fine.unwrap();
    let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 9).unwrap();
    let (bright, dim) = (fine_batch(2, fine.shape, 1), fine_batch(2, fine.shape, 2));
    let aux = |fine: &Tensor| {
        policy
            .forward_for(&screen, Some(fine), &hud, Fit::All)
            .unwrap()
            .aux_logits
    };
    let gap = (aux(&bright) - aux(&dim))
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap();
    assert!(
        gap.to_scalar::<f32>().unwrap() > 1e-4,
        "the fine screen changes nothing"
    );
    check_exported(policy, &[3, 3, 3, 3, 2, 2, 8]);
}

#[test]
fn a_model_of_the_fine_screen_says_so_in_its_card_and_imports_back() {
    let policy = with_live_fine_detector(5);
    let fine = policy.config().fine.unwrap();
    let mut card = deathmatch_card();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fine.onnx");
    onnx::write_model(&policy, &card.to_json().unwrap(), &path).unwrap();
    // The card gets the fine screen and its input from the policy, and the bot takes it.
    let bot = d2ah_bot::policy::Policy::load(&path).unwrap();
    let source = &bot.card().inputs.screen_source;
    assert_eq!(source.fine, Some(fine.screen));
    assert_eq!(source.engine_size(), [320, 240]);
    assert_eq!(bot.fine_len(), 3 * 8 * 320);
    let (back, _) = onnx::import_policy(&path).unwrap();
    assert_eq!(back.config(), policy.config());
    let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 3).unwrap();
    let seen = fine_batch(2, fine.shape, 4);
    let (a, b) = (
        policy
            .forward_for(&screen, Some(&seen), &hud, Fit::All)
            .unwrap(),
        back.forward_for(&screen, Some(&seen), &hud, Fit::All)
            .unwrap(),
    );
    let d = (a.aux_logits - b.aux_logits).unwrap().abs().unwrap();
    assert_eq!(d.max_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
    // The bot feeds it the fine screen, and refuses to run it without one.
    let [c, h, w] = bot.card().screen_shape();
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let row = |t: &Tensor| flat(&t.get(0).unwrap());
    let ran = bot.run(&row(&screen), &row(&seen), &row(&hud)).unwrap();
    let want = row(&policy
        .forward_for(&screen, Some(&seen), &hud, Fit::All)
        .unwrap()
        .aux_logits);
    let diff = want
        .iter()
        .zip(&ran.aux_logits)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(diff <= 1e-5, "aux logits differ by {diff}");
    assert!(bot.run(&vec![0.0; c * h * w], &[], &row(&hud)).is_err());
    // A card whose source is too narrow for the policy's fine screen is refused, and so is
    // one that is not a model card.
    assert!(onnx::export_bytes(&policy, &onnx::minimal_card(policy.config())).is_err());
    card.inputs.screen_source.width = 128;
    let err = onnx::write_model(&policy, &card.to_json().unwrap(), &path).unwrap_err();
    assert!(err.to_string().contains("fine screen"), "{err}");
}

#[test]
fn file_follows_the_contract() {
    let policy = Policy::new(PolicyConfig::new(24, 1)).unwrap();
    let card = r#"{"contract_version":1,"note":"test"}"#;
    let bytes = onnx::export_bytes(&policy, card).unwrap();
    let model = tract_onnx::pb::ModelProto::decode(&bytes[..]).unwrap();
    assert!(model
        .opset_import
        .iter()
        .any(|o| o.domain.is_empty() && o.version >= 13));
    let meta: Vec<_> = model
        .metadata_props
        .iter()
        .filter(|p| p.key == contract::MODEL_CARD_KEY)
        .collect();
    assert_eq!(meta.len(), 1);
    assert_eq!(meta[0].value, card);
    let graph = model.graph.unwrap();
    let names = |vs: &[tract_onnx::pb::ValueInfoProto]| {
        vs.iter().map(|v| v.name.clone()).collect::<Vec<_>>()
    };
    assert_eq!(
        names(&graph.input),
        [contract::INPUT_SCREEN, contract::INPUT_HUD]
    );
    assert_eq!(names(&graph.output), contract::OUTPUTS);
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    for v in graph.input.iter().chain(&graph.output) {
        let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) =
            &v.r#type.as_ref().unwrap().value
        else {
            panic!("{} is not a tensor", v.name)
        };
        let first = &t.shape.as_ref().unwrap().dim[0];
        assert_eq!(
            first.value,
            Some(Value::DimParam(onnx::BATCH_DIM.into())),
            "{}",
            v.name
        );
    }
    // Initializers carry the checkpoint's names; the projection is not exported.
    let inits: Vec<&str> = graph.initializer.iter().map(|t| t.name.as_str()).collect();
    assert!(inits.contains(&"encoder.conv1.weight") && inits.contains(&"heads.action.bias"));
    assert!(!inits.iter().any(|n| n.starts_with("projection.")));
    // (1+m)⊙f is a same-shape product: no Mul takes the one-channel mask.
    assert!(graph.node.iter().any(|n| n.op_type == "Mul"));
    assert!(onnx::export_bytes(&policy, "not json").is_err());
}

#[test]
fn an_exported_model_imports_back_to_the_same_policy() {
    let mut config = PolicyConfig::new(24, 5);
    config.screen_hidden = 96;
    config.mask_hidden = 8;
    let policy = Policy::new(config.clone()).unwrap();
    let written = d2ah_trainer::train::model_card(
        d2ah_agent::actions::ActionSpace::deathmatch(),
        Vec::new(),
        5,
        "test",
        0,
    );
    let card = &written.to_json().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.onnx");
    onnx::write_model(&policy, card, &path).unwrap();
    let (back, read) = onnx::import_policy(&path).unwrap();
    // The sizes come back from the weights' shapes, the seed from the card, which comes
    // back with them.
    assert_eq!(back.config(), &config);
    assert_eq!(read, written);
    let (screen, hud) = sample_inputs(2, contract::HUD_DIM, 3).unwrap();
    let (a, b) = (
        policy.forward(&screen, &hud).unwrap(),
        back.forward(&screen, &hud).unwrap(),
    );
    for ((_, want), (_, got)) in candle_outputs(&a).into_iter().zip(candle_outputs(&b)) {
        let d = (want - got).unwrap().abs().unwrap().flatten_all().unwrap();
        assert_eq!(d.max(0).unwrap().to_scalar::<f32>().unwrap(), 0.0);
    }
    // A training run copies it in by name; a checkpoint of another size is refused.
    let fresh = Policy::new(config.clone()).unwrap();
    fresh.copy_weights_from("p.onnx", &back).unwrap();
    let other = Policy::new(PolicyConfig::new(24, 5)).unwrap();
    let err = other.copy_weights_from("p.onnx", &back).unwrap_err();
    assert!(err.to_string().contains("p.onnx"), "{err}");
    // As a run's --init-from does: the file read once, as exported or as a checkpoint.
    let (given, read) = onnx::load_policy(&path).unwrap();
    assert_eq!(given.config(), &config);
    assert_eq!(read, Some(written));
    fresh.copy_weights_from("p.onnx", &given).unwrap();
    let err = other.copy_weights_from("p.onnx", &given).unwrap_err();
    assert!(err.to_string().contains("p.onnx"), "{err}");
    // A column detector, of a width other than the default, comes back with its weights.
    let wide = PolicyConfig {
        detector_channels: 12,
        ..config
    };
    let policy = with_live_detectors(wide, 4).unwrap();
    onnx::write_model(&policy, card, &path).unwrap();
    let (back, _) = onnx::import_policy(&path).unwrap();
    assert!(back.config().column_detector);
    assert_eq!(back.config().detector_channels, 12);
    let (a, b) = (
        policy.forward(&screen, &hud).unwrap(),
        back.forward(&screen, &hud).unwrap(),
    );
    let d = (a.aux_logits - b.aux_logits).unwrap().abs().unwrap();
    assert_eq!(d.max_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
    // So do the resource columns.
    assert!(back.config().resource_columns);
    let (a, b) = (a.resource_logits.unwrap(), b.resource_logits.unwrap());
    let d = (a - b).unwrap().abs().unwrap();
    assert_eq!(d.max_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
    // A file that is not an exported policy is named in the error.
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let err = match onnx::import_policy(&junk) {
        Ok(_) => panic!("junk imported as a policy"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("junk.onnx"), "{err}");
}
