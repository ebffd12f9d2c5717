"""The vectorisable opacity correction against libm (numpy's ``log`` and ``exp``)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from holostream.raycast.opacity_correction import corrected_opacity, exp_nonpositive, log_unit


@njit(error_model="numpy")
def _each(values: np.ndarray, expo: float, which: int) -> np.ndarray:
    """A loop LLVM vectorises, as in the sweeps: ``corrected_opacity(v, expo)``
    (``which`` 0), ``log_unit(v)`` (1) or ``exp_nonpositive(v)`` (2) of every value."""
    out = np.empty_like(values)
    for i in range(values.size):
        v = values[i]
        out[i] = (corrected_opacity(v, expo) if which == 0 else
                  log_unit(v) if which == 1 else exp_nonpositive(v))
    return out


def _corrected(alpha: np.ndarray, expo: float) -> np.ndarray:
    return _each(alpha, expo, 0)


def _logs(x: np.ndarray) -> np.ndarray:
    return _each(x, 0.0, 1)


def _exps(t: np.ndarray) -> np.ndarray:
    return _each(t, 0.0, 2)


def _alphas() -> np.ndarray:
    rng = np.random.default_rng(16)
    return np.concatenate([
        rng.random(200_000),  # opacities as classified
        10.0 ** rng.uniform(-12, 0, 100_000),  # faint samples
        1.0 - 10.0 ** rng.uniform(-16, -1, 100_000),  # nearly opaque ones
        [0.0, 2.0 ** -53, 0.5, np.nextafter(1.0, 0.0), 1.0, 1.5],
    ])


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.spacing(np.abs(want))


def test_log_within_one_ulp_of_libm() -> None:
    a = _alphas()
    x = 1.0 - a[a < 1.0]
    assert x.min() > 0 and x.size > 400_000
    assert _ulps(_logs(x), np.log(x)).max() <= 1.0
    assert _logs(np.array([1.0, 0.5, 0.25]))[0] == 0.0
    assert np.array_equal(_logs(np.array([0.5, 0.25])), np.log([0.5, 0.25]))


def test_exp_within_one_ulp_of_libm() -> None:
    t = -np.random.default_rng(3).uniform(0.0, 700.0, 400_000)
    t = np.concatenate([t, -np.random.default_rng(4).uniform(0.0, 1e-6, 10_000), [0.0, -700.0]])
    assert _ulps(_exps(t), np.exp(t)).max() <= 1.0
    assert _exps(np.array([0.0]))[0] == 1.0


@pytest.mark.parametrize("expo", [0.25, 0.5, 0.5123, 1.0, 1.4142, 2.5])
def test_corrected_opacity_matches_libm_to_the_last_bits(expo: float) -> None:
    """``1 − (1 − α)^e`` as libm's ``1 − exp(e·log(1 − α))``: both round ``1 − α`` and
    ``(1 − α)^e`` near 1, so they agree to a few units of 2^-53 absolute, not relative to
    a faint ``α_s`` (which neither formula has more exactly)."""
    a = _alphas()
    got = _corrected(a, expo)
    with np.errstate(divide="ignore", invalid="ignore"):
        want = np.where(a >= 1.0, 1.0, 1.0 - np.exp(expo * np.log(1.0 - a)))
    assert np.abs(got - want).max() <= 2.0 ** -51
    assert np.mean(got == want) > 0.9  # mostly the same float64
    assert got[a == 0.0].max() == 0.0 and np.all(got[a >= 1.0] == 1.0)
    assert np.all((got >= 0.0) & (got <= 1.0))
    # against exact arithmetic (expm1/log1p): within the same rounding of 1 − α
    exact = -np.expm1(expo * np.log1p(-a[a < 1.0]))
    assert np.abs(got[a < 1.0] - exact).max() <= 2.0 ** -51 * max(1.0, expo)
