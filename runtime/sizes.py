"""Image sizes as people write them (``480x640``, ``224``): the one parser for every size option and file."""
from __future__ import annotations

from typing import Optional, Tuple

from ascsw.errors import AscswError

# the rendered oblique camera's focal length is 0.6 x the frame's width: under a pixel below 2 px, which the depth
# projector refuses as a broken camera_info (its message then named --intrinsics); 16 px is a floor well above that
MIN_RENDERED_SIDE = 16
# the synthetic renderer peaks at about 0.9 GB a megapixel (7.4 GB at 3840x2160, 2.0 GB at 1920x1080, measured on
# a 2-core Zen 3 machine on 2026-12-17): a 4K UHD frame is the most a rendered frame may have; the 33.5 Mpx image cap
# would have asked for 30 GB and been killed for memory
MAX_RENDERED_PIXELS = 3840 * 2160
RENDERED_PIXELS_WHY = "3840x2160 (rendering takes about 0.9 GB of memory a megapixel)"


def parse_hw(text: str, option: str, max_side: Optional[int] = None, min_side: int = 1,
             max_pixels: Optional[int] = None, why: str = "") -> Tuple[int, int]:
    """Parse ``HxW`` (or a single number for a square) into (height, width); sides from ``min_side`` up to
    ``max_side`` (default: a camera frame's limit) and at most ``max_pixels`` (default: the image pixel cap,
    ascsw.runtime.limits); ``why`` follows the limits in the message."""
    from ascsw.runtime.limits import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE

    parts = text.lower().replace("*", "x").split("x")
    try:
        dims = tuple(int(p) for p in parts)
    except ValueError:
        dims = ()
    if len(dims) == 1:
        dims = dims * 2
    if len(dims) != 2 or min(dims) <= 0:
        raise AscswError(f"{option} {text!r} is not a size; write HEIGHTxWIDTH, e.g. 224x224")
    side, pixels = max_side or MAX_IMAGE_SIDE, max_pixels or MAX_IMAGE_PIXELS
    if max(dims) > side or dims[0] * dims[1] > pixels:
        raise AscswError(f"{option} {text!r} is too large: sides up to {side} and at most {pixels:,} pixels"
                         + (f", {why}" if why else ""))
    if min(dims) < min_side:
        raise AscswError(f"{option} {text!r} is too small: sides of at least {min_side} pixels")
    return dims


def parse_network_size(text: str, option: str = "--input-size") -> Tuple[int, int]:
    """A network input size: sides up to MAX_NETWORK_SIDE, multiples of the encoder's output stride (what a
    checkpoint's and a bundle's metadata must hold: a checkpoint trained at another size could not be loaded)."""
    from ascsw.runtime.contract import ENCODER_STRIDE
    from ascsw.runtime.limits import MAX_NETWORK_SIDE

    h, w = parse_hw(text, option, MAX_NETWORK_SIDE)
    if h % ENCODER_STRIDE or w % ENCODER_STRIDE:
        nearest = [round(side / ENCODER_STRIDE) * ENCODER_STRIDE or ENCODER_STRIDE for side in (h, w)]
        raise AscswError(f"{option} {text!r}: both sides must be multiples of {ENCODER_STRIDE} (the encoder's output "
                         f"stride); the nearest are {nearest[0]}x{nearest[1]}")
    return h, w
