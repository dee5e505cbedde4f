// The C shim over vizdoom::DoomGame: every entry point runs its body inside guarded(),
// which turns each C++ exception into a status and a thread-local message.
#include "vzd_shim.h"

#include <ViZDoom.h>

#include <cstring>
#include <exception>
#include <stdexcept>
#include <string>
#include <vector>

using namespace vizdoom;

struct vzd_game {
    DoomGame game;
    GameStatePtr state;
};

namespace {

thread_local std::string last_error;

int fail(int status, const std::string &message) {
    last_error = message;
    return status;
}

template <typename F>
int guarded(F body) {
    try {
        return body();
    } catch (const FileDoesNotExistException &e) {
        return fail(VZD_ERR_FILE_NOT_FOUND, e.what());
    } catch (const ViZDoomIsNotRunningException &e) {
        return fail(VZD_ERR_NOT_RUNNING, e.what());
    } catch (const ViZDoomUnexpectedExitException &e) {
        return fail(VZD_ERR_UNEXPECTED_EXIT, e.what());
    } catch (const ViZDoomErrorException &e) {
        return fail(VZD_ERR_ENGINE, e.what());
    } catch (const SharedMemoryException &e) {
        return fail(VZD_ERR_SHARED_MEMORY, e.what());
    } catch (const MessageQueueException &e) {
        return fail(VZD_ERR_MESSAGE_QUEUE, e.what());
    } catch (const std::invalid_argument &e) {
        return fail(VZD_ERR_INVALID_ARGUMENT, e.what());
    } catch (const std::exception &e) {
        return fail(VZD_ERR_OTHER, e.what());
    } catch (...) {
        return fail(VZD_ERR_OTHER, "unknown C++ exception");
    }
}

void copy_name(char *dst, const std::string &src) {
    std::strncpy(dst, src.c_str(), VZD_NAME_LEN - 1);
    dst[VZD_NAME_LEN - 1] = '\0';
}

template <typename T>
int copy_out(const std::vector<T> &items, int32_t *out, size_t cap, size_t *len) {
    *len = items.size();
    for (size_t i = 0; i < items.size() && i < cap; ++i) out[i] = static_cast<int32_t>(items[i]);
    return VZD_OK;
}

void buffer(const ImageBufferPtr &ptr, const uint8_t **data, size_t *len) {
    if (ptr) {
        *data = ptr->data();
        *len = ptr->size();
    } else {
        *data = nullptr;
        *len = 0;
    }
}

}  // namespace

