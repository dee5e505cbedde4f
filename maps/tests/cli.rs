//! The `d2ah-maps` binary on bad input and on a committed map.

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_d2ah-maps"))
        .args(args)
        .output()
        .expect("run d2ah-maps")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn non_wad_and_truncated_files_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.wad");
    std::fs::write(&text, "just some text\n").unwrap();
    let out = run(&["info", text.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("not a WAD file"), "{}", stderr(&out));

    let real =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("test/test01.wad")).unwrap();
    let cut = dir.path().join("cut.wad");
    std::fs::write(&cut, &real[..real.len() / 2]).unwrap();
    let out = run(&[
        "deathmatch",
        cut.to_str().unwrap(),
        dir.path().join("o.wad").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("truncated WAD"), "{}", stderr(&out));
    assert!(!dir.path().join("o.wad").exists());

    let out = run(&["info", dir.path().join("missing.wad").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("missing.wad"), "{}", stderr(&out));
}

#[test]
fn deathmatch_tops_up_starts_and_info_reports_them() {
    let dir = tempfile::tempdir().unwrap();
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("test/test01.wad");
    let output = dir.path().join("twelve.wad");
    let out = run(&[
        "deathmatch",
        input.to_str().unwrap(),
        output.to_str().unwrap(),
        "--starts",
        "12",
        "--seed",
        "3",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(report.contains("deathmatch starts 8 + 4 = 12"), "{report}");

    let out = run(&["info", output.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let info = String::from_utf8_lossy(&out.stdout);
    assert!(info.contains("deathmatch starts 12,"), "{info}");
    assert!(info.contains("monsters 0,"), "{info}");
}
