"""Preprocessing parameters and the pipeline that chains the stages.

Order of stages (each optional; all stream plane by plane)::

    NaN/Inf check (float input)  ->  rescale to HU  ->  z resample by position (always
    when the planes are unevenly spaced)  ->  in-plane resample  ->  reorient  ->  crop
    ->  2D Gaussian low-pass  ->  3D box filter  ->  window clip  ->  output dtype cast

Resampling parameters (``spacing``, ``isotropic``, ``size``, ``inplane_spacing``) refer to
the source's own axes, before reorientation; ``crop`` indices and ``lowpass_sigma`` refer
to the volume as it reaches those stages (resampled and reoriented). Intermediate values
are floats (float32 for data of up to 16 bits); the output dtype is ``dtype`` when given,
else the input's (integers rounded half to even and clipped to the dtype's range).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import ParameterError
from holostream.store.preprocess.base import Passthrough, input_name
from holostream.store.preprocess.crop import Crop, parse_crop, resolve_box
from holostream.store.preprocess.filters import BOX_SIZES, BoxFilter, GaussianLowpass
from holostream.store.preprocess.reorient import (
    VIEWS,
    Reorient,
    parse_axes_spec,
    plan_for_view,
)
from holostream.store.preprocess.resample import (
    INTERPOLATIONS,
    InplaneResample,
    ZResample,
    default_interpolation,
)
from holostream.store.preprocess.values import (
    Cast,
    NanCheck,
    Rescale,
    Window,
    check_fill_value,
)
from holostream.store.source import PlaneSource
from holostream.store.units import HU

_REL = 1e-6  # spacings closer than this (relative) are taken as equal: no resampling


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, not {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(f"{name} must be a positive number, not {value!r}")
    return v


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, not {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be a finite number, not {value!r}")
    return v


def _seq(name: str, value: Any, n: int) -> tuple[Any, ...]:
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != n:
        raise ParameterError(f"{name} must be a list of {n} numbers, not {value!r}")
    return tuple(value)


@dataclass
class PreprocessParams:
    """Everything ingest may do to a volume before it is stored (see the module doc).

    - ``nan_to``: replace NaN/±Inf of float input by this value (default: refuse them).
    - ``spacing``: z spacing in mm, or ``(sz, sy, sx)`` for all three axes.
    - ``isotropic``: ``True`` → all three axes to ``min(sy, sx)``; a number → to that mm.
    - ``size``: in-plane ``(Y, X)`` in pixels (first/last samples kept at the edges).
    - ``inplane_spacing``: in-plane ``(sy, sx)`` in mm (a single number for both).
    - ``view``: anterior, posterior, left, right, superior or inferior (needs the
      scan's patient orientation); ``axes``: explicit spec like ``"y,-z,x"``.
    - ``crop``: ``"z0:z1,y0:y1,x0:x1"`` in voxels (parts may be omitted);
      ``auto_crop``: crop to the voxels above this threshold, grown by ``crop_margin``.
    - ``lowpass_sigma`` (in ``lowpass_units``: ``"px"`` or ``"mm"``): 2D Gaussian per plane.
    - ``box``: 3D box filter of 3 or 5 voxels.
    - ``window``: ``(lo, hi)`` clip.
    - ``dtype``: output dtype (default: the input's).
    - ``allow_resample``: ``False`` refuses unevenly spaced planes instead of resampling
      them (evenly spaced planes whose step disagrees with ``spacing[0]`` are still
      re-spaced at their own step).
    - ``reorient_band``: output planes per band of the out-of-core transpose (default:
      up to 8 within 64 MiB).
    - ``interpolation``: ``nearest``, ``linear`` or ``cubic`` for every resampling
      (default: :func:`~holostream.store.preprocess.resample.default_interpolation`).
    - ``labels``: the volume is a label map (also set by a reader, e.g. for DICOM SEG):
      resampled nearest-neighbour only, no filters, and marked as labels in the store.
    - ``rescale``: ``(slope, intercept)``: raw values to HU, ``v * slope + intercept``.
    """

    nan_to: float | None = None
    spacing: float | tuple[float, float, float] | None = None
    isotropic: bool | float = False
    size: tuple[int, int] | None = None
    inplane_spacing: tuple[float, float] | None = None
    view: str | None = None
    axes: str | None = None
    crop: str | None = None
    auto_crop: float | None = None
    crop_margin: int = 0
    lowpass_sigma: float | None = None
    lowpass_units: str = "px"
    box: int | None = None
    window: tuple[float, float] | None = None
    dtype: str | None = None
    allow_resample: bool = True
    reorient_band: int | None = None
    interpolation: str | None = None
    labels: bool = False
    rescale: tuple[float, float] | None = None

    def __post_init__(self) -> None:  # noqa: C901 - one check per field
        if self.nan_to is not None:
            self.nan_to = _finite("nan_to", self.nan_to)
        if self.spacing is not None:
            if isinstance(self.spacing, int | float):
                self.spacing = _positive("spacing", self.spacing)
            else:
                self.spacing = tuple(_positive("spacing", s)  # type: ignore[assignment]
                                     for s in _seq("spacing", self.spacing, 3))
        if not isinstance(self.isotropic, bool):
            self.isotropic = _positive("isotropic", self.isotropic)
        if self.size is not None:
            vals = _seq("size", self.size, 2)
            if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1
                       for v in vals):
                raise ParameterError(f"size must be two whole numbers >= 1, not {self.size!r}")
            self.size = (int(vals[0]), int(vals[1]))
        if self.inplane_spacing is not None:
            if isinstance(self.inplane_spacing, int | float):
                v = _positive("inplane_spacing", self.inplane_spacing)
                self.inplane_spacing = (v, v)
            else:
                vals = _seq("inplane_spacing", self.inplane_spacing, 2)
                self.inplane_spacing = (_positive("inplane_spacing", vals[0]),
                                        _positive("inplane_spacing", vals[1]))
        if self.isotropic is not False and (self.spacing is not None or self.size is not None
                                            or self.inplane_spacing is not None):
            raise ParameterError("isotropic cannot be combined with spacing, size or "
                                 "inplane_spacing")
        if isinstance(self.spacing, tuple) and (self.size is not None
                                                or self.inplane_spacing is not None):
            raise ParameterError("a full (sz, sy, sx) spacing cannot be combined with size or "
                                 "inplane_spacing")
        if self.size is not None and self.inplane_spacing is not None:
            raise ParameterError("give size or inplane_spacing, not both")
        if self.view is not None:
            self.view = str(self.view).lower()
            if self.view not in VIEWS:
                raise ParameterError(f"unknown view {self.view!r} (choose one of "
                                     f"{', '.join(VIEWS)})")
        if self.axes is not None:
            self.axes = parse_axes_spec(self.axes).spec
        if self.view is not None and self.axes is not None:
            raise ParameterError("give view or axes, not both")
        if self.crop is not None:
            parsed = parse_crop(self.crop)
            self.crop = ",".join(f"{'' if a is None else a}:{'' if b is None else b}"
                                 for a, b in parsed)
        if self.auto_crop is not None:
            self.auto_crop = _finite("auto_crop", self.auto_crop)
            if self.crop is not None:
                raise ParameterError("give crop or auto_crop, not both")
        if (isinstance(self.crop_margin, bool) or not isinstance(self.crop_margin, int | np.integer)
                or self.crop_margin < 0):
            raise ParameterError(f"crop_margin must be a whole number >= 0, not "
                                 f"{self.crop_margin!r}")
        self.crop_margin = int(self.crop_margin)
        if self.crop_margin and self.auto_crop is None:
            raise ParameterError("crop_margin applies to auto_crop only")
        if self.lowpass_sigma is not None:
            self.lowpass_sigma = _positive("lowpass_sigma", self.lowpass_sigma)
        if self.lowpass_units not in ("px", "mm"):
            raise ParameterError(f"lowpass_units must be 'px' or 'mm', not "
                                 f"{self.lowpass_units!r}")
        if self.box is not None and (isinstance(self.box, bool) or self.box not in BOX_SIZES):
            raise ParameterError(f"box must be 3 or 5 voxels, not {self.box!r}")
        if self.window is not None:
            lo, hi = (_finite("window", v) for v in _seq("window", self.window, 2))
            if lo >= hi:
                raise ParameterError(f"window needs lo < hi, not ({lo:g}, {hi:g})")
            self.window = (lo, hi)
        if self.dtype is not None:
            try:
                dt = np.dtype(self.dtype)
            except TypeError:
                dt = None
            if dt is None or dt.kind not in "iuf" or dt.itemsize > 8:
                raise ParameterError(f"dtype must be an integer or float type such as uint16 or "
                                     f"float32, not {self.dtype!r}")
            self.dtype = dt.name
        if not isinstance(self.allow_resample, bool):
            raise ParameterError(f"allow_resample must be true or false, not "
                                 f"{self.allow_resample!r}")
        if self.interpolation is not None:
            self.interpolation = str(self.interpolation).lower()
            if self.interpolation not in INTERPOLATIONS:
                raise ParameterError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}"
                                     f", not {self.interpolation!r}")
        if not isinstance(self.labels, bool):
            raise ParameterError(f"labels must be true or false, not {self.labels!r}")
        if self.labels:
            check_label_params(self, "--labels")
        if self.rescale is not None:
            slope, inter = (_finite("rescale", v) for v in _seq("rescale", self.rescale, 2))
            if slope == 0:
                raise ParameterError("rescale slope must not be 0")
            self.rescale = (slope, inter)
        if self.reorient_band is not None and (
                isinstance(self.reorient_band, bool)
                or not isinstance(self.reorient_band, int | np.integer) or self.reorient_band < 1):
            raise ParameterError(f"reorient_band must be a whole number >= 1, not "
                                 f"{self.reorient_band!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PreprocessParams:
        """From a TOML table (``-`` or ``_`` in keys); unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            name = str(key).replace("-", "_")
            if name not in known:
                raise ParameterError(f"unknown preprocess parameter {key!r} (known: "
                                     f"{', '.join(sorted(known))})")
            kwargs[name] = value
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples as lists), for provenance and TOML."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def check_label_params(params: PreprocessParams, why: str) -> None:
    """Refuse what would invent labels in a label volume (``why`` says why it is one)."""
    if params.interpolation not in (None, "nearest"):
        raise ParameterError(f"a label volume ({why}) is resampled with nearest-neighbour "
                             f"interpolation only, not {params.interpolation}: interpolating "
                             "labels invents labels that are not in the source")
    for name, value in (("lowpass_sigma (--lowpass)", params.lowpass_sigma),
                        ("box (--box)", params.box), ("rescale (--rescale)", params.rescale)):
        if value is not None:
            raise ParameterError(f"{name} cannot be applied to a label volume ({why})")


def _interpolation(params: PreprocessParams, labels: bool, step_in: float,
                   step_out: float) -> str:
    """The interpolation of one resampling stage: the user's, or the default choice."""
    if params.interpolation is not None:
        return params.interpolation
    return default_interpolation(upsampling=step_out < step_in, labels=labels)


def build_pipeline(source: PlaneSource, params: PreprocessParams,
                   scratch_dir: str | Path, resolved: Mapping[str, Any] | None = None
                   ) -> PlaneSource:
    """Chain the stages ``params`` asks for over ``source`` (see the module doc for the
    order). The returned source's provenance records every stage and, under
    ``params["preprocess"]``, all parameters. Auto-crop reads the volume once when the
    pipeline is built; an out-of-core reorientation writes a temporary array under
    ``scratch_dir`` (removed by ``close()``).

    ``resolved`` carries what an earlier build of the same pipeline settled, so that the
    tasks of one ingest (and a resumed one) rebuild it without a pass over the volume:
    ``crop_box`` (the auto-crop's box), ``transpose_path`` (a fixed, shared scratch
    transpose), ``reorient_band`` / ``reorient_stack`` (the memory plan's sizes). None of
    them changes a value of the output."""
    res = dict(resolved or {})
    in_dtype = np.dtype(source.dtype)
    s: PlaneSource = source
    labels = params.labels or bool(getattr(source, "labels", False))
    if labels and not params.labels:
        check_label_params(params, f"{getattr(source, 'description', '') or 'the source'}"
                                   " is a segmentation")

    # 1. NaN / Inf
    if in_dtype.kind == "f":
        if params.nan_to is not None:  # the value must survive to the output dtype
            out = np.dtype(params.dtype) if params.dtype is not None else in_dtype
            fill = params.nan_to
            if params.window is not None:
                fill = min(max(fill, params.window[0]), params.window[1])
            check_fill_value(fill, out, input_name(source))
        s = NanCheck(s, params.nan_to)

    # 1b. rescale of raw values to HU
    if params.rescale is not None:
        if getattr(source, "units", None) is not None:
            raise ParameterError(f"--rescale converts raw values, but these are already in "
                                 f"{source.units} (the reader applied the file's rescale)",
                                 input_name(source))
        s = Rescale(s, params.rescale[0], params.rescale[1], HU)
        in_dtype = np.dtype(s.dtype)

    # 2. z resampling by position
    _, sy, sx = s.geometry.spacing
    iso: float | None = None
    if params.isotropic is True:
        iso = float(min(sy, sx))
    elif params.isotropic is not False:
        iso = float(params.isotropic)
    target_z = iso if iso is not None else (
        params.spacing if isinstance(params.spacing, float) else
        params.spacing[0] if params.spacing is not None else None)
    pos = s.geometry.plane_positions(s.shape[0])
    steps = np.diff(pos)
    if not s.geometry.is_uniform():
        even = len(steps) > 0 and np.allclose(steps, steps.mean(), rtol=1e-3, atol=1e-6)
        if not params.allow_resample and not even:
            raise ParameterError(
                f"planes are unevenly spaced ({steps.min():g} to {steps.max():g} mm apart) and "
                "need resampling by position; allow_resample is off")
        if even and target_z is None:  # evenly spaced, but not at spacing[0]: keep them
            target_z = float(pos[-1] - pos[0]) / (len(pos) - 1)
        step_out = target_z if target_z is not None else float(steps.min())
        s = ZResample(s, target_z, reason="positions disagree with spacing" if even
                      else "non-uniform",
                      interpolation=_interpolation(params, labels, float(steps.min()),
                                                   step_out))
    elif target_z is not None and not math.isclose(target_z, s.geometry.spacing[0],
                                                   rel_tol=_REL):
        s = ZResample(s, target_z, reason="isotropic" if iso is not None else "requested",
                      interpolation=_interpolation(params, labels, s.geometry.spacing[0],
                                                   target_z))

    # 3. in-plane resampling
    g = s.geometry
    target_yx = ((iso, iso) if iso is not None else
                 params.spacing[1:] if isinstance(params.spacing, tuple) else
                 params.inplane_spacing)
    if target_yx is not None:
        if not all(math.isclose(t, c, rel_tol=_REL)
                   for t, c in zip(target_yx, g.spacing[1:], strict=True)):
            s = InplaneResample(s, spacing=(float(target_yx[0]), float(target_yx[1])),
                                interpolation=_interpolation(params, labels, min(g.spacing[1:]),
                                                             min(target_yx)))
    elif params.size is not None and tuple(params.size) != tuple(s.shape[1:]):
        up = params.size[0] > s.shape[1] or params.size[1] > s.shape[2]
        s = InplaneResample(s, size=params.size,
                            interpolation=_interpolation(params, labels, 1.0,
                                                         0.5 if up else 1.0))

    # 4. reorientation
    plan = None
    label = None
    angle = 0.0
    if params.view is not None:
        plan, angle = plan_for_view(s.geometry, params.view)
        label = params.view
    elif params.axes is not None:
        plan = parse_axes_spec(params.axes)
    notes: list[str] = []
    if plan is not None and not plan.is_identity:
        s = Reorient(s, plan, scratch_dir=scratch_dir,
                     band=res.get("reorient_band") or params.reorient_band, label=label,
                     angle=angle, stack=res.get("reorient_stack"),
                     transpose_path=res.get("transpose_path"))
    elif plan is not None:
        notes.append(f"already in the {label} view: no reorientation" if label
                     else "axes spec z,y,x: no reorientation")

    # 5. crop
    if params.crop is not None:
        s = Crop(s, resolve_box(parse_crop(params.crop), s.shape))
    elif params.auto_crop is not None and res.get("crop_box") is not None:
        (z0, z1), (y0, y1), (x0, x1) = res["crop_box"]
        s = Crop(s, ((z0, z1), (y0, y1), (x0, x1)),
                 {"mode": "auto", "threshold": float(params.auto_crop),
                  "margin": int(params.crop_margin)})
    elif params.auto_crop is not None:
        s = Crop.auto(s, params.auto_crop, params.crop_margin)

    # 6.-7. filters
    if params.lowpass_sigma is not None:
        s = GaussianLowpass(s, params.lowpass_sigma, params.lowpass_units)
    if params.box is not None:
        s = BoxFilter(s, params.box)

    # 8. window
    if params.window is not None:
        s = Window(s, *params.window)

    # 9. output dtype
    out_dtype = np.dtype(params.dtype) if params.dtype is not None else in_dtype
    if np.dtype(s.dtype) != out_dtype:
        s = Cast(s, out_dtype)

    if s is source:
        s = Passthrough(source)
    s.labels = labels  # type: ignore[attr-defined]
    s.provenance.params["preprocess"] = params.to_dict()
    s.provenance.notes.extend(notes)
    return s