extern "C" {

const char *vzd_last_error(void) { return last_error.c_str(); }

int vzd_new(vzd_game **out) {
    return guarded([&]() -> int {
        *out = new vzd_game();
        return VZD_OK;
    });
}

void vzd_free(vzd_game *game) {
    if (!game) return;
    guarded([&]() -> int {
        game->state.reset();
        game->game.close();
        return VZD_OK;
    });
    guarded([&]() -> int {
        delete game;
        return VZD_OK;
    });
}

int vzd_load_config(vzd_game *game, const char *path) {
    return guarded([&]() -> int {
        if (!game->game.loadConfig(path))
            return fail(VZD_ERR_CONFIG, std::string("could not load config ") + path);
        return VZD_OK;
    });
}

int vzd_init(vzd_game *game) {
    return guarded([&]() -> int {
        if (!game->game.init()) return fail(VZD_ERR_ENGINE, "the engine did not start");
        return VZD_OK;
    });
}

int vzd_close(vzd_game *game) {
    return guarded([&]() -> int {
        game->state.reset();
        game->game.close();
        return VZD_OK;
    });
}

int vzd_new_episode(vzd_game *game, const char *record_path) {
    return guarded([&]() -> int {
        game->state.reset();
        game->game.newEpisode(record_path ? record_path : "");
        return VZD_OK;
    });
}

int vzd_replay_episode(vzd_game *game, const char *path, uint32_t player) {
    return guarded([&]() -> int {
        game->state.reset();
        game->game.replayEpisode(path, player);
        return VZD_OK;
    });
}

int vzd_instance_id(vzd_game *game, char *out, size_t cap) {
    return guarded([&]() -> int {
        std::string id = game->game.getInstanceId();
        if (cap == 0) return fail(VZD_ERR_INVALID_ARGUMENT, "empty output buffer");
        std::strncpy(out, id.c_str(), cap - 1);
        out[cap - 1] = '\0';
        return VZD_OK;
    });
}

int vzd_set_flag(vzd_game *game, int flag, int value) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        bool v = value != 0;
        switch (flag) {
            case VZD_FLAG_DEPTH_BUFFER: g.setDepthBufferEnabled(v); break;
            case VZD_FLAG_LABELS_BUFFER: g.setLabelsBufferEnabled(v); break;
            case VZD_FLAG_AUTOMAP_BUFFER: g.setAutomapBufferEnabled(v); break;
            case VZD_FLAG_OBJECTS_INFO: g.setObjectsInfoEnabled(v); break;
            case VZD_FLAG_SECTORS_INFO: g.setSectorsInfoEnabled(v); break;
            case VZD_FLAG_RENDER_HUD: g.setRenderHud(v); break;
            case VZD_FLAG_RENDER_MINIMAL_HUD: g.setRenderMinimalHud(v); break;
            case VZD_FLAG_RENDER_WEAPON: g.setRenderWeapon(v); break;
            case VZD_FLAG_RENDER_CROSSHAIR: g.setRenderCrosshair(v); break;
            case VZD_FLAG_RENDER_DECALS: g.setRenderDecals(v); break;
            case VZD_FLAG_RENDER_PARTICLES: g.setRenderParticles(v); break;
            case VZD_FLAG_RENDER_EFFECTS_SPRITES: g.setRenderEffectsSprites(v); break;
            case VZD_FLAG_RENDER_MESSAGES: g.setRenderMessages(v); break;
            case VZD_FLAG_RENDER_CORPSES: g.setRenderCorpses(v); break;
            case VZD_FLAG_RENDER_SCREEN_FLASHES: g.setRenderScreenFlashes(v); break;
            case VZD_FLAG_RENDER_ALL_FRAMES: g.setRenderAllFrames(v); break;
            case VZD_FLAG_WINDOW_VISIBLE: g.setWindowVisible(v); break;
            case VZD_FLAG_CONSOLE: g.setConsoleEnabled(v); break;
            case VZD_FLAG_SOUND: g.setSoundEnabled(v); break;
            case VZD_FLAG_AUTOMAP_ROTATE: g.setAutomapRotate(v); break;
            case VZD_FLAG_AUTOMAP_RENDER_TEXTURES: g.setAutomapRenderTextures(v); break;
            case VZD_FLAG_AUDIO_BUFFER: g.setAudioBufferEnabled(v); break;
            case VZD_FLAG_NOTIFICATIONS_BUFFER: g.setNotificationsBufferEnabled(v); break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown flag " + std::to_string(flag));
        }
        return VZD_OK;
    });
}

int vzd_get_flag(vzd_game *game, int query, int *out) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        bool v;
        switch (query) {
            case VZD_QUERY_RUNNING: v = g.isRunning(); break;
            case VZD_QUERY_EPISODE_FINISHED: v = g.isEpisodeFinished(); break;
            case VZD_QUERY_NEW_EPISODE: v = g.isNewEpisode(); break;
            case VZD_QUERY_PLAYER_DEAD: v = g.isPlayerDead(); break;
            case VZD_QUERY_EPISODE_TIMEOUT_REACHED: v = g.isEpisodeTimeoutReached(); break;
            case VZD_QUERY_MULTIPLAYER: v = g.isMultiplayerGame(); break;
            case VZD_QUERY_DEPTH_BUFFER: v = g.isDepthBufferEnabled(); break;
            case VZD_QUERY_LABELS_BUFFER: v = g.isLabelsBufferEnabled(); break;
            case VZD_QUERY_AUTOMAP_BUFFER: v = g.isAutomapBufferEnabled(); break;
            case VZD_QUERY_RECORDING: v = g.isRecordingEpisode(); break;
            case VZD_QUERY_REPLAYING: v = g.isReplayingEpisode(); break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown query " + std::to_string(query));
        }
        *out = v ? 1 : 0;
        return VZD_OK;
    });
}

