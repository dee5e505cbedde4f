/* A small C interface over ViZDoom's C++ DoomGame, written for this project.
 *
 * Every function returns a status (VZD_OK or an error kind) and never lets a C++
 * exception cross the boundary; the message of the last error on the calling thread
 * is read with vzd_last_error(). Outputs are written through pointers. */
#ifndef VZD_SHIM_H
#define VZD_SHIM_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct vzd_game vzd_game;

enum vzd_status {
    VZD_OK = 0,
    VZD_ERR_FILE_NOT_FOUND = 1,
    VZD_ERR_NOT_RUNNING = 2,
    VZD_ERR_UNEXPECTED_EXIT = 3,
    VZD_ERR_ENGINE = 4,
    VZD_ERR_SHARED_MEMORY = 5,
    VZD_ERR_MESSAGE_QUEUE = 6,
    VZD_ERR_INVALID_ARGUMENT = 7,
    VZD_ERR_CONFIG = 8,
    VZD_ERR_NO_STATE = 9,
    VZD_ERR_OTHER = 10,
};

#define VZD_MAX_PLAYERS 16
#define VZD_NAME_LEN 64

typedef struct vzd_label {
    uint8_t value;
    uint32_t x, y, width, height;
    uint32_t object_id;
    double position[3];
    double angle, pitch, roll;
    double velocity[3];
    char name[VZD_NAME_LEN];
    char category[VZD_NAME_LEN];
} vzd_label;

typedef struct vzd_server_state {
    uint32_t tic;
    uint32_t player_count;
    uint8_t in_game[VZD_MAX_PLAYERS];
    int32_t frags[VZD_MAX_PLAYERS];
    char names[VZD_MAX_PLAYERS][VZD_NAME_LEN];
    uint8_t afk[VZD_MAX_PLAYERS];
    uint32_t last_action_tic[VZD_MAX_PLAYERS];
    uint32_t last_kill_tic[VZD_MAX_PLAYERS];
} vzd_server_state;

/* Buffers of the current state; pointers stay valid until the next vzd_update_state,
 * action or episode call on the same game. Absent buffers are NULL with length 0. */
typedef struct vzd_buffers {
    uint32_t number;
    uint32_t tic;
    const double *game_variables;
    size_t game_variables_len;
    const uint8_t *screen;
    size_t screen_len;
    const uint8_t *depth;
    size_t depth_len;
    const uint8_t *labels;
    size_t labels_len;
    const uint8_t *automap;
    size_t automap_len;
    size_t labels_count;
    /* Console messages of the last tics (obituaries, pickups), when enabled. */
    const char *notifications;
    size_t notifications_len;
} vzd_buffers;

/* Which boolean setter vzd_set_flag calls. */
enum vzd_flag {
    VZD_FLAG_DEPTH_BUFFER = 0,
    VZD_FLAG_LABELS_BUFFER = 1,
    VZD_FLAG_AUTOMAP_BUFFER = 2,
    VZD_FLAG_OBJECTS_INFO = 3,
    VZD_FLAG_SECTORS_INFO = 4,
    VZD_FLAG_RENDER_HUD = 5,
    VZD_FLAG_RENDER_MINIMAL_HUD = 6,
    VZD_FLAG_RENDER_WEAPON = 7,
    VZD_FLAG_RENDER_CROSSHAIR = 8,
    VZD_FLAG_RENDER_DECALS = 9,
    VZD_FLAG_RENDER_PARTICLES = 10,
    VZD_FLAG_RENDER_EFFECTS_SPRITES = 11,
    VZD_FLAG_RENDER_MESSAGES = 12,
    VZD_FLAG_RENDER_CORPSES = 13,
    VZD_FLAG_RENDER_SCREEN_FLASHES = 14,
    VZD_FLAG_RENDER_ALL_FRAMES = 15,
    VZD_FLAG_WINDOW_VISIBLE = 16,
    VZD_FLAG_CONSOLE = 17,
    VZD_FLAG_SOUND = 18,
    VZD_FLAG_AUTOMAP_ROTATE = 19,
    VZD_FLAG_AUTOMAP_RENDER_TEXTURES = 20,
    VZD_FLAG_AUDIO_BUFFER = 21,
    VZD_FLAG_NOTIFICATIONS_BUFFER = 22,
};

/* Which boolean getter vzd_get_flag reads (a subset of the setters). */
enum vzd_query {
    VZD_QUERY_RUNNING = 0,
    VZD_QUERY_EPISODE_FINISHED = 1,
    VZD_QUERY_NEW_EPISODE = 2,
    VZD_QUERY_PLAYER_DEAD = 3,
    VZD_QUERY_EPISODE_TIMEOUT_REACHED = 4,
    VZD_QUERY_MULTIPLAYER = 5,
    VZD_QUERY_DEPTH_BUFFER = 6,
    VZD_QUERY_LABELS_BUFFER = 7,
    VZD_QUERY_AUTOMAP_BUFFER = 8,
    VZD_QUERY_RECORDING = 9,
    VZD_QUERY_REPLAYING = 10,
};

