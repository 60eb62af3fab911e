#!/usr/bin/env bash
# ROS 1 for the live-node tests and benchmarks: Debian's packages (roscore, rospy, rosbag, sensor_msgs,
# message_filters, diagnostic_msgs: the Noetic line, for Debian's /usr/bin/python3) and .venv-ros, a venv made
# from that Python with --system-site-packages (it sees rospy) holding ascsw with the robot-side dependencies.
# Idempotent: installs only what is missing. Sourced: exports ASCSW_ROS_PYTHON.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
packages=(ros-core python3-rospy python3-sensor-msgs python3-rosbag python3-message-filters python3-diagnostic-msgs)
if ! command -v roscore >/dev/null 2>&1 || ! /usr/bin/python3 -c 'import rospy, sensor_msgs.msg, diagnostic_msgs.msg' 2>/dev/null; then
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
fi
if [ ! -x .venv-ros/bin/python ] || [ pyproject.toml -nt .venv-ros/.ascsw-installed ]; then
  /usr/bin/python3 -m venv --system-site-packages .venv-ros
  .venv-ros/bin/python -m pip install -q -c constraints.txt -e ".[openvino,plot]" 2>&1 | grep -v "^WARNING: Location" || true
  touch .venv-ros/.ascsw-installed
fi
.venv-ros/bin/python -c 'import rospy, ascsw.runtime.node, onnxruntime, cv2' || { echo "ros_env: .venv-ros is broken" >&2; exit 1; }
export ASCSW_ROS_PYTHON="$PWD/.venv-ros/bin/python"
echo "ROS 1: $(rosversion -d 2>/dev/null || echo debian) ($(dpkg-query -W -f='${Version}' python3-rospy)), node Python $(.venv-ros/bin/python --version)"
