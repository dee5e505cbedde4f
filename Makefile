# D2AH: every target a person or CI runs. `make setup` is idempotent and project-local.
SHELL := /bin/bash
CARGO ?= cargo
export CARGO_TERM_COLOR ?= never

.PHONY: setup setup-engine setup-python build run test lint fmt bench bench-engine \
        bench-trainer maps eval no-engines-left clean-engines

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

# Fails when any engine process outlived the tests.
no-engines-left:
	@if pgrep -x vizdoom >/dev/null; then echo "engine processes left behind:"; pgrep -a -x vizdoom; exit 1; fi

clean-engines:
	-pkill -9 -x vizdoom

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --release -- -D warnings

fmt:
	$(CARGO) fmt --all

bench: bench-engine bench-trainer

bench-engine: setup
	$(CARGO) bench -p vizdoom --bench engine
	@$(MAKE) --no-print-directory no-engines-left

# Our training step (kernels + fused Adam) against candle's stock ops, same policy, batch 256.
bench-trainer: setup
	$(CARGO) build --release -p d2ah-trainer
	target/release/d2ah-train --threads 2 bench-step --batch 256 --iters 5 --out target/bench/trainer-step.json

# Regenerates maps/train, maps/test and maps/MANIFEST from fixed seeds (builds Oblige once).
maps: setup
	scripts/maps.sh

# The shipped model on the three held-out maps and on cig.wad map01, 15 game-minutes each
# against 7 built-in bots; results under models/results/.
EVAL_MODEL ?= models/d2ah_deathmatch.onnx
eval: build
	mkdir -p models/results
	target/release/d2ah-bot match --model $(EVAL_MODEL) --map maps/test/test01.wad --map maps/test/test02.wad \
	  --map maps/test/test03.wad --bots 7 --timelimit 15 --json models/results/test_maps.json --csv models/results/test_maps.csv
	target/release/d2ah-bot match --model $(EVAL_MODEL) --map cig.wad:map01 --bots 7 --timelimit 15 \
	  --json models/results/cig_map01.json --csv models/results/cig_map01.csv
