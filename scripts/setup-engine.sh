#!/usr/bin/env bash
# Builds ViZDoom 1.3.2 from its PyPI source distribution into .deps/ (project-local,
# git-ignored). Idempotent: each stage leaves a stamp and is skipped when present.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
. "$root/scripts/common.sh"
deps="$root/.deps"
ver=1.3.2
mkdir -p "$deps"

install_missing_debs setup cmake build-essential pkg-config libboost-filesystem-dev \
  libboost-thread-dev libboost-system-dev libboost-date-time-dev libboost-chrono-dev \
  libboost-regex-dev libboost-iostreams-dev libboost-program-options-dev libsdl2-dev \
  zlib1g-dev libjpeg-dev libbz2-dev python3-venv

src="$deps/vizdoom-$ver"
if [ ! -f "$src/CMakeLists.txt" ]; then
  echo "setup: downloading vizdoom==$ver source distribution from PyPI"
  dl="$deps/sdist"
  mkdir -p "$dl"
  # Reading the sdist's metadata needs `wheel`: keep it in a project-local venv.
  venv="$deps/venv-build"
  [ -x "$venv/bin/pip" ] || python3 -m venv "$venv"
  "$venv/bin/pip" install -q wheel setuptools
  download_sdist "$venv" "$dl" "vizdoom==$ver"
  tar -xzf "$dl/vizdoom-$ver.tar.gz" -C "$deps"
fi

# libvizdoom 1.3.2 dereferences a null game state in close() when the engine exits
# while init() still waits for it (a host whose players never join), crashing the
# caller. One null check fixes it; rebuild when the patch is new.
controller="$src/src/lib/ViZDoomController.cpp"
if grep -q 'if (this->gameState->DEMO_RECORDING)' "$controller"; then
  echo "setup: patching ViZDoomController::close() (null game state during init)"
  sed -i 's/if (this->gameState->DEMO_RECORDING)/if (this->gameState \&\& this->gameState->DEMO_RECORDING)/' "$controller"
  rm -f "$deps/engine.stamp"
fi

# The host reads each guest's name and colours from every setup packet, but a guest that
# knows the host has its info sends a 10-byte packet without them, and the host then
# reads the rest of its buffer: the last long packet, often another guest's. With two or
# more guests joining at once, a player takes another's name for the whole match (seen
# in 4-5% of loaded 2-guest matches). Read the info only from packets that carry it.
netcode="$src/src/vizdoom/src/d_net.cpp"
if grep -q '^			D_ReadUserInfoStrings (netbuffer\[1\], &stream, false);' "$netcode"; then
  echo "setup: patching D_ArbitrateNetStart (userinfo read from short setup packets)"
  sed -i 's/^			D_ReadUserInfoStrings (netbuffer\[1\], &stream, false);/			if (netbuffer[0] == NCMD_SETUP+1 || doomcom.datalength > 10) D_ReadUserInfoStrings (netbuffer[1], \&stream, false);/' "$netcode"
  rm -f "$deps/engine.stamp"
fi

build="$src/build"
if [ ! -f "$deps/engine.stamp" ]; then
  echo "setup: building the ViZDoom engine and libvizdoom (about 7 minutes on 2 cores)"
  mkdir -p "$build"
  (cd "$build" && cmake -DCMAKE_BUILD_TYPE=Release -DBUILD_PYTHON=OFF -DBUILD_ENGINE=ON \
     -DNO_OPENAL=ON .. >"$deps/cmake.log" 2>&1 && make -j"$(nproc)" >"$deps/make.log" 2>&1) || {
    echo "setup: engine build failed, see $deps/cmake.log and $deps/make.log" >&2
    exit 1
  }
  touch "$deps/engine.stamp"
fi

# Runtime layout the Rust crates look for (no environment variable needed):
# .deps/vizdoom/{vizdoom, vizdoom.pk3, freedoom2.wad, bots.cfg, scenarios/}
rt="$deps/vizdoom"
mkdir -p "$rt"
cp -f "$build/bin/vizdoom" "$build/bin/vizdoom.pk3" "$rt/"
cp -f "$src/src/freedoom2.wad" "$rt/" 2>/dev/null || cp -f "$(find "$src" -name freedoom2.wad | head -1)" "$rt/"
cp -f "$(find "$src" -name bots.cfg | head -1)" "$rt/"
rm -rf "$rt/scenarios"
cp -r "$src/scenarios" "$rt/scenarios"
echo "setup: engine ready in $rt"
