#!/usr/bin/env python3
"""Plays each deathmatch map in the real ViZDoom engine (PyPI vizdoom==1.3.2).

For every WAD: host a deathmatch (-host 1 -deathmatch +sv_forcerespawn 1
+viz_nocheat 0 +timelimit MINUTES) in sync mode, replace the default bots with
7 built-in ones, play until the time limit ends the game, and check that
  - the engine neither crashed nor hung,
  - the bots scored frags in combat (the map is playable, not sealed rooms);
    frags of the first second are left out: bots that join together can
    telefrag each other on arrival, whatever the map,
  - the level holds weapons, health, armor and ammo pickups (objects list; the
    labels seen from the player's view are reported too).
Each map runs in a child process in its own session, killed by process group
afterwards: an engine whose controller dies keeps spinning at 100% CPU.

Usage: verify_maps.py [--minutes 1] [--json out.json] [WAD ...]
(default: maps/train/*.wad maps/test/*.wad). Exit status 1 if any map fails.
"""
import argparse
import glob
import json
import os
import signal
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))

WEAPONS = {"Chainsaw", "Shotgun", "SuperShotgun", "Chaingun", "RocketLauncher", "PlasmaRifle", "BFG9000"}
HEALTH = {"Stimpack", "Medikit", "HealthBonus", "Soulsphere", "Megasphere"}
ARMOR = {"GreenArmor", "BlueArmor", "ArmorBonus"}
AMMO = {"Clip", "ClipBox", "Shell", "ShellBox", "RocketAmmo", "RocketBox", "Cell", "CellPack", "Backpack"}


def play(wad, config, minutes, bots, seed):
    """Runs one match in this process and returns what it saw."""
    import vizdoom as vzd

    game = vzd.DoomGame()
    game.load_config(config)
    game.set_doom_scenario_path(wad)
    game.set_mode(vzd.Mode.PLAYER)
    game.set_window_visible(False)
    game.set_seed(seed)
    game.set_labels_buffer_enabled(True)
    game.set_objects_info_enabled(True)
    # The config's buttons, reduced to a wandering player who also shoots.
    game.set_available_buttons([vzd.Button.ATTACK, vzd.Button.MOVE_FORWARD, vzd.Button.TURN_LEFT])
    players = bots + 1
    frag_vars = [getattr(vzd.GameVariable, f"PLAYER{i}_FRAGCOUNT") for i in range(1, players + 1)]
    game.set_available_game_variables(frag_vars + [vzd.GameVariable.PLAYER_COUNT, vzd.GameVariable.DEATHCOUNT])
    game.add_game_args(f"-host 1 -deathmatch +sv_forcerespawn 1 +viz_nocheat 0 +timelimit {minutes}")
    # Safety net only: the time limit is what ends the game.
    game.set_episode_timeout(int(minutes * 60 * 35) + 350)
    game.init()
    game.send_game_command("removebots")
    for _ in range(bots):
        game.send_game_command("addbot")

    labels, objects = set(), set()
    frags = [0] * players
    arrival = None
    player_count = deaths = 0
    tics = 0
    actions = [[1, 1, 0], [0, 1, 1], [1, 0, 1], [0, 1, 0]]
    while not game.is_episode_finished():
        if game.is_player_dead():
            game.respawn_player()
            continue
        state = game.get_state()
        if state is not None:
            labels.update(l.object_name for l in state.labels)
            objects.update(o.name for o in state.objects)
            values = [int(v) for v in state.game_variables]
            frags = values[:players]
            player_count = max(player_count, values[players])
            deaths = values[players + 1]
            if arrival is None and tics >= 35:
                arrival = frags
        game.make_action(actions[(tics // 35) % len(actions)], 4)
        tics += 4
    game.close()
    arrival = arrival or [0] * players
    return {
        "tics": tics,
        "player_count": player_count,
        "frags": frags,
        "arrival_frags": sum(arrival),
        "bot_frags": sum(max(0, f - a) for f, a in zip(frags[1:], arrival[1:])),
        "player1_deaths": deaths,
        "weapons": sorted(objects & WEAPONS),
        "health": sorted(objects & HEALTH),
        "armor": sorted(objects & ARMOR),
        "ammo": sorted(objects & AMMO),
        "labels_seen": sorted(labels),
    }


def check(wad, args):
    """Runs `play` in a child process group and judges the result."""
    cmd = [sys.executable, os.path.abspath(__file__), "--one", wad, "--minutes", str(args.minutes),
           "--bots", str(args.bots), "--seed", str(args.seed), "--config", args.config]
    start = time.time()
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        out, err = child.communicate(timeout=args.timeout)
        failure = None if child.returncode == 0 else f"engine or controller exited with {child.returncode}"
    except subprocess.TimeoutExpired:
        out, err, failure = "", "", f"no result within {args.timeout} s"
    finally:
        # The engine ignores SIGTERM once its controller is gone: SIGKILL the group.
        try:
            os.killpg(child.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        child.wait()
    result = {"wad": os.path.relpath(wad), "seconds": round(time.time() - start, 1)}
    if failure is None:
        result.update(json.loads(out.strip().splitlines()[-1]))
        if result["bot_frags"] == 0:
            failure = "bots scored no frags after arriving"
        else:
            missing = [k for k in ("weapons", "health", "armor", "ammo") if not result[k]]
            if missing:
                failure = "no " + ", ".join(missing) + " pickups in the level"
    if failure:
        result["stderr_tail"] = err[-2000:]
    result["ok"] = failure is None
    result["failure"] = failure
    return result


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("wads", nargs="*")
    p.add_argument("--config", default=os.path.join(HERE, "deathmatch.cfg"))
    p.add_argument("--minutes", type=float, default=1)
    p.add_argument("--bots", type=int, default=7)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=int, default=600, help="seconds per map")
    p.add_argument("--json", help="write the per-map results here")
    p.add_argument("--one", help=argparse.SUPPRESS)
    args = p.parse_args()

    if args.one:
        print(json.dumps(play(args.one, args.config, args.minutes, args.bots, args.seed)))
        return 0

    wads = args.wads or sorted(glob.glob(os.path.join(HERE, "train", "*.wad"))) + sorted(
        glob.glob(os.path.join(HERE, "test", "*.wad")))
    if not wads:
        print("verify_maps: no WADs found", file=sys.stderr)
        return 1
    results = []
    for wad in wads:
        r = check(wad, args)
        results.append(r)
        if r["ok"]:
            print(f"ok   {r['wad']}: frags {r['frags']} (bots in combat {r['bot_frags']}, on arrival "
                  f"{r['arrival_frags']}), player 1 deaths {r['player1_deaths']}, players {r['player_count']}, "
                  f"weapons {len(r['weapons'])}, health {len(r['health'])}, armor {len(r['armor'])}, "
                  f"ammo {len(r['ammo'])} kinds; {r['seconds']} s", flush=True)
        else:
            print(f"FAIL {r['wad']}: {r['failure']}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    failed = [r for r in results if not r["ok"]]
    print(f"verify_maps: {len(results) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
