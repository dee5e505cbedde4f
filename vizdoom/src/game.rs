//! `Game`: one engine process, owned, watched and always cleaned up.
//!
//! Every blocking engine call runs under a watchdog: if it does not return in time (a
//! multiplayer peer died, the engine hung) the engine is killed, which unblocks
//! libvizdoom, and the call returns [`Error::Timeout`]. The engine is launched through a
//! guard that arms SIGKILL on the death of its controller, and `Drop` kills it too, so no
//! engine outlives its `Game`.
use crate::process;
use crate::runtime::Runtime;
use crate::{
    AutomapMode, Button, Error, GameVariable, Mode, Result, ScreenFormat, ScreenResolution,
};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
pub use vizdoom_sys::Label;
use vizdoom_sys::{flag, query, reward, string, uint, uint_query, RawGame};

/// Engines start one at a time per process, so a new child engine can be told apart.
static INIT_LOCK: Mutex<()> = Mutex::new(());

/// How long blocking calls may take before the engine is declared stalled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timeouts {
    /// `init`: includes a host waiting for its players.
    pub init: Duration,
    /// `make_action`, `advance_action`, `new_episode`, `respawn_player`.
    pub step: Duration,
}

impl Default for Timeouts {
    fn default() -> Timeouts {
        Timeouts {
            init: Duration::from_secs(60),
            step: Duration::from_secs(10),
        }
    }
}

/// The current state: borrowed buffers, valid until the next call on the game.
#[derive(Debug, Clone)]
pub struct State<'a> {
    pub number: u32,
    pub tic: u32,
    /// Values of the available game variables, in their order.
    pub game_variables: &'a [f64],
    pub screen: &'a [u8],
    pub depth: Option<&'a [u8]>,
    pub labels_buffer: Option<&'a [u8]>,
    pub automap: Option<&'a [u8]>,
    /// The labels list; empty unless the labels buffer is on.
    pub labels: Vec<Label>,
    /// Console messages (obituaries, pickups) of the last tics, one per line; empty
    /// unless the notifications buffer is on.
    pub notifications: std::borrow::Cow<'a, str>,
}

/// One player slot as the server sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlayerSlot {
    /// Slot number, 0-based (PLAYERn_FRAGCOUNT is slot n-1).
    pub slot: usize,
    pub name: String,
    pub frags: i32,
    pub afk: bool,
}

/// The players in the game and their frags.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerState {
    pub tic: u32,
    pub player_count: u32,
    pub players: Vec<PlayerSlot>,
}

/// How often the watchdog looks at the call in progress: the hot path only writes two
/// atomics, so a step costs no lock and no thread wake-up.
const WATCH_TICK: Duration = Duration::from_millis(50);

/// No engine targeted yet: while starting, unclaimed engines of this process are killed.
const NO_PID: i32 = 0;

#[derive(Default)]
struct WatchShared {
    /// Nanoseconds since `epoch` at which the call in progress expires; 0 when idle.
    deadline_ns: AtomicU64,
    pid: AtomicI32,
    fired: AtomicBool,
    quit: AtomicBool,
}

struct Watchdog {
    shared: Arc<WatchShared>,
    epoch: Instant,
    thread: Option<JoinHandle<()>>,
}

impl Watchdog {
    fn start() -> Watchdog {
        let shared = Arc::new(WatchShared::default());
        let epoch = Instant::now();
        let inner = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("vizdoom-watchdog".into())
            .spawn(move || watch(&inner, epoch))
            .expect("spawning the watchdog thread");
        Watchdog {
            shared,
            epoch,
            thread: Some(thread),
        }
    }

    fn arm(&self, limit: Duration, pid: Option<i32>) {
        let deadline = (self.epoch.elapsed() + limit).as_nanos().max(1) as u64;
        self.shared
            .pid
            .store(pid.unwrap_or(NO_PID), Ordering::SeqCst);
        self.shared.fired.store(false, Ordering::SeqCst);
        self.shared.deadline_ns.store(deadline, Ordering::SeqCst);
    }

