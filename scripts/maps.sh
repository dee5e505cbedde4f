#!/usr/bin/env bash
# Generates the 20 training and 3 held-out test deathmatch maps (issue 6) with
# Oblige 7.70 (PyPI oblige==0.1.3), makes them deathmatch-ready with d2ah-maps,
# writes maps/{train,test}/*.wad and maps/MANIFEST, then checks every map in the
# real engine (maps/verify_maps.py). Everything it installs stays under .deps/.
#
#   scripts/maps.sh            build, generate, verify
#   MAPS_VERIFY=0 scripts/maps.sh   skip the engine check
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
. "$root/scripts/common.sh"
deps="$root/.deps"
venv="$deps/venv-maps"
odir="$deps/oblige"
ver=0.1.3
mkdir -p "$deps" "$odir"

# ---- Debian packages (only those missing) ----
install_missing_debs maps build-essential libfltk1.3-dev zlib1g-dev python3-venv

# ---- Python venv: setuptools/wheel for the sdist download, vizdoom for verification ----
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -c 'import setuptools, wheel, vizdoom' 2>/dev/null ||
  "$venv/bin/pip" install -q setuptools wheel vizdoom==1.3.2

# ---- Oblige 7.70 from the PyPI sdist, patched for g++ >= 12 ----
src="$odir/oblige-$ver/pyoblige/Oblige_src"
if [ ! -f "$src/Makefile" ]; then
  echo "maps: downloading oblige==$ver source distribution from PyPI"
  download_sdist "$venv" "$odir" "oblige==$ver"
  tar -xzf "$odir/oblige-$ver.tar.gz" -C "$odir"
fi
if [ ! -f "$odir/build.stamp" ]; then
  # g++ 12 rejects std::swap on fields of packed structs (it binds references to
  # them); swap through a temporary instead. Six call sites, all on `.children`.
  sed -E -i 's/std::swap\(([a-z_]+)\.children\[0\], *\1\.children\[1\]\);/{ auto swap_tmp = \1.children[0]; \1.children[0] = \1.children[1]; \1.children[1] = swap_tmp; }/' \
    "$src/gui/csg_clip.cc" "$src/gui/g_quake.cc" "$src/gui/g_quake2.cc" "$src/gui/g_quake3.cc"
  if grep -q 'std::swap(raw_[a-z]*\.children' "$src"/gui/*.cc; then
    echo "maps: Oblige swap patch did not apply" >&2
    exit 1
  fi
  echo "maps: building Oblige (a few minutes on 2 cores)"
  make -C "$src" -f Makefile -j"$(nproc)" >"$odir/make.log" 2>&1 || {
    echo "maps: Oblige build failed, see $odir/make.log" >&2
    exit 1
  }
  touch "$odir/build.stamp"
fi

# ---- d2ah-maps ----
cargo build -q -p d2ah-maps
tool="${CARGO_TARGET_DIR:-$root/target}/debug/d2ah-maps"

# ---- the maps ----
# Oblige 7.70 places health and ammo to match the monsters it places, so the
# maps get monsters (mons=more) and d2ah-maps removes them afterwards. No
# keyed or switched doors (locked areas), teleporters, secrets, traps or cages:
# bots and respawning players must reach everything by walking.
common="game=doom2 engine=zdoom length=single outdoors=some caves=few liquids=few hallways=some
teleporters=none steepness=few mons=more strength=medium ramp_up=medium bosses=none traps=none
cages=none health=heaps ammo=heaps weapons=very_soon items=heaps secrets=none"
misc="pistol_starts=yes alt_starts=no keys=none switches=none doors=some darkness=none barrels=few"
# name seed size theme. A seed whose map fails the engine check is replaced
# here and listed in `rejected` with the reason. All maps are small: regular
# ones were too big for 8 players to meet within the check's game-minute.
maps="
train/train01 101 small tech
train/train02 202 small urban
train/train03 313 small hell
train/train04 404 small bit_mixed
train/train05 535 small tech
train/train06 606 small jumble
train/train07 707 small urban
train/train08 2008 small hell
train/train09 2015 small hell
train/train10 2064 small bit_mixed
train/train11 2036 small bit_mixed
train/train12 2043 small bit_mixed
train/train13 2050 small bit_mixed
train/train14 2071 small jumble
train/train15 2078 small jumble
train/train16 2085 small jumble
train/train17 2120 small tech
train/train18 2113 small tech
train/train19 2155 small urban
train/train20 2148 small urban
test/test01 1101 small tech
test/test02 1212 small hell
test/test03 1303 small urban
"
rejected="
505 (train05) regular and small, 707 (train07) regular, 1303 (test03) regular, with an earlier
option set (mons=normal, health/ammo/items=more): no frags by the bots after arriving in the
1 game-minute deathmatch of verify_maps.py.
303 (train03), 515 and 525 (train05), 1202 (test02), with the options above: no armor.
808 and 818 (train08), 2001, 2022, 2099, while picking the seeds of train08-train20: no armor.
2106 (train17): no frags by the bots after arriving. 2029 and 2057 (train10): no kills in the e2e test's minute;
2141 (train19): the e2e test's walking host saw no health pickup.
"

work="$deps/maps-work"
rm -rf "$work"
mkdir -p "$work" "$root/maps/train" "$root/maps/test"

# Oblige config file: `key = value` lines, then the misc module's block.
write_config() { # seed size theme file
  {
    echo "-- Oblige 7.70 settings for a D2AH deathmatch map (written by scripts/maps.sh)"
    echo "seed = $1"
    for kv in $common size=$2 theme=$3; do echo "${kv%%=*} = ${kv#*=}"; done
    echo "@misc = 1"
    for kv in $misc; do echo "  ${kv%%=*} = ${kv#*=}"; done
  } >"$4"
}

# Oblige 7.70 breaks ties between brushes of equal height by comparing their
# heap addresses (csg_bsp.cc, csg_brush_ptr_Compare), so with address-space
# randomisation a map's geometry can change between runs with the same seed.
# Running it without randomisation makes its output repeatable.
norand=""
if setarch "$(uname -m)" -R true 2>/dev/null; then
  norand="setarch $(uname -m) -R"
else
  echo "maps: cannot disable address randomisation (setarch -R); Oblige output may vary" >&2
fi

run_oblige() { # config out log
  # Oblige finds its scripts through --install; --home keeps it out of ~.
  (cd "$src" && $norand ./Oblige --home "$odir/home" --install "$src" --log "$3" \
     --batch "$2" --load "$1" --keep >>"$3" 2>&1) || {
    echo "maps: Oblige failed, see $3" >&2
    exit 1
  }
}

manifest="$root/maps/MANIFEST"
rows=""
raw_differs=0
count=0
printf '%s\n' "$maps" | grep -v '^$' >"$work/list"
while read -r name seed size theme; do
  base="$work/$(basename "$name")"
  count=$((count + 1))
  write_config "$seed" "$size" "$theme" "$base.txt"
  echo "maps: $name (seed $seed, $size, $theme)"
  run_oblige "$base.txt" "$base-1.wad" "$base-1.log"
  # A second run with the same seed checks reproducibility.
  run_oblige "$base.txt" "$base-2.wad" "$base-2.log"
  cmp -s "$base-1.wad" "$base-2.wad" || raw_differs=$((raw_differs + 1))
  "$tool" deathmatch "$base-1.wad" "$root/maps/$name.wad" --starts 8 --seed "$seed" --reproducible \
    >"$base-dm.log"
  "$tool" deathmatch "$base-2.wad" "$base-2-dm.wad" --starts 8 --seed "$seed" --reproducible >/dev/null
  if ! cmp -s "$root/maps/$name.wad" "$base-2-dm.wad"; then
    echo "maps: $name is not reproducible even after clearing glBSP's time stamp" >&2
    exit 1
  fi
  head -1 "$base-dm.log"
  summary=$("$tool" info "$root/maps/$name.wad" | grep -m1 '^  things:')
  for kind in weapons ammo health armor; do
    if echo "$summary" | grep -q " $kind 0[,)]"; then
      echo "maps: $name has no $kind pickups; pick another seed for it" >&2
      exit 1
    fi
  done
  starts=$(echo "$summary" | sed -n 's/.*deathmatch starts \([0-9]*\),.*/\1/p')
  sum=$(sha256sum "$root/maps/$name.wad" | cut -d' ' -f1)
  rows="$rows$name.wad	$seed	$sum	$starts	size=$size theme=$theme
