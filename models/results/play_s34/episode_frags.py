"""Frags per episode of the demos.json files here, and paired differences.

Recordings of one seed play the same maps against the same bots episode by episode, so
episode k of one is paired with episode k of another. Usage, from the repository root:
  python models/results/play_s34/episode_frags.py BASE PROBE [PROBE...]
with names as in demos_NAME.json (play_sNN/NAME for another session's folder of results);
prints one line per recording and writes nothing.
"""
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).parent


def frags(name):
    # A name of another session's folder: play_s35/NAME for play_s35/demos_NAME.json.
    folder, _, name = name.rpartition("/")
    path = (HERE.parent / folder if folder else HERE) / f"demos_{name}.json"
    return json.loads(path.read_text())["episode_frags"]


def mean_and_error(values):
    n = len(values)
    m = sum(values) / n
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, sd / math.sqrt(n)


def main(base, *probes):
    b = frags(base)
    m, e = mean_and_error(b)
    print(f"{base}: {len(b)} episodes, {m:.3f} ± {e:.3f} frags an episode")
    for probe in probes:
        p = frags(probe)
        k = min(len(b), len(p))
        m, e = mean_and_error(p)
        dm, de = mean_and_error([p[i] - b[i] for i in range(k)])
        print(f"{probe}: {len(p)} episodes, {m:.3f} ± {e:.3f}; paired with {base}: {dm:+.3f} ± {de:.3f} over {k}")


if __name__ == "__main__":
    main(*sys.argv[1:])
