#!/usr/bin/env bash
# CI: ascsw-node live on a real ROS 1 graph (roscore on 127.0.0.1, rosbag play / record), after installing ROS 1
# from Debian's packages and .venv-ros (scripts/ros_env.sh). A missing part fails the job instead of skipping.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
source scripts/ros_env.sh
ASCSW_REQUIRE_ROS=1 python -m pytest -q -p no:cacheprovider -m ros tests/runtime/node \
  tests/benchmarks/test_every_benchmark.py
