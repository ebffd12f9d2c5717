"""Slice-position checks: duplicates, missing slices, non-uniform spacing."""

from __future__ import annotations

import numpy as np
import pytest

from holostream.errors import InputError
from holostream.store.positions import check_positions


def test_uniform_passes_silently() -> None:
    assert check_positions(np.arange(10) * 2.5, "here", allow_gaps=False) is None
    assert check_positions([4.0], "here", allow_gaps=False) is None
    assert check_positions([], "here", allow_gaps=False) is None


def test_order_does_not_matter() -> None:
    assert check_positions([3.0, 0.0, 2.0, 1.0], "here", allow_gaps=False) is None


def test_small_rounding_jitter_is_uniform() -> None:
    pos = np.arange(20) * 0.625 + np.array([0, 1e-4, -1e-4, 2e-4] * 5)
    assert check_positions(pos, "here", allow_gaps=False) is None


def test_duplicate_names_the_position_and_slices() -> None:
    with pytest.raises(InputError) as err:
        check_positions([0.0, 1.0, 1.0, 2.0], "/scans/a", allow_gaps=True,
                        labels=["a", "b", "c", "d"])
    msg = str(err.value)
    assert msg.startswith("/scans/a:")
    assert "same position 1 mm" in msg and "(b, c)" in msg


def test_missing_slice_names_the_positions() -> None:
    pos = [-3.0, -1.0, 1.0, 5.0, 7.0]  # 3 is missing
    with pytest.raises(InputError) as err:
        check_positions(pos, "/scans/a", allow_gaps=False)
    msg = str(err.value)
    assert "missing slice(s) between positions 1 and 5 mm" in msg
    assert "--allow-gaps" in msg


def test_missing_slices_accepted_with_allow_gaps() -> None:
    pos = [0.0, 2.0, 4.0, 10.0, 12.0, 14.0]  # two slices missing at 6 and 8
    note = check_positions(pos, "here", allow_gaps=True)
    assert note is not None and "between positions 4 and 10 mm" in note


def test_several_gaps_are_counted() -> None:
    pos = [0, 1, 2, 4, 5, 6, 9, 10]
    with pytest.raises(InputError, match=r"between positions 2 and 4 mm.*1 more gap"):
        check_positions(pos, "here", allow_gaps=False)


def test_non_uniform_spacing_is_valid() -> None:
    # the thesis's skull: slices 3 to 10 mm apart
    pos = np.cumsum([0, 3, 4, 5, 7, 10, 8, 3.5, 6.5, 10, 9, 4, 3])
    note = check_positions(pos, "here", allow_gaps=False)
    assert note is not None and "non-uniform" in note and "3 to 10 mm" in note


def test_mostly_doubled_steps_are_non_uniform_not_gaps() -> None:
    # a gap is the exception to a spacing; here 2 mm steps are the rule
    assert "non-uniform" in str(check_positions([0, 1, 3, 5, 7, 9], "here", allow_gaps=False))


def test_not_finite_is_refused() -> None:
    with pytest.raises(InputError, match="finite"):
        check_positions([0.0, float("nan")], "here", allow_gaps=False)
