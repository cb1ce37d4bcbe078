#!/usr/bin/env bash
# Set up rwip on a fresh machine: a virtual environment in .venv with the package
# (editable) and its pinned dependencies. `--test` also installs what the test suite
# needs beyond Python packages (Debian's headless Chromium for the MLflow UI test).
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.rwip-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ requirements.lock -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  # torch==2.13.0 is pinned in pyproject.toml: pip takes the local CPU wheel.
  .venv/bin/python -m pip install -q -e '.[dev]' -c requirements.lock
  touch "$stamp"
fi

if [ "${1:-}" = "--test" ]; then
  if ! command -v chromium >/dev/null 2>&1; then
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
      (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
        || echo "setup: could not install chromium; the browser test will be skipped" >&2
    else
      echo "setup: chromium not found (the MLflow UI browser test will be skipped)" >&2
    fi
  fi
fi
# DVC runs stage commands with `python`: make sure it is this environment's.
echo "setup: done (activate with: source .venv/bin/activate)"