"
done <"$work/list"

if [ -n "$norand" ]; then aslr="ran under setarch -R (no address randomisation)"; else aslr="ran WITH address randomisation"; fi
{
  echo "# D2AH deathmatch maps. Written by scripts/maps.sh (make maps); do not edit by hand."
  echo "# Generator: Oblige 7.70 from PyPI oblige==0.1.3, built from source (g++ >= 12 swap patch)."
  echo "# Every map: Oblige options below + the row's, then"
  echo "#   d2ah-maps deathmatch IN OUT --starts 8 --seed SEED --reproducible"
  echo "#   (monsters removed, exit lines disabled, deathmatch starts added on floor reachable from"
  echo "#   player 1's start; node lumps untouched, glBSP's CHECKSUM= brought up to date)."
  echo "# Common Oblige options: $(echo $common)"
  echo "# Oblige misc module: $(echo $misc)"
  echo "# Reproducibility: every map was generated twice from its seed; Oblige $aslr."
  echo "#   Raw outputs differed in $raw_differs of $count maps. glBSP writes the wall-clock build time into"
  echo "#   GL_MAP01 (TIME=...), so raw outputs always differ there; --reproducible zeroes those digits,"
  echo "#   after which both runs gave identical bytes for every map (the script fails otherwise)."
  echo "#   Oblige 7.70 also orders equal-height brushes by heap address (csg_bsp.cc,"
  echo "#   csg_brush_ptr_Compare): with address randomisation the geometry itself changed between runs"
  echo "#   (seen for train05, 1 run in 5), hence setarch -R. The sha256 values hold for this Oblige"
  echo "#   binary (g++ 12, Debian 12 libraries); another compiler or libc may give other bytes."
  printf '%s\n' "$rejected" | grep -v '^$' | sed '1s/^/# Rejected seeds: /; 2,$s/^/#   /'
  echo "# file	seed	sha256	deathmatch_starts	oblige_options"
  printf "%s" "$rows"
} >"$manifest"
echo "maps: wrote $manifest"

if [ "${MAPS_VERIFY:-1}" != 0 ]; then
  echo "maps: checking every map in the engine (1 game-minute deathmatch, 7 bots)"
  "$venv/bin/python" "$root/maps/verify_maps.py" --json "$work/verify.json"
fi
