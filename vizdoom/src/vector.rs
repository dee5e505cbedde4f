//! N engines stepped in parallel, one thread each, observations gathered into one
//! contiguous batch buffer. Episodes reset themselves; an engine that dies or stalls is
//! replaced by a fresh one and the restart is reported in that env's step.
use crate::{Game, Result, State};
use std::sync::mpsc::{channel, Receiver, RecvError, Sender, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an env thread keeps polling (yielding its CPU to anything runnable) for the
/// next command before it sleeps. Waking a thread whose CPU went idle costs about 170 us on
/// the 2-core VM this was measured on, close to half a basic step at frame skip 4. Polling
/// took 2 basic engines from about 2,100 to about 2,550 env steps/s there (medians of 4 and
/// 8 runs of 8,000 steps; single runs swing by a third) and left PPO's frames/s as it was.
/// A caller busy for longer (a policy update) finds its envs asleep. The caller waits for
/// the envs' replies the same way: with 2 pinned basic envs on this VM that took the
/// vector env from 75-83% of what its engines alone give to 87-88% (`make bench-engine`,
/// four runs before, two after).
const MESSAGE_POLL: Duration = Duration::from_millis(3);

/// `receiver.recv()`, polling first for up to [`MESSAGE_POLL`].
fn recv_polling<M>(receiver: &Receiver<M>) -> std::result::Result<M, RecvError> {
    let start = Instant::now();
    while start.elapsed() < MESSAGE_POLL {
        match receiver.try_recv() {
            Ok(message) => return Ok(message),
            Err(TryRecvError::Disconnected) => return Err(RecvError),
            Err(TryRecvError::Empty) => std::thread::yield_now(),
        }
    }
    receiver.recv()
}

/// Builds (and starts) the engine for env `index`'s `episode`-th game (counting from 0);
/// called again with the same numbers after a crash, and with the next episode when
/// [`VecEnvConfig::engine_per_episode`] is set.
pub type GameFactory = dyn Fn(usize, u64) -> Result<Game> + Send + Sync;
/// Writes env observation features into `out` and returns whatever else the caller
/// wants from the state (game variables, privileged perception...).
pub type Observer<T> = dyn Fn(&State<'_>, &mut [f32]) -> T + Send + Sync;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VecEnvConfig {
    pub envs: usize,
    /// Tics each action is held for.
    pub frame_skip: u32,
    /// f32 values the observer writes per env.
    pub obs_len: usize,
    /// Tries to bring up a replacement engine before giving up.
    pub restart_attempts: u32,
    /// Env `i`'s thread and engine share CPU `i mod n` ([`Game::pin_to_cpu`]).
    pub pin_cpus: bool,
    /// Start every episode in a fresh engine from the factory instead of restarting the
    /// same game: the way to move an env on to another map (a WAD is fixed at `init`).
    pub engine_per_episode: bool,
}

/// What one env did in one step.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvStep {
    pub reward: f64,
    /// The episode ended in this step (a new one has begun).
    pub done: bool,
    /// The engine died or stalled and was replaced (`done` is set too).
    pub restarted: bool,
    /// Return and length of the episode that just ended.
    pub episode: Option<(f64, u32)>,
}

enum Command {
    Step(Vec<f64>, Vec<f32>),
    Quit,
}

struct Reply<T> {
    /// The step and the observer's extra, or the error that could not be recovered.
    outcome: Result<(EnvStep, T)>,
    obs: Vec<f32>,
    engine_pid: Option<i32>,
}

struct Worker<T> {
    commands: Sender<Command>,
    replies: Receiver<Reply<T>>,
    thread: Option<JoinHandle<()>>,
}

/// N engines in parallel.
pub struct VecEnv<T: Send + 'static> {
    config: VecEnvConfig,
    workers: Vec<Worker<T>>,
    obs: Vec<f32>,
    spare: Vec<Vec<f32>>,
    extras: Vec<T>,
    engine_pids: Vec<Option<i32>>,
    restarts: usize,
}

struct EnvLoop<T> {
    index: usize,
    config: VecEnvConfig,
    factory: Arc<GameFactory>,
    observer: Arc<Observer<T>>,
    game: Game,
    /// The factory's episode number of the running game.
    episode: u64,
    episode_return: f64,
    episode_length: u32,
}

impl<T> EnvLoop<T> {
    fn fresh_game(&mut self) -> Result<()> {
        let mut last = None;
        for _ in 0..self.config.restart_attempts.max(1) {
            match (self.factory)(self.index, self.episode)
                .and_then(|mut g| g.new_episode().map(|_| g))
            {
                Ok(game) => {
                    self.game = game;
                    self.pin();
                    return Ok(());
                }
                Err(e) => last = Some(e),
            }
        }
        Err(last.expect("at least one attempt"))
    }

    /// Best effort: a pin the kernel refuses costs speed, not correctness.
    fn pin(&mut self) {
        if !self.config.pin_cpus {
            return;
        }
        let cpus = crate::process::allowed_cpus();
        if !cpus.is_empty() {
            let _ = self.game.pin_to_cpu(cpus[self.index % cpus.len()]);
        }
    }

    fn observe(&mut self, out: &mut [f32]) -> Result<T> {
        loop {
            if let Some(state) = self.game.state()? {
                return Ok((self.observer)(&state, out));
            }
            // No state: the episode ended between steps.
            self.game.new_episode()?;
        }
    }

