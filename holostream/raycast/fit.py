"""Whether a mapping fits a store, decided before a classify pass: the value units
(a mapping in HU on a store in HU only), percentile breakpoints resolved against the
store's histogram, and the share of voxels the mapping gives opacity, read off that
same histogram (no pass over the data).

- :func:`fit_mapping`: the one check ``classify`` runs (refusal, resolution, finding);
- :func:`mapped_fraction`: ``Σ counts·[α_tf > 0] / Σ counts`` over the stored bins;
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from holostream.errors import ParameterError
from holostream.params import ClassifyParams
from holostream.raycast.transfer import TransferFunction
from holostream.store.histogram import percentile_values, stored_counts
from holostream.store.units import describe_units, value_units

#: below this share of voxels with mapped opacity, the picture is (almost) empty
NEARLY_EMPTY = 0.001
#: above this share, (almost) everything is opaque
NEARLY_FULL = 0.95
#: sample points per histogram bin for :func:`mapped_fraction`
_SAMPLES = 16


@dataclass(frozen=True)
class MappingFit:
    """What :func:`fit_mapping` found: the parameters to classify with (percentiles
    resolved), the percentile text they came from, the share of voxels with mapped
    opacity (``None`` without a histogram) and a one-line finding (or ``None``)."""

    params: ClassifyParams
    percentiles: str | None
    mapped: float | None
    finding: str | None


def unit_hint(units: str | None) -> str:
    """How to get a store into ``units`` (the refusal's second half)."""
    if units == "HU":
        return ("ingest a CT with its rescale applied (DICOM does), or convert raw values: "
                "holostream ingest SRC OUT --rescale SLOPE,INTERCEPT, e.g. --rescale 1,-1024 "
                "for a CT stored with an offset of 1024")
    return f"ingest data whose values are in {units}"


def check_units(params: ClassifyParams, store: Any) -> None:
    """Refuse a mapping in units (``[classify] units``) on a store not in those units."""
    if params.units is None or not isinstance(params.tf, TransferFunction):
        return
    have = value_units(store)
    if have != params.units:
        raise ParameterError(f"the mapping is in {describe_units(params.units)} but the "
                             f"store's values are {describe_units(have)}; "
                             f"{unit_hint(params.units)}", getattr(store, "path", None))


def resolve_percentiles(tf: TransferFunction, edges: np.ndarray, counts: np.ndarray
                        ) -> TransferFunction:
    """``tf`` with its percentile breakpoints replaced by the values at those percentiles
    of the histogram ``(edges, counts)``. Equal values (a histogram peak spanning several
    percentiles) are spread by a millionth of the value range so the breakpoints still
    increase."""
    values = percentile_values(edges, counts, np.array([q for q, _ in tf.points]))
    step = max(float(edges[-1] - edges[0]), 1.0) * 1e-6
    for i in range(1, values.size):
        values[i] = max(values[i], values[i - 1] + step)
    return TransferFunction(tuple((float(v), a) for v, (_, a) in zip(values, tf.points,
                                                                         strict=True)),
                            tf.colors)


def mapped_fraction(tf: TransferFunction, edges: np.ndarray, counts: np.ndarray) -> float:
    """The share of voxels with ``α_tf > 0``: each bin's counts weighted by the share of
    :data:`_SAMPLES` evenly spaced points in it where the mapping is non-zero."""
    lo, hi = edges[:-1], edges[1:]
    t = (np.arange(_SAMPLES) + 0.5) / _SAMPLES
    points = lo[:, None] + (hi - lo)[:, None] * t[None, :]
    share = (tf(points.ravel()).reshape(points.shape) > 0).mean(axis=1)
    return float((share * counts).sum() / counts.sum())


def fit_mapping(params: ClassifyParams, store: Any) -> MappingFit:
    """Check ``params`` against ``store`` before classifying: refuse a mapping in units
    the store is not in (:func:`check_units`), resolve percentile breakpoints against the
    stored histogram, and report a mapping that gives opacity to under
    :data:`NEARLY_EMPTY` or over :data:`NEARLY_FULL` of the voxels, with the store's value
    range and the breakpoints."""
    tf = params.tf
    if not isinstance(tf, TransferFunction):  # a label table: nothing to fit
        return MappingFit(params, None, None, None)
    check_units(params, store)
    hist = stored_counts(dict(store.attrs).get("histogram"))
    percentiles = None
    if tf.percentiles:
        if hist is None:
            raise ParameterError(f"the mapping {tf.text()} is in percentiles of the value "
                                 "histogram, but the store records none (re-ingest it)",
                                 getattr(store, "path", None))
        percentiles = tf.text()
        tf = resolve_percentiles(tf, *hist)
        params = dataclasses.replace(params, tf=tf)
    if hist is None:
        return MappingFit(params, percentiles, None, None)
    mapped = mapped_fraction(tf, *hist)
    finding = None
    if mapped < NEARLY_EMPTY or mapped > NEARLY_FULL:
        what = "(almost) nothing" if mapped < NEARLY_EMPTY else "(almost) everything"
        units = value_units(store)
        lo, hi = hist[0][0], hist[0][-1]
        rng = dict(store.attrs).get("value_range") or [lo, hi]
        source = f" (from {percentiles})" if percentiles else ""
        finding = (f"the mapping {tf.text()}{source} leaves {what} opaque: "
                   f"{100 * mapped:.3g} % of voxels get opacity; the store's values are "
                   f"{float(rng[0]):g} .. {float(rng[1]):g}"
                   f"{' ' + units if units else ' (raw)'}")
    return MappingFit(params, percentiles, mapped, finding)

