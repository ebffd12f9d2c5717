"""Frame post-processing before output (SPEC §8), one view at a time.

The steps, in this order, each optional:

1. **flatten** onto a background colour using coverage: ``C + (1 − A)·bg`` (the store's
   ``attrs["background"]`` unless :attr:`PostParams.background` is given);
2. **pad** with the background, centred, to a size ``pad_size = (W, H)`` or to an aspect
   ``pad_aspect = W / H`` (the thesis padded 180 × 113 frames to 320 × 240);
3. **resize** to ``resize = (W, H)`` with a resampling ``filter`` (nearest, box,
   bilinear, hamming, bicubic, lanczos), in floating point;
4. **tone**: multiply by ``exposure``, then ``clip`` to [0, 1] or map with Reinhard's
   ``x / (1 + x)``;
5. **gamma**: encode with ``x ** (1 / gamma)`` or the sRGB curve (``gamma = "srgb"``);
6. **quantise** to ``bits`` = 8 or 16: ``round(x · (2**bits − 1))``.

With the defaults (no pad, no resize, exposure 1, clip, gamma 1, 8 bits) an output is
the flattened frame quantised. :meth:`PostParams.to_dict` is what exports record.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image

from holostream.errors import ParameterError
from holostream.store.frames import FrameStore

MAX_SIDE = 16384
"""Largest width or height (pixels) of any output image: beyond it a size is a mistake."""
MAX_AREA = 2**26
"""Most pixels of any image made (a view, a padded view, a quilt, a sheet, a hogel image)."""
MAX_VIEW_BYTES = 2**31
"""Most working memory (bytes, estimated by :func:`view_memory`) to process one view."""
_CHUNK = 2**20

FILTERS = {
    "nearest": Image.Resampling.NEAREST,
    "box": Image.Resampling.BOX,
    "bilinear": Image.Resampling.BILINEAR,
    "hamming": Image.Resampling.HAMMING,
    "bicubic": Image.Resampling.BICUBIC,
    "lanczos": Image.Resampling.LANCZOS,
}
TONES = ("clip", "reinhard")
CHANNELS = {"red": 0, "green": 1, "blue": 2, "r": 0, "g": 1, "b": 2}


def check_size(size: Sequence[Any], what: str) -> tuple[int, int]:
    """A ``(width, height)`` of whole numbers in ``1..MAX_SIDE``, or :class:`ParameterError`."""
    try:
        values = tuple(size)
    except TypeError:
        raise ParameterError(f"{what} must be WIDTHxHEIGHT, not {size!r}") from None
    if len(values) != 2:
        raise ParameterError(f"{what} must be WIDTHxHEIGHT, not {size!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating) \
                or not math.isfinite(v) or v != int(v):
            raise ParameterError(f"{what} must be whole numbers of pixels, not {size!r}")
        if not 1 <= int(v) <= MAX_SIDE:
            raise ParameterError(f"{what} {int(values[0])}x{int(values[1])} is outside "
                                 f"1..{MAX_SIDE} pixels a side")
        out.append(int(v))
    check_area(out[0], out[1], f"{what} {out[0]}x{out[1]}")
    return out[0], out[1]


def check_area(width: int, height: int, what: str) -> None:
    """Refuse an image of more than :data:`MAX_AREA` pixels (``what`` names it)."""
    if width * height > MAX_AREA:
        raise ParameterError(f"{what} is {width * height} pixels, over the limit of "
                             f"{MAX_AREA} (2^{MAX_AREA.bit_length() - 1})")


def parse_image_size(text: str, what: str) -> tuple[int, int]:
    """``"640x480"`` (or ``"640,480"``) → ``(640, 480)``, checked."""
    parts = str(text).lower().replace(",", "x").split("x")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(f"{what} must be WIDTHxHEIGHT, not {text!r}") from None
    return check_size(numbers, what)


def parse_aspect(value: Any) -> float:
    """An aspect ``W / H`` from a number or ``"4:3"``; positive and sane."""
    text = str(value)
    try:
        if ":" in text:
            w, h = (float(p) for p in text.split(":"))
            aspect = w / h
        else:
            aspect = float(value)
    except (ValueError, ZeroDivisionError):
        raise ParameterError(f"aspect must be a number or W:H, not {value!r}") from None
    if not (math.isfinite(aspect) and 1.0 / MAX_SIDE <= aspect <= MAX_SIDE):
        raise ParameterError(f"aspect {value!r} makes no sense (give W/H > 0, e.g. 4:3)")
    return aspect


def parse_color(value: Any) -> tuple[float, float, float]:
    """A colour from ``"#rrggbb"``, ``"r,g,b"`` in [0, 1], a sequence, or black/white/grey."""
    names = {"black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0), "grey": (0.5, 0.5, 0.5),
             "gray": (0.5, 0.5, 0.5)}
    if isinstance(value, str):
        text = value.strip().lower()
        if text in names:
            return names[text]
        if text.startswith("#") and len(text) == 7:
            try:
                return tuple(int(text[i:i + 2], 16) / 255.0 for i in (1, 3, 5))  # type: ignore
            except ValueError:
                pass
            raise ParameterError(f"colour {value!r} is not #rrggbb")
        parts: Sequence[Any] = text.split(",")
    else:
        parts = value
    try:
        rgb = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise ParameterError(f"colour {value!r} is not R,G,B, #rrggbb or a name") from None
    if len(rgb) != 3 or not all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in rgb):
        raise ParameterError(f"colour {value!r} must be three numbers in [0, 1] (or #rrggbb)")
    return rgb  # type: ignore[return-value]


@dataclass(frozen=True)
class PostParams:
    """How frames become output images; see the module docstring. Sizes are ``(W, H)``."""

    background: tuple[float, float, float] | None = None
    pad_size: tuple[int, int] | None = None
    pad_aspect: float | None = None
    resize: tuple[int, int] | None = None
    filter: str = "bicubic"
    exposure: float = 1.0
    tone: str = "clip"
    gamma: float | str = 1.0
    bits: int = 8

    def __post_init__(self) -> None:
        put = object.__setattr__
        if self.background is not None:
            put(self, "background", parse_color(self.background))
        if self.pad_size is not None and self.pad_aspect is not None:
            raise ParameterError("give pad_size or pad_aspect, not both")
        if self.pad_size is not None:
            put(self, "pad_size", check_size(self.pad_size, "pad size"))
        if self.pad_aspect is not None:
            put(self, "pad_aspect", parse_aspect(self.pad_aspect))
        if self.resize is not None:
            put(self, "resize", check_size(self.resize, "resize"))
        if self.filter not in FILTERS:
            raise ParameterError(f"unknown filter {self.filter!r}; choose from "
                                 f"{', '.join(FILTERS)}")
        try:
            exposure = float(self.exposure)
        except (TypeError, ValueError):
            exposure = math.nan
        if not (math.isfinite(exposure) and exposure > 0):
            raise ParameterError(f"exposure must be a positive number, not {self.exposure!r}")
        put(self, "exposure", exposure)
        if self.tone not in TONES:
            raise ParameterError(f"unknown tone mapping {self.tone!r}; choose from "
                                 f"{', '.join(TONES)}")
        if isinstance(self.gamma, str) and self.gamma.lower() == "srgb":
            put(self, "gamma", "srgb")
        else:
            try:
                gamma = float(self.gamma)
            except (TypeError, ValueError):
                gamma = math.nan
            if not (math.isfinite(gamma) and 0.1 <= gamma <= 10.0):
                raise ParameterError(f"gamma must be 'srgb' or a number in 0.1..10, "
                                     f"not {self.gamma!r}")
            put(self, "gamma", gamma)
        if self.bits not in (8, 16) or isinstance(self.bits, bool):
            raise ParameterError(f"bits must be 8 or 16, not {self.bits!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> PostParams:
        """Build from a mapping (a TOML ``[post]`` table); unknown keys are refused."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ParameterError(f"unknown post-processing key(s) {', '.join(unknown)}; "
                                 f"known: {', '.join(sorted(known))}")
        kw = dict(values)
        for key in ("pad_size", "resize"):
            if isinstance(kw.get(key), str):
                kw[key] = parse_image_size(kw[key], key.replace("_", " "))
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """The parameters as plain JSON-ready values (what an export records)."""
        out = dataclasses.asdict(self)
        for key in ("background", "pad_size", "resize"):
            if out[key] is not None:
                out[key] = list(out[key])
        return out

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.uint8 if self.bits == 8 else np.uint16)


