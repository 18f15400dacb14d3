#!/usr/bin/env bash
# Sets up a fresh machine for ViP-Rig: system packages (Chromium for browser tests and plotly
# PNG export, Blender for import checks), the Khronos glTF validator (npm), and .venv.
# Idempotent: re-running skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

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

if [ ! -x .venv/bin/python ]; then
  echo "[setup] python3 -m venv .venv"
  python3 -m venv .venv
fi
echo "[setup] pip install -r requirements.txt"
.venv/bin/pip install -q --disable-pip-version-check -r requirements.txt 2> >(grep -v "is ignored: it is neither" >&2)
echo "[setup] done"
