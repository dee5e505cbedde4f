//! The only owner of a `vzd_game` pointer: each method is one shim call, its status
//! turned into a [`RawError`] carrying the shim's error kind and message.
use crate::*;
use std::ffi::{CStr, CString};
use std::os::raw::c_int;

/// A failed shim call: the status code (`VZD_ERR_*`) and the engine's message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawError {
    pub code: c_int,
    pub message: String,
}

pub type RawResult<T> = Result<T, RawError>;

fn check(status: c_int) -> RawResult<()> {
    if status == VZD_OK {
        return Ok(());
    }
    // SAFETY: the shim returns a pointer to a thread-local NUL-terminated string.
    let message = unsafe { CStr::from_ptr(vzd_last_error()) }
        .to_string_lossy()
        .into_owned();
    Err(RawError {
        code: status,
        message,
    })
}

fn c_string(text: &str) -> RawResult<CString> {
    CString::new(text).map_err(|_| RawError {
        code: VZD_ERR_INVALID_ARGUMENT,
        message: format!("string contains a NUL byte: {text:?}"),
    })
}

fn name_of(raw: &[std::os::raw::c_char]) -> String {
    let bytes: Vec<u8> = raw
        .iter()
        .take_while(|c| **c != 0)
        .map(|c| *c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// One object on screen, from the labels list: copied out of the state, and what
/// `vizdoom` hands out as its `Label` (a second copy would add nothing).
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// The value of this object's pixels in the labels buffer.
    pub value: u8,
    /// Bounding box on screen, in pixels.
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    pub object_id: u32,
    pub object_name: String,
    pub object_category: String,
    pub position: [f64; 3],
    pub angle: f64,
    pub pitch: f64,
    pub roll: f64,
    pub velocity: [f64; 3],
}

/// The server's view of the players, slot by slot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawServerState {
    pub tic: u32,
    pub player_count: u32,
    pub in_game: Vec<bool>,
    pub frags: Vec<i32>,
    pub names: Vec<String>,
    pub afk: Vec<bool>,
    pub last_action_tic: Vec<u32>,
    pub last_kill_tic: Vec<u32>,
}

/// Borrowed views of the current state's buffers; they live until the next call that
/// changes the game, which the borrow on the [`RawGame`] enforces.
#[derive(Debug, Clone, Copy)]
pub struct RawBuffers<'a> {
    pub number: u32,
    pub tic: u32,
    pub game_variables: &'a [f64],
    pub screen: &'a [u8],
    pub depth: Option<&'a [u8]>,
    pub labels: Option<&'a [u8]>,
    pub automap: Option<&'a [u8]>,
    pub labels_count: usize,
    /// Console messages of the last tics; empty unless the notifications buffer is on.
    pub notifications: &'a [u8],
}

/// Owns one `DoomGame`; dropping it closes the engine.
pub struct RawGame {
    ptr: *mut vzd_game,
}

// SAFETY: a DoomGame is not tied to the thread that made it; it only must not be used
// from two threads at once, which `&mut self` on every call guarantees.
unsafe impl Send for RawGame {}

impl Drop for RawGame {
    fn drop(&mut self) {
        // SAFETY: ptr came from vzd_new and is freed exactly once here.
        unsafe { vzd_free(self.ptr) };
    }
}

/// Slice from a shim pointer and length, `None` when the buffer is absent.
///
/// # Safety
/// `ptr` must be valid for `len` bytes for the lifetime `'a`.
unsafe fn slice<'a, T>(ptr: *const T, len: usize) -> Option<&'a [T]> {
    if ptr.is_null() {
        None
    } else {
        Some(std::slice::from_raw_parts(ptr, len))
    }
}

impl RawGame {
    pub fn new() -> RawResult<RawGame> {
        let mut ptr = std::ptr::null_mut();
        // SAFETY: the shim writes a fresh game pointer on success.
        check(unsafe { vzd_new(&mut ptr) })?;
        Ok(RawGame { ptr })
    }

    pub fn load_config(&mut self, path: &str) -> RawResult<()> {
        let path = c_string(path)?;
        // SAFETY (all calls below): self.ptr is a live game; strings outlive the call.
        check(unsafe { vzd_load_config(self.ptr, path.as_ptr()) })
    }

    pub fn init(&mut self) -> RawResult<()> {
        check(unsafe { vzd_init(self.ptr) })
    }

    pub fn close(&mut self) -> RawResult<()> {
        check(unsafe { vzd_close(self.ptr) })
    }

    pub fn new_episode(&mut self, record_path: Option<&str>) -> RawResult<()> {
        let path = c_string(record_path.unwrap_or(""))?;
        check(unsafe { vzd_new_episode(self.ptr, path.as_ptr()) })
    }

    pub fn replay_episode(&mut self, path: &str, player: u32) -> RawResult<()> {
        let path = c_string(path)?;
        check(unsafe { vzd_replay_episode(self.ptr, path.as_ptr(), player) })
    }

