# D2AH: every target a person or CI runs. `make setup` is idempotent and project-local.
SHELL := /bin/bash
CARGO ?= cargo
export CARGO_TERM_COLOR ?= never

.PHONY: setup setup-engine setup-python build run test lint fmt bench bench-engine train-deathmatch-resources \
        bench-trainer setup-bench bench-bot maps eval ablation train-deathmatch train-deathmatch-dagger train-deathmatch-default train-deathmatch-mirror train-deathmatch-band train-deathmatch-ppo no-engines-left clean-engines

setup: setup-engine setup-python

setup-engine:
	@scripts/setup-engine.sh

setup-python:
	@scripts/setup-python.sh

build: setup
	$(CARGO) build --release --workspace

# The main job: a short match of the shipped model against built-in bots.
run: setup
	$(CARGO) build --release -p d2ah-bot
	target/release/d2ah-bot match --model models/d2ah_deathmatch.onnx --map cig.wad:map01 --bots 7 --timelimit 2

# The end-to-end tests run the workspace's binaries (d2ah-bot, d2ah-train): build them first.
test: setup
	$(CARGO) build --release --workspace
	$(CARGO) test --workspace --release
	@$(MAKE) --no-print-directory no-engines-left

# Fails when an engine started from this checkout (ours, or the PyPI package's in .deps)
# outlived the tests. Engines of other checkouts, say a training run beside a CI clone, are
# not the tests' doing.
no-engines-left:
	@left=$$(for p in $$(pgrep -x vizdoom); do case "$$(readlink /proc/$$p/exe)" in \
	  "$(CURDIR)"/*) echo $$p;; esac; done); \
	if [ -n "$$left" ]; then echo "engine processes left behind:"; ps -o pid=,args= -p $$left; exit 1; fi

clean-engines:
	-pkill -9 -x vizdoom

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --release -- -D warnings

fmt:
	$(CARGO) fmt --all

bench: bench-engine bench-trainer bench-bot

bench-engine: setup
	$(CARGO) bench -p vizdoom --bench engine
	@$(MAKE) --no-print-directory no-engines-left

# Baselines for bench-trainer (torch, Sample Factory 2.1.1) in .deps/venv-bench.
setup-bench:
	@scripts/setup-bench.sh

# Our trainer against PyTorch (training step, batch 256, 2 threads) and Sample Factory
# (frames/s on ViZDoom basic, 2 envs) in one run: target/bench/trainer.json and a table.
bench-trainer: setup setup-bench
	$(CARGO) build --release -p d2ah-trainer
	.deps/venv-bench/bin/python trainer/benches/bench_trainer.py --out target/bench/trainer.json

# Per-decision latency of the bot's policy (batch 1, one thread): tract through the bot's own
# loading path against onnxruntime on the same file, interleaved rounds; p50/p99 in
# target/bench/bot.json. BENCH_BOT_ARGS passes flags, e.g. `--cpu 0 --rounds 80` or `--no-pin`.
BENCH_BOT_ARGS ?=
bench-bot: setup
	$(CARGO) bench -p d2ah-bot --bench inference -- $(BENCH_BOT_ARGS)

# The paper's ablation (Fig. 3): full D2AH-PPO and w/o D2A, IRS, RBAM, each with 3 seeds on
# maps/train for ABLATION_FRAMES frames (episodes of ABLATION_TIMELIMIT game-minutes); runs
# resume when rerun. Curves PNG and JSON summary in ABLATION_DIR.
ABLATION_FRAMES ?= 200000
ABLATION_SEEDS ?= 1 2 3
ABLATION_TIMELIMIT ?= 2
ABLATION_DIR ?= runs/ablation
ablation: build
	@for variant in full no-d2a no-irs no-rbam; do for seed in $(ABLATION_SEEDS); do \
	  run=$(ABLATION_DIR)/$${variant}__seed$${seed}; \
	  flag=$$([ $$variant = full ] || echo --$$variant); \
	  resume=$$([ -f $$run/config.json ] && echo --resume); \
	  echo "== $$variant seed $$seed -> $$run"; \
	  target/release/d2ah-train d2ah --maps maps/train --bots 7 --timelimit $(ABLATION_TIMELIMIT) --envs 2 \
	    --rollout 32 --frames $(ABLATION_FRAMES) --seed $$seed $$flag --run-dir $$run $$resume \
	    || exit 1; \
	done; done
	target/release/d2ah-train ablation-report --runs $(ABLATION_DIR) --metric charts/episodic_return \
	  --png $(ABLATION_DIR)/fig3.png --json $(ABLATION_DIR)/summary.json

# The enemy-column deathmatch model's recipe (models/d2ah_deathmatch_columns.onnx; see
# models/README.md for the default model's steps): demonstrations by the scripted demonstrator on the
# 7 maps of maps/train (the 2 envs take the maps in turn), Eq 2 pre-training (controller,
# aux heads with the enemy columns, workers by imitation, Attacker samples weighted up),
# one DAgger round (the round-1 policy drives 70% of the steps, the demonstrator labels),
# then round 2 goes on from round 1 on both pools with the aux heads weighted up. Each step
# is skipped when its output exists. Export: DM_DIR/d2ah_deathmatch.onnx.
DM_DIR ?= runs/deathmatch
DM_FRAMES ?= 600000
DM_DEMOS = target/release/d2ah-train demos --maps maps/train --envs 2 --bots 7 --timelimit 3
DM_PRETRAIN = target/release/d2ah-train pretrain --batch 128 --workers --attacker-weight 2
train-deathmatch: build
	test -f $(DM_DIR)/teacher/demos.safetensors || $(DM_DEMOS) --samples 280000 --seed 43 \
	  --out $(DM_DIR)/teacher
	test -f $(DM_DIR)/round1.safetensors || $(DM_PRETRAIN) --demos $(DM_DIR)/teacher \
	  --epochs 3 --seed 1 --out $(DM_DIR)/round1.safetensors
	test -f $(DM_DIR)/round1.onnx || target/release/d2ah-train export \
	  --checkpoint $(DM_DIR)/round1.safetensors --out $(DM_DIR)/round1.onnx
	test -f $(DM_DIR)/dagger1/demos.safetensors || $(DM_DEMOS) --samples 70000 --seed 44 \
	  --student $(DM_DIR)/round1.onnx --student-share 0.7 --out $(DM_DIR)/dagger1
	test -f $(DM_DIR)/round2.safetensors || $(DM_PRETRAIN) --demos $(DM_DIR)/teacher \
	  --demos $(DM_DIR)/dagger1 --init-from $(DM_DIR)/round1.safetensors --epochs 2 \
	  --aux-coef 2 --seed 2 --out $(DM_DIR)/round2.safetensors
	target/release/d2ah-train export --checkpoint $(DM_DIR)/round2.safetensors \
	  --out $(DM_DIR)/d2ah_deathmatch.onnx

# The DAgger model's recipe (models/d2ah_deathmatch_dagger.onnx, where the shipped default
# starts from): a DAgger round from an exported model (DAGGER_FROM, the enemy-column model
# by default). It drives 90% of 80,000 new steps on maps/train while the demonstrator
# labels them all, then two epochs of pre-training go on from its own weights (imported
# from the .onnx) on that recording. Export: DM_DIR/dagger/d2ah_deathmatch.onnx.
DAGGER_FROM ?= models/d2ah_deathmatch_columns.onnx
train-deathmatch-dagger: build
	test -f $(DM_DIR)/dagger/demos/demos.safetensors || $(DM_DEMOS) --samples 80000 --seed 47 \
	  --student $(DAGGER_FROM) --student-share 0.9 --out $(DM_DIR)/dagger/demos
	test -f $(DM_DIR)/dagger/round.safetensors || $(DM_PRETRAIN) --demos $(DM_DIR)/dagger/demos \
	  --init-from $(DAGGER_FROM) --epochs 2 --lr 1.5e-4 --aux-coef 2 --seed 7 \
	  --out $(DM_DIR)/dagger/round.safetensors
	target/release/d2ah-train export --checkpoint $(DM_DIR)/dagger/round.safetensors \
	  --out $(DM_DIR)/dagger/d2ah_deathmatch.onnx

# The D2AH-PPO model's recipe (models/d2ah_deathmatch_ppo1m.onnx, the shipped default of
# sessions 12-14): D2AH-PPO on maps/train against 7 built-in bots from the DAgger model;
# resumes when rerun. The shipped run trained 500k frames, was resumed with --frames 1300000
# and stopped by Ctrl-C after 1,028,608 (update 4018). Export: DM_DIR/default/model.onnx.
DEFAULT_FRAMES ?= 1028608
train-deathmatch-default: build
	target/release/d2ah-train --threads 2 d2ah --maps maps/train --bots 7 --timelimit 3 --envs 2 \
	  --rollout 32 --frames $(DEFAULT_FRAMES) --lr 3e-5 --ent-coef 0.003 --target-kl 0.02 \
	  --aux-coef 2 --seed 11 --init-from models/d2ah_deathmatch_dagger.onnx --checkpoint-every 5 \
	  --run-dir $(DM_DIR)/default $$([ -f $(DM_DIR)/default/config.json ] && echo --resume)

# Session 20's models/d2ah_deathmatch_resources.onnx (not the default): resource columns
# fitted alone on the shipped model, from two new recordings in which that model drives half
# the steps; every other weight is kept. Export: DM_DIR/resources/d2ah_deathmatch.onnx
# (with a minimal card; the shipped file's card is the default's, its command and frames
# updated).
RESOURCES_FROM ?= models/d2ah_deathmatch.onnx
train-deathmatch-resources: build
	for seed in 201 202; do test -f $(DM_DIR)/resources/rec$$seed/demos.safetensors || \
	  $(DM_DEMOS) --samples 40000 --seed $$seed --student $(RESOURCES_FROM) --student-share 0.5 \
	  --out $(DM_DIR)/resources/rec$$seed || exit 1; done
	test -f $(DM_DIR)/resources/head.safetensors || target/release/d2ah-train pretrain \
	  --demos $(DM_DIR)/resources/rec201 --demos $(DM_DIR)/resources/rec202 \
	  --init-from $(RESOURCES_FROM) --resource-columns --resources-only --epochs 4 --batch 128 \
	  --lr 1e-3 --mirror --seed 23 --out $(DM_DIR)/resources/head.safetensors
	target/release/d2ah-train export --checkpoint $(DM_DIR)/resources/head.safetensors \
	  --out $(DM_DIR)/resources/d2ah_deathmatch.onnx

# The shipped default's recipe since session 15 (models/d2ah_deathmatch.onnx): a mirrored
# DAgger round from the D2AH-PPO model. That model drives 90% of 80k new demonstration steps
# on maps/train, then 2 epochs of pre-training from its own weights, half the samples
# mirrored (pretrain --mirror). The shipped round ran its pretrain with --threads 1 beside
# another; the sums' order, and so the last digits, may differ. Export:
# DM_DIR/mirror/d2ah_deathmatch.onnx.
MIRROR_FROM ?= models/d2ah_deathmatch_ppo1m.onnx
train-deathmatch-mirror: build
	test -f $(DM_DIR)/mirror/demos/demos.safetensors || $(DM_DEMOS) --samples 80000 --seed 91 \
	  --student $(MIRROR_FROM) --student-share 0.9 --out $(DM_DIR)/mirror/demos
	test -f $(DM_DIR)/mirror/round.safetensors || $(DM_PRETRAIN) --demos $(DM_DIR)/mirror/demos \
	  --init-from $(MIRROR_FROM) --epochs 2 --lr 1.5e-4 --aux-coef 2 --seed 7 --mirror \
	  --out $(DM_DIR)/mirror/round.safetensors
	target/release/d2ah-train export --checkpoint $(DM_DIR)/mirror/round.safetensors \
	  --out $(DM_DIR)/mirror/d2ah_deathmatch.onnx

# Session 27's band model (models/d2ah_deathmatch_band.onnx): one round of demonstrations the
# demonstrator drives, seen through the source rows 24:96 only, from the shipped model. Its
# enemy threshold, 0.3925, gave 5% false alarms on a held-out banded recording.
BAND_FROM ?= models/d2ah_deathmatch.onnx
train-deathmatch-band: build
	test -f $(DM_DIR)/band/demos/demos.safetensors || $(DM_DEMOS) --samples 120000 --seed 127 \
	  --rows 24:96 --out $(DM_DIR)/band/demos
	test -f $(DM_DIR)/band/round.safetensors || $(DM_PRETRAIN) --demos $(DM_DIR)/band/demos \
	  --init-from $(BAND_FROM) --epochs 2 --lr 1.5e-4 --aux-coef 2 --seed 7 --mirror \
	  --out $(DM_DIR)/band/round.safetensors
	target/release/d2ah-train export --checkpoint $(DM_DIR)/band/round.safetensors --rows 24:96 \
	  --out $(DM_DIR)/band/round.onnx
	target/release/d2ah-train retune --model $(DM_DIR)/band/round.onnx --enemy-threshold 0.3925 \
	  --fine-aim --fire-after 2 --out $(DM_DIR)/band/d2ah_deathmatch_band.onnx

# D2AH-PPO on maps/train against 7 built-in bots with a bot-skill curriculum, from the
# pre-trained weights; resumes when rerun. Export: DM_DIR/d2ah/model.onnx.
train-deathmatch-ppo: train-deathmatch
	target/release/d2ah-train d2ah --maps maps/train --bots 7 --timelimit 3 --envs 2 --rollout 32 \
	  --frames $(DM_FRAMES) --lr 1e-4 --ent-coef 0.003 --curriculum 0.5,0.75,1 --seed 1 \
	  --init-from $(DM_DIR)/round2.safetensors --checkpoint-every 5 --run-dir $(DM_DIR)/d2ah \
	  $$([ -f $(DM_DIR)/d2ah/config.json ] && echo --resume)

# Regenerates maps/train, maps/test and maps/MANIFEST from fixed seeds (builds Oblige once).
maps: setup
	scripts/maps.sh

# The shipped model on the three held-out maps and on cig.wad map01, 15 game-minutes each
# against 7 built-in bots, EVAL_SEEDS repeats per map (the spread the results report);
# results under models/results/.
EVAL_MODEL ?= models/d2ah_deathmatch.onnx
EVAL_SEEDS ?= --seed 1 --seed 2 --seed 3 --seed 4 --seed 5 --seed 6
eval: build
	mkdir -p models/results
	target/release/d2ah-bot match --model $(EVAL_MODEL) --map maps/test/test01.wad --map maps/test/test02.wad \
	  --map maps/test/test03.wad $(EVAL_SEEDS) --bots 7 --timelimit 15 \
	  --json models/results/test_maps.json --csv models/results/test_maps.csv
	target/release/d2ah-bot match --model $(EVAL_MODEL) --map cig.wad:map01 $(EVAL_SEEDS) --bots 7 --timelimit 15 \
	  --json models/results/cig_map01.json --csv models/results/cig_map01.csv
