#!/usr/bin/env bash
# Idempotent bootstrap: system packages (Mesa lavapipe >= 24 for SAPIEN on CPU) and the .venv.
# A second run is fast: each step is skipped when its stamp/probe says it is already done.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"

lavapipe_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 24 && dpkg -s libvulkan1 >/dev/null 2>&1
}

apt_ok() { lavapipe_ok && dpkg -s chromium >/dev/null 2>&1; }

if ! apt_ok; then
  echo "[bootstrap] installing system packages (mesa-vulkan-drivers from backports, libvulkan1, chromium)"
  if ! lavapipe_ok && [ ! -f /etc/apt/sources.list.d/gaudp-backports.sources ]; then
    # Derive the backports entry from the machine's own Debian sources (its URIs: line); name no host here.
    uris=$(grep -h '^URIs:' /etc/apt/sources.list.d/*.sources 2>/dev/null | grep -v -- '-security' | grep -i debian | head -1 | sed 's/^URIs:[[:space:]]*//')
    if [ -z "$uris" ] && [ -f /etc/apt/sources.list ]; then
      uris=$(awk '$1=="deb" && $0 !~ /security/ {print $2; exit}' /etc/apt/sources.list)
    fi
    codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-bookworm}")
    [ -n "$uris" ] || { echo "[bootstrap] error: no Debian URIs: line found in /etc/apt/sources.list.d/*.sources" >&2; exit 1; }
    printf 'Types: deb\nURIs: %s\nSuites: %s-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
      "$uris" "$codename" | $SUDO tee /etc/apt/sources.list.d/gaudp-backports.sources >/dev/null
  fi
  codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-bookworm}")
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t "${codename}-backports" mesa-vulkan-drivers >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libvulkan1 chromium >/dev/null
fi

PY=${PYTHON:-python3}
STAMP=.venv/.gaudp-stamp
want=$(cat pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -x .venv/bin/python ]; then
  echo "[bootstrap] creating .venv"
  "$PY" -m venv .venv
fi
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$want" ]; then
  echo "[bootstrap] installing python packages into .venv (first run takes several minutes)"
  .venv/bin/python -m pip install -q --upgrade pip setuptools wheel
  .venv/bin/python -m pip install -q -e ".[dev]"
  echo "$want" > "$STAMP"
fi
echo "[bootstrap] ready"
