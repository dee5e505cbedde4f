#!/usr/bin/env python3
"""`make bench-trainer`: our trainer against PyTorch and Sample Factory, in one run.

(a) Training step, batch 256, forward + backward + Adam, 2 threads: `d2ah-train bench-step`
    (candle + this crate's kernels) against trainer/benches/torch_step.py (the same network,
    loss and Adam in PyTorch), in alternating rounds so that machine drift hits both.
    PyTorch runs twice per round: with its defaults, and with OMP_WAIT_POLICY=PASSIVE
    (OpenMP's spin-waiting collapses when other work holds the cores); the faster of the
    two is the baseline, so a loaded machine cannot flatter our side.
(b) End-to-end training frames/s on ViZDoom basic, 160x120 RGB rendered and resized to
    128x72, frame skip 4, 2 envs: `d2ah-train ppo` (its metrics.csv `charts/SPS`) at Sample
    Factory's sample reuse (one gradient pass per sample, one minibatch of its 1024-sample
    batch) and, reported beside it, at our own defaults (4x that gradient work) against
    Sample Factory 2.1.1's ViZDoom example (APPO, its default convnet_simple encoder, CPU),
    from its logged FPS, alternating. Both count game tics (frame skip included).

Writes target/bench/trainer.json (raw per-round outputs under target/bench/trainer-raw/)
and prints a table. Every process tree it starts runs in its own session and is killed by
session id at the end, engines included; it checks that none is left. Stdlib only.
"""

import argparse
import json
import os
import platform
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# --- processes -------------------------------------------------------------------------


