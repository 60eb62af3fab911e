"""Frame sources and sinks: image folders, videos, ROS 1 / ROS 2 bags (the latter need the [bags] extra)."""
