"""The opacity correction ``α_s = 1 − (1 − α)^e`` in a form LLVM vectorises.

The sweeps composite samples ``ℓ = (sz/S)·path`` mm apart, so a voxel's opacity ``α``
(defined for a step of one plane spacing) becomes ``α_s = 1 − (1 − α)^e`` with
``e = path/S`` (SPEC §5; Max, "Optical models for direct volume rendering", IEEE TVCG
1(2), 1995, eq. 4). Computed as ``1 − exp(e·log(1 − α))`` with libm's ``exp`` and
``log`` this took about a quarter of the HPO kernel's time (docs/perf-notes.md): two
scalar library calls per composited sample, which also stop a loop over samples from
being vectorised. Here ``log`` and ``exp`` are written out as branch-free arithmetic on
the bits of the float, the argument reductions and minimax polynomials of fdlibm's
``e_log.c`` and ``e_exp.c`` (Sun Microsystems, 1993; both within 1 ulp), restricted to
the arguments that occur (``0 < 1 − α ≤ 1``, ``e·log(1 − α) ≤ 0``), so that a loop of
:func:`corrected_opacity` over a row's samples compiles to SIMD instructions. The result
differs from libm's in the last bit of a float64 at most for a few arguments, far below
the float32 rounding of the rendering state (``tests/test_opacity_correction.py``).
"""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

# fdlibm e_log.c: ln 2 in two parts, and the minimax polynomial of
# R(s) = log(1 + f) − 2s + ... in s² (s = f / (2 + f), |s| ≤ 0.1716), error < 2^-58.45
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
# fdlibm e_exp.c: 1/ln 2 and the minimax polynomial of r·(e^r + 1)/(e^r − 1) on
# |r| ≤ ln2 / 2, error < 2^-59
_INV_LN2 = 1.44269504088896338700e+00
_P1 = 1.66666666666666019037e-01
_P2 = -2.77777777770155933842e-03
_P3 = 6.61375632143793436117e-05
_P4 = -1.65339022054652515390e-06
_P5 = 4.13813679705723846039e-08
# the exponent bits of sqrt(2)/2 = 0x3fe6a09e667f3bcd: mantissas are reduced to
# [sqrt(2)/2, sqrt(2)) around 1
_SQRT_HALF_BITS = 0x3FE6A09E00000000
_ONE_BITS = 0x3FF0000000000000
_MANTISSA = 0x000FFFFFFFFFFFFF
_TINY = 2.0 ** -60  # 1 − α ≥ 2^-53 for α < 1; the floor keeps α ≥ 1 in range


@intrinsic
def _bits_of(typingctx, x):  # noqa: ANN001, ANN202, ARG001
    """The IEEE 754 bits of a float64, as an int64 (a bit cast, no conversion)."""
    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202, ARG001
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _float_of(typingctx, bits):  # noqa: ANN001, ANN202, ARG001
    """The float64 whose IEEE 754 bits are ``bits`` (int64)."""
    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202, ARG001
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


@njit(cache=True, inline="always")
def log_unit(x: float) -> float:
    """``log x`` for a normal float ``0 < x ≤ 1`` (fdlibm ``e_log.c``, without branches).

    ``x = 2^k·(1 + f)`` with ``sqrt(2)/2 ≤ 1 + f < sqrt(2)``, ``s = f/(2 + f)``:
    ``log x = k·ln2 + f − f²/2 + s·(f²/2 + R(s))``.
    """
    bits = _bits_of(x) + (_ONE_BITS - _SQRT_HALF_BITS)
    k = (bits >> 52) - 1023
    f = _float_of((bits & _MANTISSA) + _SQRT_HALF_BITS) - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = (z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
         + w * (_LG2 + w * (_LG4 + w * _LG6)))
    hfsq = 0.5 * f * f
    dk = float(k)
    return dk * _LN2_HI - ((hfsq - (s * (hfsq + r) + dk * _LN2_LO)) - f)


@njit(cache=True, inline="always")
def exp_nonpositive(t: float) -> float:
    """``e^t`` for ``−700 ≤ t ≤ 0`` (fdlibm ``e_exp.c``, without branches).

    ``t = k·ln2 + r`` with ``|r| ≤ ln2/2``; ``e^r = 1 + 2r/(2 − c)`` with
    ``c = r − r²·P(r²)``; ``e^t = 2^k·e^r`` by adding ``k`` to the exponent bits.
    """
    kf = float(int(t * _INV_LN2 - 0.5))  # round to nearest: t·(1/ln2) ≤ 0
    hi = t - kf * _LN2_HI
    lo = kf * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_P1 + rr * (_P2 + rr * (_P3 + rr * (_P4 + rr * _P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    return _float_of(_bits_of(y) + (int(kf) << 52))


@njit(cache=True, inline="always")
def corrected_opacity(alpha: float, expo: float) -> float:
    """``α_s = 1 − (1 − α)^expo`` for ``0 ≤ α``, 1 where ``α ≥ 1`` (SPEC §5)."""
    x = max(1.0 - alpha, _TINY)
    out = 1.0 - exp_nonpositive(expo * log_unit(x))
    return 1.0 if alpha >= 1.0 else out
