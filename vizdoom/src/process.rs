//! Finding and killing engine processes through `/proc`: libvizdoom does not tell us the
//! pid of the engine it launched, so we find it among our children.
use std::collections::HashSet;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Engine pids already owned by a `Game` of this process.
static CLAIMED: Mutex<Option<HashSet<i32>>> = Mutex::new(None);

/// The engine's process name (the guard execs into it, keeping its pid).
const ENGINE_COMM: &str = "vizdoom";

struct ProcStat {
    pid: i32,
    comm: String,
    state: char,
    ppid: i32,
}

fn read_stat(pid: i32) -> Option<ProcStat> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // comm sits in parentheses and may contain spaces: split at the last ')'.
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let comm = text[open + 1..close].to_string();
    let mut rest = text[close + 1..].split_whitespace();
    let state = rest.next()?.chars().next()?;
    let ppid = rest.next()?.parse().ok()?;
    Some(ProcStat {
        pid,
        comm,
        state,
        ppid,
    })
}

/// The entries of `dir` named by a number (pids under /proc, tids under /proc/PID/task).
fn numbered_entries(dir: &str) -> Vec<i32> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .collect()
}

fn all_pids() -> Vec<i32> {
    numbered_entries("/proc")
}

/// Live engine processes whose parent is `parent`.
pub fn engines_of(parent: i32) -> Vec<i32> {
    all_pids()
        .into_iter()
        .filter_map(read_stat)
        .filter(|s| s.ppid == parent && s.comm == ENGINE_COMM && s.state != 'Z')
        .map(|s| s.pid)
        .collect()
}

/// Live engine processes whose parent is this process.
pub(crate) fn own_engines() -> Vec<i32> {
    engines_of(std::process::id() as i32)
}

/// Our live engines that no `Game` has claimed yet.
pub(crate) fn unclaimed_engines() -> Vec<i32> {
    let claimed = CLAIMED.lock().unwrap_or_else(|e| e.into_inner());
    let empty = HashSet::new();
    let set = claimed.as_ref().unwrap_or(&empty);
    own_engines()
        .into_iter()
        .filter(|p| !set.contains(p))
        .collect()
}

/// The engine started with `+viz_instance_id <id>`.
pub(crate) fn engine_with_instance(id: &str) -> Option<i32> {
    own_engines().into_iter().find(|&pid| {
        command_line(pid).is_some_and(|args| {
            args.windows(2)
                .any(|w| w[0] == "+viz_instance_id" && w[1] == id)
        })
    })
}

/// The command line of process `pid`, one argument each, while it runs.
pub fn command_line(pid: i32) -> Option<Vec<String>> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    Some(
        raw.split(|b| *b == 0)
            .map(|arg| String::from_utf8_lossy(arg).into_owned())
            .collect(),
    )
}

pub(crate) fn claim(pid: i32) {
    let mut claimed = CLAIMED.lock().unwrap_or_else(|e| e.into_inner());
    claimed.get_or_insert_with(HashSet::new).insert(pid);
}

pub(crate) fn release(pid: i32) {
    let mut claimed = CLAIMED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(set) = claimed.as_mut() {
        set.remove(&pid);
    }
}

/// Whether `pid` is alive and not a zombie.
pub fn is_running(pid: i32) -> bool {
    read_stat(pid).is_some_and(|s| s.state != 'Z')
}

/// SIGKILL (the engine ignores SIGTERM), then wait up to `wait` for it to be gone.
pub fn kill_hard(pid: i32, wait: Duration) -> bool {
    vizdoom_sys::kill_process(pid, libc_sigkill());
    let start = Instant::now();
    while is_running(pid) {
        if start.elapsed() > wait {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    true
}

/// SIGKILL to every process of group `pgid` (a child started in its own group).
pub fn kill_group(pgid: i32) -> bool {
    pgid > 1 && vizdoom_sys::kill_process(-pgid, libc_sigkill())
}

/// Every `vizdoom` process on the machine, ours or not (tests check none is left).
pub fn all_engines() -> Vec<i32> {
    all_pids()
        .into_iter()
        .filter_map(read_stat)
        .filter(|s| s.comm == ENGINE_COMM && s.state != 'Z')
        .map(|s| s.pid)
        .collect()
}

/// The CPUs this process may run on, ascending: the mask its threads had when first
/// asked, before any pin of ours narrowed one of them.
pub fn allowed_cpus() -> Vec<usize> {
    static FIRST: std::sync::OnceLock<Vec<usize>> = std::sync::OnceLock::new();
    FIRST.get_or_init(vizdoom_sys::allowed_cpus).clone()
}

/// Pins the calling thread to `cpu`; what it starts later inherits the mask.
pub fn pin_current_thread(cpu: usize) -> bool {
    vizdoom_sys::pin_thread(0, cpu)
}

/// Pins every thread of process `pid` to `cpu`; true when all of them took it.
pub fn pin_process(pid: i32, cpu: usize) -> bool {
    let tids = numbered_entries(&format!("/proc/{pid}/task"));
    !tids.is_empty()
        && tids
            .into_iter()
            .all(|tid| vizdoom_sys::pin_thread(tid, cpu))
}

const fn libc_sigkill() -> i32 {
    9
}
