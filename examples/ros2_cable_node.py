"""A thin ROS 2 node over ascsw.runtime: colour + aligned depth in; cable mask, obstacle points, overlay out.

Everything but the rclpy plumbing is the tested runtime: Pipeline.from_bundle builds the pipeline (once the
camera_info has arrived, so the projector gets the real intrinsics), ascsw.runtime.io.images.decode_image reads
the Image messages, ascsw.runtime.io.ros_messages fills the outgoing ones. Not run in CI (no ROS here).

    python3 examples/ros2_cable_node.py --ros-args -p bundle:=/path/to/bundle -p expect_sha256:=<manifest sha256>

Conventions: the mono8 mask (0/255) carries the colour frame's header; PointCloud2 float32 x, y, z; an rgb8
overlay only when `overlay` is true; QoS depth 1 everywhere (a late frame is worth less than the next one).
"""
import rclpy
from message_filters import ApproximateTimeSynchronizer, Subscriber
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from ascsw.runtime import Pipeline
from ascsw.runtime.io.images import decode_image
from ascsw.runtime.io.ros_messages import image_fields, overlay, pointcloud2_fields

PARAMETERS = {
    "bundle": "bundle", "precision": "auto", "backend": "auto", "expect_sha256": "", "voxel": 0.02,
    "colour_topic": "/camera/camera/color/image_raw",
    "depth_topic": "/camera/camera/aligned_depth_to_color/image_raw",
    "info_topic": "/camera/camera/aligned_depth_to_color/camera_info",
    "mask_topic": "ascsw/cable_mask", "points_topic": "ascsw/cable_points", "overlay_topic": "ascsw/overlay",
    "overlay": False, "slop": 0.02,
}


def image_msg(header, array) -> Image:
    h, w, encoding, step, data = image_fields(array)
    return Image(header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=step, data=data)


def cloud_msg(header, points) -> PointCloud2:
    f = pointcloud2_fields(points)
    fields = [PointField(name=n, offset=o, datatype=t, count=c) for n, o, t, c in f.pop("fields")]
    return PointCloud2(header=header, fields=fields, **f)


class CableNode(Node):
    def __init__(self):
        super().__init__("ascsw_cables")
        self.p = {k: self.declare_parameter(k, v).value for k, v in PARAMETERS.items()}
        self.pipeline = None
        self.mask_pub = self.create_publisher(Image, self.p["mask_topic"], 1)
        self.cloud_pub = self.create_publisher(PointCloud2, self.p["points_topic"], 1)
        self.overlay_pub = self.create_publisher(Image, self.p["overlay_topic"], 1) if self.p["overlay"] else None
        self.create_subscription(CameraInfo, self.p["info_topic"], self.on_info, 1)
        sync = ApproximateTimeSynchronizer([Subscriber(self, Image, self.p["colour_topic"]),
                                            Subscriber(self, Image, self.p["depth_topic"])],
                                           queue_size=1, slop=self.p["slop"])
        sync.registerCallback(self.on_frames)

    def on_info(self, info):
        if self.pipeline is None:
            self.pipeline = Pipeline.from_bundle(self.p["bundle"], precision=self.p["precision"],
                                                 backend=self.p["backend"], expect_sha256=self.p["expect_sha256"] or None,
                                                 camera_info=info, voxel_size=self.p["voxel"])
            self.get_logger().info(f"segmenter: {self.pipeline.segmenter.describe()}")

    def on_frames(self, colour, depth):
        if self.pipeline is None:
            return  # waiting for camera_info
        rgb = decode_image(colour, self.p["colour_topic"])
        result = self.pipeline.process(rgb, decode_image(depth, self.p["depth_topic"]))
        self.mask_pub.publish(image_msg(colour.header, result.filtered_mask))
        if result.points is not None:
            self.cloud_pub.publish(cloud_msg(colour.header, result.points))
        if self.overlay_pub is not None:
            self.overlay_pub.publish(image_msg(colour.header, overlay(rgb, result.filtered_mask)))


def main():
    rclpy.init()
    rclpy.spin(CableNode())


if __name__ == "__main__":
    main()
