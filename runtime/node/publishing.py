"""What both adapters publish the same way: sensor_msgs/Image from an array, on the colour frame's header.

``sensor_msgs.msg.Image`` has the same fields in ROS 1 and ROS 2, so the mask and the overlay are built once,
here; the point cloud's header (ROS 1 has ``seq``) and the publishers stay in each adapter.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ascsw.runtime.io.ros_messages import image_fields
from ascsw.runtime.node.core import Outputs


class ImageOutputs(Outputs):
    """Outputs whose ``mask_pub`` and ``overlay_pub`` take sensor_msgs/Image (the adapter makes them)."""

    mask_pub: Any = None
    overlay_pub: Any = None

    def _image(self, header: Any, array: np.ndarray) -> Any:
        from sensor_msgs.msg import Image

        h, w, encoding, step, data = image_fields(array)
        return Image(header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=step, data=data)

    def mask(self, colour_msg: Any, mask: np.ndarray) -> None:
        self.mask_pub.publish(self._image(colour_msg.header, mask))

    def overlay(self, colour_msg: Any, rgb: np.ndarray) -> None:
        self.overlay_pub.publish(self._image(colour_msg.header, rgb))
