"""Opening a frame store for output: completeness, missing views and view selections."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from holostream.errors import ParameterError, StoreError
from holostream.store.frames import FrameStore, partial_frames_path
from holostream.store.frames import view_ranges as format_ranges
from holostream.store.location import Location, locate


def open_frame_source(path: str | Path | Location, allow_partial: bool = False
                ) -> tuple[FrameStore, list[int]]:
    """Open a frame store; return it and the views that can be exported.

    An incomplete store (an interrupted render's partial folder) is refused with the
    list of its missing views, unless ``allow_partial``: then only complete views are
    returned (and none at all is an error).
    """
    path = locate(path)
    try:
        frames = FrameStore(path)
    except StoreError as exc:
        partial = path if isinstance(path, Path) and ".partial" in path.name else \
            partial_frames_path(path)
        if not partial.exists() or not (partial / "zarr.json").exists():
            raise
        try:
            frames = FrameStore(partial, allow_partial=True)
        except Exception:
            raise exc from None
    views = list(range(frames.views))
    if frames.complete:
        frames.verify_complete(views)
        return frames, views
    missing = frames.missing_views()
    present = sorted(set(views) - set(missing))
    if not present:
        raise StoreError(f"incomplete frame store: none of its {frames.views} views is "
                         "rendered yet; resume the render (run it again) to finish it", path)
    if not allow_partial:
        raise StoreError(f"incomplete frame store: {len(missing)} of {frames.views} views are "
                         f"missing ({format_ranges(missing)}); use --allow-partial to export "
                         f"the {len(present)} that exist", path)
    frames.verify_complete(present)
    return frames, present


def parse_views(text: str | None, available: list[int], total: int) -> list[int]:
    """Select views: ``None``/``"all"``, ``"0,10,20"``, ``"0:100:10"`` (Python slices).

    Indices name store views (``0..total−1``; negative counts from the end); a slice keeps
    only available views, a listed view that is not available is an error. A view or a
    slice end beyond the store is refused (a slice may end at ``total``, as in Python).
    """
    if text is None or str(text).strip().lower() in ("", "all"):
        return list(available)
    have = set(available)
    chosen: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if ":" in part:
                bits = [int(b) if b.strip() else None for b in part.split(":")]
                if len(bits) > 3 or (len(bits) == 3 and bits[2] == 0):
                    raise ValueError
                for end in bits[:2]:
                    if end is not None and not -total <= end <= total:
                        raise ParameterError(f"views {part}: {end} is outside "
                                             f"-{total}..{total} (the store has views "
                                             f"0..{total - 1})")
                chosen += [v for v in range(total)[slice(*bits)] if v in have]
            else:
                v = int(part)
                v = v + total if v < 0 else v
                if not 0 <= v < total:
                    raise ParameterError(f"view {part} is outside 0..{total - 1}")
                if v not in have:
                    raise ParameterError(f"view {v} is not rendered yet")
                chosen.append(v)
        except ValueError:
            raise ParameterError(f"cannot read views {text!r} (e.g. 0,10,20 or 0:100:10)") \
                from None
    if not chosen:
        raise ParameterError(f"views {text!r} select no view")
    return list(dict.fromkeys(chosen))


def evenly(views: list[int], n: int) -> list[int]:
    """``n`` views spread evenly over ``views`` (first and last included), in order."""
    if n >= len(views):
        return list(views)
    if n == 1:
        return [views[len(views) // 2]]
    index = np.round(np.linspace(0, len(views) - 1, n)).astype(int)
    return [views[i] for i in index]


def view_digits(total: int) -> int:
    """Digits of zero-padded view numbers: at least 4, enough for ``total − 1``."""
    return max(4, len(str(max(total - 1, 0))))
