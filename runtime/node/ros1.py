"""The ROS 1 (rospy) adapter: subscriptions, publishers, parameters and shutdown, over NodeCore.

Inputs are subscribed with a queue of one and a receive buffer larger than a 640x480 frame (rospy's default
64 kB buffer makes a subscriber fall behind on images); the core's latest-frame policy does the rest.
"""
from __future__ import annotations

import sys
import threading
from typing import Any, Dict, List, Optional

from ascsw.errors import AscswError
from ascsw.runtime.io.ros_messages import pointcloud2_fields
from ascsw.runtime.node.core import ERROR, OK, WARN, NodeCore
from ascsw.runtime.node.params import NodeSettings, resolve
from ascsw.runtime.node.publishing import ImageOutputs
from ascsw.runtime.node.run import build_pipeline, check_summary_path, finish, stop_event, wait

NODE_NAME = "ascsw_node"
BUFF_SIZE = 1 << 25
OUT_QUEUE = 10


class Ros1Outputs(ImageOutputs):
    def __init__(self, settings: NodeSettings, hardware_id: str):
        import rospy
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import Image, PointCloud2

        self.rospy, self.hardware_id = rospy, hardware_id
        self.mask_pub = rospy.Publisher(settings.mask_topic, Image, queue_size=OUT_QUEUE)
        self.points_pub = rospy.Publisher(settings.points_topic, PointCloud2, queue_size=OUT_QUEUE)
        self.overlay_pub = rospy.Publisher(settings.overlay_topic, Image, queue_size=OUT_QUEUE) if settings.overlay else None
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=OUT_QUEUE)

    def points(self, colour_msg, frame_id: str, points) -> None:
        from sensor_msgs.msg import PointCloud2, PointField
        from std_msgs.msg import Header

        f = pointcloud2_fields(points)
        fields = [PointField(name=n, offset=o, datatype=t, count=c) for n, o, t, c in f.pop("fields")]
        header = Header(seq=colour_msg.header.seq, stamp=colour_msg.header.stamp, frame_id=frame_id)
        self.points_pub.publish(PointCloud2(header=header, fields=fields, **f))

    def diagnostics(self, level: int, message: str, values) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        status = DiagnosticStatus(level=level, name=f"{self.rospy.get_name()}: cable detector", message=message,
                                  hardware_id=self.hardware_id, values=[KeyValue(key=k, value=v) for k, v in values])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.rospy.Time.now()
        self.diag_pub.publish(array)

    def log(self, level: int, text: str) -> None:
        {OK: self.rospy.loginfo, WARN: self.rospy.logwarn, ERROR: self.rospy.logerr}[level](text)


def run(flags: Dict[str, Any], ros_args: List[str], summary_json: Optional[str] = None,
        stop: Optional[threading.Event] = None) -> int:
    """``stop``: set to stop the node (default: SIGINT or SIGTERM)."""
    try:
        import rosgraph
        import rospy
        from sensor_msgs.msg import CameraInfo, Image
    except ImportError as exc:
        raise AscswError(f"ROS 1 was chosen but rospy cannot be imported ({exc}); source ROS 1's setup.bash, or "
                         "install Debian's python3-rospy and python3-sensor-msgs") from None
    if not rosgraph.is_master_online():
        raise AscswError(f"no ROS master at {rosgraph.get_master_uri()}: start roscore, or set ROS_MASTER_URI")
    # our own SIGINT/SIGTERM handling, so the summary is printed on either
    rospy.init_node(NODE_NAME, argv=[sys.argv[0]] + list(ros_args), disable_signals=True)
    stop = stop or stop_event()
    try:
        settings = resolve(1, flags, lambda name, default: rospy.get_param("~" + name, default))
        check_summary_path(summary_json, settings.bundle)  # the bundle may have been a ROS parameter
        pipeline = build_pipeline(settings)
    except AscswError:
        rospy.signal_shutdown("startup failed")
        raise
    outputs = Ros1Outputs(settings, hardware_id=pipeline.segmenter.describe())
    core = NodeCore(pipeline, settings, outputs, stamp_clock=lambda: rospy.get_rostime().to_sec())
    rospy.loginfo(f"ascsw-node (ROS 1): {pipeline.segmenter.describe()}; colour {settings.colour_topic}, depth "
                  f"{settings.depth_topic or 'none (masks only)'}, camera_info {settings.info_topic}")
    core.start()
    subs = [rospy.Subscriber(settings.info_topic, CameraInfo, core.on_camera_info, queue_size=1),
            rospy.Subscriber(settings.colour_topic, Image, core.on_colour, queue_size=1, buff_size=BUFF_SIZE)]
    if settings.depth_topic:
        subs.append(rospy.Subscriber(settings.depth_topic, Image, core.on_depth, queue_size=1, buff_size=BUFF_SIZE))
    wait(stop, lambda: not rospy.is_shutdown())
    for sub in subs:
        sub.unregister()
    finish(core, lambda text: (rospy.loginfo(text), print(text, flush=True)), summary_json)
    rospy.signal_shutdown("stopped")
    return 0
