"""The Rust engine benchmark's workloads through the PyPI `vizdoom` package.

Usage: engine_py.py STEPS WORKLOAD [--pin]. Prints one JSON object, workload name ->
steps per second. Run by benches/engine.rs with the project's venv, one workload at a
time so that each Python run sits right beside the Rust run it is compared with; the
workloads mirror that file's exactly. `--pin` runs the interpreter and its engines on one
CPU, as the Rust side does.
"""
import json
import os
import sys
import time

import vizdoom as vzd

STEPS = int(sys.argv[1])
WORKLOAD = sys.argv[2]
if "--pin" in sys.argv:
    # The engine process inherits the interpreter's mask.
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def basic(fmt, frame_skip, privileged=False):
    game = vzd.DoomGame()
    game.load_config(os.path.join(vzd.scenarios_path, "basic.cfg"))
    game.set_window_visible(False)
    game.set_sound_enabled(False)
    game.set_mode(vzd.Mode.PLAYER)
    game.set_screen_resolution(vzd.ScreenResolution.RES_160X120)
    game.set_screen_format(fmt)
    if privileged:
        game.set_depth_buffer_enabled(True)
        game.set_labels_buffer_enabled(True)
        game.set_automap_buffer_enabled(True)
    game.init()
    return game


def cig_bots():
    game = vzd.DoomGame()
    game.load_config(os.path.join(vzd.scenarios_path, "cig.cfg"))
    game.set_window_visible(False)
    game.set_sound_enabled(False)
    game.set_mode(vzd.Mode.PLAYER)
    game.set_doom_map("map01")
    game.set_screen_resolution(vzd.ScreenResolution.RES_320X240)
    game.set_screen_format(vzd.ScreenFormat.RGB24)
    game.add_game_args("-host 1 -deathmatch +timelimit 60 +sv_spawnfarthest 1 +name Bench")
    game.init()
    game.send_game_command("removebots")
    for _ in range(7):
        game.send_game_command("addbot")
    return game


def run(game, frame_skip, steps):
    buttons = game.get_available_buttons_size()
    game.new_episode()
    start = time.perf_counter()
    for i in range(steps):
        if game.is_episode_finished():
            game.new_episode()
        if game.is_player_dead():
            game.respawn_player()
        action = [0.0] * buttons
        action[i % buttons] = 1.0
        game.make_action(action, frame_skip)
        state = game.get_state()
        if state is not None:
            _ = state.screen_buffer
    elapsed = time.perf_counter() - start
    game.close()
    return steps / elapsed


WORKLOADS = {
    "basic_fs1": lambda: run(basic(vzd.ScreenFormat.GRAY8, 1), 1, STEPS),
    "basic_fs4": lambda: run(basic(vzd.ScreenFormat.GRAY8, 4), 4, STEPS),
    "cig_bots_fs1": lambda: run(cig_bots(), 1, STEPS // 4),
    "privileged_fs1": lambda: run(basic(vzd.ScreenFormat.GRAY8, 1, privileged=True), 1, STEPS),
}
print(json.dumps({WORKLOAD: WORKLOADS[WORKLOAD]()}))