    /// Disarms; true when the watchdog fired during the call.
    fn disarm(&self) -> bool {
        self.shared.deadline_ns.store(0, Ordering::SeqCst);
        self.shared.fired.swap(false, Ordering::SeqCst)
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

fn watch(shared: &WatchShared, epoch: Instant) {
    while !shared.quit.load(Ordering::SeqCst) {
        std::thread::park_timeout(WATCH_TICK);
        let deadline = shared.deadline_ns.load(Ordering::SeqCst);
        if deadline == 0 || (epoch.elapsed().as_nanos() as u64) < deadline {
            continue;
        }
        // Expired: only fire once per call, even if the kill takes a while.
        if shared
            .deadline_ns
            .compare_exchange(deadline, 0, Ordering::SeqCst, Ordering::SeqCst)
            .is_err()
        {
            continue;
        }
        shared.fired.store(true, Ordering::SeqCst);
        let victims = match shared.pid.load(Ordering::SeqCst) {
            NO_PID => process::unclaimed_engines(),
            pid => vec![pid],
        };
        for pid in victims {
            process::kill_hard(pid, Duration::from_secs(2));
        }
    }
}

/// One ViZDoom engine.
pub struct Game {
    raw: RawGame,
    runtime: Runtime,
    watchdog: Watchdog,
    timeouts: Timeouts,
    game_args: Vec<String>,
    engine_pid: Option<i32>,
    button_count: usize,
    labels_on: bool,
    cpu: Option<usize>,
}

impl Game {
    /// A game using the runtime `make setup` built (or `VIZDOOM_DIR`).
    pub fn new() -> Result<Game> {
        Game::with_runtime(Runtime::locate()?)
    }

    pub fn with_runtime(runtime: Runtime) -> Result<Game> {
        let mut raw = RawGame::new()?;
        raw.set_string(string::VIZDOOM_PATH, vizdoom_sys::GUARD_PATH)?;
        raw.set_string(string::DOOM_GAME_PATH, &path_text(&runtime.freedoom2())?)?;
        raw.set_flag(flag::WINDOW_VISIBLE, false)?;
        raw.set_flag(flag::SOUND, false)?;
        Ok(Game {
            raw,
            runtime,
            watchdog: Watchdog::start(),
            timeouts: Timeouts::default(),
            game_args: Vec::new(),
            engine_pid: None,
            button_count: 0,
            labels_on: false,
            cpu: None,
        })
    }

    pub fn runtime(&self) -> &Runtime {
        &self.runtime
    }

    pub fn set_timeouts(&mut self, timeouts: Timeouts) {
        self.timeouts = timeouts;
    }

    /// Loads a standard `.cfg` file. A relative `doom_scenario_path` in it is resolved
    /// against the file's folder, as ViZDoom does.
    pub fn load_config(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(Error::Config {
                path: path.into(),
                message: "no such file".into(),
            });
        }
        self.raw
            .load_config(&path_text(path)?)
            .map_err(|e| Error::Config {
                path: path.into(),
                message: e.message,
            })?;
        // A config may not re-point the engine: it must stay behind the guard.
        self.raw
            .set_string(string::VIZDOOM_PATH, vizdoom_sys::GUARD_PATH)?;
        self.button_count = self.raw.available_buttons()?.len();
        Ok(())
    }

    /// Loads a standard scenario by name (`basic`, `defend_the_center`, `cig`...).
    pub fn load_scenario(&mut self, name: &str) -> Result<PathBuf> {
        let path = self.runtime.scenario(name)?;
        self.load_config(&path)?;
        Ok(path)
    }

    pub fn set_doom_scenario_path(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(Error::FileNotFound(path.display().to_string()));
        }
        Ok(self
            .raw
            .set_string(string::DOOM_SCENARIO_PATH, &path_text(path)?)?)
    }

    pub fn set_doom_map(&mut self, map: &str) -> Result<()> {
        Ok(self.raw.set_string(string::DOOM_MAP, map)?)
    }

    pub fn set_doom_skill(&mut self, skill: u32) -> Result<()> {
        Ok(self.raw.set_uint(uint::DOOM_SKILL, skill)?)
    }

