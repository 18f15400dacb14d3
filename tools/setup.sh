#!/usr/bin/env bash
# Sets up a fresh machine for ViP-Rig. Idempotent: re-running skips what is already there.
#
#   bash tools/setup.sh          what the app needs: .venv with viprig installed (editable) from the pins
#   bash tools/setup.sh --test   also what the tests need: pytest & co in .venv, Debian's chromium (browser
#                                test, plotly PNG export) and blender (GLB import check), the Khronos
#                                gltf-validator (npm, into tools/)
#
# Python packages come from pyproject.toml, held to the exact versions in requirements.txt (pip's -c), so
# the CPU torch wheel on this machine's disk is the torch installed.
set -euo pipefail
cd "$(dirname "$0")/.."

case "${1:-}" in
  "") mode=app ;;
  --test) mode=test ;;
  *) echo "usage: bash tools/setup.sh [--test]" >&2; exit 2 ;;
esac

if [ "$mode" = test ]; then
  need_apt=()
  command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
  command -v blender >/dev/null 2>&1 || need_apt+=(blender python3-numpy)
  if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
    echo "[setup] apt-get install ${need_apt[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
  fi
  if [ ! -f tools/node_modules/gltf-validator/package.json ]; then
    echo "[setup] npm install gltf-validator"
    (cd tools && npm install --silent --no-audit --no-fund --no-package-lock >/dev/null)  # the exact pin in tools/package.json
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] python3 -m venv .venv"
  python3 -m venv .venv
fi
# A stamp of the pins and the package metadata: a re-run with neither changed does not call pip again.
# The test install is a superset of the app's, so its stamp serves both.
digest=$(cat requirements.txt pyproject.toml | sha256sum | cut -c1-16)
if [ "$mode" = test ]; then extras="[test]"; stamps=(test); else extras=""; stamps=(app test); fi
for stamp in "${stamps[@]}"; do
  if [ "$(cat ".venv/.viprig-setup-$stamp" 2>/dev/null)" = "$digest" ] && [ -x .venv/bin/viprig ]; then
    echo "[setup] .venv is up to date ($mode)"
    exit 0
  fi
done
echo "[setup] pip install -c requirements.txt -e .$extras"
.venv/bin/pip install -q --disable-pip-version-check -c requirements.txt -e ".$extras" \
  2> >(grep -v "is ignored: it is neither" >&2)
echo "$digest" >".venv/.viprig-setup-$mode"
echo "[setup] done"
