"""A value histogram accumulated plane by plane during ingest."""

from __future__ import annotations

from typing import Any

import numpy as np

#: bins of the stored histogram (integer volumes with a smaller range get one bin per value)
BINS = 256


class Histogram:
    """Exact counts for 8/16-bit integer planes; for other dtypes, a value range is
    tracked while writing and :meth:`add_fixed` fills bins in a second pass."""

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = np.dtype(dtype)
        self.exact = self.dtype.kind in "ui" and self.dtype.itemsize <= 2
        self.offset = -int(np.iinfo(self.dtype).min) if self.exact else 0
        self.counts = np.zeros(1 << (8 * self.dtype.itemsize), np.int64) if self.exact else None
        self.lo = np.inf
        self.hi = -np.inf
        self.edges: np.ndarray | None = None
        self.binned: np.ndarray | None = None

    def add(self, plane: np.ndarray) -> None:
        """Count one plane (exact dtypes) and widen the value range."""
        if plane.size == 0:
            return
        self.lo = min(self.lo, float(plane.min()))
        self.hi = max(self.hi, float(plane.max()))
        if self.exact:
            idx = plane.ravel().astype(np.int64) + self.offset if self.offset else plane.ravel()
            self.counts += np.bincount(idx, minlength=self.counts.size)

    def merge(self, other: Histogram) -> None:
        """Add the counts and range of ``other`` (a histogram of other planes)."""
        self.lo = min(self.lo, other.lo)
        self.hi = max(self.hi, other.hi)
        if self.exact and other.counts is not None:
            self.counts += other.counts

    def to_parts(self) -> dict[str, np.ndarray]:
        """Compact arrays (range, non-zero counts) to save a task's part; see :meth:`from_parts`."""
        out = {"range": np.array([self.lo, self.hi], np.float64)}
        if self.exact:
            nz = np.flatnonzero(self.counts)
            out.update(bins=nz.astype(np.int64), counts=self.counts[nz])
        return out

    @classmethod
    def from_parts(cls, dtype: np.dtype, parts: dict[str, np.ndarray]) -> Histogram:
        h = cls(dtype)
        h.lo, h.hi = (float(v) for v in parts["range"])
        if h.exact:
            h.counts[parts["bins"]] = parts["counts"]
        return h

    @property
    def needs_second_pass(self) -> bool:
        return not self.exact

    def start_fixed(self) -> None:
        """Fix the bin edges from the range seen, before :meth:`add_fixed` passes."""
        lo, hi = (self.lo, self.hi) if np.isfinite(self.lo) else (0.0, 1.0)
        if hi <= lo:
            hi = lo + 1.0
        self.edges = np.linspace(lo, hi, BINS + 1)
        self.binned = np.zeros(BINS, np.int64)

    def add_fixed(self, plane: np.ndarray) -> None:
        assert self.edges is not None and self.binned is not None
        self.binned += np.histogram(plane, bins=self.edges)[0]

    def to_attrs(self) -> dict[str, Any]:
        """``{"edges": [...], "counts": [...]}`` with at most :data:`BINS` bins."""
        if self.exact:
            lo, hi = int(self.lo), int(self.hi)
            counts = self.counts[lo + self.offset: hi + self.offset + 1]
            nvals = hi - lo + 1
            if nvals <= BINS:
                return {"edges": [lo + i - 0.5 for i in range(nvals + 1)],
                        "counts": [int(c) for c in counts]}
            edges = np.linspace(lo, hi + 1, BINS + 1)
            bin_of = ((np.arange(nvals) * BINS) // nvals).astype(np.int64)
            binned = np.bincount(bin_of, weights=counts, minlength=BINS).astype(np.int64)
            return {"edges": [float(e) for e in edges], "counts": [int(c) for c in binned]}
        if self.binned is None:
            self.start_fixed()
        return {"edges": [float(e) for e in self.edges], "counts": [int(c) for c in self.binned]}


def stored_counts(attrs: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``(edges, counts)`` of a stored histogram attribute (:meth:`Histogram.to_attrs`), or
    ``None`` when there is none or it holds no counts."""
    if not isinstance(attrs, dict):
        return None
    try:
        edges = np.asarray(attrs["edges"], np.float64)
        counts = np.asarray(attrs["counts"], np.float64)
    except (KeyError, TypeError, ValueError):
        return None
    if edges.ndim != 1 or counts.shape != (edges.size - 1,) or not np.isfinite(edges).all():
        return None
    counts = np.clip(np.nan_to_num(counts), 0.0, None)
    return (edges, counts) if counts.sum() > 0 else None


def percentile_values(edges: np.ndarray, counts: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """The values at percentiles ``qs`` (0 … 100) of a binned histogram: the cumulative
    distribution, linear within each bin, inverted (``np.interp`` of the fraction
    ``q/100`` on the cumulative fractions at the bin edges)."""
    cdf = np.concatenate([[0.0], np.cumsum(counts)]) / counts.sum()
    # bins without counts make flat runs of the cdf: interp takes their left edge
    keep = np.concatenate([[True], np.diff(cdf) > 0])
    return np.interp(np.asarray(qs, np.float64) / 100.0, cdf[keep], edges[keep])
