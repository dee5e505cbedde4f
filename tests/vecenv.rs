use d2ah_e2e::thread_cpu_lists;
use std::sync::Arc;
use std::time::Duration;
use vizdoom::{Game, ScreenFormat, ScreenResolution, VecEnv, VecEnvConfig};

fn basic_game(index: usize) -> vizdoom::Result<Game> {
    let mut game = Game::new()?;
    game.load_scenario("basic")?;
    game.set_screen_resolution(ScreenResolution::Res160x120)?;
    game.set_screen_format(ScreenFormat::Gray8)?;
    game.set_seed(1000 + index as u32)?;
    game.set_timeouts(vizdoom::Timeouts {
        init: Duration::from_secs(30),
        step: Duration::from_secs(5),
    });
    game.init()?;
    Ok(game)
}

fn basic_factory() -> Arc<vizdoom::GameFactory> {
    Arc::new(|index, _| basic_game(index))
}

/// Mean pixel value into out[0], the tic as the extra.
fn mean_pixel() -> Arc<vizdoom::Observer<u32>> {
    Arc::new(|state, out| {
        out[0] = state.screen.iter().map(|v| *v as f32).sum::<f32>() / state.screen.len() as f32;
        state.tic
    })
}

/// Two basic-scenario engines at frame skip 4, each restarted up to twice.
fn two_basic_envs() -> VecEnv<u32> {
    let config = VecEnvConfig {
        envs: 2,
        frame_skip: 4,
        obs_len: 1,
        restart_attempts: 2,
        pin_cpus: true,
        engine_per_episode: false,
    };
    VecEnv::new(config, basic_factory(), mean_pixel()).unwrap()
}

/// The CPU env `index` should share with its engine.
fn cpu_of_env(index: usize) -> String {
    let cpus = vizdoom::process::allowed_cpus();
    cpus[index % cpus.len()].to_string()
}

#[test]
fn each_engine_is_pinned_to_its_env_cpu() {
    let mut env = two_basic_envs();
    env.step(&[vec![0.0; 3], vec![0.0; 3]]).unwrap();
    for (index, pid) in env.engine_pids().iter().copied().enumerate() {
        let lists = thread_cpu_lists(pid.expect("engine running"));
        assert!(
            lists.iter().all(|l| *l == cpu_of_env(index)),
            "env {index}: engine threads on {lists:?}, expected {}",
            cpu_of_env(index)
        );
    }
}

#[test]
fn two_engines_step_in_parallel_and_reset_themselves() {
    let mut env = two_basic_envs();
    assert!(
        env.obs().iter().all(|v| *v > 0.0),
        "first observations written: {:?}",
        env.obs()
    );
    let mut episodes = 0;
    for _ in 0..200 {
        let steps = env
            .step(&[vec![0.0, 0.0, 1.0], vec![1.0, 0.0, 0.0]])
            .unwrap();
        for step in &steps {
            if let Some((ret, len)) = step.episode {
                assert!(step.done);
                assert!(len > 0 && ret != 0.0);
                episodes += 1;
            }
        }
    }
    // Basic episodes last at most 300 tics = 75 steps: 200 steps end at least two each.
    assert!(episodes >= 4, "{episodes} episodes");
    assert_eq!(env.restarts(), 0);
}

#[test]
fn an_engine_killed_mid_run_is_restarted_and_reported() {
    let mut env = two_basic_envs();
    env.step(&[vec![0.0; 3], vec![0.0; 3]]).unwrap();
    let victim = env.engine_pids()[1].expect("env 1 has an engine");
    assert!(vizdoom::process::kill_hard(victim, Duration::from_secs(2)));
    let steps = env.step(&[vec![0.0; 3], vec![0.0; 3]]).unwrap();
    assert!(!steps[0].restarted);
    assert!(steps[1].restarted && steps[1].done, "{:?}", steps[1]);
    assert_eq!(env.restarts(), 1);
    let replacement = env.engine_pids()[1].unwrap();
    assert_ne!(replacement, victim);
    assert!(thread_cpu_lists(replacement)
        .iter()
        .all(|l| *l == cpu_of_env(1)));
    // The replacement plays on.
    for _ in 0..20 {
        env.step(&[vec![0.0; 3], vec![0.0; 3]]).unwrap();
    }
    assert_eq!(env.restarts(), 1);
}

#[test]
fn an_engine_per_episode_asks_the_factory_for_each_next_episode() {
    let asked = Arc::new(std::sync::Mutex::new(Vec::new()));
    let log = Arc::clone(&asked);
    let factory: Arc<vizdoom::GameFactory> = Arc::new(move |index, episode| {
        log.lock().unwrap().push((index, episode));
        basic_game(index)
    });
    let config = VecEnvConfig {
        envs: 2,
        frame_skip: 4,
        obs_len: 1,
        restart_attempts: 1,
        pin_cpus: true,
        engine_per_episode: true,
    };
    let mut env = VecEnv::new(config, factory, mean_pixel()).unwrap();
    let first = env.engine_pids().to_vec();
    let mut ended = [0u64; 2];
    // Basic episodes last at most 75 steps: 160 steps end at least two in each env.
    for _ in 0..160 {
        let steps = env.step(&[vec![0.0; 3], vec![0.0; 3]]).unwrap();
        for (i, step) in steps.iter().enumerate() {
            assert!(!step.restarted, "a planned new engine is not a crash");
            ended[i] += u64::from(step.done);
        }
    }
    assert!(ended.iter().all(|&n| n >= 2), "{ended:?}");
    assert_eq!(env.restarts(), 0);
    for (i, pid) in env.engine_pids().iter().enumerate() {
        assert_ne!(*pid, first[i], "env {i} runs a new engine");
    }
    let asked = asked.lock().unwrap().clone();
    for (i, &n) in ended.iter().enumerate() {
        let episodes: Vec<u64> = asked.iter().filter(|a| a.0 == i).map(|a| a.1).collect();
        assert_eq!(episodes, (0..=n).collect::<Vec<u64>>(), "env {i}");
    }
}