    pub fn set_mode(&mut self, mode: Mode) -> Result<()> {
        Ok(self.raw.set_uint(uint::MODE, mode.raw() as u32)?)
    }

    pub fn mode(&mut self) -> Result<Mode> {
        let raw = self.raw.get_uint(uint_query::MODE)?;
        Ok(Mode::ALL[raw as usize])
    }

    pub fn set_ticrate(&mut self, ticrate: u32) -> Result<()> {
        Ok(self.raw.set_uint(uint::TICRATE, ticrate)?)
    }

    pub fn set_seed(&mut self, seed: u32) -> Result<()> {
        Ok(self.raw.set_uint(uint::SEED, seed)?)
    }

    pub fn set_episode_timeout(&mut self, tics: u32) -> Result<()> {
        Ok(self.raw.set_uint(uint::EPISODE_TIMEOUT, tics)?)
    }

    pub fn set_episode_start_time(&mut self, tics: u32) -> Result<()> {
        Ok(self.raw.set_uint(uint::EPISODE_START_TIME, tics)?)
    }

    pub fn episode_time(&mut self) -> Result<u32> {
        Ok(self.raw.get_uint(uint_query::EPISODE_TIME)?)
    }

    pub fn set_screen_resolution(&mut self, resolution: ScreenResolution) -> Result<()> {
        Ok(self
            .raw
            .set_uint(uint::SCREEN_RESOLUTION, resolution.raw() as u32)?)
    }

    pub fn set_screen_format(&mut self, format: ScreenFormat) -> Result<()> {
        Ok(self
            .raw
            .set_uint(uint::SCREEN_FORMAT, format.raw() as u32)?)
    }

    pub fn screen_format(&mut self) -> Result<ScreenFormat> {
        let raw = self.raw.get_uint(uint_query::SCREEN_FORMAT)?;
        Ok(ScreenFormat::ALL[raw as usize])
    }

    /// Width, height and bytes per pixel of the screen buffer.
    pub fn screen_shape(&mut self) -> Result<(usize, usize, usize)> {
        Ok((
            self.raw.get_uint(uint_query::SCREEN_WIDTH)? as usize,
            self.raw.get_uint(uint_query::SCREEN_HEIGHT)? as usize,
            self.raw.get_uint(uint_query::SCREEN_CHANNELS)? as usize,
        ))
    }

