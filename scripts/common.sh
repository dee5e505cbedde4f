# Shell functions the setup scripts share: source it (`. scripts/common.sh`), do not run it.

# install_missing_debs WHO PACKAGE...: installs those of the Debian packages that are not
# installed yet (through sudo unless root), naming them in a line that starts with WHO.
install_missing_debs() {
  local who=$1 missing="" p sudo
  shift
  for p in "$@"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
  done
  if [ -n "$missing" ]; then
    echo "$who: installing Debian packages:$missing"
    if [ "$(id -u)" = 0 ]; then sudo=""; else sudo="sudo"; fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq $missing >/dev/null
  fi
}

# download_sdist VENV DIR SPEC: downloads SPEC's source distribution from PyPI into DIR with
# VENV's pip. No build isolation: reading an sdist's metadata needs only the setuptools and
# wheel already in VENV.
download_sdist() {
  "$1/bin/pip" download -q --no-deps --no-binary :all: --no-build-isolation -d "$2" "$3"
}
