use d2ah_e2e::{
    engines_of, play_match, random_model, read_json, run_bin, wait_gone, workspace_bin, Peer,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Processes whose command line mentions `marker` (a test's temporary folder).
fn processes_mentioning(marker: &str) -> Vec<i32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|pid| vizdoom::process::is_running(*pid))
        .filter(|&pid| {
            vizdoom::process::command_line(pid)
                .is_some_and(|args| args.iter().any(|arg| arg.contains(marker)))
        })
        .collect()
}

/// Runs `d2ah-bot ARGS` to the end, noting every engine it starts; returns (exit code,
/// stdout, stderr, engines seen).
fn run_bot_watching_engines(
    args: &[&str],
    limit: Duration,
) -> (Option<i32>, String, String, Vec<i32>) {
    let bin = workspace_bin("d2ah-bot");
    let mut peer = Peer::spawn(bin.to_str().unwrap(), args);
    let start = Instant::now();
    let mut engines = Vec::new();
    while peer.child.try_wait().unwrap().is_none() && start.elapsed() < limit {
        for pid in engines_of(peer.pid()) {
            if !engines.contains(&pid) {
                engines.push(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, out, err) = peer.finish(Duration::from_secs(1));
    (code, out, err, engines)
}

/// Every frame of a GIF, decoded with the `image` crate.
fn gif_frames(path: &Path) -> Vec<image::RgbaImage> {
    use image::AnimationDecoder;
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let decoder = image::codecs::gif::GifDecoder::new(file).expect("a GIF file");
    decoder
        .into_frames()
        .collect_frames()
        .expect("every frame decodes")
        .into_iter()
        .map(|f| f.into_buffer())
        .collect()
}

#[test]
fn a_recorded_match_writes_a_demo_that_replays_into_a_gif() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().to_str().unwrap().to_string();
    let model = random_model(dir.path(), 21);
    let demos = dir.path().join("demos");
    let (report, _) = play_match(
        &model,
        "1",
        "0.5",
        &["--record", demos.to_str().unwrap()],
        &dir.path().join("report.json"),
        Duration::from_secs(240),
    );
    let played = &report["matches"][0];
    assert_eq!(played["status"], "completed", "{report}");
    let demo = PathBuf::from(
        played["demo"]
            .as_str()
            .unwrap_or_else(|| panic!("{report}")),
    );
    assert!(demo.starts_with(&demos), "{}", demo.display());
    assert!(
        std::fs::metadata(&demo).unwrap().len() > 100,
        "an empty demo"
    );
    // The sidecar names the WAD and who held which player number.
    let info = read_json(&demo.with_extension("json"));
    assert_eq!(info["map"], "map01", "{info}");
    assert!(info["wad"].as_str().unwrap().ends_with("cig.wad"), "{info}");
    let d2ah = info["players"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "D2AH")
        .unwrap_or_else(|| panic!("{info}"));
    let number = d2ah["number"].as_u64().unwrap();
    assert!(number >= 2, "player 1 is the spectating host: {info}");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !processes_mentioning(&marker).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        processes_mentioning(&marker).is_empty(),
        "the match left its host, players or engines running"
    );

    // The whole demo, through our bot's eyes (the default player), one frame a second.
    let gif = dir.path().join("out.gif");
    let (code, out, err, engines) = run_bot_watching_engines(
        &[
            "replay",
            demo.to_str().unwrap(),
            "--gif",
            gif.to_str().unwrap(),
            "--every",
            "35",
        ],
        Duration::from_secs(180),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    assert!(out.contains(&format!("as player {number} (D2AH)")), "{out}");
    let tics: u64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no tic count in {out:?}"));
    let match_tics = played["tics"].as_u64().unwrap();
    // Under load the host's last tics may not reach the demo before it closes; most of
    // the match must be there, and no more than the match.
    assert!(
        2 * tics >= match_tics && tics <= match_tics + 35,
        "the demo replays {tics} tics of a {match_tics}-tic match"
    );
    assert!(!engines.is_empty(), "the replay ran an engine");
    for pid in engines {
        assert!(
            wait_gone(pid, Duration::from_secs(5)),
            "replay engine {pid} left running"
        );
    }

    let frames = gif_frames(&gif);
    assert!(
        frames.len() as u64 >= tics / 35,
        "{} frames for {tics} tics",
        frames.len()
    );
    for frame in &frames {
        assert_eq!(frame.dimensions(), (320, 240));
    }
    // Real pictures: not one flat colour, and the view changes over the match.
    let flat = |f: &image::RgbaImage| f.pixels().all(|p| p == f.get_pixel(0, 0));
    assert!(frames.iter().filter(|f| !flat(f)).count() >= frames.len() / 2);
    assert!(
        frames.windows(2).any(|w| w[0] != w[1]),
        "every frame is the same"
    );

    // A stretch: seconds 10 to 14, one frame a second.
    let stretch = dir.path().join("stretch.gif");
    let (code, out, err) = run_bin(
        "d2ah-bot",
        &[
            "replay",
            demo.to_str().unwrap(),
            "--gif",
            stretch.to_str().unwrap(),
            "--every",
            "35",
            "--from",
            "10",
            "--seconds",
            "14",
        ],
        Duration::from_secs(180),
    );
    assert_eq!(code, Some(0), "{out} {err}");
    let stretch = gif_frames(&stretch);
    assert_eq!(stretch.len(), 4, "tics 350, 385, 420 and 455");
    assert_eq!(
        stretch[0], frames[10],
        "the frame of second 10 of the whole demo"
    );
}

#[test]
fn replay_refuses_a_missing_demo_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing.lmp");
    let (code, out, err) = run_bin(
        "d2ah-bot",
        &["replay", missing.to_str().unwrap(), "--gif", "/dev/null"],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(1), "{out} {err}");
    assert!(err.contains("no demo file"), "{err}");
}