    pub fn instance_id(&mut self) -> RawResult<String> {
        let mut buf = [0 as std::os::raw::c_char; 64];
        check(unsafe { vzd_instance_id(self.ptr, buf.as_mut_ptr(), buf.len()) })?;
        Ok(name_of(&buf))
    }

    pub fn set_flag(&mut self, flag: c_int, value: bool) -> RawResult<()> {
        check(unsafe { vzd_set_flag(self.ptr, flag, value as c_int) })
    }

    pub fn get_flag(&mut self, query: c_int) -> RawResult<bool> {
        let mut out = 0;
        check(unsafe { vzd_get_flag(self.ptr, query, &mut out) })?;
        Ok(out != 0)
    }

    pub fn set_reward(&mut self, which: c_int, value: f64) -> RawResult<()> {
        check(unsafe { vzd_set_reward(self.ptr, which, value) })
    }

    pub fn set_string(&mut self, which: c_int, value: &str) -> RawResult<()> {
        let value = c_string(value)?;
        check(unsafe { vzd_set_string(self.ptr, which, value.as_ptr()) })
    }

    pub fn set_uint(&mut self, which: c_int, value: u32) -> RawResult<()> {
        check(unsafe { vzd_set_uint(self.ptr, which, value) })
    }

    pub fn get_uint(&mut self, which: c_int) -> RawResult<u32> {
        let mut out = 0;
        check(unsafe { vzd_get_uint(self.ptr, which, &mut out) })?;
        Ok(out)
    }

    pub fn set_available_buttons(&mut self, buttons: &[i32]) -> RawResult<()> {
        check(unsafe { vzd_set_available_buttons(self.ptr, buttons.as_ptr(), buttons.len()) })
    }

    pub fn available_buttons(&mut self) -> RawResult<Vec<i32>> {
        let mut out = vec![0i32; 64];
        let mut len = 0;
        check(unsafe {
            vzd_get_available_buttons(self.ptr, out.as_mut_ptr(), out.len(), &mut len)
        })?;
        out.truncate(len.min(64));
        Ok(out)
    }

    pub fn set_button_max_value(&mut self, button: i32, value: f64) -> RawResult<()> {
        check(unsafe { vzd_set_button_max_value(self.ptr, button, value) })
    }

    pub fn set_available_game_variables(&mut self, vars: &[i32]) -> RawResult<()> {
        check(unsafe { vzd_set_available_game_variables(self.ptr, vars.as_ptr(), vars.len()) })
    }

    pub fn available_game_variables(&mut self) -> RawResult<Vec<i32>> {
        let mut out = vec![0i32; 256];
        let mut len = 0;
        check(unsafe {
            vzd_get_available_game_variables(self.ptr, out.as_mut_ptr(), out.len(), &mut len)
        })?;
        out.truncate(len.min(256));
        Ok(out)
    }

    pub fn game_variable(&mut self, var: i32) -> RawResult<f64> {
        let mut out = 0.0;
        check(unsafe { vzd_get_game_variable(self.ptr, var, &mut out) })?;
        Ok(out)
    }

    pub fn set_action(&mut self, action: &[f64]) -> RawResult<()> {
        check(unsafe { vzd_set_action(self.ptr, action.as_ptr(), action.len()) })
    }

    pub fn advance_action(&mut self, tics: u32, update_state: bool) -> RawResult<()> {
        check(unsafe { vzd_advance_action(self.ptr, tics, update_state as c_int) })
    }

    pub fn make_action(&mut self, action: &[f64], tics: u32) -> RawResult<f64> {
        let mut reward = 0.0;
        check(unsafe {
            vzd_make_action(self.ptr, action.as_ptr(), action.len(), tics, &mut reward)
        })?;
        Ok(reward)
    }

    pub fn respawn_player(&mut self) -> RawResult<()> {
        check(unsafe { vzd_respawn_player(self.ptr) })
    }

    pub fn send_game_command(&mut self, command: &str) -> RawResult<()> {
        let command = c_string(command)?;
        check(unsafe { vzd_send_game_command(self.ptr, command.as_ptr()) })
    }

    pub fn last_reward(&mut self) -> RawResult<f64> {
        let mut out = 0.0;
        check(unsafe { vzd_last_reward(self.ptr, &mut out) })?;
        Ok(out)
    }

    pub fn total_reward(&mut self) -> RawResult<f64> {
        let mut out = 0.0;
        check(unsafe { vzd_total_reward(self.ptr, &mut out) })?;
        Ok(out)
    }

