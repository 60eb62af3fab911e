"""The ROS 2 (rclpy) adapter: subscriptions, publishers, parameters and shutdown, over NodeCore.

It cannot run where this project is tested (rclpy is not installable here); everything it calls is the tested
core, the parameter table and the message conversion of ascsw.runtime.io.ros_messages, and its own plumbing is
exercised against a stand-in for rclpy in the tests. Inputs use the sensor-data QoS (best effort, keep last),
which a reliable publisher such as realsense2_camera also serves; outputs and /diagnostics the default QoS.
"""
from __future__ import annotations

import threading
from typing import Any, Dict, List, Optional

from ascsw.errors import AscswError
from ascsw.runtime.io.ros_messages import pointcloud2_fields
from ascsw.runtime.node.core import ERROR, OK, WARN, NodeCore
from ascsw.runtime.node.params import NodeSettings, resolve
from ascsw.runtime.node.publishing import ImageOutputs
from ascsw.runtime.node.run import build_pipeline, check_summary_path, finish, stop_event, wait

NODE_NAME = "ascsw_node"
OUT_QUEUE = 10


class Ros2Outputs(ImageOutputs):
    def __init__(self, node, settings: NodeSettings, hardware_id: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import Image, PointCloud2

        self.node, self.hardware_id = node, hardware_id
        self.mask_pub = node.create_publisher(Image, settings.mask_topic, OUT_QUEUE)
        self.points_pub = node.create_publisher(PointCloud2, settings.points_topic, OUT_QUEUE)
        self.overlay_pub = node.create_publisher(Image, settings.overlay_topic, OUT_QUEUE) if settings.overlay else None
        self.diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", OUT_QUEUE)

    def points(self, colour_msg, frame_id: str, points) -> None:
        from sensor_msgs.msg import PointCloud2, PointField
        from std_msgs.msg import Header

        f = pointcloud2_fields(points)
        fields = [PointField(name=n, offset=o, datatype=t, count=c) for n, o, t, c in f.pop("fields")]
        header = Header(stamp=colour_msg.header.stamp, frame_id=frame_id)
        self.points_pub.publish(PointCloud2(header=header, fields=fields, **f))

    def diagnostics(self, level: int, message: str, values) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        status = DiagnosticStatus(level=bytes([level]), name=f"{self.node.get_name()}: cable detector",
                                  message=message, hardware_id=self.hardware_id,
                                  values=[KeyValue(key=k, value=v) for k, v in values])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.diag_pub.publish(array)

    def log(self, level: int, text: str) -> None:
        logger = self.node.get_logger()
        {OK: logger.info, WARN: logger.warning, ERROR: logger.error}[level](text)


def run(flags: Dict[str, Any], ros_args: List[str], summary_json: Optional[str] = None,
        stop: Optional[threading.Event] = None) -> int:
    """``stop``: set to stop the node (default: SIGINT or SIGTERM)."""
    try:
        import rclpy
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image
    except ImportError as exc:
        raise AscswError(f"ROS 2 was chosen but rclpy cannot be imported ({exc}); source your ROS 2 setup.bash "
                         "(e.g. /opt/ros/humble/setup.bash)") from None
    args = ["ascsw-node"] + (["--ros-args"] + list(ros_args) if ros_args else [])
    try:  # our own SIGINT/SIGTERM handling, so the summary is printed on either (Humble and later)
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except ImportError:
        rclpy.init(args=args)
    stop = stop or stop_event()
    node = rclpy.create_node(NODE_NAME)
    try:
        settings = resolve(2, flags, lambda name, default: node.declare_parameter(name, default).value)
        check_summary_path(summary_json, settings.bundle)  # the bundle may have been a ROS parameter
        pipeline = build_pipeline(settings)
    except AscswError:
        node.destroy_node()
        rclpy.try_shutdown()
        raise
    outputs = Ros2Outputs(node, settings, hardware_id=pipeline.segmenter.describe())
    clock = node.get_clock()
    core = NodeCore(pipeline, settings, outputs, stamp_clock=lambda: clock.now().nanoseconds * 1e-9)
    node.get_logger().info(f"ascsw-node (ROS 2): {pipeline.segmenter.describe()}; colour {settings.colour_topic}, "
                           f"depth {settings.depth_topic or 'none (masks only)'}, camera_info {settings.info_topic}")
    core.start()
    node.create_subscription(CameraInfo, settings.info_topic, core.on_camera_info, qos_profile_sensor_data)
    node.create_subscription(Image, settings.colour_topic, core.on_colour, qos_profile_sensor_data)
    if settings.depth_topic:
        node.create_subscription(Image, settings.depth_topic, core.on_depth, qos_profile_sensor_data)
    wait(stop, rclpy.ok, step=lambda: rclpy.spin_once(node, timeout_sec=0.1))
    finish(core, lambda text: (node.get_logger().info(text), print(text, flush=True)), summary_json)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0