    fn advance(&mut self, action: &[f64]) -> Result<EnvStep> {
        let reward = self.game.make_action(action, self.config.frame_skip)?;
        self.episode_return += reward;
        self.episode_length += 1;
        let mut step = EnvStep {
            reward,
            done: false,
            restarted: false,
            episode: None,
        };
        if self.game.is_episode_finished()? {
            step.done = true;
            step.episode = Some((self.episode_return, self.episode_length));
            self.episode_return = 0.0;
            self.episode_length = 0;
            if self.config.engine_per_episode {
                self.episode += 1;
                self.fresh_game()?;
            } else {
                self.game.new_episode()?;
            }
        } else if self.game.is_player_dead()? {
            self.game.respawn_player()?;
        }
        Ok(step)
    }

    /// One step; an engine that fails is replaced and the step reports the restart.
    fn step(&mut self, action: &[f64], obs: &mut [f32]) -> Result<(EnvStep, T)> {
        match self
            .advance(action)
            .and_then(|step| Ok((step, self.observe(obs)?)))
        {
            Ok(done) => Ok(done),
            Err(_) => {
                self.fresh_game()?;
                self.episode_return = 0.0;
                self.episode_length = 0;
                let extra = self.observe(obs)?;
                Ok((
                    EnvStep {
                        reward: 0.0,
                        done: true,
                        restarted: true,
                        episode: None,
                    },
                    extra,
                ))
            }
        }
    }

    fn run(mut self, commands: Receiver<Command>, replies: Sender<Reply<T>>) {
        self.pin();
        while let Ok(Command::Step(action, mut obs)) = recv_polling(&commands) {
            let outcome = self.step(&action, &mut obs);
            let failed = outcome.is_err();
            let engine_pid = self.game.engine_pid();
            if replies
                .send(Reply {
                    outcome,
                    obs,
                    engine_pid,
                })
                .is_err()
                || failed
            {
                return;
            }
        }
    }
}

impl<T: Send + 'static> VecEnv<T> {
    /// Starts `config.envs` engines with `factory` and observes their first states.
    pub fn new(
        config: VecEnvConfig,
        factory: Arc<GameFactory>,
        observer: Arc<Observer<T>>,
    ) -> Result<VecEnv<T>> {
        let mut workers = Vec::with_capacity(config.envs);
        let mut obs = vec![0.0; config.envs * config.obs_len];
        let mut extras = Vec::with_capacity(config.envs);
        let mut engine_pids = Vec::with_capacity(config.envs);
        for (index, out) in obs
            .chunks_mut(config.obs_len.max(1))
            .enumerate()
            .take(config.envs)
        {
            let mut game = factory(index, 0)?;
            game.new_episode()?;
            let mut env = EnvLoop {
                index,
                config,
                factory: Arc::clone(&factory),
                observer: Arc::clone(&observer),
                game,
                episode: 0,
                episode_return: 0.0,
                episode_length: 0,
            };
            extras.push(env.observe(out)?);
            engine_pids.push(env.game.engine_pid());
            let (command_tx, command_rx) = channel();
            let (reply_tx, reply_rx) = channel();
            let thread = std::thread::Builder::new()
                .name(format!("vizdoom-env-{index}"))
                .spawn(move || env.run(command_rx, reply_tx))?;
            workers.push(Worker {
                commands: command_tx,
                replies: reply_rx,
                thread: Some(thread),
            });
        }
        let spare = (0..config.envs)
            .map(|_| vec![0.0; config.obs_len])
            .collect();
        Ok(VecEnv {
            config,
            workers,
            obs,
            spare,
            extras,
            engine_pids,
            restarts: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.config.envs
    }

    pub fn is_empty(&self) -> bool {
        self.config.envs == 0
    }

    /// Observations of every env, `[envs * obs_len]`, env-major.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// What the observer returned for each env's current state.
    pub fn extras(&self) -> &[T] {
        &self.extras
    }

    /// The engine process of each env, as of the last step.
    pub fn engine_pids(&self) -> &[Option<i32>] {
        &self.engine_pids
    }

    /// Engines replaced so far.
    pub fn restarts(&self) -> usize {
        self.restarts
    }

    /// Steps every env with its action (engine button values).
    pub fn step(&mut self, actions: &[Vec<f64>]) -> Result<Vec<EnvStep>> {
        assert_eq!(actions.len(), self.workers.len(), "one action per env");
        for ((worker, action), buffer) in self.workers.iter().zip(actions).zip(self.spare.drain(..))
        {
            worker
                .commands
                .send(Command::Step(action.clone(), buffer))
                .map_err(|_| crate::Error::EngineExited("env worker thread is gone".into()))?;
        }
        let mut steps = Vec::with_capacity(self.workers.len());
        let mut first_error = None;
        for (index, worker) in self.workers.iter().enumerate() {
            let reply = recv_polling(&worker.replies)
                .map_err(|_| crate::Error::EngineExited("env worker thread is gone".into()))?;
            self.spare.push(reply.obs);
            self.engine_pids[index] = reply.engine_pid;
            let (step, extra) = match reply.outcome {
                Ok(done) => done,
                Err(e) => {
                    first_error.get_or_insert(e);
                    continue;
                }
            };
            if step.restarted {
                self.restarts += 1;
            }
            let range = index * self.config.obs_len..(index + 1) * self.config.obs_len;
            self.obs[range].copy_from_slice(self.spare.last().expect("just pushed"));
            self.extras[index] = extra;
            steps.push(step);
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(steps),
        }
    }
}

impl<T: Send + 'static> Drop for VecEnv<T> {
    fn drop(&mut self) {
        for worker in &self.workers {
            let _ = worker.commands.send(Command::Quit);
        }
        for worker in &mut self.workers {
            if let Some(t) = worker.thread.take() {
                let _ = t.join();
            }
        }
    }
}