int vzd_set_reward(vzd_game *game, int which, double value) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        switch (which) {
            case VZD_REWARD_LIVING: g.setLivingReward(value); break;
            case VZD_REWARD_DEATH_PENALTY: g.setDeathPenalty(value); break;
            case VZD_REWARD_DEATH: g.setDeathReward(value); break;
            case VZD_REWARD_MAP_EXIT: g.setMapExitReward(value); break;
            case VZD_REWARD_KILL: g.setKillReward(value); break;
            case VZD_REWARD_SECRET: g.setSecretReward(value); break;
            case VZD_REWARD_ITEM: g.setItemReward(value); break;
            case VZD_REWARD_FRAG: g.setFragReward(value); break;
            case VZD_REWARD_HIT: g.setHitReward(value); break;
            case VZD_REWARD_HIT_TAKEN: g.setHitTakenReward(value); break;
            case VZD_REWARD_HIT_TAKEN_PENALTY: g.setHitTakenPenalty(value); break;
            case VZD_REWARD_DAMAGE_MADE: g.setDamageMadeReward(value); break;
            case VZD_REWARD_DAMAGE_TAKEN: g.setDamageTakenReward(value); break;
            case VZD_REWARD_DAMAGE_TAKEN_PENALTY: g.setDamageTakenPenalty(value); break;
            case VZD_REWARD_HEALTH: g.setHealthReward(value); break;
            case VZD_REWARD_ARMOR: g.setArmorReward(value); break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown reward " + std::to_string(which));
        }
        return VZD_OK;
    });
}

int vzd_set_string(vzd_game *game, int which, const char *value) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        std::string v(value);
        switch (which) {
            case VZD_STRING_VIZDOOM_PATH: g.setViZDoomPath(v); break;
            case VZD_STRING_DOOM_GAME_PATH: g.setDoomGamePath(v); break;
            case VZD_STRING_DOOM_SCENARIO_PATH: g.setDoomScenarioPath(v); break;
            case VZD_STRING_DOOM_MAP: g.setDoomMap(v); break;
            case VZD_STRING_DOOM_CONFIG_PATH: g.setDoomConfigPath(v); break;
            case VZD_STRING_GAME_ARGS: g.setGameArgs(v); break;
            case VZD_STRING_ADD_GAME_ARGS: g.addGameArgs(v); break;
            case VZD_STRING_CONFIG:
                if (!g.setConfig(v)) return fail(VZD_ERR_CONFIG, "could not parse config text");
                break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown string setting " + std::to_string(which));
        }
        return VZD_OK;
    });
}

int vzd_set_uint(vzd_game *game, int which, uint32_t value) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        switch (which) {
            case VZD_UINT_MODE: g.setMode(static_cast<Mode>(value)); break;
            case VZD_UINT_TICRATE: g.setTicrate(value); break;
            case VZD_UINT_SEED: g.setSeed(value); break;
            case VZD_UINT_EPISODE_START_TIME: g.setEpisodeStartTime(value); break;
            case VZD_UINT_EPISODE_TIMEOUT: g.setEpisodeTimeout(value); break;
            case VZD_UINT_SCREEN_RESOLUTION: g.setScreenResolution(static_cast<ScreenResolution>(value)); break;
            case VZD_UINT_SCREEN_FORMAT: g.setScreenFormat(static_cast<ScreenFormat>(value)); break;
            case VZD_UINT_DOOM_SKILL: g.setDoomSkill(static_cast<int>(value)); break;
            case VZD_UINT_AUTOMAP_MODE: g.setAutomapMode(static_cast<AutomapMode>(value)); break;
            case VZD_UINT_NOTIFICATIONS_BUFFER_TICS: g.setNotificationsBufferSize(static_cast<int>(value)); break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown setting " + std::to_string(which));
        }
        return VZD_OK;
    });
}

