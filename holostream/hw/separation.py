"""The image a display shows for one exposure: a colour separation of one view.

:func:`separation_image` is the outputs stage's post-processing (SPEC §8,
:func:`holostream.outputs.postprocess.separation`) with the display's settings: flatten
the view onto the frame store's background, pad it with the background to the
display's aspect ratio (centred), resize it to the display with Pillow (bilinear), take
one colour channel, quantise it to uint8. The exposure job only relies on "view +
separation + display size → uint8 (H, W)". :func:`image_digest` names what was shown.
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

import numpy as np

from holostream.errors import ParameterError
from holostream.hw.bands import CHANNELS

if TYPE_CHECKING:  # the display program imports this module: keep zarr out of it
    from holostream.store.frames import FrameStore


def separation_image(frame_store: FrameStore, view: int, channel: str,
                     display_size: tuple[int, int] | None = None) -> np.ndarray:
    """View ``view``'s ``channel`` ("red", "green", "blue") separation as uint8 (H, W).

    ``display_size`` is the display's ``(width, height)``; ``None`` keeps the frame size.
    """
    from holostream.outputs.postprocess import PostParams, separation

    if channel not in CHANNELS:
        raise ParameterError(f"separation must be one of {', '.join(CHANNELS)}, "
                             f"not {channel!r}")
    if display_size is None:
        post = PostParams(bits=8)
    else:
        width, height = int(display_size[0]), int(display_size[1])
        post = PostParams(pad_aspect=width / height, resize=(width, height),
                          filter="bilinear", bits=8)
    return separation(frame_store, view, channel, post)


def image_digest(image: np.ndarray) -> str:
    """``sha256:…`` of an image's shape, dtype and pixels."""
    array = np.ascontiguousarray(image)
    h = hashlib.sha256(f"{array.shape}|{array.dtype.str}|".encode())
    h.update(array.tobytes())
    return "sha256:" + h.hexdigest()
