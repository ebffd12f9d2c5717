"""Streaming preprocessing stages of ingest: each is a :class:`PlaneSource` wrapping one.

Every stage reads its input plane by plane, holding only a small window (two planes for
z resampling, ``size`` planes for the box filter, one band for an out-of-core
reorientation), updates the :class:`~holostream.store.source.Geometry` (spacing,
origin, axes, positions) and appends its parameters and a note to a copy of the input's
provenance (``params["preprocess_stages"]``, ``notes``).

Conventions:

- Resampling (z and in-plane) puts output sample ``i`` at ``i * s_out`` mm from the first
  input sample and stops at the last input sample (noting what that leaves out); values
  are linear interpolations between the two bracketing input samples by default
  (``map_coordinates(order=1)`` at coordinates ``i * s_out / s_in``), or nearest (label
  volumes) or cubic B-spline (``map_coordinates(order=3, mode="mirror")``), see
  :mod:`~holostream.store.preprocess.resample`. Along z the bracketing is by plane
  *position*, so unevenly spaced planes are resampled correctly; the origin does not move.
- Reorientation target axes (z away from the viewer, y down, x the viewer's right) per
  named view are in :data:`~holostream.store.preprocess.reorient.VIEWS`.
- Filters use border mode ``nearest``. Values are computed in float (float32 for data of
  up to 16 bits) and cast once at the end: integers round half to even and clip.

:func:`build_pipeline` chains the stages in a fixed order from :class:`PreprocessParams`.
"""

from holostream.store.preprocess.base import Passthrough, Stage
from holostream.store.preprocess.crop import Crop, find_bounding_box, parse_crop
from holostream.store.preprocess.filters import BoxFilter, GaussianLowpass
from holostream.store.preprocess.pipeline import PreprocessParams, build_pipeline
from holostream.store.preprocess.reorient import (
    VIEWS,
    Reorient,
    Reorientation,
    parse_axes_spec,
    plan_for_axes,
    plan_for_view,
)
from holostream.store.preprocess.resample import InplaneResample, ZResample
from holostream.store.preprocess.values import Cast, NanCheck, Rescale, Window, cast_plane

__all__ = [
    "VIEWS", "BoxFilter", "Cast", "Crop", "GaussianLowpass", "InplaneResample", "NanCheck",
    "Passthrough", "PreprocessParams", "Reorient", "Reorientation", "Rescale", "Stage", "Window",
    "ZResample", "build_pipeline", "cast_plane", "find_bounding_box", "parse_axes_spec",
    "parse_crop", "plan_for_axes", "plan_for_view",
]
