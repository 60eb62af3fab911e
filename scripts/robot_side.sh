#!/usr/bin/env bash
# The robot side installed as on a robot: `pip install ascsw` only (no extras: no torch, no rosbags) in a fresh
# environment, on Python 3.8 where this machine has it (JetPack 5's Python). A bundle and inputs are made
# first with the main environment; then every robot-side command the README promises runs on them, and any
# traceback fails the job. The output bag is read back with rosbags and mcap_ros2 (neither wrote it).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python - "$work" <<'PY'
import sys
from pathlib import Path
from ascsw import checkpoint
from ascsw.data.io import write_oblique
from ascsw.data.oblique import render_sequence
from ascsw.data.rosbag import write_realsense_bag
from ascsw.export.build import build
from ascsw.export.options import ExportOptions
from tests.conftest import make_tiny_model
w = Path(sys.argv[1])
checkpoint.save(make_tiny_model(), w / "tiny.safetensors")
build(ExportOptions(checkpoint=str(w / "tiny.safetensors"), out=str(w / "bundle"), calib_frames=8, quiet=True))
write_oblique(w / "seqs", 2, 12, seed=5, width=320, height=240)
seq = render_sequence(6, 0, frames=10, width=320, height=240, supersample=1)
write_realsense_bag(w / "ros2_bag", list(seq), seq.info["intrinsics"], ros=2, storage="mcap")
write_realsense_bag(w / "ros1.bag", list(render_sequence(6, 1, frames=3, width=160, height=120, supersample=1)),
                    seq.info["intrinsics"], ros=1)
PY
PYROBOT=${ROBOT_PYTHON:-}
if [ -z "$PYROBOT" ]; then
  for c in python3.8 /root/.pyenv/versions/3.8*/bin/python; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; assert sys.version_info[:2] == (3, 8)' 2>/dev/null; then
      PYROBOT=$c; break
    fi
  done
fi
if [ -z "$PYROBOT" ]; then
  echo "robot side: no Python 3.8 here; using $(python3 --version) instead" >&2
  PYROBOT=python3
fi
rm -rf .venv-robot
"$PYROBOT" -m venv .venv-robot
constraints=()
if .venv-robot/bin/python -c 'import sys; assert sys.version_info[:2] == (3, 8)' 2>/dev/null; then
  constraints=(-c scripts/robot-constraints.txt)
fi
.venv-robot/bin/python -m pip install -q "${constraints[@]}" . 2>&1 | grep -v "^WARNING: Location" || true
.venv-robot/bin/python -c 'import ascsw.runtime, sys; assert "torch" not in sys.modules' \
  && ! .venv-robot/bin/python -c 'import torch' 2>/dev/null && ! .venv-robot/bin/python -c 'import rosbags' 2>/dev/null
echo "robot side: $(.venv-robot/bin/python --version), ascsw with no extras (no torch, no rosbags)"

failed=0
step() {  # step EXPECTED_RC CMD...: run a robot-side command, fail on a traceback or an unexpected exit status
  local want=$1; shift
  local log="$work/step.log" rc=0
  (cd "$work" && PATH="$OLDPWD/.venv-robot/bin:$PATH" "$@") >"$log" 2>&1 || rc=$?
  if grep -q "Traceback" "$log" || [ "$rc" != "$want" ]; then
    echo "FAILED (exit $rc, wanted $want): $*"; cat "$log"; failed=1
  else
    echo "ok (exit $rc): $*"; tail -n 2 "$log" | sed 's/^/    /'
  fi
}
step 0 ascsw-run seqs/seq_000 --bundle bundle -o out-folder -q
step 0 ascsw-run ros2_bag --bundle bundle -o out-bag -q
step 0 ascsw-export --verify bundle
step 0 ascsw-bench --profile orin --bundle bundle --duration 0.3 -o bench.md -q
step 0 ascsw-eval --bundle bundle --data seqs -o eval.md -q
step 1 ascsw-info ascnet
step 1 ascsw-node --bundle bundle  # no ROS on this robot: one message naming what is missing
step 1 ascsw-export -o never
step 1 ascsw-run ros1.bag --bundle bundle -o out-ros1 -q
python - "$work" <<'PY'
import sys
from pathlib import Path
import numpy as np
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
w = Path(sys.argv[1])
for name, frames in (("out-folder", 12), ("out-bag", 10)):
    out = w / name
    with AnyReader([out]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, _, raw in reader.messages([c for c in reader.connections if c.topic == "/ascsw/cable_mask"]):
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg.encoding == "mono8" and msg.height == 240 and msg.width == 320
    assert counts["/ascsw/cable_mask"] == frames and counts["/ascsw/cable_points"] == frames, counts
    with open(next(out.glob("*.mcap")), "rb") as f:
        clouds = [m.ros_msg for m in read_ros2_messages(f) if m.channel.topic == "/ascsw/cable_points"]
    assert all(c.point_step == 12 and len(c.data) == 12 * c.width for c in clouds)
    print(f"{name}: read back with rosbags and mcap_ros2: {counts}")
PY
if [ "$failed" != 0 ]; then
  echo "robot side: FAILED"; exit 1
fi
echo "robot side: every command ran without a traceback"
