/* Starts the ViZDoom engine so that it can never outlive the thread that launched it.
 *
 * libvizdoom launches the engine with the path it was given as the ViZDoom path; we give
 * it this program, which arranges for SIGKILL on parent death (the engine ignores
 * SIGTERM), then execs the real engine named by "-vzd-engine PATH" among the arguments.
 * Those two arguments are removed before exec. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <unistd.h>

int main(int argc, char **argv) {
    pid_t parent = getppid();
    if (prctl(PR_SET_PDEATHSIG, SIGKILL) != 0) {
        perror("vizdoom-guard: prctl");
        return 111;
    }
    /* The parent may have died before prctl took effect. */
    if (getppid() != parent) return 112;

    const char *engine = NULL;
    char **args = calloc((size_t)argc + 1, sizeof(char *));
    if (!args) return 113;
    int n = 0;
    for (int i = 0; i < argc; ++i) {
        if (strcmp(argv[i], "-vzd-engine") == 0 && i + 1 < argc) {
            engine = argv[++i];
            continue;
        }
        args[n++] = argv[i];
    }
    args[n] = NULL;
    if (!engine) {
        fprintf(stderr, "vizdoom-guard: no -vzd-engine PATH argument\n");
        return 114;
    }
    args[0] = (char *)engine;
    execv(engine, args);
    perror("vizdoom-guard: exec");
    return 115;
}
