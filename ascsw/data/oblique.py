"""Test sequences in the mobile robot's oblique view, rendered by ray casting a textured room.

A floor plane (Z = 0) carrying cables, grout lines, plank seams and a door threshold, and a wall ahead with
a baseboard, are seen by a RealSense D455-like camera (640x480, fx = fy ~ 380, 0.2-0.5 m high, pitched
20-60 deg down) driving a smooth path at 30 FPS. Each frame gives RGB, a pixel-exact cable mask, aligned
depth (uint16 mm, noise growing with Z^2 as DEVICES.md states, invalid pixels as zeros) and the pose.

Distractors come in two kinds, because SW is built for the difference: static ones (baseboard, threshold,
seams) persist like cables; thin shadows (of chair legs under a flickering light, a passer-by) appear for a
few frames at a time, the flicker that SW's persistence vote removes. Cables persist in every frame.

Ground truth beyond the binary mask, for judging by what the robot needs (ascsw.evaluation.obstacles): each
frame's cable instance ids (``instances``: 0 background, k = the k-th cable of ``info["scene"]["cables"]``, the
same id in every frame; a pixel two cables cover takes the one covering most of it) and its distractor pixels
(``distractors``: k = flickering shadow k while it is visible, DOOR_THRESHOLD_ID, BASEBOARD_ID).
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Iterator, List, Optional

import cv2
import numpy as np

from ascsw.data.cables import CABLE_COLOURS, draw_cable, random_curve
from ascsw.data.camera import Intrinsics, pixel_rays, rotation
from ascsw.data.textures import FLOORS, floor_texture, smooth_noise

FLOOR_PX_PER_CM = 5.0  # floor texture resolution: 2 mm per texel
WALL_PX_PER_CM = 2.0
FLOOR_X, FLOOR_Y = (-0.5, 4.5), (-2.0, 2.0)  # metres covered by the floor texture
DOOR_THRESHOLD_ID, BASEBOARD_ID = 255, 254  # in the distractor images; flickering shadows are 1, 2, ...
SHADOW_CORE = 0.5  # a shadow's pixels: where it darkens the floor by at least half its peak


@dataclasses.dataclass
class Frame:
    index: int
    stamp: float
    rgb: np.ndarray  # HxWx3 uint8, RGB order
    mask: np.ndarray  # HxW uint8 {0, 255}
    depth: np.ndarray  # HxW uint16 millimetres, 0 = invalid
    pose: Dict[str, object]  # camera position (m) and optical->world rotation
    instances: Optional[np.ndarray] = None  # HxW uint8 cable instance ids, 0 where ``mask`` is 0
    distractors: Optional[np.ndarray] = None  # HxW uint8 distractor ids visible in this frame, 0 elsewhere


@dataclasses.dataclass
class Scene:
    floor: np.ndarray  # float32 RGB floor texture
    cable_mask: np.ndarray  # uint8 {0,1} at floor resolution
    wall: np.ndarray
    wall_x: float
    shadows: List[Dict[str, object]]
    info: Dict[str, object]
    cable_layers: List[np.ndarray] = dataclasses.field(default_factory=list)  # uint8 {0,255} per cable
    static_distractors: Optional[np.ndarray] = None  # uint8 at floor resolution: the door threshold's id
    baseboard_m: float = 0.0


def _floor_px(x: np.ndarray, y: np.ndarray):
    return ((x - FLOOR_X[0]) * 100 * FLOOR_PX_PER_CM).astype(np.float32), \
           ((y - FLOOR_Y[0]) * 100 * FLOOR_PX_PER_CM).astype(np.float32)


def build_scene(rng: np.random.Generator, start_x: float, end_x: float) -> Scene:
    h = int((FLOOR_Y[1] - FLOOR_Y[0]) * 100 * FLOOR_PX_PER_CM)
    w = int((FLOOR_X[1] - FLOOR_X[0]) * 100 * FLOOR_PX_PER_CM)
    kind = list(FLOORS)[int(rng.integers(len(FLOORS)))]
    floor = floor_texture(rng, kind, (h, w), FLOOR_PX_PER_CM)
    floor *= (1 + 0.12 * smooth_noise(rng, h, w, 150))[..., None]  # uneven lighting
    wall_x = end_x + rng.uniform(1.0, 1.6)
    info: Dict[str, object] = {"floor": kind, "wall_x": wall_x, "cables": [], "distractors": []}
    static = np.zeros((h, w), np.uint8)
    # door threshold: a flat strip across the path (static, line-like, not a cable)
    if rng.random() < 0.7:
        tx = rng.uniform(start_x + 0.6, wall_x - 0.3)
        u0, _ = _floor_px(np.array([tx]), np.array([0.0]))
        width_px = int(rng.uniform(3, 6) * FLOOR_PX_PER_CM)
        colour = np.array([(0.7, 0.7, 0.72), (0.55, 0.4, 0.25), (0.25, 0.25, 0.25)][int(rng.integers(3))], np.float32)
        x0 = int(u0[0])
        floor[:, x0:x0 + width_px] = colour * (1 + 0.05 * smooth_noise(rng, h, width_px, 10))[..., None]
        floor[:, x0:x0 + 1] *= 0.5
        static[:, max(0, x0):x0 + width_px] = DOOR_THRESHOLD_ID
        info["distractors"].append({"kind": "door_threshold", "x_m": float(tx), "width_cm": width_px / FLOOR_PX_PER_CM,
                                    "distractor_id": DOOR_THRESHOLD_ID})
    mask = np.zeros((h, w), np.uint8)
    layers = []
    for _ in range(int(rng.integers(2, 5))):
        name = list(CABLE_COLOURS)[int(rng.integers(len(CABLE_COLOURS)))]
        sx, sy = _floor_px(np.array([rng.uniform(start_x + 0.3, wall_x - 0.4)]), np.array([rng.uniform(-0.6, 0.6)]))
        width_mm = rng.uniform(8, 16)
        pts = random_curve(rng, (float(sx[0]), float(sy[0])), length=rng.uniform(0.8, 2.5) * 100 * FLOOR_PX_PER_CM,
                           step=4.0, curviness=rng.uniform(0.01, 0.05), loop_chance=0.15)
        layer = np.zeros((h, w), np.uint8)  # this cable alone; drawing draws nothing from the mask it is given
        draw_cable(floor, layer, pts, width=width_mm / 10 * FLOOR_PX_PER_CM, colour=CABLE_COLOURS[name], rng=rng,
                   shadow=(0.5, 0.8), shadow_strength=0.35)
        mask |= layer
        layers.append(layer * np.uint8(255))
        info["cables"].append({"colour": name, "width_mm": round(float(width_mm), 1), "instance_id": len(layers)})
    # thin shadows that flicker: each visible in short bursts
    shadows = []
    for _ in range(int(rng.integers(3, 7))):
        cx, cy = _floor_px(np.array([rng.uniform(start_x + 0.4, wall_x - 0.2)]), np.array([rng.uniform(-0.7, 0.7)]))
        pts = random_curve(rng, (float(cx[0]), float(cy[0])), length=rng.uniform(0.3, 0.9) * 100 * FLOOR_PX_PER_CM,
                           step=4.0, curviness=0.005, loop_chance=0.0)
        shade = np.zeros((h, w), np.uint8)
        cv2.polylines(shade, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], False, 255,
                      thickness=int(rng.uniform(0.6, 1.6) * FLOOR_PX_PER_CM))
        ys, xs = np.nonzero(shade)
        if len(ys) == 0:
            continue
        y0, y1, x0, x1 = max(0, ys.min() - 8), ys.max() + 9, max(0, xs.min() - 8), xs.max() + 9
        patch = cv2.GaussianBlur(shade[y0:y1, x0:x1].astype(np.float32) / 255, (0, 0), 2.0)
        on, off = rng.integers(1, 7), rng.integers(4, 25)
        period = int(on + off)
        shadows.append({"box": (int(y0), int(x0)), "patch": patch * rng.uniform(0.5, 0.8),
                        "on": int(on), "period": period, "phase": int(rng.integers(period)), "id": len(shadows) + 1})
        info["distractors"].append({"kind": "flickering_shadow", "frames_on": int(on), "period": period,
                                    "phase": shadows[-1]["phase"], "distractor_id": len(shadows)})
    wall_h, wall_w = int(300 * WALL_PX_PER_CM), int(800 * WALL_PX_PER_CM)
    paint = np.array([(0.85, 0.84, 0.8), (0.7, 0.75, 0.8), (0.8, 0.78, 0.65)][int(rng.integers(3))], np.float32)
    wall = paint * (1 + 0.04 * smooth_noise(rng, wall_h, wall_w, 20))[..., None]
    bb_h = int(rng.uniform(6, 12) * WALL_PX_PER_CM)
    bb = np.array([(0.95, 0.95, 0.95), (0.2, 0.15, 0.1), (0.5, 0.35, 0.2)][int(rng.integers(3))], np.float32)
    wall[-bb_h:] = bb
    wall[-bb_h:-bb_h + 2] *= 0.6  # the baseboard's top edge: a long horizontal line
    info["distractors"].append({"kind": "baseboard", "height_cm": bb_h / WALL_PX_PER_CM, "distractor_id": BASEBOARD_ID})
    info["distractors"].append({"kind": "seams_and_grout", "floor": kind})
    return Scene(floor=np.clip(floor, 0, 1), cable_mask=mask, wall=np.clip(wall, 0, 1), wall_x=wall_x,
                 shadows=shadows, info=info, cable_layers=layers, static_distractors=static,
                 baseboard_m=bb_h / WALL_PX_PER_CM / 100)


class RenderedSequence:
    """One sequence: ``info`` (intrinsics, scene, camera height, pitch, speed, fps) known up front, and its
    frames rendered lazily when iterated (a pure function of the arguments)."""

    def __init__(self, info: Dict[str, object], frames: Iterator[Frame], scene: Optional[Scene] = None):
        self.info = info
        self._frames = frames
        self.scene = scene  # what was drawn (floor maps of each cable and distractor), for checking ground truth

    def __iter__(self) -> Iterator[Frame]:
        return self._frames


def render_sequence(seed: int, index: int, frames: int = 150, width: int = 640, height: int = 480,
                    depth_noise: bool = True, supersample: int = 2, fps: float = 30.0) -> RenderedSequence:
    """The frames of one sequence, with its description; a pure function of its arguments."""
    rng = np.random.default_rng([seed, index, 2])
    scale = width / 640.0
    k = Intrinsics(fx=rng.uniform(375, 390) * scale, fy=0.0, cx=(320 + rng.uniform(-4, 4)) * scale,
                   cy=(240 + rng.uniform(-4, 4)) * scale, width=width, height=height)
    k.fy = k.fx * rng.uniform(0.998, 1.002)
    cam_h, pitch = rng.uniform(0.2, 0.5), np.deg2rad(rng.uniform(20, 60))
    speed, sway, sway_period = rng.uniform(0.15, 0.35), rng.uniform(0.0, 0.25), rng.uniform(3, 8)
    travel = rng.uniform(1.2, 2.0)  # the scene does not depend on the frame count; the pace does
    scene = build_scene(rng, 0.0, travel)
    speed = min(speed, travel * fps / max(1, frames))
    ks = k.scaled(supersample)
    rays_s, rays = pixel_rays(ks), pixel_rays(k)
    exposure = 1 + 0.03 * np.sin(np.linspace(0, 6, frames) + rng.uniform(0, 6))
    info = {"intrinsics": k.to_dict(), "scene": scene.info, "camera_height_m": cam_h,
            "pitch_deg": float(np.rad2deg(pitch)), "speed_mps": speed, "fps": fps}
    return RenderedSequence(info, _frames(scene, rays_s, rays, exposure, frames, fps, speed, sway,
                                          sway_period, pitch, cam_h, depth_noise, np.random.default_rng([seed, index, 3]),
                                          width, height), scene)


def _frames(scene: Scene, rays_s, rays, exposure, frames: int, fps: float, speed: float, sway: float,
            sway_period: float, pitch: float, cam_h: float, depth_noise: bool, noise_rng, width: int,
            height: int) -> Iterator[Frame]:
    for i in range(frames):
        t = i / fps
        y = sway * np.sin(2 * np.pi * t / sway_period)
        yaw = np.arctan2(sway * 2 * np.pi / sway_period * np.cos(2 * np.pi * t / sway_period), speed)
        bob = np.deg2rad(0.7) * np.sin(2 * np.pi * t * 1.3)
        r = rotation(yaw, pitch + bob)
        c = np.array([speed * t, y, cam_h])
        img, cable, hit = _render(scene, rays_s, r, c, i)
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA) * exposure[i]
        cable = cv2.resize(cable, (width, height), interpolation=cv2.INTER_AREA)
        img += noise_rng.normal(0, 0.012, img.shape).astype(np.float32)
        depth_m = _hit_depth(rays, r, c, scene.wall_x)
        depth = _depth_to_mm(depth_m, noise_rng if depth_noise else None)
        mask = cable >= 0.5
        yield Frame(index=i, stamp=round(t, 6), rgb=(np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8),
                    mask=np.where(mask, 255, 0).astype(np.uint8), depth=depth,
                    pose={"position": c.round(6).tolist(), "rotation": r.round(9).tolist(),
                          "height_m": float(cam_h), "pitch_deg": float(np.rad2deg(pitch + bob)),
                          "yaw_deg": float(np.rad2deg(yaw))},
                    instances=_instances(scene, hit, mask), distractors=_distractors(scene, hit, i, (width, height)))


def _instances(scene: Scene, hit, mask: np.ndarray) -> np.ndarray:
    """Each mask pixel's cable: the one covering most of it, sampled exactly as the mask is (supersampled
    linear coverage, area-averaged), so every mask pixel gets an id and no other pixel does."""
    fx, fy, on_floor, _ = hit
    out = np.zeros(mask.shape, np.uint8)
    if not mask.any() or not scene.cable_layers:
        return out
    size = (mask.shape[1], mask.shape[0])
    coverage = np.stack([cv2.resize(np.where(on_floor, cv2.remap(layer, fx, fy, cv2.INTER_LINEAR,
                                                                 borderMode=cv2.BORDER_CONSTANT), 0).astype(np.uint8),
                                    size, interpolation=cv2.INTER_AREA) for layer in scene.cable_layers])
    out[mask] = (np.argmax(coverage[:, mask], axis=0) + 1).astype(np.uint8)
    return out


def _distractors(scene: Scene, hit, i: int, size) -> np.ndarray:
    """The distractors visible in frame ``i``: flickering shadows (their dark core) while on, the door
    threshold on the floor, the baseboard on the wall."""
    fx, fy, on_floor, height = hit
    ids = scene.static_distractors.copy() if scene.static_distractors is not None else \
        np.zeros(scene.cable_mask.shape, np.uint8)
    for s in scene.shadows:
        if (i + s["phase"]) % s["period"] < s["on"]:
            (y0, x0), patch = s["box"], s["patch"]
            region = ids[y0:y0 + patch.shape[0], x0:x0 + patch.shape[1]]
            core = patch[:region.shape[0], :region.shape[1]]
            region[core >= SHADOW_CORE * core.max()] = s["id"]
    sampled = cv2.remap(ids, fx, fy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    sampled = np.where(on_floor, sampled, np.where(height < scene.baseboard_m, BASEBOARD_ID, 0)).astype(np.uint8)
    return cv2.resize(sampled, size, interpolation=cv2.INTER_NEAREST)


def sequence_info(seed: int, index: int, width: int = 640, height: int = 480) -> Dict[str, object]:
    """Intrinsics and scene description of a sequence without rendering it (same draws as render_sequence)."""
    return dict(render_sequence(seed, index, frames=1, width=width, height=height, supersample=1).info)


def _hits(rays: np.ndarray, r: np.ndarray, c: np.ndarray, wall_x: float):
    d = rays @ r.T  # world directions, with optical z = 1 so t is the depth
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 2] < -1e-9, -c[2] / d[..., 2], np.inf)
        t_wall = np.where(d[..., 0] > 1e-9, (wall_x - c[0]) / d[..., 0], np.inf)
    return d, t_floor, t_wall


def _hit_depth(rays: np.ndarray, r: np.ndarray, c: np.ndarray, wall_x: float) -> np.ndarray:
    _, t_floor, t_wall = _hits(rays, r, c, wall_x)
    return np.minimum(t_floor, t_wall)


def _render(scene: Scene, rays: np.ndarray, r: np.ndarray, c: np.ndarray, i: int):
    d, t_floor, t_wall = _hits(rays, r, c, scene.wall_x)
    on_floor = t_floor <= t_wall
    t = np.where(on_floor, t_floor, t_wall)
    t = np.where(np.isfinite(t), t, 1e3)
    p = c + d * t[..., None]
    fx, fy = _floor_px(p[..., 0], p[..., 1])
    floor = cv2.remap(scene.floor, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    cable = cv2.remap(scene.cable_mask.astype(np.float32), fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    shade = np.ones(scene.cable_mask.shape, np.float32)
    for s in scene.shadows:
        if (i + s["phase"]) % s["period"] < s["on"]:
            (y0, x0), patch = s["box"], s["patch"]
            region = shade[y0:y0 + patch.shape[0], x0:x0 + patch.shape[1]]
            region *= 1 - patch[:region.shape[0], :region.shape[1]]
    floor *= cv2.remap(shade, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)[..., None]
    wy = ((4.0 - p[..., 1]) * 100 * WALL_PX_PER_CM).astype(np.float32)
    wz = ((3.0 - p[..., 2]) * 100 * WALL_PX_PER_CM).astype(np.float32)
    wall = cv2.remap(scene.wall, wy, wz, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    img = np.where(on_floor[..., None], floor, wall)
    img *= np.clip(1.15 - 0.06 * t, 0.6, 1.1)[..., None].astype(np.float32)  # light falls off with distance
    return img.astype(np.float32), np.where(on_floor, cable, 0).astype(np.float32), (fx, fy, on_floor, p[..., 2])


def _depth_to_mm(depth_m: np.ndarray, rng: Optional[np.random.Generator], min_m: float = 0.25,
                 max_m: float = 10.0) -> np.ndarray:
    """RealSense-like depth: sigma = 2 mm * Z^2 (Z in m), speckle dropouts, 0 outside [min_m, max_m]."""
    z = np.where(np.isfinite(depth_m), depth_m, 0.0)
    if rng is not None:
        z = z + rng.normal(0, 1, z.shape) * 0.002 * np.minimum(z, max_m) ** 2
        z[rng.random(z.shape) < 0.01] = 0
    z[(z < min_m) | (z > max_m)] = 0
    return np.round(z * 1000).astype(np.uint16)
