use d2ah_e2e::{engines_of, free_port, wait_gone, Peer};
use std::time::{Duration, Instant};

const PEER: &str = env!("CARGO_BIN_EXE_e2e-peer");

/// The last JSON line a peer printed, as a map of player name to frags.
fn frags(stdout: &str) -> serde_json::Map<String, serde_json::Value> {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON in {stdout:?}"));
    serde_json::from_str::<serde_json::Value>(line)
        .unwrap()
        .as_object()
        .unwrap()
        .clone()
}

#[test]
fn host_and_client_in_two_processes_finish_a_match_and_agree_on_frags() {
    let port = free_port().to_string();
    let host = Peer::spawn(PEER, &["host", &port, "1", "0.5", "10", "2"]);
    std::thread::sleep(Duration::from_millis(300));
    let client = Peer::spawn(PEER, &["join", &port, "Client", "10"]);
    let (client_code, client_out, client_err) = client.finish(Duration::from_secs(120));
    let (host_code, host_out, host_err) = host.finish(Duration::from_secs(30));
    assert_eq!(host_code, Some(0), "host: {host_out} {host_err}");
    assert_eq!(client_code, Some(0), "client: {client_out} {client_err}");
    let (h, c) = (frags(&host_out), frags(&client_out));
    assert_eq!(h, c, "both sides read the same per-player frags");
    assert_eq!(h.len(), 4, "host, client and two bots: {h:?}");
    assert!(h.contains_key("Host") && h.contains_key("Client"));
}

/// A host and a client that joined it and plays, with the client's engine.
struct Playing {
    host: Peer,
    client: Peer,
    client_engines: Vec<i32>,
}

/// Starts a host (3 s step timeout) and a client, and waits until the client plays. `Err`
/// says why not when the client's game ended by itself before the test could kill it:
/// a CI run under load once found its engine gone, the client having exited cleanly with
/// its final frags (`{"Host":1,"Victim":0}`).
fn host_and_playing_client() -> Result<Playing, String> {
    let port = free_port().to_string();
    let mut host = Peer::spawn(PEER, &["host", &port, "1", "5", "3"]);
    std::thread::sleep(Duration::from_millis(300));
    // The victim's own step timeout is long: under load it must not give up before it is
    // killed; the host's 3 s one is what the test is about.
    let mut client = Peer::spawn(PEER, &["join", &port, "Victim", "10"]);
    // Wait until the client is in the game and playing.
    let mut line = String::new();
    {
        use std::io::BufRead;
        let mut reader = std::io::BufReader::new(client.child.stdout.as_mut().unwrap());
        reader.read_line(&mut line).unwrap();
    }
    assert!(line.starts_with("ready"), "client said {line:?}");
    std::thread::sleep(Duration::from_millis(500));
    let client_engines = engines_of(client.pid());
    if client_engines.len() == 1 {
        return Ok(Playing {
            host,
            client,
            client_engines,
        });
    }
    let exited = client.child.try_wait().unwrap();
    let (mut out, mut err) = (String::new(), String::new());
    if exited.is_some() {
        use std::io::Read;
        let _ = client.child.stdout.take().unwrap().read_to_string(&mut out);
        let _ = client.child.stderr.take().unwrap().read_to_string(&mut err);
    }
    let why = format!(
        "the client runs one engine, found {client_engines:?}; client exit {exited:?}: {out} {err}"
    );
    // Only a client that finished its game by itself is worth another try; anything else
    // is a failure of what the test is about.
    assert!(exited.is_some_and(|s| s.success()), "{why}");
    let _ = host.child.kill();
    let _ = host.child.wait();
    Err(why)
}

#[test]
fn killing_one_peer_gives_the_other_a_timeout_and_leaves_no_engine() {
    let mut tries = Vec::new();
    let Playing {
        host,
        mut client,
        client_engines,
    } = loop {
        match host_and_playing_client() {
            Ok(playing) => break playing,
            Err(why) if tries.len() < 2 => tries.push(why),
            Err(why) => {
                panic!("three tries, the client's game ended early each time: {tries:?} {why}")
            }
        }
    };
    let host_pid = host.pid();
    let host_engines = engines_of(host_pid);
    assert_eq!(host_engines.len(), 1, "the host runs one engine");

    let killed = Instant::now();
    client.child.kill().unwrap(); // SIGKILL: no chance to clean up
    let _ = client.child.wait();
    let (code, out, err) = host.finish(Duration::from_secs(30));
    let waited = killed.elapsed();
    assert_eq!(code, Some(3), "host reports a timeout: {out} {err}");
    assert!(out.contains("timeout"), "{out}");
    assert!(
        waited < Duration::from_secs(12),
        "timeout came after {waited:?}"
    );
    for pid in client_engines.into_iter().chain(host_engines) {
        assert!(
            wait_gone(pid, Duration::from_secs(5)),
            "engine {pid} outlived its controller"
        );
    }
}