def session_members(sid):
    """PIDs (and names) of every live process whose session id is `sid`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        head, _, rest = stat.rpartition(")")
        fields = rest.split()
        # fields: state ppid pgrp session ...
        if len(fields) > 3 and int(fields[3]) == sid and fields[0] != "Z":
            found.append((int(entry), head.partition("(")[2]))
    return found


def kill_session(sid, grace_s=0.0):
    """SIGKILLs every process of session `sid` (the engines ignore SIGTERM); returns
    "name pid" of those that were still alive, and raises if any outlives 10 s."""
    if grace_s > 0:
        try:
            os.killpg(sid, signal.SIGINT)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and session_members(sid):
            time.sleep(0.2)
    killed = {}
    deadline = time.monotonic() + 10
    while True:
        members = session_members(sid)
        if not members:
            return [f"{name} {pid}" for pid, name in sorted(killed.items())]
        if time.monotonic() > deadline:
            raise RuntimeError(f"processes of session {sid} survive SIGKILL: {members}")
        for pid, name in members:
            killed[pid] = name
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)


STARTED_SESSIONS = []


def start(cmd, log_path, env=None):
    log = open(log_path, "w")
    proc = subprocess.Popen(
        [str(c) for c in cmd], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, start_new_session=True)
    proc._log = log  # noqa: SLF001 (closed in finish)
    STARTED_SESSIONS.append(proc.pid)
    return proc


def finish(proc, timeout_s):
    """Waits for `proc` (killing its session after `timeout_s`), then kills whatever of its
    session is left; returns (exit code or None when killed, names of leftovers)."""
    try:
        rc = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        rc = None
    leftovers = kill_session(proc.pid)
    proc.wait()
    proc._log.close()  # noqa: SLF001
    return rc, leftovers


def loadavg():
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "unknown"


# --- (a) training step -----------------------------------------------------------------


def run_ours_step(args, raw, r):
    out = raw / f"candle-step-{r}.json"
    proc = start([args.bin, "--threads", args.threads, "bench-step", "--batch", args.batch,
                  "--iters", args.step_iters, "--warmup", args.step_warmup, "--no-stock",
                  "--out", out], raw / f"candle-step-{r}.log")
    rc, left = finish(proc, 300)
    if rc != 0:
        raise RuntimeError(f"d2ah-train bench-step failed ({rc}): see {raw}/candle-step-{r}.log")
    rep = json.loads(out.read_text())["ours"]
    return {"median_ms": rep["median_ms"], "steps": rep["steps"], "leftovers": left}


def run_torch_step(args, raw, r, variant):
    out = raw / f"torch-step-{variant}-{r}.json"
    env = dict(os.environ)
    for k in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(k, None)
    if variant == "passive":
        env["OMP_WAIT_POLICY"] = "PASSIVE"
    proc = start([sys.executable, ROOT / "trainer/benches/torch_step.py", "--batch", args.batch,
                  "--iters", args.step_iters, "--warmup", args.step_warmup, "--threads",
                  args.threads, "--out", out], raw / f"torch-step-{variant}-{r}.log", env=env)
    rc, left = finish(proc, 300)
    if rc != 0:
        raise RuntimeError(f"torch_step.py failed ({rc}): see {raw}/torch-step-{variant}-{r}.log")
    rep = json.loads(out.read_text())
    rep["leftovers"] = left
    return rep


def pooled(rounds, key="total_ms"):
    return statistics.median(s[key] for rnd in rounds for s in rnd["steps"])


def bench_step(args, raw):
    ours, torch_default, torch_passive = [], [], []
    for r in range(args.step_rounds):
        jobs = [("ours", lambda: ours.append(run_ours_step(args, raw, r))),
                ("torch", lambda: torch_default.append(run_torch_step(args, raw, r, "default"))),
                ("torch-passive",
                 lambda: torch_passive.append(run_torch_step(args, raw, r, "passive")))]
        if r % 2 == 1:
            jobs.reverse()
        for name, job in jobs:
            print(f"  step round {r + 1}/{args.step_rounds}: {name}", flush=True)
            job()
    phases = lambda rounds: {k: pooled(rounds, k) for k in  # noqa: E731
                             ("forward_ms", "backward_ms", "optimizer_ms", "total_ms")}
    t_def, t_pas = pooled(torch_default), pooled(torch_passive)
    return {
        "candle_train_step_ms": pooled(ours),
        "torch_train_step_ms": min(t_def, t_pas),
        "torch_train_step_ms_default": t_def,
        "torch_train_step_ms_omp_passive": t_pas,
        "torch_baseline_variant": "default" if t_def <= t_pas else "OMP_WAIT_POLICY=PASSIVE",
        "candle_phases_ms": phases(ours),
        "torch_phases_ms_default": phases(torch_default),
        "torch_phases_ms_omp_passive": phases(torch_passive),
        "candle_round_medians_ms": [x["median_ms"] for x in ours],
        "torch_round_medians_ms_default": [x["median_ms"] for x in torch_default],
        "torch_round_medians_ms_omp_passive": [x["median_ms"] for x in torch_passive],
        "torch_version": torch_default[0]["torch_version"],
        "torch_parameters": torch_default[0]["parameters"],
        "leftovers": [n for x in ours + torch_default + torch_passive for n in x["leftovers"]],
    }


# --- (b) end-to-end frames/s -----------------------------------------------------------


def matched_ppo_args(args):
    """Our PPO at Sample Factory's sample reuse: one pass, one minibatch of SF's batch."""
    return ["--epochs", 1, "--minibatches", 1, "--rollout", args.sf_batch // args.envs]


def run_ours_fps(args, raw, r, tmp, variant, ppo_args, frames):
    run_dir = Path(tmp) / f"ours-{variant}-{r}"
    log = raw / f"ours-{variant}-ppo-{r}.log"
    t0 = time.monotonic()
    proc = start([args.bin, "--threads", args.threads, "ppo", "--scenario", "basic", "--envs",
                  args.envs, "--frames", frames, "--seed", 1, *ppo_args, "--run-dir", run_dir],
                 log)
    rc, left = finish(proc, args.fps_timeout)
    wall = time.monotonic() - t0
    if rc != 0:
        raise RuntimeError(f"d2ah-train ppo failed ({rc}): see {log}")
    sps = []
    with open(run_dir / "metrics.csv") as fh:
        next(fh)
        for line in fh:
            step, wall_time, name, value = line.rstrip("\n").split(",")
            if name == "charts/SPS":
                sps.append((int(step), float(wall_time), float(value)))
    if not sps:
        raise RuntimeError(f"no charts/SPS rows in {run_dir}/metrics.csv")
    shutil.copy(run_dir / "metrics.csv", raw / f"ours-{variant}-metrics-{r}.csv")
    frames, _, fps = sps[-1]
    # Rate between the first and the last update: leaves out the first update's warm-up.
    (f1, t1, _), (f2, t2, _) = sps[0], sps[-1]
    steady = (f2 - f1) / (t2 - t1) if t2 > t1 else float("nan")
    return {"fps": fps, "fps_after_first_update": steady, "frames": frames,
            "process_wall_s": wall, "leftovers": left}


FPS_LINE = re.compile(
    r"\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]\[\d+\] Fps is \(10 sec: ([\d.na]+), "
    r"60 sec: ([\d.na]+), 300 sec: ([\d.na]+)\)\. Total num frames: (\d+)\..*Samples: (\d+)")


def parse_sf(log_path):
    rows = []
    for line in Path(log_path).read_text(errors="replace").splitlines():
        m = FPS_LINE.search(line)
        if m:
            t = time.mktime(time.strptime(m.group(1)[:19], "%Y-%m-%d %H:%M:%S"))
            t += int(m.group(1)[20:]) / 1000
            rows.append({"t": t, "fps10": float(m.group(2)), "fps60": float(m.group(3)),
                         "frames": int(m.group(5)), "samples": int(m.group(6))})
    return rows


def run_sf_fps(args, raw, r, tmp):
    log = raw / f"sf-{r}.log"
    env = dict(os.environ, TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD="1")
    cmd = [sys.executable, "-m", "sf_examples.vizdoom.train_vizdoom", "--env", "doom_basic",
           "--experiment", f"bench-{r}", "--train_dir", Path(tmp) / "sf",
           "--num_workers", args.sf_workers, "--num_envs_per_worker", args.sf_envs_per_worker,
           "--worker_num_splits", 1 if args.sf_envs_per_worker == 1 else 2,
           "--device", "cpu", "--res_w", 128, "--res_h", 72, "--env_frameskip", 4,
           "--train_for_env_steps", args.sf_max_frames, "--save_every_sec", 100000,
           "--with_wandb", "False", "--seed", 1]
    t0 = time.monotonic()
    proc = start(cmd, log, env=env)
    # Stop once the logged 60-s window holds no start-up: `sf_window` s of reports after
    # the first one with trained frames (SF reports every 5 s).
    stopped_by_us = False
    while proc.poll() is None:
        time.sleep(1)
        rows = parse_sf(log)
        first = next((x for x in rows if x["frames"] > 0), None)
        if first and rows[-1]["t"] - first["t"] >= args.sf_window + 5:
            stopped_by_us = True
            break
        if time.monotonic() - t0 > args.fps_timeout:
            break
    rc, left = finish(proc, 0.1) if proc.poll() is None else finish(proc, 1)
    wall = time.monotonic() - t0
    rows = parse_sf(log)
    first = next((i for i, x in enumerate(rows) if x["frames"] > 0), None)
    if first is None or rows[-1]["t"] - rows[first]["t"] < min(30, args.sf_window):
        raise RuntimeError(f"Sample Factory logged too little FPS (rc {rc}): see {log}")
    a, b = rows[first], rows[-1]
    return {
        # SF's own number: its last logged 60-s window (frames trained on x frame skip).
        "fps": b["fps60"],
        "fps_10s_last": b["fps10"],
        # The same, computed over the whole span of reports after the first trained frames.
        "fps_trained_span": (b["frames"] - a["frames"]) / (b["t"] - a["t"]),
        # Frames collected by its samplers over that span (Samples x frame skip).
        "fps_collected_span": (b["samples"] - a["samples"]) * 4 / (b["t"] - a["t"]),
        "frames": b["frames"],
        "span_s": b["t"] - a["t"],
        "process_wall_s": wall,
        "stopped_by_bench": stopped_by_us,
        "exit_code": rc,
        "leftovers": left,
    }


def bench_fps(args, raw):
    ours, ours_default, sf = [], [], []
    with tempfile.TemporaryDirectory(prefix="d2ah-bench-") as tmp:
        for r in range(args.fps_rounds):
            jobs = [("ours (SF's sample reuse)", lambda: ours.append(run_ours_fps(
                        args, raw, r, tmp, "matched", matched_ppo_args(args),
                        args.our_matched_frames))),
                    ("ours (its own defaults)", lambda: ours_default.append(run_ours_fps(
                        args, raw, r, tmp, "default", [], args.our_frames))),
                    ("sample-factory", lambda: sf.append(run_sf_fps(args, raw, r, tmp)))]
            if r % 2 == 1:
                jobs.reverse()
            for name, job in jobs:
                print(f"  fps round {r + 1}/{args.fps_rounds}: {name}", flush=True)
                job()
    med = lambda xs, k: statistics.median(x[k] for x in xs)  # noqa: E731
    return {
        "trainer_fps": med(ours, "fps"),
        "sample_factory_fps": med(sf, "fps"),
        "trainer_fps_own_defaults": med(ours_default, "fps"),
        "trainer_rounds": ours,
        "trainer_own_defaults_rounds": ours_default,
        "sample_factory_rounds": sf,
        "trainer_fps_after_first_update": med(ours, "fps_after_first_update"),
        "sample_factory_fps_trained_span": med(sf, "fps_trained_span"),
        "sample_factory_fps_collected_span": med(sf, "fps_collected_span"),
        "leftovers": [n for x in ours + ours_default + sf for n in x["leftovers"]],
    }


# --- report ----------------------------------------------------------------------------


def sf_version():
    try:
        from importlib.metadata import version
        return version("sample-factory")
    except Exception:  # noqa: BLE001
        return "unknown"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bin", default=str(ROOT / "target/release/d2ah-train"))
    p.add_argument("--out", default=str(ROOT / "target/bench/trainer.json"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--step-iters", type=int, default=5)
    p.add_argument("--step-warmup", type=int, default=1)
    p.add_argument("--step-rounds", type=int, default=3)
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--our-frames", type=int, default=24576,
                   help="frames (tics) of our ppo run at its defaults: 48 updates of 2 envs x "
                        "64 steps x 4")
    p.add_argument("--our-matched-frames", type=int, default=49152,
                   help="frames (tics) of our ppo run at SF's sample reuse: 12 updates of "
                        "1024 steps x 4")
    p.add_argument("--sf-batch", type=int, default=1024,
                   help="Sample Factory's batch_size (its default), which the matched run uses")
    p.add_argument("--sf-workers", type=int, default=2)
    p.add_argument("--sf-envs-per-worker", type=int, default=1)
    p.add_argument("--sf-window", type=float, default=60.0,
                   help="seconds of SF reports after its first trained frames before stopping")
    p.add_argument("--sf-max-frames", type=int, default=400000)
    p.add_argument("--fps-rounds", type=int, default=2)
    p.add_argument("--fps-timeout", type=float, default=240.0)
    p.add_argument("--skip-fps", action="store_true", help="only the training step")
    args = p.parse_args()
    if args.sf_workers * args.sf_envs_per_worker != args.envs:
        p.error("--sf-workers x --sf-envs-per-worker must equal --envs")

    out = Path(args.out)
    raw = out.parent / "trainer-raw"
    raw.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    load_before = loadavg()
    print("bench-trainer: (a) training step", flush=True)
    step = bench_step(args, raw)
    fps = None
    if not args.skip_fps:
        print("bench-trainer: (b) end-to-end frames/s on ViZDoom basic", flush=True)
        fps = bench_fps(args, raw)
    report = {
        "candle_train_step_ms": step["candle_train_step_ms"],
        "torch_train_step_ms": step["torch_train_step_ms"],
        "ratio_step_over_torch": step["candle_train_step_ms"] / step["torch_train_step_ms"],
        "trainer_fps": fps and fps["trainer_fps"],
        "sample_factory_fps": fps and fps["sample_factory_fps"],
        "ratio_fps_over_sf": fps and fps["trainer_fps"] / fps["sample_factory_fps"],
        "trainer_fps_own_defaults": fps and fps["trainer_fps_own_defaults"],
        "ratio_fps_own_defaults_over_sf":
            fps and fps["trainer_fps_own_defaults"] / fps["sample_factory_fps"],
        "settings": {
            "threads": args.threads,
            "step": {
                "batch": args.batch, "warmup": args.step_warmup, "iters": args.step_iters,
                "rounds": args.step_rounds, "action_total": 24,
                "network": "3x72x128 screen + 16 HUD; conv 32 8x8/4, 64 4x4/2, 64 3x3/1 (ReLU); "
                           "mask conv 32 3x3 + 1x1 sigmoid, (1+m)*f; dense 3840->512, HUD 16->64, "
                           "trunk 576->512; heads option 4, action 4x24, value 5, aux 2+12",
                "loss": "clipped surrogate (0.9-1.1) + 0.5 value + -0.01 entropy + aux BCE "
                        "+ 0.01 mask L1 (trainer/src/bench.rs ppo_like_loss)",
                "adam": "lr 1e-4, betas 0.9/0.999, eps 1e-8, no weight decay, no clipping",
                "statistic": "median over every timed step of every round; rounds alternate "
                             "the order of ours, torch, torch with OMP_WAIT_POLICY=PASSIVE",
                "torch_baseline": "the faster of torch's default and OMP_WAIT_POLICY=PASSIVE",
            },
            "fps": {
                "scenario": "basic (ours: the engine's basic.cfg; SF: its doom_basic)",
                "render": "160x120 RGB, resized to 128x72 (both)",
                "frame_skip": 4,
                "envs": args.envs,
                "rounds": args.fps_rounds,
                "ours": f"d2ah-train --threads {args.threads} ppo --scenario basic --envs "
                        f"{args.envs} --frames {args.our_matched_frames} "
                        + " ".join(map(str, matched_ppo_args(args)))
                        + " (synchronous PPO at Sample Factory's sample reuse: each sample "
                        "in one gradient pass, one minibatch of SF's batch_size; the d2ah "
                        "policy above with A from the scenario's buttons)",
                "ours_own_defaults": f"the same with --frames {args.our_frames} and our "
                                     "defaults (rollout 64, 2 epochs x 2 minibatches: 4x SF's "
                                     "gradient work per frame): trainer_fps_own_defaults",
                "sample_factory": f"sample-factory {sf_version()} sf_examples.vizdoom."
                                  f"train_vizdoom --env doom_basic --num_workers "
                                  f"{args.sf_workers} --num_envs_per_worker "
                                  f"{args.sf_envs_per_worker} --device cpu (APPO, "
                                  "convnet_simple + GRU 512, its Doom defaults)",
                "frame_counting": "both count game tics, frame skip included: ours adds "
                                  "frame_skip x envs per env step (trainer/src/train.rs) and "
                                  "trainer_fps is the last charts/SPS row of metrics.csv "
                                  "(frames since training started, engines already up, over "
                                  "wall time, updates included); SF's learner adds samples x "
                                  "env_frameskip (summaries_use_frameskip) and "
                                  "sample_factory_fps is its last logged 60-s window "
                                  "(Fps is (..., 60 sec: X)), taken once 60 s of reports "
                                  "follow its first trained frames, so start-up is outside",
            },
        },
        "step": step,
        "fps": fps,
        "machine": {
            "cpus": os.cpu_count(),
            "cpu": next((line.split(":", 1)[1].strip() for line in
                         Path("/proc/cpuinfo").read_text().splitlines()
                         if line.startswith("model name")), "unknown"),
            "python": platform.python_version(),
            "loadavg_before": load_before,
            "loadavg_after": loadavg(),
        },
        "wall_s": time.monotonic() - started,
    }
    leftovers = step["leftovers"] + (fps["leftovers"] if fps else [])
    report["killed_at_end"] = leftovers
    # Every session this bench started, engines included, must be gone.
    report["processes_left"] = [m for sid in STARTED_SESSIONS for m in session_members(sid)]
    out.write_text(json.dumps(report, indent=2) + "\n")

    s = report
    rows = [
        ("training step, batch 256 (ms)", f"{s['candle_train_step_ms']:.1f}",
         f"{s['torch_train_step_ms']:.1f}", "PyTorch", f"{s['ratio_step_over_torch']:.2f}"),
    ]
    if fps:
        rows.append(("frames/s, basic, 2 envs, SF's reuse", f"{s['trainer_fps']:.0f}",
                     f"{s['sample_factory_fps']:.0f}", "Sample Factory",
                     f"{s['ratio_fps_over_sf']:.2f}"))
        rows.append(("frames/s, ours at its defaults", f"{s['trainer_fps_own_defaults']:.0f}",
                     f"{s['sample_factory_fps']:.0f}", "Sample Factory",
                     f"{s['ratio_fps_own_defaults_over_sf']:.2f}"))
    header = ("", "ours", "peer", "peer is", "ours/peer")
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(5)]
    line = lambda r: "  ".join(c.ljust(w) if i in (0, 3) else c.rjust(w)  # noqa: E731
                               for i, (c, w) in enumerate(zip(r, widths)))
    print()
    print(line(header))
    for r in rows:
        print(line(r))
    print(f"torch default {step['torch_train_step_ms_default']:.1f} ms, with OMP_WAIT_POLICY="
          f"PASSIVE {step['torch_train_step_ms_omp_passive']:.1f} ms; load average before "
          f"{load_before.split()[0]}, after {loadavg().split()[0]}; {report['wall_s']:.0f} s")
    print(f"wrote {out}")
    if report["processes_left"]:
        sys.exit(f"processes left behind: {report['processes_left']}")


if __name__ == "__main__":
    main()
