#!/usr/bin/env bash
# The test command: creates .venv if needed, installs, runs the suite (slow tests: add `-m slow`).
source "$(dirname "$0")/env.sh"
python -m pytest "$@"
