"""An outside bot, as a competitor would write one with the PyPI `vizdoom` package: it
joins a host by address and plays random moves until the match ends.

    python outside_bot.py --host 127.0.0.1 --port 5029 --name Rando --colorset 2 --wad cig.wad [--die-after N]

--wad is the WAD the host plays: every player loads it (the engine sends no maps).

--die-after N kills this process (SIGKILL, no clean-up) after N steps, to test how a
harness copes with a player that crashes mid-match; --leave-after N leaves the game
cleanly after N steps, as a bot that gives up early does.
"""
import argparse
import os
import random
import signal

import vizdoom as vzd

parser = argparse.ArgumentParser()
parser.add_argument("--host", required=True)
parser.add_argument("--port", type=int, required=True)
parser.add_argument("--name", required=True)
parser.add_argument("--colorset", type=int, default=0)
parser.add_argument("--wad", default=None)
parser.add_argument("--die-after", type=int, default=0)
parser.add_argument("--leave-after", type=int, default=0)
parser.add_argument("--async", dest="async_", action="store_true")
args = parser.parse_args()

game = vzd.DoomGame()
game.load_config(os.path.join(vzd.scenarios_path, "cig.cfg"))
if args.wad:
    game.set_doom_scenario_path(args.wad)
game.set_mode(vzd.Mode.ASYNC_PLAYER if args.async_ else vzd.Mode.PLAYER)
game.set_window_visible(False)
game.set_screen_resolution(vzd.ScreenResolution.RES_160X120)
game.add_game_args(f"-join {args.host} -port {args.port} +name {args.name} +colorset {args.colorset}")
game.init()

buttons = game.get_available_buttons_size()
steps = 0
while not game.is_episode_finished():
    if game.is_player_dead():
        game.respawn_player()
        continue
    action = [float(random.random() < 0.3) for _ in range(buttons)]
    game.make_action(action, 4)
    steps += 1
    if args.die_after and steps >= args.die_after:
        os.kill(os.getpid(), signal.SIGKILL)
    if args.leave_after and steps >= args.leave_after:
        break

print(f"{args.name}: frags {game.get_game_variable(vzd.GameVariable.FRAGCOUNT)}")
game.close()
