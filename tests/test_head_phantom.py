"""The demo's analytic CT head (holostream.head_phantom): values in HU that the demo's
preset fits, boundaries smooth enough (band-limited) that renders show neither rings nor
stair-steps, and the anatomy the demo is meant to show (a closed vault, open orbits,
teeth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from holostream.config import fitting_presets
from holostream.head_phantom import AIR, EXTENT, SKULL, TOOTH, HeadPhantom, head_plane
from holostream.pipeline_demo import DEMO_PRESET
from holostream.store.ingest import write_volume
from holostream.store.units import value_units

N = 128  # the demo's size


@pytest.fixture(scope="module")
def head() -> np.ndarray:
    return np.stack([head_plane(k, (N, N, N)) for k in range(N)])


def index(mm: float) -> int:
    """The voxel whose centre is nearest ``mm`` (volume centre at 0)."""
    return int(round((mm + EXTENT / 2) / (EXTENT / N) - 0.5))


def test_a_store_of_it_is_in_hu_and_fits_the_demo_preset(tmp_path: Path) -> None:
    store = write_volume(HeadPhantom((40, 48, 56)), tmp_path / "head.zarr", progress=False)
    assert value_units(store) == "HU" and store.dtype == np.int16
    lo, hi = store.attrs["value_range"]
    assert lo == AIR and hi > 1000
    assert DEMO_PRESET in fitting_presets("HU")


def test_boundaries_are_band_limited(head: np.ndarray) -> None:
    """No step between neighbouring voxels exceeds 0.55 of the air–bone contrast (a sharp
    profile does: the older phantom, holostream.phantom, steps by 0.91 of its own; this
    one by 0.50 at 128³, the smootherstep's 0.47 per voxel of a 2-voxel half-width),
    and the vault's outer surface rises from air to bone over at least four voxels,
    strictly (no flat treads of a stair)."""
    contrast = SKULL - AIR
    for axis in range(3):
        assert np.abs(np.diff(head.astype(np.int32), axis=axis)).max() < 0.55 * contrast
    column = head[index(5.0), :, N // 2].astype(np.int32)  # down through the vertex
    top = int(np.argmax(column > AIR + 5))
    peak = top + int(np.argmax(column[top:top + 12]))
    assert column[peak] > SKULL - 100
    rise = column[top - 1:peak + 1]
    assert peak - top >= 3 and np.all(np.diff(rise) > 0), rise


def test_the_anatomy_is_there(head: np.ndarray) -> None:
    """A closed vault in front of the brain, open orbits (no bone in front of the eyes),
    teeth (enamel values) and a spine below the skull."""
    front = slice(0, N // 2)
    forehead = head[front, index(-45.0), index(0.0)]
    assert forehead.max() > SKULL - 100
    for x in (-31.0, 31.0):
        assert head[front, index(-5.0), index(x)].max() < 600  # through the orbit
    assert (head >= TOOTH - 200).sum() > 50
    assert head[index(20.0), index(78.0), index(0.0)] > 500  # a vertebral body