def background_of(frames: FrameStore, post: PostParams) -> tuple[float, float, float]:
    """The background a view is flattened onto: the parameter's, else the store's, else black."""
    if post.background is not None:
        return post.background
    stored = frames.attrs.get("background")
    try:
        return parse_color(stored) if stored is not None else (0.0, 0.0, 0.0)
    except ParameterError:
        return (0.0, 0.0, 0.0)


def output_size(post: PostParams, height: int, width: int) -> tuple[int, int]:
    """``(H, W)`` of an output image made from an ``height × width`` frame, checked against
    :data:`MAX_AREA` and :data:`MAX_VIEW_BYTES`."""
    h, w = padded_size(post, height, width)
    if post.resize is not None:
        w, h = post.resize
    need = view_memory(post, height, width)
    if need > MAX_VIEW_BYTES:
        raise ParameterError(f"making {w}x{h} images from {width}x{height} frames needs about "
                             f"{need / 2**30:.1f} GiB to process one view, over the limit of "
                             f"{MAX_VIEW_BYTES / 2**30:g} GiB; choose a smaller --pad or "
                             "--resize")
    return h, w


def view_memory(post: PostParams, height: int, width: int) -> int:
    """Estimated peak bytes to post-process one ``height × width`` view (a bound: the
    frame read and flattened, the padded and resized float images, the tone-mapped copy
    and the quantised output)."""
    ph, pw = padded_size(post, height, width)
    oh, ow = (ph, pw) if post.resize is None else post.resize[::-1]
    need = 32 * height * width + 12 * oh * ow + 3 * post.dtype.itemsize * oh * ow
    if (ph, pw) != (height, width):
        need += 12 * ph * pw
    if (oh, ow) != (ph, pw):
        need += 12 * oh * ow
    return need


