#!/usr/bin/env bash
# Regenerate environment.lock from requirements.in (+ overrides.txt). Run after editing requirements.in.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
uv="${UV:-$root/.venv/bin/uv}"
find_links="${EVONAV_FIND_LINKS:-$(python3.11 -m pip config get global.find-links 2>/dev/null || true)}"
args=()
[ -n "$find_links" ] && args+=(--find-links "$find_links")
cd "$root"
"$uv" pip compile requirements.in --python-version 3.11 --override overrides.txt "${args[@]}" \
  --no-header --annotation-style line -o environment.lock