    /// Fetches the current state with its labels list; `Ok(None)` when the game has
    /// none (episode over). Labels are copied only when `with_labels` is set.
    pub fn update_state(
        &mut self,
        with_labels: bool,
    ) -> RawResult<Option<(RawBuffers<'_>, Vec<Label>)>> {
        let mut b = std::mem::MaybeUninit::<vzd_buffers>::zeroed();
        let status = unsafe { vzd_update_state(self.ptr, b.as_mut_ptr()) };
        if status == VZD_ERR_NO_STATE {
            return Ok(None);
        }
        check(status)?;
        // SAFETY: on success the shim filled every field.
        let b = unsafe { b.assume_init() };
        let mut labels = Vec::new();
        if with_labels {
            labels.reserve(b.labels_count);
            for index in 0..b.labels_count {
                labels.push(self.state_label(index)?);
            }
        }
        // SAFETY: the pointers stay valid while the state is held by the game, i.e.
        // until the next &mut call on self, which the returned borrow prevents.
        let buffers = unsafe {
            RawBuffers {
                number: b.number,
                tic: b.tic,
                game_variables: slice(b.game_variables, b.game_variables_len).unwrap_or(&[]),
                screen: slice(b.screen, b.screen_len).unwrap_or(&[]),
                depth: slice(b.depth, b.depth_len),
                labels: slice(b.labels, b.labels_len),
                automap: slice(b.automap, b.automap_len),
                labels_count: b.labels_count,
                notifications: slice(b.notifications as *const u8, b.notifications_len)
                    .unwrap_or(&[]),
            }
        };
        Ok(Some((buffers, labels)))
    }

    /// Label `index` of the state fetched by the last [`RawGame::update_state`].
    fn state_label(&mut self, index: usize) -> RawResult<Label> {
        let mut l = std::mem::MaybeUninit::<vzd_label>::zeroed();
        check(unsafe { vzd_state_label(self.ptr, index, l.as_mut_ptr()) })?;
        // SAFETY: filled by the shim on success.
        let l = unsafe { l.assume_init() };
        Ok(Label {
            value: l.value,
            x: l.x,
            y: l.y,
            width: l.width,
            height: l.height,
            object_id: l.object_id,
            object_name: name_of(&l.name),
            object_category: name_of(&l.category),
            position: l.position,
            angle: l.angle,
            pitch: l.pitch,
            roll: l.roll,
            velocity: l.velocity,
        })
    }

    pub fn server_state(&mut self) -> RawResult<RawServerState> {
        let mut s = std::mem::MaybeUninit::<vzd_server_state>::zeroed();
        check(unsafe { vzd_get_server_state(self.ptr, s.as_mut_ptr()) })?;
        // SAFETY: filled by the shim on success.
        let s = unsafe { s.assume_init() };
        Ok(RawServerState {
            tic: s.tic,
            player_count: s.player_count,
            in_game: s.in_game.iter().map(|v| *v != 0).collect(),
            frags: s.frags.to_vec(),
            names: s.names.iter().map(|n| name_of(n)).collect(),
            afk: s.afk.iter().map(|v| *v != 0).collect(),
            last_action_tic: s.last_action_tic.to_vec(),
            last_kill_tic: s.last_kill_tic.to_vec(),
        })
    }
}

/// Sends `signal` to process `pid`; false when no such process could be signalled.
pub fn kill_process(pid: i32, signal: i32) -> bool {
    // SAFETY: kill(2) has no memory-safety preconditions.
    unsafe { libc_kill(pid, signal) == 0 }
}

/// Whether process `pid` exists (signal 0 probes without delivering anything).
pub fn process_alive(pid: i32) -> bool {
    kill_process(pid, 0)
}

/// A `cpu_set_t` of glibc's default size (1024 CPUs).
type CpuMask = [u64; 16];
const MASK_CPUS: usize = 1024;

/// Restricts thread `tid` (0: the calling thread) to the one CPU `cpu`; threads and
/// processes it starts afterwards inherit the mask. False when the kernel refused.
pub fn pin_thread(tid: i32, cpu: usize) -> bool {
    if cpu >= MASK_CPUS {
        return false;
    }
    let mut mask: CpuMask = [0; 16];
    mask[cpu / 64] |= 1 << (cpu % 64);
    // SAFETY: `mask` is a valid cpu_set_t of the size passed and outlives the call.
    unsafe { libc_sched_setaffinity(tid, std::mem::size_of::<CpuMask>(), mask.as_ptr()) == 0 }
}

/// The CPUs the calling thread may run on, ascending.
pub fn allowed_cpus() -> Vec<usize> {
    let mut mask: CpuMask = [0; 16];
    // SAFETY: the kernel writes at most the size passed into `mask`.
    let ok = unsafe {
        libc_sched_getaffinity(0, std::mem::size_of::<CpuMask>(), mask.as_mut_ptr()) == 0
    };
    if !ok {
        return Vec::new();
    }
    (0..MASK_CPUS)
        .filter(|cpu| mask[cpu / 64] & (1 << (cpu % 64)) != 0)
        .collect()
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, signal: i32) -> c_int;
    #[link_name = "sched_setaffinity"]
    fn libc_sched_setaffinity(pid: i32, size: usize, mask: *const u64) -> c_int;
    #[link_name = "sched_getaffinity"]
    fn libc_sched_getaffinity(pid: i32, size: usize, mask: *mut u64) -> c_int;
}
