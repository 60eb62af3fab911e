# Sourced by the scripts: create .venv on first use and install ascsw with pinned versions.
# torch is installed first and exactly (2.13.0, a local CPU wheel on the project's machines): any other
# version, or an unpinned `torch`, would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.ascsw-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[export,bags,dev,openvino,cluster,fast-sw]"
  touch "$stamp"
fi
export PATH="$PWD/.venv/bin:$PATH"
