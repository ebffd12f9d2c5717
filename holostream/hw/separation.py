"""The image a display shows for one exposure: a colour separation of one view.

:func:`separation_image` is a small stand-in for the outputs stage's post-processing
(SPEC §8): flatten the view onto the frame store's background, take one colour
channel, pad it with the background to the display's aspect ratio (centred), resize it
to the display with Pillow (bilinear) and quantise it to uint8. The outputs module is
expected to replace it with its own (same signature); the exposure job only relies on
"view + separation + display size → uint8 (H, W)". :func:`image_digest` names what was
shown.
"""

from __future__ import annotations

import hashlib

import numpy as np

from holostream.errors import ParameterError
from holostream.hw.bands import CHANNELS
from holostream.store.frames import FrameStore


def separation_image(frame_store: FrameStore, view: int, channel: str,
                     display_size: tuple[int, int] | None = None) -> np.ndarray:
    """View ``view``'s ``channel`` ("red", "green", "blue") separation as uint8 (H, W).

    ``display_size`` is the display's ``(width, height)``; ``None`` keeps the frame size.
    """
    if channel not in CHANNELS:
        raise ParameterError(f"separation must be one of {', '.join(CHANNELS)}, "
                             f"not {channel!r}")
    c = CHANNELS[channel]
    flat = frame_store.flatten(view)
    plane = np.clip(flat[..., c], 0.0, 1.0)
    background = float(np.clip(np.asarray(frame_store.attrs.get("background",
                                                                (0, 0, 0)))[c], 0, 1))
    if display_size is not None:
        plane = _fit(plane, background, display_size)
    return np.rint(plane * 255.0).astype(np.uint8)


def _fit(plane: np.ndarray, background: float, size: tuple[int, int]) -> np.ndarray:
    from PIL import Image

    width, height = int(size[0]), int(size[1])
    h, w = plane.shape
    # pad to the display's aspect ratio, centred, with the background
    if w * height > h * width:
        ph, pw = int(round(w * height / width)), w
    else:
        ph, pw = h, int(round(h * width / height))
    padded = np.full((ph, pw), background, np.float32)
    y0, x0 = (ph - h) // 2, (pw - w) // 2
    padded[y0:y0 + h, x0:x0 + w] = plane
    if (pw, ph) == (width, height):
        return padded
    image = Image.fromarray(padded.astype(np.float32), mode="F")
    resized = image.resize((width, height), Image.Resampling.BILINEAR)
    return np.clip(np.asarray(resized, dtype=np.float32), 0.0, 1.0)


def image_digest(image: np.ndarray) -> str:
    """``sha256:…`` of an image's shape, dtype and pixels."""
    array = np.ascontiguousarray(image)
    h = hashlib.sha256(f"{array.shape}|{array.dtype.str}|".encode())
    h.update(array.tobytes())
    return "sha256:" + h.hexdigest()
