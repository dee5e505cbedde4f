# D2AH: every target a person or CI runs. `make setup` is idempotent and project-local.
SHELL := /bin/bash
CARGO ?= cargo
export CARGO_TERM_COLOR ?= never

.PHONY: setup setup-engine setup-python build run test lint fmt bench bench-engine bench-bot \
        bench-trainer maps eval ablation no-engines-left clean-engines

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
	$(CARGO) clippy --workspace --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

bench: bench-engine bench-bot bench-trainer

bench-engine: setup
	$(CARGO) bench -p vizdoom --bench engine
	@$(MAKE) --no-print-directory no-engines-left
