//! `d2ah-train init` and `export` write contract-conforming files with the right card and
//! weights.
use std::process::Command;

use d2ah_agent::contract;
use d2ah_trainer::policy::{Policy, PolicyConfig};
use prost::Message;
use tract_onnx::pb::ModelProto;

fn train(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_d2ah-train"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "d2ah-train {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read_model(path: &std::path::Path) -> ModelProto {
    ModelProto::decode(&std::fs::read(path).unwrap()[..]).unwrap()
}

fn card(model: &ModelProto) -> String {
    let entry = model
        .metadata_props
        .iter()
        .find(|p| p.key == contract::MODEL_CARD_KEY);
    entry.expect("model card").value.clone()
}

fn initializer(model: &ModelProto, name: &str) -> Vec<f32> {
    let graph = model.graph.as_ref().unwrap();
    let t = graph
        .initializer
        .iter()
        .find(|t| t.name == name)
        .expect(name);
    t.raw_data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn init_writes_a_seeded_policy_with_a_card() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.onnx");
    let b = dir.path().join("b.onnx");
    let (a_s, b_s) = (a.to_str().unwrap(), b.to_str().unwrap());
    train(&["init", "--out", a_s, "--seed", "3", "--action-total", "10"]);
    train(&["init", "--out", b_s, "--seed", "3", "--action-total", "10"]);
    let (model, again) = (read_model(&a), read_model(&b));
    let card: serde_json::Value = serde_json::from_str(&card(&model)).unwrap();
    assert_eq!(card["contract_version"], contract::CONTRACT_VERSION);
    let policy = Policy::new(PolicyConfig::new(10, 3)).unwrap();
    for name in ["encoder.conv1.weight", "heads.action.weight"] {
        let want = policy
            .named_vars()
            .into_iter()
            .find(|(n, _)| n == name)
            .unwrap()
            .1;
        let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(initializer(&model, name), want, "{name}");
        assert_eq!(
            initializer(&again, name),
            want,
            "{name}: same seed, same weights"
        );
    }
}

#[test]
fn export_takes_the_checkpoint_weights_and_the_given_card() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("c.safetensors");
    let card_path = dir.path().join("card.json");
    let out = dir.path().join("m.onnx");
    let policy = Policy::new(PolicyConfig::new(7, 99)).unwrap();
    policy.save(&ckpt).unwrap();
    let card_json = r#"{"contract_version":1,"name":"test card"}"#;
    std::fs::write(&card_path, card_json).unwrap();
    let args = [
        "export",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--card",
        card_path.to_str().unwrap(),
    ];
    train(&args);
    let model = read_model(&out);
    assert_eq!(card(&model), card_json);
    let want = policy
        .named_vars()
        .into_iter()
        .find(|(n, _)| n == "torso.screen.weight")
        .unwrap()
        .1;
    let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(initializer(&model, "torso.screen.weight"), want);

    // A missing checkpoint fails with a message, not a panic.
    let missing = dir.path().join("missing.safetensors");
    let run = Command::new(env!("CARGO_BIN_EXE_d2ah-train"))
        .args([
            "export",
            "--checkpoint",
            missing.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("missing.safetensors"));
}

#[test]
fn retune_sets_the_cards_enemy_threshold_and_keeps_the_network() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("random.onnx");
    let tuned = dir.path().join("tuned.onnx");
    train(&["init", "--out", model.to_str().unwrap(), "--seed", "3"]);
    train(&[
        "retune",
        "--model",
        model.to_str().unwrap(),
        "--enemy-threshold",
        "-1.5",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    let (before, after) = (read_model(&model), read_model(&tuned));
    let card_of = |m: &ModelProto| contract::ModelCard::from_json(&card(m)).unwrap();
    assert_eq!(card_of(&before).enemy_threshold, 0.0);
    assert_eq!(card_of(&after).enemy_threshold, -1.5);
    let mut rest = card_of(&after);
    rest.enemy_threshold = 0.0;
    assert_eq!(rest, card_of(&before), "the rest of the card is as it was");
    assert_eq!(before.graph, after.graph, "the network is unchanged");

    // In place, and a file that is no model is refused by name, leaving it as it was.
    train(&[
        "retune",
        "--model",
        tuned.to_str().unwrap(),
        "--enemy-threshold",
        "2",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    assert_eq!(card_of(&read_model(&tuned)).enemy_threshold, 2.0);
    // The aim and fire settings, each alone; what is not given stays.
    train(&[
        "retune",
        "--model",
        tuned.to_str().unwrap(),
        "--fine-aim",
        "--fire-after",
        "2",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    let played = card_of(&read_model(&tuned));
    assert_eq!(
        (
            played.play.fine_aim,
            played.play.fire_after,
            played.play.run
        ),
        (true, 2, false)
    );
    assert_eq!(played.enemy_threshold, 2.0);
    train(&[
        "retune",
        "--model",
        tuned.to_str().unwrap(),
        "--run",
        "--out",
        tuned.to_str().unwrap(),
    ]);
    let running = card_of(&read_model(&tuned));
    assert!(running.play.run && running.play.fine_aim && running.play.fire_after == 2);
    let nothing = Command::new(env!("CARGO_BIN_EXE_d2ah-train"))
        .args(["retune", "--model", tuned.to_str().unwrap()])
        .args(["--out", tuned.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!nothing.status.success(), "a retune that sets nothing ran");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_d2ah-train"))
        .args(["retune", "--model", junk.to_str().unwrap()])
        .args(["--enemy-threshold", "1", "--out", junk.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("junk.onnx is not an ONNX model"), "{err}");
    assert_eq!(std::fs::read(&junk).unwrap(), b"not a model");
}

#[test]
fn demos_refuses_a_screen_the_engine_has_not_before_starting_a_game() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rec");
    for (screen, said) in [
        ("333x222", "the engine has no 333x222 screen resolution"),
        ("wide", "`wide` is not WIDTHxHEIGHT"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_d2ah-train"))
            .args([
                "demos",
                "--maps",
                "maps/test",
                "--samples",
                "1",
                "--screen",
                screen,
            ])
            .args(["--out", out_dir.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(!out.status.success(), "--screen {screen} was taken");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(said), "{err}");
        assert!(
            !out_dir.exists(),
            "nothing is written for a refused --screen"
        );
    }
}
