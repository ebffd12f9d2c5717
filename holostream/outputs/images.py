"""Writing one image file: PNG (8-bit RGB, 8/16-bit grey) or TIFF (8/16-bit) by suffix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tifffile
from PIL import Image

from holostream.errors import ParameterError, StoreError

SUFFIXES = {"png": ".png", "tiff": ".tif"}


def write_image(path: Path, image: np.ndarray) -> None:
    """Write ``image`` ((H, W) or (H, W, 3), ``uint8``/``uint16``) to ``path``."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".png":
            if image.dtype == np.uint16 and image.ndim == 3:
                raise ParameterError("16-bit colour images need TIFF (use --format tiff or "
                                     "--bits 8)")
            Image.fromarray(image).save(path, format="PNG", compress_level=3)
        elif suffix in (".tif", ".tiff"):
            tifffile.imwrite(path, image, photometric="rgb" if image.ndim == 3
                             else "minisblack")
        else:
            raise ParameterError(f"cannot write {suffix or 'suffix-less'} images "
                                 "(use .png or .tif)")
    except OSError as exc:
        raise StoreError(f"cannot write image: {exc.strerror or exc}", path) from None


def read_image(path: Path) -> np.ndarray:
    """An image file as an array (PNG through Pillow, TIFF through tifffile)."""
    if path.suffix.lower() in (".tif", ".tiff"):
        return tifffile.imread(path)
    with Image.open(path) as im:
        return np.asarray(im)


def check_suffix(path: str | Path, allowed: tuple[str, ...], what: str) -> Path:
    """``path`` if its suffix is one of ``allowed`` (e.g. ``(".png",)``), else an error."""
    path = Path(path)
    if path.suffix.lower() not in allowed:
        raise ParameterError(f"{what} output must end in {' or '.join(allowed)}, "
                             f"not {path.name!r}")
    return path
