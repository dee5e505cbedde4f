// The engine benchmark's workloads straight on ViZDoom's C++ library, the ceiling for any
// binding of it: what benches/engine.rs measures this binding and the PyPI package
// against. Usage: engine_cpp RUNTIME_DIR STEPS WORKLOAD [--pin]. Prints one JSON object,
// workload name -> steps per second. The loops mirror engine.rs and engine_py.py exactly;
// `--pin` runs the program and the engine it starts on one CPU, as engine_py.py's does.
#include <ViZDoom.h>
#include <sched.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

using namespace vizdoom;

static std::string runtime;

static void prepare(DoomGame &game, const char *scenario) {
    game.setViZDoomPath(runtime + "/vizdoom");
    game.setDoomGamePath(runtime + "/freedoom2.wad");
    game.loadConfig(runtime + "/scenarios/" + scenario + ".cfg");
    game.setWindowVisible(false);
    game.setSoundEnabled(false);
    game.setMode(PLAYER);
}

static void basic(DoomGame &game, bool privileged) {
    prepare(game, "basic");
    game.setScreenResolution(RES_160X120);
    game.setScreenFormat(GRAY8);
    if (privileged) {
        game.setDepthBufferEnabled(true);
        game.setLabelsBufferEnabled(true);
        game.setAutomapBufferEnabled(true);
    }
    game.init();
}

static void cig_bots(DoomGame &game) {
    prepare(game, "cig");
    game.setDoomMap("map01");
    game.setScreenResolution(RES_320X240);
    game.setScreenFormat(RGB24);
    game.addGameArgs("-host 1 -deathmatch +timelimit 60 +sv_spawnfarthest 1 +name Bench");
    game.init();
    game.sendGameCommand("removebots");
    for (int i = 0; i < 7; ++i) game.sendGameCommand("addbot");
}

// Cycle one button per step, read the screen each step.
static double run(DoomGame &game, unsigned frame_skip, int steps) {
    const size_t buttons = game.getAvailableButtonsSize();
    std::vector<uint8_t> screen;
    game.newEpisode();
    const auto start = std::chrono::steady_clock::now();
    for (int i = 0; i < steps; ++i) {
        if (game.isEpisodeFinished()) game.newEpisode();
        if (game.isPlayerDead()) game.respawnPlayer();
        std::vector<double> action(buttons, 0.0);
        action[i % buttons] = 1.0;
        game.makeAction(action, frame_skip);
        GameStatePtr state = game.getState();
        if (state) screen.assign(state->screenBuffer->begin(), state->screenBuffer->end());
    }
    const std::chrono::duration<double> elapsed = std::chrono::steady_clock::now() - start;
    game.close();
    return steps / elapsed.count();
}

int main(int argc, char **argv) {
    if (argc < 4) {
        std::fprintf(stderr, "usage: engine_cpp RUNTIME_DIR STEPS WORKLOAD [--pin]\n");
        return 2;
    }
    runtime = argv[1];
    const int steps = std::atoi(argv[2]);
    const std::string workload = argv[3];
    if (argc > 4 && std::strcmp(argv[4], "--pin") == 0) {
        // The engine process inherits this mask; the lowest allowed CPU, as engine_py.py.
        cpu_set_t allowed;
        sched_getaffinity(0, sizeof(allowed), &allowed);
        for (int cpu = 0; cpu < CPU_SETSIZE; ++cpu) {
            if (!CPU_ISSET(cpu, &allowed)) continue;
            cpu_set_t one;
            CPU_ZERO(&one);
            CPU_SET(cpu, &one);
            sched_setaffinity(0, sizeof(one), &one);
            break;
        }
    }
    try {
        DoomGame game;
        double rate;
        if (workload == "basic_fs1") { basic(game, false); rate = run(game, 1, steps); }
        else if (workload == "basic_fs4") { basic(game, false); rate = run(game, 4, steps); }
        else if (workload == "cig_bots_fs1") { cig_bots(game); rate = run(game, 1, steps / 4); }
        else if (workload == "privileged_fs1") { basic(game, true); rate = run(game, 1, steps); }
        else {
            std::fprintf(stderr, "engine_cpp: no workload %s\n", workload.c_str());
            return 2;
        }
        std::printf("{\"%s\": %.3f}\n", workload.c_str(), rate);
    } catch (const std::exception &e) {
        std::fprintf(stderr, "engine_cpp: %s\n", e.what());
        return 1;
    }
    return 0;
}
