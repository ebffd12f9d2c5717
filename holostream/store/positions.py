"""Checks on the positions of a stack's slices along its normal, for any format.

A reader that knows where each slice is (DICOM's Image Position, a NIfTI or TIFF
stack with per-slice positions ...) calls :func:`check_positions` once it has them:
two slices at one position are refused, a stack with missing slices is refused unless
the user allows gaps, and genuinely non-uniform spacing (the thesis's skull, slices 3
to 10 mm apart) is valid, to be resampled by position later.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from holostream.errors import InputError

#: positions closer than this (mm), or than this fraction of the mean step, are one position
DUPLICATE_MM = 1e-3
DUPLICATE_REL = 1e-3
#: two steps are "the same spacing" within this (mm), or this fraction of the step
SAME_STEP_MM = 1e-2
SAME_STEP_REL = 1e-2


def check_positions(positions: Sequence[float], where: str | Path, allow_gaps: bool = False,
                    labels: Sequence[str] | None = None) -> str | None:
    """Check slice positions (mm along the normal, any order) and return a note or ``None``.

    Raises :class:`InputError` naming ``where`` when two slices share a position, or
    when the stack has missing slices and ``allow_gaps`` is false. Missing slices are
    a gap that is a whole multiple (2 or more) of the smallest step in a stack whose
    other steps all equal that step, with gaps the exception (no more gaps than
    regular steps). Any other spacing is non-uniform and valid. The returned note
    says when gaps were accepted or the spacing is non-uniform. ``labels`` names
    each slice (e.g. its file) in messages.
    """
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 1:
        raise ValueError("positions must be a 1-D sequence")
    if labels is not None and len(labels) != pos.size:
        raise ValueError("labels must match positions")
    if not np.all(np.isfinite(pos)):
        raise InputError("a slice position is not a finite number", where)
    if pos.size < 2:
        return None
    order = np.argsort(pos, kind="stable")
    p = pos[order]
    steps = np.diff(p)

    def name(i: int) -> str:
        return "" if labels is None else f" ({labels[order[i]]}, {labels[order[i + 1]]})"

    mean_step = (p[-1] - p[0]) / (p.size - 1)
    dup = np.flatnonzero(steps <= max(DUPLICATE_MM, DUPLICATE_REL * mean_step))
    if dup.size:
        i = int(dup[0])
        more = f"; {dup.size} duplicate positions in all" if dup.size > 1 else ""
        raise InputError(f"two slices at the same position {_mm(p[i])} mm{name(i)}{more}", where)

    smallest = float(steps.min())
    tol = max(SAME_STEP_MM, SAME_STEP_REL * smallest)
    base = float(np.median(steps[steps <= smallest + tol]))
    multiple = np.rint(steps / base)
    whole = np.abs(steps - multiple * base) <= multiple * tol
    gaps = np.flatnonzero(multiple >= 2)
    if gaps.size and bool(np.all(whole)) and steps.size - gaps.size >= gaps.size:
        i = int(gaps[0])
        more = f" and {gaps.size - 1} more gap(s)" if gaps.size > 1 else ""
        what = (f"missing slice(s) between positions {_mm(p[i])} and {_mm(p[i + 1])} mm"
                f"{name(i)}{more} in an otherwise uniform {_mm(base)} mm spacing")
        if not allow_gaps:
            raise InputError(f"{what}; allow gaps (--allow-gaps) to resample across them", where)
        return f"accepted {what}: planes are resampled by position"
    if np.any(np.abs(steps - np.median(steps)) > tol):
        return (f"non-uniform slice spacing, steps from {_mm(smallest)} to "
                f"{_mm(float(steps.max()))} mm: planes are resampled by position")
    return None


def _mm(value: float) -> str:
    """A position or length in mm, short: ``12``, ``-3.5``, ``0.625``."""
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text
