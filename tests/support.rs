//! Shared helpers for the end-to-end tests: ports, child processes, engine checks.
#![forbid(unsafe_code)]
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Ports handed out so far, so two tests never pick the same one.
static PORTS: Mutex<Vec<u16>> = Mutex::new(Vec::new());

/// A UDP port on 127.0.0.1 free right now and not given to another test.
pub fn free_port() -> u16 {
    let mut taken = PORTS.lock().unwrap();
    loop {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("binding a UDP port on loopback");
        let port = socket.local_addr().unwrap().port();
        if !taken.contains(&port) {
            taken.push(port);
            return port;
        }
    }
}

/// A child process killed (SIGKILL) when dropped, so a failing test leaves none behind.
pub struct Peer {
    pub child: Child,
}

impl Peer {
    pub fn spawn(program: &str, args: &[&str]) -> Peer {
        let child = Command::new(program)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {program}: {e}"));
        Peer { child }
    }

    /// Waits up to `limit` for exit; returns (exit code, stdout, stderr).
    pub fn finish(mut self, limit: Duration) -> (Option<i32>, String, String) {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                let mut out = String::new();
                let mut err = String::new();
                use std::io::Read;
                if let Some(mut s) = self.child.stdout.take() {
                    s.read_to_string(&mut out).unwrap();
                }
                if let Some(mut s) = self.child.stderr.take() {
                    s.read_to_string(&mut err).unwrap();
                }
                return (status.code(), out, err);
            }
            if start.elapsed() > limit {
                let _ = self.child.kill();
                panic!("process did not finish within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Engine processes whose parent is `pid`.
pub use vizdoom::process::engines_of;

/// Waits until `pid` is gone (or a zombie), up to `limit`.
pub fn wait_gone(pid: i32, limit: Duration) -> bool {
    let start = Instant::now();
    while vizdoom::process::is_running(pid) {
        if start.elapsed() > limit {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

/// A binary of the workspace, built beside this test (`make test` builds them first).
pub fn workspace_bin(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/e2e-<hash> -> target/<profile>/<name>
    let path = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target dir")
        .join(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace binaries first (`cargo build --release --workspace`, which `make test` does)",
        path.display()
    );
    path
}

/// The project's Python venv with the PyPI vizdoom package (`make setup` makes it).
pub fn venv_python() -> std::path::PathBuf {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    let python = root.join(".deps/venv-py/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run `make setup`",
        python.display()
    );
    python
}

/// `d2ah-bot host ARGS` in its own process, given a moment to open its port.
pub fn spawn_host(args: &[&str]) -> Peer {
    let mut all = vec!["host"];
    all.extend_from_slice(args);
    let host = Peer::spawn(workspace_bin("d2ah-bot").to_str().unwrap(), &all);
    std::thread::sleep(Duration::from_millis(300));
    host
}

/// Runs a workspace binary to completion; returns (exit code, stdout, stderr).
pub fn run_bin(name: &str, args: &[&str], limit: Duration) -> (Option<i32>, String, String) {
    let bin = workspace_bin(name);
    Peer::spawn(bin.to_str().unwrap(), args).finish(limit)
}

/// A seeded, randomly initialised deathmatch policy written by `d2ah-train init`.
pub fn random_model(dir: &std::path::Path, seed: u64) -> std::path::PathBuf {
    let out = dir.join(format!("random-{seed}.onnx"));
    let (code, stdout, stderr) = run_bin(
        "d2ah-train",
        &[
            "init",
            "--out",
            out.to_str().unwrap(),
            "--seed",
            &seed.to_string(),
        ],
        Duration::from_secs(120),
    );
    assert_eq!(code, Some(0), "d2ah-train init failed: {stdout} {stderr}");
    out
}

/// A JSON file a binary wrote (a match report, a run's config, a demo's sidecar).
pub fn read_json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Plays `d2ah-bot match` of `model` against `bots` built-in bots on cig.wad MAP01 for
/// `minutes` game minutes (`extra`: more players, recording, limits), asserts a clean exit
/// and returns the report it wrote to `report` and its stdout.
pub fn play_match(
    model: &std::path::Path,
    bots: &str,
    minutes: &str,
    extra: &[&str],
    report: &std::path::Path,
    limit: Duration,
) -> (serde_json::Value, String) {
    let mut args = vec![
        "match",
        "--model",
        model.to_str().unwrap(),
        "--map",
        "cig.wad:map01",
        "--bots",
        bots,
        "--timelimit",
        minutes,
        "--json",
        report.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, out, err) = run_bin("d2ah-bot", &args, limit);
    assert_eq!(code, Some(0), "{out} {err}");
    (read_json(report), out)
}

/// A match report's row of player `name`.
pub fn row<'a>(report: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    report["players"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == name)
        .unwrap_or_else(|| panic!("no row for {name}: {report}"))
}

/// `Cpus_allowed_list` of every thread of process `pid`.
pub fn thread_cpu_lists(pid: i32) -> Vec<String> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .map(|task| {
            let status = std::fs::read_to_string(task.unwrap().path().join("status")).unwrap();
            status
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                .unwrap()
                .trim()
                .to_string()
        })
        .collect()
}
