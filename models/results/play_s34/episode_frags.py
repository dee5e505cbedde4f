"""Frags per episode of the demos.json files here, and paired differences.

Recordings of one seed play the same maps against the same bots episode by episode, so
episode k of one is paired with episode k of another. Usage, from the repository root:
  python models/results/play_s34/episode_frags.py BASE PROBE [PROBE...]
with names as in demos_NAME.json (play_sNN/NAME for another session's folder of results);
prints one line per recording and writes nothing. Recordings of several seeds pool as one
name joined by commas (play_s38/plain82,play_s38/plain83), each paired seed by seed with
the same place in the base's list, so give the seeds in the same order on both sides.
"""
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).parent


def frags(names):
    # A name of another session's folder: play_s35/NAME for play_s35/demos_NAME.json;
    # several, comma-joined, are their episodes one after the other.
    episodes = []
    for name in names.split(","):
        folder, _, name = name.rpartition("/")
        path = (HERE.parent / folder if folder else HERE) / f"demos_{name}.json"
        episodes.append(json.loads(path.read_text())["episode_frags"])
    return episodes


def paired(base, probe):
    # Episode k of a seed's probe with episode k of the same seed's base.
    return [p - b for bs, ps in zip(base, probe) for b, p in zip(bs, ps)]


def mean_and_error(values):
    n = len(values)
    m = sum(values) / n
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, sd / math.sqrt(n)


def main(base, *probes):
    b = frags(base)
    flat = sum(b, [])
    m, e = mean_and_error(flat)
    print(f"{base}: {len(flat)} episodes, {m:.3f} ± {e:.3f} frags an episode")
    for probe in probes:
        p = frags(probe)
        if len(p) != len(b):
            sys.exit(f"{probe} names {len(p)} recordings and {base} {len(b)}: pair them seed by seed")
        flat = sum(p, [])
        m, e = mean_and_error(flat)
        d = paired(b, p)
        dm, de = mean_and_error(d)
        print(f"{probe}: {len(flat)} episodes, {m:.3f} ± {e:.3f}; paired with {base}: {dm:+.3f} ± {de:.3f} over {len(d)}")


if __name__ == "__main__":
    main(*sys.argv[1:])