/* Which reward setter vzd_set_reward calls. */
enum vzd_reward {
    VZD_REWARD_LIVING = 0,
    VZD_REWARD_DEATH_PENALTY = 1,
    VZD_REWARD_DEATH = 2,
    VZD_REWARD_MAP_EXIT = 3,
    VZD_REWARD_KILL = 4,
    VZD_REWARD_SECRET = 5,
    VZD_REWARD_ITEM = 6,
    VZD_REWARD_FRAG = 7,
    VZD_REWARD_HIT = 8,
    VZD_REWARD_HIT_TAKEN = 9,
    VZD_REWARD_HIT_TAKEN_PENALTY = 10,
    VZD_REWARD_DAMAGE_MADE = 11,
    VZD_REWARD_DAMAGE_TAKEN = 12,
    VZD_REWARD_DAMAGE_TAKEN_PENALTY = 13,
    VZD_REWARD_HEALTH = 14,
    VZD_REWARD_ARMOR = 15,
};

/* Which string setter vzd_set_string calls. */
enum vzd_string {
    VZD_STRING_VIZDOOM_PATH = 0,
    VZD_STRING_DOOM_GAME_PATH = 1,
    VZD_STRING_DOOM_SCENARIO_PATH = 2,
    VZD_STRING_DOOM_MAP = 3,
    VZD_STRING_DOOM_CONFIG_PATH = 4,
    VZD_STRING_GAME_ARGS = 5,
    VZD_STRING_ADD_GAME_ARGS = 6,
    VZD_STRING_CONFIG = 7,
};

/* Which unsigned setter vzd_set_uint calls. */
enum vzd_uint {
    VZD_UINT_MODE = 0,
    VZD_UINT_TICRATE = 1,
    VZD_UINT_SEED = 2,
    VZD_UINT_EPISODE_START_TIME = 3,
    VZD_UINT_EPISODE_TIMEOUT = 4,
    VZD_UINT_SCREEN_RESOLUTION = 5,
    VZD_UINT_SCREEN_FORMAT = 6,
    VZD_UINT_DOOM_SKILL = 7,
    VZD_UINT_AUTOMAP_MODE = 8,
    VZD_UINT_NOTIFICATIONS_BUFFER_TICS = 9,
};

/* Which unsigned getter vzd_get_uint reads. */
enum vzd_uint_query {
    VZD_UQ_MODE = 0,
    VZD_UQ_TICRATE = 1,
    VZD_UQ_SEED = 2,
    VZD_UQ_EPISODE_TIMEOUT = 3,
    VZD_UQ_EPISODE_TIME = 4,
    VZD_UQ_SCREEN_WIDTH = 5,
    VZD_UQ_SCREEN_HEIGHT = 6,
    VZD_UQ_SCREEN_CHANNELS = 7,
    VZD_UQ_SCREEN_FORMAT = 8,
    VZD_UQ_AVAILABLE_BUTTONS = 9,
    VZD_UQ_AVAILABLE_GAME_VARIABLES = 10,
};

const char *vzd_last_error(void);

int vzd_new(vzd_game **out);
void vzd_free(vzd_game *game);

int vzd_load_config(vzd_game *game, const char *path);
int vzd_init(vzd_game *game);
int vzd_close(vzd_game *game);
int vzd_new_episode(vzd_game *game, const char *record_path);
int vzd_replay_episode(vzd_game *game, const char *path, uint32_t player);
int vzd_instance_id(vzd_game *game, char *out, size_t cap);

int vzd_set_flag(vzd_game *game, int flag, int value);
int vzd_get_flag(vzd_game *game, int query, int *out);
int vzd_set_reward(vzd_game *game, int which, double value);
int vzd_set_string(vzd_game *game, int which, const char *value);
int vzd_set_uint(vzd_game *game, int which, uint32_t value);
int vzd_get_uint(vzd_game *game, int which, uint32_t *out);

int vzd_set_available_buttons(vzd_game *game, const int32_t *buttons, size_t len);
int vzd_get_available_buttons(vzd_game *game, int32_t *out, size_t cap, size_t *len);
int vzd_set_button_max_value(vzd_game *game, int32_t button, double value);
int vzd_set_available_game_variables(vzd_game *game, const int32_t *vars, size_t len);
int vzd_get_available_game_variables(vzd_game *game, int32_t *out, size_t cap, size_t *len);
int vzd_get_game_variable(vzd_game *game, int32_t var, double *out);

int vzd_set_action(vzd_game *game, const double *action, size_t len);
int vzd_advance_action(vzd_game *game, uint32_t tics, int update_state);
int vzd_make_action(vzd_game *game, const double *action, size_t len, uint32_t tics, double *reward);
int vzd_respawn_player(vzd_game *game);
int vzd_send_game_command(vzd_game *game, const char *command);
int vzd_last_reward(vzd_game *game, double *out);
int vzd_total_reward(vzd_game *game, double *out);

/* Fetches the current state into the game; VZD_ERR_NO_STATE when there is none. */
int vzd_update_state(vzd_game *game, vzd_buffers *out);
int vzd_state_label(vzd_game *game, size_t index, vzd_label *out);
int vzd_get_server_state(vzd_game *game, vzd_server_state *out);

#ifdef __cplusplus
}
#endif

#endif