int vzd_get_uint(vzd_game *game, int which, uint32_t *out) {
    return guarded([&]() -> int {
        DoomGame &g = game->game;
        switch (which) {
            case VZD_UQ_MODE: *out = static_cast<uint32_t>(g.getMode()); break;
            case VZD_UQ_TICRATE: *out = g.getTicrate(); break;
            case VZD_UQ_SEED: *out = g.getSeed(); break;
            case VZD_UQ_EPISODE_TIMEOUT: *out = g.getEpisodeTimeout(); break;
            case VZD_UQ_EPISODE_TIME: *out = g.getEpisodeTime(); break;
            case VZD_UQ_SCREEN_WIDTH: *out = static_cast<uint32_t>(g.getScreenWidth()); break;
            case VZD_UQ_SCREEN_HEIGHT: *out = static_cast<uint32_t>(g.getScreenHeight()); break;
            case VZD_UQ_SCREEN_CHANNELS: *out = static_cast<uint32_t>(g.getScreenChannels()); break;
            case VZD_UQ_SCREEN_FORMAT: *out = static_cast<uint32_t>(g.getScreenFormat()); break;
            case VZD_UQ_AVAILABLE_BUTTONS: *out = static_cast<uint32_t>(g.getAvailableButtonsSize()); break;
            case VZD_UQ_AVAILABLE_GAME_VARIABLES:
                *out = static_cast<uint32_t>(g.getAvailableGameVariablesSize());
                break;
            default: return fail(VZD_ERR_INVALID_ARGUMENT, "unknown query " + std::to_string(which));
        }
        return VZD_OK;
    });
}

int vzd_set_available_buttons(vzd_game *game, const int32_t *buttons, size_t len) {
    return guarded([&]() -> int {
        std::vector<Button> list;
        for (size_t i = 0; i < len; ++i) {
            if (buttons[i] < 0 || buttons[i] >= static_cast<int32_t>(BUTTON_COUNT))
                return fail(VZD_ERR_INVALID_ARGUMENT, "button out of range: " + std::to_string(buttons[i]));
            list.push_back(static_cast<Button>(buttons[i]));
        }
        game->game.setAvailableButtons(list);
        return VZD_OK;
    });
}

int vzd_get_available_buttons(vzd_game *game, int32_t *out, size_t cap, size_t *len) {
    return guarded([&]() -> int { return copy_out(game->game.getAvailableButtons(), out, cap, len); });
}

int vzd_set_button_max_value(vzd_game *game, int32_t button, double value) {
    return guarded([&]() -> int {
        game->game.setButtonMaxValue(static_cast<Button>(button), value);
        return VZD_OK;
    });
}

int vzd_set_available_game_variables(vzd_game *game, const int32_t *vars, size_t len) {
    return guarded([&]() -> int {
        std::vector<GameVariable> list;
        for (size_t i = 0; i < len; ++i) list.push_back(static_cast<GameVariable>(vars[i]));
        game->game.setAvailableGameVariables(list);
        return VZD_OK;
    });
}

int vzd_get_available_game_variables(vzd_game *game, int32_t *out, size_t cap, size_t *len) {
    return guarded([&]() -> int { return copy_out(game->game.getAvailableGameVariables(), out, cap, len); });
}

int vzd_get_game_variable(vzd_game *game, int32_t var, double *out) {
    return guarded([&]() -> int {
        *out = game->game.getGameVariable(static_cast<GameVariable>(var));
        return VZD_OK;
    });
}

int vzd_set_action(vzd_game *game, const double *action, size_t len) {
    return guarded([&]() -> int {
        game->game.setAction(std::vector<double>(action, action + len));
        return VZD_OK;
    });
}

int vzd_advance_action(vzd_game *game, uint32_t tics, int update_state) {
    return guarded([&]() -> int {
        game->state.reset();
        game->game.advanceAction(tics, update_state != 0);
        return VZD_OK;
    });
}