    pub fn set_depth_buffer_enabled(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::DEPTH_BUFFER, on)?)
    }

    pub fn set_labels_buffer_enabled(&mut self, on: bool) -> Result<()> {
        self.raw.set_flag(flag::LABELS_BUFFER, on)?;
        self.labels_on = on;
        Ok(())
    }

    pub fn set_automap_buffer_enabled(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::AUTOMAP_BUFFER, on)?)
    }

    pub fn set_automap_mode(&mut self, mode: AutomapMode) -> Result<()> {
        Ok(self.raw.set_uint(uint::AUTOMAP_MODE, mode.raw() as u32)?)
    }

    /// Whether the depth, labels and automap buffers are on, in that order.
    pub fn privileged_buffers(&mut self) -> Result<(bool, bool, bool)> {
        Ok((
            self.raw.get_flag(query::DEPTH_BUFFER)?,
            self.raw.get_flag(query::LABELS_BUFFER)?,
            self.raw.get_flag(query::AUTOMAP_BUFFER)?,
        ))
    }

    /// Console messages in the state, covering the last `tics` tics.
    pub fn set_notifications_buffer(&mut self, on: bool, tics: u32) -> Result<()> {
        self.raw.set_flag(flag::NOTIFICATIONS_BUFFER, on)?;
        Ok(self.raw.set_uint(uint::NOTIFICATIONS_BUFFER_TICS, tics)?)
    }

    pub fn set_objects_info_enabled(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::OBJECTS_INFO, on)?)
    }

    pub fn set_render_hud(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_HUD, on)?)
    }

    pub fn set_render_minimal_hud(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_MINIMAL_HUD, on)?)
    }

    pub fn set_render_weapon(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_WEAPON, on)?)
    }

    pub fn set_render_crosshair(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_CROSSHAIR, on)?)
    }

    pub fn set_render_decals(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_DECALS, on)?)
    }

    pub fn set_render_particles(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_PARTICLES, on)?)
    }

    pub fn set_render_effects_sprites(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_EFFECTS_SPRITES, on)?)
    }

    pub fn set_render_messages(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_MESSAGES, on)?)
    }

    pub fn set_render_corpses(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_CORPSES, on)?)
    }

    pub fn set_render_screen_flashes(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_SCREEN_FLASHES, on)?)
    }

    pub fn set_render_all_frames(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::RENDER_ALL_FRAMES, on)?)
    }

    pub fn set_window_visible(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::WINDOW_VISIBLE, on)?)
    }

    pub fn set_console_enabled(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::CONSOLE, on)?)
    }

    pub fn set_sound_enabled(&mut self, on: bool) -> Result<()> {
        Ok(self.raw.set_flag(flag::SOUND, on)?)
    }

    pub fn set_living_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::LIVING, value)?)
    }

    pub fn set_death_penalty(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::DEATH_PENALTY, value)?)
    }

    pub fn set_kill_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::KILL, value)?)
    }

    pub fn set_frag_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::FRAG, value)?)
    }

    pub fn set_hit_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::HIT, value)?)
    }

    pub fn set_damage_made_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::DAMAGE_MADE, value)?)
    }

    pub fn set_damage_taken_penalty(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::DAMAGE_TAKEN_PENALTY, value)?)
    }

    pub fn set_health_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::HEALTH, value)?)
    }

    pub fn set_armor_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::ARMOR, value)?)
    }

    pub fn set_item_reward(&mut self, value: f64) -> Result<()> {
        Ok(self.raw.set_reward(reward::ITEM, value)?)
    }

    pub fn set_available_buttons(&mut self, buttons: &[Button]) -> Result<()> {
        let raw: Vec<i32> = buttons.iter().map(|b| b.raw()).collect();
        self.raw.set_available_buttons(&raw)?;
        self.button_count = buttons.len();
        Ok(())
    }

    /// Sets the buttons from engine names, rejecting unknown ones by name.
    pub fn set_available_buttons_by_name(&mut self, names: &[&str]) -> Result<()> {
        let buttons = names
            .iter()
            .map(|n| {
                Button::from_name(n).ok_or_else(|| Error::UnknownName {
                    kind: "button",
                    name: n.to_string(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        self.set_available_buttons(&buttons)
    }

    pub fn available_buttons(&mut self) -> Result<Vec<Button>> {
        let raw = self.raw.available_buttons()?;
        Ok(raw
            .into_iter()
            .filter_map(|r| Button::ALL.get(r as usize).copied())
            .collect())
    }

    /// Caps a delta button's value (e.g. degrees of turn per tic).
    pub fn set_button_max_value(&mut self, button: Button, value: f64) -> Result<()> {
        Ok(self.raw.set_button_max_value(button.raw(), value)?)
    }

    pub fn set_available_game_variables(&mut self, vars: &[GameVariable]) -> Result<()> {
        let raw: Vec<i32> = vars.iter().map(|v| v.raw()).collect();
        Ok(self.raw.set_available_game_variables(&raw)?)
    }

    pub fn available_game_variables(&mut self) -> Result<Vec<GameVariable>> {
        let raw = self.raw.available_game_variables()?;
        Ok(raw
            .into_iter()
            .filter_map(|r| GameVariable::ALL.get(r as usize).copied())
            .collect())
    }

    pub fn game_variable(&mut self, var: GameVariable) -> Result<f64> {
        Ok(self.raw.game_variable(var.raw())?)
    }

    /// Engine command-line arguments (`-host 2 -deathmatch ...`), split on whitespace.
    pub fn add_game_args(&mut self, args: &str) {
        self.game_args
            .extend(args.split_whitespace().map(str::to_string));
    }

    pub fn clear_game_args(&mut self) {
        self.game_args.clear();
    }

    pub fn game_args(&self) -> &[String] {
        &self.game_args
    }

    /// Starts the engine. A host waits here for its players.
    pub fn init(&mut self) -> Result<()> {
        let engine = path_text(&self.runtime.engine())?;
        if engine.contains(char::is_whitespace) {
            return Err(Error::InvalidArgument(format!(
                "the engine path may not contain spaces: {engine}"
            )));
        }
        let mut args = self.game_args.join(" ");
        args.push_str(" -vzd-engine ");
        args.push_str(&engine);
        self.raw.set_string(string::GAME_ARGS, &args)?;

        // Each engine makes `./_vizdoom/` as it starts, and exits when another engine (of any
        // process) made it first: "Failed to create ./_vizdoom/ directory: File exists".
        // Made here, an existing one is fine; a failure is left for the engine to report.
        let _ = std::fs::create_dir_all("_vizdoom");
        let _serial = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        self.watchdog.arm(self.timeouts.init, None);
        let result = self.raw.init();
        let fired = self.watchdog.disarm();
        if fired {
            return Err(Error::Timeout {
                operation: "init",
                limit: self.timeouts.init,
            });
        }
        result?;
        let id = self.raw.instance_id()?;
        let pid = process::engine_with_instance(&id).ok_or_else(|| {
            Error::Engine(format!(
                "engine for instance {id} started but its process was not found"
            ))
        })?;
        process::claim(pid);
        self.engine_pid = Some(pid);
        self.button_count = self.raw.available_buttons()?.len();
        if let Some(cpu) = self.cpu {
            self.pin_to_cpu(cpu)?;
        }
        Ok(())
    }

    /// Runs the engine and the calling thread (the one that steps it) on the one CPU
    /// `cpu`, now if the engine is running, else from `init` on. In sync mode every tic is
    /// a hand-over between the two; on one core that needs no cross-CPU wake-up, which
    /// on virtual machines costs more than the tic itself (see `make bench-engine`).
    /// The calling thread keeps the pin: call it from a thread that only steps games.
    pub fn pin_to_cpu(&mut self, cpu: usize) -> Result<()> {
        let allowed = process::allowed_cpus();
        if !allowed.contains(&cpu) {
            return Err(Error::InvalidArgument(format!(
                "CPU {cpu} is not among this process's CPUs {allowed:?}"
            )));
        }
        self.cpu = Some(cpu);
        if !process::pin_current_thread(cpu) {
            return Err(Error::InvalidArgument(format!(
                "the kernel refused to pin this thread to CPU {cpu}"
            )));
        }
        if let Some(pid) = self.engine_pid {
            if !process::pin_process(pid, cpu) {
                return Err(Error::InvalidArgument(format!(
                    "the kernel refused to pin engine {pid} to CPU {cpu}"
                )));
            }
        }
        Ok(())
    }

    /// The engine's process id, once started.
    pub fn engine_pid(&self) -> Option<i32> {
        self.engine_pid
    }

    fn watched<T>(
        &mut self,
        operation: &'static str,
        call: impl FnOnce(&mut RawGame) -> std::result::Result<T, vizdoom_sys::RawError>,
    ) -> Result<T> {
        let limit = self.timeouts.step;
        self.watchdog.arm(limit, self.engine_pid);
        let result = call(&mut self.raw);
        if self.watchdog.disarm() {
            return Err(Error::Timeout { operation, limit });
        }
        Ok(result?)
    }

    pub fn new_episode(&mut self) -> Result<()> {
        self.watched("new_episode", |raw| raw.new_episode(None))
    }

    /// Starts an episode recorded to a demo file (`.lmp`).
    pub fn new_episode_recorded(&mut self, demo: &Path) -> Result<()> {
        let demo = path_text(demo)?;
        self.watched("new_episode", |raw| raw.new_episode(Some(&demo)))
    }

    /// Plays back a demo recorded with [`Game::new_episode_recorded`], seen by `player`.
    pub fn replay_episode(&mut self, demo: &Path, player: u32) -> Result<()> {
        if !demo.exists() {
            return Err(Error::FileNotFound(demo.display().to_string()));
        }
        let demo = path_text(demo)?;
        self.watched("replay_episode", |raw| raw.replay_episode(&demo, player))
    }

    fn check_action(&self, action: &[f64]) -> Result<()> {
        if action.len() != self.button_count {
            return Err(Error::ActionLength {
                got: action.len(),
                expected: self.button_count,
            });
        }
        Ok(())
    }

    /// Holds `action` for `tics` tics and returns the reward gained meanwhile.
    pub fn make_action(&mut self, action: &[f64], tics: u32) -> Result<f64> {
        self.check_action(action)?;
        self.watched("make_action", |raw| raw.make_action(action, tics))
    }

    pub fn set_action(&mut self, action: &[f64]) -> Result<()> {
        self.check_action(action)?;
        Ok(self.raw.set_action(action)?)
    }

    pub fn advance_action(&mut self, tics: u32, update_state: bool) -> Result<()> {
        self.watched("advance_action", |raw| {
            raw.advance_action(tics, update_state)
        })
    }

    pub fn respawn_player(&mut self) -> Result<()> {
        self.watched("respawn_player", |raw| raw.respawn_player())
    }

    pub fn send_game_command(&mut self, command: &str) -> Result<()> {
        Ok(self.raw.send_game_command(command)?)
    }

    pub fn is_running(&mut self) -> Result<bool> {
        Ok(self.raw.get_flag(query::RUNNING)?)
    }

    pub fn is_episode_finished(&mut self) -> Result<bool> {
        Ok(self.raw.get_flag(query::EPISODE_FINISHED)?)
    }

    pub fn is_player_dead(&mut self) -> Result<bool> {
        Ok(self.raw.get_flag(query::PLAYER_DEAD)?)
    }

    pub fn is_multiplayer_game(&mut self) -> Result<bool> {
        Ok(self.raw.get_flag(query::MULTIPLAYER)?)
    }

    pub fn total_reward(&mut self) -> Result<f64> {
        Ok(self.raw.total_reward()?)
    }

    pub fn last_reward(&mut self) -> Result<f64> {
        Ok(self.raw.last_reward()?)
    }

    /// The current state, or `None` once the episode is over.
    pub fn state(&mut self) -> Result<Option<State<'_>>> {
        let labels_on = self.labels_on;
        let Some((b, labels)) = self.raw.update_state(labels_on)? else {
            return Ok(None);
        };
        Ok(Some(State {
            number: b.number,
            tic: b.tic,
            game_variables: b.game_variables,
            screen: b.screen,
            depth: b.depth,
            labels_buffer: b.labels,
            automap: b.automap,
            labels,
            notifications: String::from_utf8_lossy(b.notifications),
        }))
    }

    /// Who is in the game and their frags (multiplayer).
    pub fn server_state(&mut self) -> Result<ServerState> {
        let s = self.raw.server_state()?;
        let players = (0..s.in_game.len())
            .filter(|i| s.in_game[*i])
            .map(|i| PlayerSlot {
                slot: i,
                name: s.names[i].clone(),
                frags: s.frags[i],
                afk: s.afk[i],
            })
            .collect();
        Ok(ServerState {
            tic: s.tic,
            player_count: s.player_count,
            players,
        })
    }

    /// Closes the engine and makes sure its process is gone.
    pub fn close(&mut self) -> Result<()> {
        let result = self.raw.close();
        self.reap();
        Ok(result?)
    }

    fn reap(&mut self) {
        if let Some(pid) = self.engine_pid.take() {
            if process::is_running(pid) {
                process::kill_hard(pid, Duration::from_secs(2));
            }
            process::release(pid);
        }
    }
}

impl Drop for Game {
    fn drop(&mut self) {
        // Kill first: closing a game whose peer died can block inside libvizdoom.
        self.reap();
        let _ = self.raw.close();
    }
}

fn path_text(path: &Path) -> Result<String> {
    path.to_str()
        .map(str::to_string)
        .ok_or_else(|| Error::InvalidArgument(format!("path is not UTF-8: {}", path.display())))
}