def padded_size(post: PostParams, height: int, width: int) -> tuple[int, int]:
    """``(H, W)`` after padding (before resizing)."""
    if post.pad_size is not None:
        pw, ph = post.pad_size
        if pw < width or ph < height:
            raise ParameterError(f"pad size {pw}x{ph} is smaller than the frames "
                                 f"({width}x{height}); resize instead")
        return ph, pw
    if post.pad_aspect is not None:
        if width / height < post.pad_aspect:
            h, w = height, max(width, int(round(height * post.pad_aspect)))
        else:
            h, w = max(height, int(round(width / post.pad_aspect))), width
        if max(h, w) > MAX_SIDE:
            raise ParameterError(f"padding {width}x{height} to aspect {post.pad_aspect:g} "
                                 f"gives {w}x{h}, over {MAX_SIDE} pixels a side")
        check_area(w, h, f"padding {width}x{height} to aspect {post.pad_aspect:g} gives "
                   f"{w}x{h}, which")
        return h, w
    return height, width


def pad(image: np.ndarray, size: tuple[int, int], color: Sequence[float]) -> np.ndarray:
    """Centre ``image`` (H, W, C) in a ``size = (H', W')`` canvas of ``color``."""
    h, w = image.shape[:2]
    ph, pw = size
    if (ph, pw) == (h, w):
        return image
    out = np.empty((ph, pw) + image.shape[2:], image.dtype)
    out[...] = np.asarray(color, image.dtype)
    y0, x0 = (ph - h) // 2, (pw - w) // 2
    out[y0:y0 + h, x0:x0 + w] = image
    return out


def resize(image: np.ndarray, size: tuple[int, int], filter: str = "bicubic") -> np.ndarray:
    """Resample a float image (H, W[, C]) to ``size = (W', H')``, channel by channel."""
    w, h = size
    if image.shape[:2] == (h, w):
        return image
    resample = FILTERS[filter]
    planes = image[..., None] if image.ndim == 2 else image
    out = np.empty((h, w, planes.shape[2]), np.float32)
    for c in range(planes.shape[2]):
        plane = Image.fromarray(np.ascontiguousarray(planes[..., c], np.float32))
        out[..., c] = np.asarray(plane.resize((w, h), resample))
    return out[..., 0] if image.ndim == 2 else out


