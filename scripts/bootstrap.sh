#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment .venv from environment.lock.
# Needs only python3.11 on PATH. Idempotent: a second run re-syncs in about a second.
#
#   EVONAV_VENV         where to put the venv (default: .venv in the repository root)
#   EVONAV_FIND_LINKS   a folder or index page with extra wheels (default: pip's configured find-links,
#                       which on our machines holds the torch CPU wheel)
#   EVONAV_EXTRA_INDEX  an extra package index, e.g. PyTorch's CPU or CUDA wheel index on other machines
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${EVONAV_VENV:-$root/.venv}"
py="${EVONAV_PYTHON:-python3.11}"

if [ ! -x "$venv/bin/python" ]; then
  echo "[bootstrap] creating $venv with $py" >&2
  "$py" -m venv "$venv"
fi
if [ ! -x "$venv/bin/uv" ]; then
  echo "[bootstrap] installing uv into the venv" >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check "uv==0.13.15"
fi

find_links="${EVONAV_FIND_LINKS:-$("$venv/bin/python" -m pip config get global.find-links 2>/dev/null || true)}"
args=()
[ -n "$find_links" ] && args+=(--find-links "$find_links")
[ -n "${EVONAV_EXTRA_INDEX:-}" ] && args+=(--extra-index-url "$EVONAV_EXTRA_INDEX")

export VIRTUAL_ENV="$venv"
echo "[bootstrap] syncing environment.lock" >&2
# uv pip sync removes packages not in the lock; keep uv itself by installing afterwards.
"$venv/bin/uv" pip sync --python "$venv/bin/python" "${args[@]}" "$root/environment.lock" >&2
"$venv/bin/uv" pip install --python "$venv/bin/python" --no-deps -q "uv==0.13.15" -e "$root" >&2
"$venv/bin/python" -m evonav --version >/dev/null
echo "[bootstrap] ready: $venv" >&2
