//! The exported file passes `onnx.checker` and onnxruntime agrees with candle, through the
//! project-local venv with onnx and onnxruntime that `make setup` makes (`.deps/venv-py`).
//! Without it the test fails under CI=true and is skipped, with a notice, elsewhere.
use std::path::PathBuf;
use std::process::Command;

use candle_core::Tensor;
use d2ah_agent::contract;
use d2ah_trainer::bench::sample_inputs;
use d2ah_trainer::onnx;
use d2ah_trainer::policy::{Policy, PolicyConfig};
use serde_json::{json, Value};

fn entry(t: &Tensor) -> Value {
    json!({"shape": t.dims(), "data": t.flatten_all().unwrap().to_vec1::<f32>().unwrap()})
}

#[test]
fn onnx_checker_and_onnxruntime_agree() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = root.join(".deps/venv-py/bin/python");
    if !python.exists() {
        let msg = format!("no venv with onnx at {}: run make setup", python.display());
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("{msg}");
        }
        eprintln!("skipping the onnx/onnxruntime check: {msg}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("policy.onnx");
    let policy = Policy::new(PolicyConfig::new(24, 3)).unwrap();
    onnx::write_model(&policy, &onnx::minimal_card(policy.config()), &model_path).unwrap();
    let (screen, hud) = sample_inputs(3, contract::HUD_DIM, 5).unwrap();
    let out = policy.forward(&screen, &hud).unwrap();
    let outputs = [
        &out.option_logits,
        &out.action_logits,
        &out.values,
        &out.mask,
        &out.aux_logits,
    ];
    let expected: serde_json::Map<String, Value> = contract::OUTPUTS
        .iter()
        .zip(outputs)
        .map(|(n, t)| (n.to_string(), entry(t)))
        .collect();
    let case = json!({
        "model": model_path,
        "input_order": [contract::INPUT_SCREEN, contract::INPUT_HUD],
        "output_order": contract::OUTPUTS,
        "card_key": contract::MODEL_CARD_KEY,
        "inputs": {contract::INPUT_SCREEN: entry(&screen), contract::INPUT_HUD: entry(&hud)},
        "expected": expected,
        "tolerance": 1e-4,
    });
    let case_path = dir.path().join("case.json");
    std::fs::write(&case_path, case.to_string()).unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/onnx_check.py");
    let run = Command::new(python)
        .arg(&script)
        .arg(&case_path)
        .output()
        .unwrap();
    print!("{}", String::from_utf8_lossy(&run.stdout));
    eprint!("{}", String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success(), "onnx_check.py failed: {}", run.status);
}
