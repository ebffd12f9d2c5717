"""The classify passes' fused kernels (plain numba, no storage): the opacity (gradient
magnitude, lookup-table mapping, Levoy's gradient factor and the clamp in one pass over a
plane) and the magnitudes the g_ref histogram counts (those of voxels with ``α_tf > 0``).

For a voxel with gradient ``(gx, gy, gz)`` (float32, value per mm), data value ``d`` and
the transfer function's table ``α_tf`` (SPEC §3; Levoy 1988)::

    |∇d| = sqrt(gx² + gy² + gz²)
    α    = clamp(min(1, |∇d| / g_ref) · α_tf(d), 0, 1)

in float32, operation for operation as :func:`~holostream.raycast.gradient.magnitude`
and :func:`~holostream.raycast.transfer.opacity_plane` compute them with numpy, so the
results are the same bits (``tests/test_classify_paths.py`` compares them); they only
save the temporary planes. Only integer data of up to 16 bits have a table; other
data take the numpy path.
"""

from __future__ import annotations

import numba
import numpy as np

from holostream.raycast.transfer import TransferFunction


@numba.njit(cache=True, nogil=True)
def _opacity_kernel(grad, values, lut, offset, inv, g_ref, out):  # noqa: ANN001
    """``out[j, i] = clamp(min(1, |grad[j, i]| / g_ref) · lut[values[j, i] − offset])``;
    ``inv`` False: no gradient factor (``g_ref`` None)."""
    ny, nx = out.shape
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for j in range(ny):
        for i in range(nx):
            a = lut[np.int64(values[j, i]) - offset]
            if inv:
                gx, gy, gz = grad[j, i, 0], grad[j, i, 1], grad[j, i, 2]
                s = np.sqrt(gx * gx + gy * gy + gz * gz) / g_ref
                if s > one:  # np.minimum: NaN stays NaN
                    s = one
                a = s * a
            if a > one:  # np.clip: NaN and -0.0 stay, below zero becomes +0.0
                a = one
            elif a < zero:
                a = zero
            out[j, i] = a


def has_table(values: np.ndarray, tf: object) -> bool:
    """Whether data of this dtype map through ``tf``'s lookup table: integers of ≤ 16 bits
    and a :class:`~holostream.raycast.transfer.TransferFunction` (a label table maps
    labels through its own lookup, :mod:`holostream.raycast.labels`)."""
    return isinstance(tf, TransferFunction) and values.dtype.kind in "ui" and \
        values.dtype.itemsize <= 2


def opacity_from_gradient(values: np.ndarray, grad: np.ndarray, tf: TransferFunction,
                          g_ref: float | None) -> np.ndarray:
    """The opacity plane ``(Y, X)`` float32 of data ``values`` (integers of ≤ 16 bits, see
    :func:`has_table`) and their gradients ``grad`` ``(Y, X, 3)`` float32: equal bit for
    bit to ``opacity_plane(values, magnitude(grad), tf, g_ref)``."""
    lut = tf.lookup_table(values.dtype)
    offset = int(np.iinfo(values.dtype).min) if values.dtype.kind == "i" else 0
    out = np.empty(values.shape, np.float32)
    g = np.ascontiguousarray(grad, dtype=np.float32)
    _opacity_kernel(g, values, lut, offset, g_ref is not None,
                    np.float32(1.0 if g_ref is None else g_ref), out)
    return out


@numba.njit(cache=True, nogil=True)
def _mapped_kernel(grad, values, lut, offset, out):  # noqa: ANN001
    """``|grad|`` of the voxels whose ``lut[value − offset] > 0``, into ``out`` in C order;
    returns how many."""
    n = 0
    planes, ny, nx = values.shape
    for k in range(planes):
        for j in range(ny):
            for i in range(nx):
                if lut[np.int64(values[k, j, i]) - offset] > 0:
                    gx, gy, gz = grad[k, j, i, 0], grad[k, j, i, 1], grad[k, j, i, 2]
                    out[n] = np.sqrt(gx * gx + gy * gy + gz * gz)
                    n += 1
    return n


def mapped_magnitudes(values: np.ndarray, grad: np.ndarray,
                      tf: TransferFunction) -> np.ndarray:
    """``|∇d|`` (float32) of the voxels of ``values`` (P, Y, X) with ``α_tf > 0``, from
    their gradients ``grad`` (P, Y, X, 3): ``magnitude(grad)[tf(values) > 0]``, the same
    values in the same order, without the magnitude and mask planes."""
    lut = tf.lookup_table(values.dtype)
    offset = int(np.iinfo(values.dtype).min) if values.dtype.kind == "i" else 0
    out = np.empty(values.size, np.float32)
    n = _mapped_kernel(np.ascontiguousarray(grad, dtype=np.float32), values, lut, offset, out)
    return out[:n]