def tone_map(image: np.ndarray, post: PostParams) -> np.ndarray:
    """Exposure, tone mapping and gamma: linear values → display values in [0, 1].

    One float32 copy of ``image``, transformed in place a chunk at a time (so temporaries
    stay small however large the image)."""
    x = np.array(image, dtype=np.float32, order="C", copy=True)
    flat = x.reshape(-1)
    for i in range(0, flat.size, _CHUNK):
        c = flat[i:i + _CHUNK]
        if post.exposure != 1.0:
            c *= np.float32(post.exposure)
        np.maximum(c, 0.0, out=c)
        if post.tone == "reinhard":
            c[...] = c / (1.0 + c)
        else:
            np.minimum(c, 1.0, out=c)
        if post.gamma == "srgb":
            c[...] = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
        elif post.gamma != 1.0:
            np.power(c, np.float32(1.0 / float(post.gamma)), out=c)
        np.clip(c, 0.0, 1.0, out=c)
    return x


def quantise(image: np.ndarray, bits: int = 8) -> np.ndarray:
    """Display values in [0, 1] → ``uint8`` or ``uint16`` (rounded, clipped), by chunks."""
    top = (1 << bits) - 1
    image = np.ascontiguousarray(image)
    out = np.empty(image.shape, np.uint8 if bits == 8 else np.uint16)
    src, dst = image.reshape(-1), out.reshape(-1)
    for i in range(0, src.size, _CHUNK):
        dst[i:i + _CHUNK] = np.rint(np.clip(src[i:i + _CHUNK], 0.0, 1.0) * top)
    return out


def finish(flat: np.ndarray, post: PostParams, background: Sequence[float]) -> np.ndarray:
    """Steps 2–5 on a flattened frame (H, W, 3): display values in [0, 1], float32."""
    h, w = flat.shape[:2]
    output_size(post, h, w)  # the size and memory bounds, before any allocation
    image = pad(flat.astype(np.float32, copy=False), padded_size(post, h, w), background)
    if post.resize is not None:
        image = resize(image, post.resize, post.filter)
    return tone_map(image, post)


def display_view(frames: FrameStore, view: int, post: PostParams) -> np.ndarray:
    """View ``view`` post-processed to display values in [0, 1] (H', W', 3) float32."""
    bg = background_of(frames, post)
    return finish(frames.flatten(view, bg), post, bg)


def background_pixel(frames: FrameStore, post: PostParams) -> np.ndarray:
    """The output value (3,) of the background (after tone and gamma, quantised): what
    padding added beside a finished image (a quilt's spare pixels, an MP4's even row)."""
    bg = np.asarray(background_of(frames, post), np.float32).reshape(1, 1, 3)
    return quantise(tone_map(bg, post), post.bits)[0, 0]


def render_view(frames: FrameStore, view: int, post: PostParams) -> np.ndarray:
    """View ``view`` as an output image: (H', W', 3) ``uint8`` or ``uint16``."""
    return quantise(display_view(frames, view, post), post.bits)


def channel_index(channel: int | str) -> int:
    """0, 1, 2 from ``"red"``/``"r"``/0, ``"green"``/``"g"``/1, ``"blue"``/``"b"``/2."""
    if isinstance(channel, str):
        if channel.lower() in CHANNELS:
            return CHANNELS[channel.lower()]
    elif not isinstance(channel, bool) and channel in (0, 1, 2):
        return int(channel)
    raise ParameterError(f"colour channel must be red, green or blue, not {channel!r}")


def separation(frames: FrameStore, view: int, channel: int | str,
               post: PostParams | None = None) -> np.ndarray:
    """One colour separation of one view: a (H', W') ``uint8`` (or ``uint16``) image.

    The printer shows it for the view's exposure in that colour's band; the three
    separations of a view stacked as R, G, B are exactly :func:`render_view`'s image.
    """
    post = post or PostParams()
    index = channel_index(channel)
    return np.ascontiguousarray(render_view(frames, view, post)[..., index])
