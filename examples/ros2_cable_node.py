"""A thin ROS 2 node over ascsw.runtime.Pipeline: colour + aligned depth in, cable mask + PointCloud2 out.

Not run in CI (no ROS here): everything it does besides message plumbing is the tested Pipeline API.
    ros2 run ... or: python3 examples/ros2_cable_node.py --ros-args -p bundle:=/path/to/bundle
"""
import numpy as np
import rclpy
from message_filters import ApproximateTimeSynchronizer, Subscriber
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from ascsw.runtime import DepthProjector, Pipeline
from ascsw.runtime.io.images import decode_image


class CableNode(Node):
    def __init__(self):
        super().__init__("ascsw_cables")
        bundle = self.declare_parameter("bundle", "bundle").value
        self.pipeline = Pipeline.from_bundle(bundle)  # built once; SW with the bundle's recommended settings
        self.get_logger().info(f"segmenter: {self.pipeline.segmenter.describe()}")
        self.mask_pub = self.create_publisher(Image, "ascsw/cable_mask", 1)
        self.cloud_pub = self.create_publisher(PointCloud2, "ascsw/cable_points", 1)
        self.create_subscription(CameraInfo, "/camera/camera/aligned_depth_to_color/camera_info", self.on_info, 1)
        sync = ApproximateTimeSynchronizer([Subscriber(self, Image, "/camera/camera/color/image_raw"),
                                            Subscriber(self, Image, "/camera/camera/aligned_depth_to_color/image_raw")],
                                           queue_size=5, slop=0.02)
        sync.registerCallback(self.on_frames)

    def on_info(self, info):
        if self.pipeline.projector is None:
            self.pipeline.projector = DepthProjector.from_camera_info(info, voxel_size=0.02)

    def on_frames(self, colour, depth):
        result = self.pipeline.process(decode_image(colour), decode_image(depth))
        mask = Image(header=colour.header, height=result.filtered_mask.shape[0], width=result.filtered_mask.shape[1],
                     encoding="mono8", step=result.filtered_mask.shape[1], data=result.filtered_mask.tobytes())
        self.mask_pub.publish(mask)
        if result.points is not None:
            pts = np.ascontiguousarray(result.points, "<f4")
            fields = [PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1)
                      for n, o in (("x", 0), ("y", 4), ("z", 8))]
            self.cloud_pub.publish(PointCloud2(header=colour.header, height=1, width=len(pts), fields=fields,
                                               is_bigendian=False, point_step=12, row_step=12 * len(pts),
                                               data=pts.tobytes(), is_dense=True))


def main():
    rclpy.init()
    rclpy.spin(CableNode())


if __name__ == "__main__":
    main()
