"""The one-step printer's hogel grid (params.HogelGeometry): centres, direction tangents,
validation."""

import math

import numpy as np
import pytest

from holostream.errors import ParameterError
from holostream.params import HogelGeometry


def test_centres_and_tangents_follow_the_formulas():
    h = HogelGeometry(columns=5, rows=3, pitch=0.5, directions=(4, 6), field_of_view=(60, 30))
    x, y = h.centres()
    np.testing.assert_allclose(x, [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(y, [-0.5, 0.0, 0.5])
    tx, ty = h.tangents()
    half = math.tan(math.radians(30))
    np.testing.assert_allclose(tx, half * np.array([-0.75, -0.25, 0.25, 0.75]))
    assert ty.shape == (6,) and ty[0] < 0 < ty[-1]
    np.testing.assert_allclose(ty + ty[::-1], 0.0, atol=1e-15)
    assert h.count == 15 and h.plate_size == (2.5, 1.5)
    assert HogelGeometry.from_dict(h.to_dict()) == h


@pytest.mark.parametrize("values, words", [
    ({"columns": 0}, "hogels.columns"),
    ({"pitch": -1}, "hogels.pitch"),
    ({"directions": [4]}, "hogels.directions"),
    ({"field_of_view": [180, 20]}, "under 180"),
    ({"spacing": 1}, "unknown key"),
])
def test_bad_tables_are_refused_naming_the_key(values, words):
    with pytest.raises(ParameterError, match=words):
        HogelGeometry.from_dict(values)