int vzd_make_action(vzd_game *game, const double *action, size_t len, uint32_t tics, double *reward) {
    return guarded([&]() -> int {
        game->state.reset();
        *reward = game->game.makeAction(std::vector<double>(action, action + len), tics);
        return VZD_OK;
    });
}

int vzd_respawn_player(vzd_game *game) {
    return guarded([&]() -> int {
        game->state.reset();
        game->game.respawnPlayer();
        return VZD_OK;
    });
}

int vzd_send_game_command(vzd_game *game, const char *command) {
    return guarded([&]() -> int {
        game->game.sendGameCommand(command);
        return VZD_OK;
    });
}

int vzd_last_reward(vzd_game *game, double *out) {
    return guarded([&]() -> int {
        *out = game->game.getLastReward();
        return VZD_OK;
    });
}

int vzd_total_reward(vzd_game *game, double *out) {
    return guarded([&]() -> int {
        *out = game->game.getTotalReward();
        return VZD_OK;
    });
}

int vzd_update_state(vzd_game *game, vzd_buffers *out) {
    return guarded([&]() -> int {
        game->state = game->game.getState();
        if (!game->state) return fail(VZD_ERR_NO_STATE, "the game has no state (episode finished or not started)");
        const GameState &s = *game->state;
        out->number = s.number;
        out->tic = s.tic;
        out->game_variables = s.gameVariables.data();
        out->game_variables_len = s.gameVariables.size();
        buffer(s.screenBuffer, &out->screen, &out->screen_len);
        buffer(s.depthBuffer, &out->depth, &out->depth_len);
        buffer(s.labelsBuffer, &out->labels, &out->labels_len);
        buffer(s.automapBuffer, &out->automap, &out->automap_len);
        out->labels_count = s.labels.size();
        out->notifications = s.notificationsBuffer.c_str();
        out->notifications_len = s.notificationsBuffer.size();
        return VZD_OK;
    });
}

int vzd_state_label(vzd_game *game, size_t index, vzd_label *out) {
    return guarded([&]() -> int {
        if (!game->state) return fail(VZD_ERR_NO_STATE, "no state fetched");
        if (index >= game->state->labels.size()) return fail(VZD_ERR_INVALID_ARGUMENT, "label index out of range");
        const Label &l = game->state->labels[index];
        out->value = l.value;
        out->x = l.x;
        out->y = l.y;
        out->width = l.width;
        out->height = l.height;
        out->object_id = l.objectId;
        out->position[0] = l.objectPositionX;
        out->position[1] = l.objectPositionY;
        out->position[2] = l.objectPositionZ;
        out->angle = l.objectAngle;
        out->pitch = l.objectPitch;
        out->roll = l.objectRoll;
        out->velocity[0] = l.objectVelocityX;
        out->velocity[1] = l.objectVelocityY;
        out->velocity[2] = l.objectVelocityZ;
        copy_name(out->name, l.objectName);
        copy_name(out->category, l.objectCategory);
        return VZD_OK;
    });
}

int vzd_get_server_state(vzd_game *game, vzd_server_state *out) {
    return guarded([&]() -> int {
        ServerStatePtr s = game->game.getServerState();
        if (!s) return fail(VZD_ERR_NO_STATE, "no server state");
        out->tic = s->tic;
        out->player_count = s->playerCount;
        for (unsigned i = 0; i < VZD_MAX_PLAYERS && i < MAX_PLAYERS; ++i) {
            out->in_game[i] = s->playersInGame[i] ? 1 : 0;
            out->frags[i] = s->playersFrags[i];
            copy_name(out->names[i], s->playersNames[i]);
            out->afk[i] = s->playersAfk[i] ? 1 : 0;
            out->last_action_tic[i] = s->playersLastActionTic[i];
            out->last_kill_tic[i] = s->playersLastKillTic[i];
        }
        return VZD_OK;
    });
}

}  // extern "C"
