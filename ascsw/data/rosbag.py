"""Write RealSense-style bags (ROS 1 .bag, ROS 2 sqlite3 / mcap) from synthetic frames, with rosbags.

The topics, encodings and frame ids are realsense2_camera's (DEVICES.md), so that `ascsw-run` is exercised
on what a robot records. Needs the [bags] extra.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Iterable, Optional, Sequence

import cv2
import numpy as np

from ascsw.runtime.io.ros_messages import image_fields

FRAME_ID = "camera_color_optical_frame"


def topics(ros: int):
    base = "/camera/camera" if ros == 2 else "/camera"
    return {"colour": f"{base}/color/image_raw", "depth": f"{base}/aligned_depth_to_color/image_raw",
            "info": f"{base}/aligned_depth_to_color/camera_info"}


def write_realsense_bag(path: Path | str, frames: Iterable, intrinsics: dict, ros: int = 2, storage: str = "mcap",
                        colour_encoding: str = "rgb8", depth: bool = True, compressed: bool = False,
                        depth_offset_s: float = 0.003, skip_depth: Sequence[int] = (), fps: float = 30.0,
                        start_s: float = 1_700_000_000.0, mask_topic: Optional[str] = None,
                        skip_mask: Sequence[int] = (), colour_fields: Optional[Dict[int, dict]] = None,
                        depth_fields: Optional[Dict[int, dict]] = None, depth_log_offset_s: Optional[float] = None,
                        colour_stamp_shift: Optional[Dict[int, float]] = None,
                        depth_stamp_shift: Optional[Dict[int, float]] = None, info_every_frame: bool = False,
                        frame_intrinsics: Optional[Dict[int, dict]] = None, info_fields: Optional[Dict[int, dict]] = None,
                        depth_topic: Optional[str] = None, info_topic: Optional[str] = None) -> Path:
    """Frames are objects with .rgb (RGB uint8) and .depth (uint16 mm); stamps at ``fps`` from ``start_s``.

    ``mask_topic``: also write each frame's .mask (mono8, nonzero = cable) there with the colour stamp, as a
    labelled recording would carry it (frames in ``skip_mask`` stay unlabelled). ``colour_fields`` and
    ``depth_fields`` override Image fields of chosen frames (``{3: {"height": 0}}``), to record the malformed
    messages a robot's field data can hold. ``depth_log_offset_s``: when each depth is logged relative to its
    colour frame (default: at its stamp, ``depth_offset_s`` after; negative logs it first).
    ``colour_stamp_shift`` / ``depth_stamp_shift``: seconds added to chosen frames' header stamps only (their
    log times stay), for the clock jumps and glitches real recordings carry. ``info_every_frame``: a camera_info
    with every frame (1 ms before it), as realsense2_camera publishes it live; else one, with the first frame.
    ``frame_intrinsics``: intrinsics from frame i on (a camera that changes mode, a recalibration; frames may
    change size too); ``info_fields`` overrides CameraInfo fields of the camera_info written with frame i
    (``{0: {"width": 0, "height": 0}}``, binning, roi, d, distortion_model). ``depth_topic`` / ``info_topic``
    replace realsense2_camera's aligned names (unaligned depth is ``.../depth/image_rect_raw``)."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    T = ts.types
    names = {**topics(ros), **{n: t for n, t in (("depth", depth_topic), ("info", info_topic)) if t}}
    if ros == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
        serialize = ts.serialize_cdr
    writer.open()
    colour_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    colour_topic = names["colour"] + ("/compressed" if compressed else "")
    c_conn = writer.add_connection(colour_topic, colour_type, typestore=ts)
    d_conn = writer.add_connection(names["depth"], "sensor_msgs/msg/Image", typestore=ts) if depth else None
    i_conn = writer.add_connection(names["info"], "sensor_msgs/msg/CameraInfo", typestore=ts)
    m_conn = writer.add_connection(mask_topic, "sensor_msgs/msg/Image", typestore=ts) if mask_topic else None

    def header(t: float, frame_id: str = FRAME_ID, seq: int = 0):
        sec = int(t)
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id) if ros == 1 else \
            T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def image(img: np.ndarray, t: float, encoding: Optional[str] = None, seq: int = 0, override: Optional[dict] = None):
        h, w, enc, step, data = image_fields(img)
        data = np.frombuffer(data, np.uint8)
        if encoding == "bgr8":
            data, enc = np.ascontiguousarray(img[..., ::-1]).ravel(), "bgr8"
        fields = {**dict(height=h, width=w, encoding=enc, is_bigendian=0, step=step, data=data), **(override or {})}
        return T["sensor_msgs/msg/Image"](header=header(t, seq=seq), **fields)

    k = intrinsics
    for i, f in enumerate(frames):
        t = start_s + i / fps
        ns = int(round(t * 1e9))
        k = (frame_intrinsics or {}).get(i, k)
        if i == 0 or info_every_frame:
            kk = np.array([k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1], np.float64)
            pp = np.array([k["fx"], 0, k["cx"], 0, 0, k["fy"], k["cy"], 0, 0, 0, 1, 0], np.float64)
            fields = dict(header=header(t), height=f.rgb.shape[0], width=f.rgb.shape[1], distortion_model="plumb_bob",
                          binning_x=0, binning_y=0,
                          roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                   do_rectify=False))
            for name, v in (info_fields or {}).get(i, {}).items():
                if name == "roi":
                    v = T["sensor_msgs/msg/RegionOfInterest"](**{"do_rectify": False, **v})
                elif name in ("k", "d"):
                    v = np.asarray(v, np.float64)
                fields[name if ros == 2 or name not in ("k", "d") else name.upper()] = v
            if ros == 1:
                fields = {"D": np.zeros(5), "K": kk, **fields}
                info = T["sensor_msgs/msg/CameraInfo"](R=np.eye(3).ravel(), P=pp, **fields)
            else:
                fields = {"d": np.zeros(5), "k": kk, **fields}
                info = T["sensor_msgs/msg/CameraInfo"](r=np.eye(3).ravel(), p=pp, **fields)
            writer.write(i_conn, ns - (1_000_000 if info_every_frame else 0), serialize(info, info.__msgtype__))
        tc = t + (colour_stamp_shift or {}).get(i, 0.0)
        if compressed:
            ok, png = cv2.imencode(".png", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(tc, seq=i), format="rgb8; png compressed bgr8",
                                                      data=png.ravel())
        else:
            msg = image(f.rgb, tc, colour_encoding, seq=i, override=(colour_fields or {}).get(i))
        depth_first = depth_log_offset_s is not None and depth_log_offset_s < 0
        if not depth_first:
            writer.write(c_conn, ns, serialize(msg, msg.__msgtype__))
        if depth and i not in skip_depth:
            td = t + depth_offset_s + (depth_stamp_shift or {}).get(i, 0.0)
            d = image(f.depth, td, seq=i, override=(depth_fields or {}).get(i))
            log = t + (depth_offset_s if depth_log_offset_s is None else depth_log_offset_s)
            writer.write(d_conn, int(round(log * 1e9)), serialize(d, d.__msgtype__))
        if depth_first:
            writer.write(c_conn, ns, serialize(msg, msg.__msgtype__))
        if m_conn is not None and i not in skip_mask:
            m = image(np.ascontiguousarray(f.mask, np.uint8), t, seq=i)
            writer.write(m_conn, ns, serialize(m, m.__msgtype__))
    writer.close()
    return path
