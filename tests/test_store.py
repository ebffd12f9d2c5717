"""The volume store: publish only when complete, clear errors, exact planes and metadata."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import zarr

from holostream.errors import StoreError
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry, PlaneSource, Provenance
from holostream.store.volume import VolumeWriter, open_volume


def _vol(shape=(5, 6, 7), dtype=np.uint16, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 4000, size=shape).astype(dtype)


def test_round_trip_planes_bands_and_metadata(tmp_path: Path) -> None:
    vol = _vol()
    geom = Geometry(spacing=(1.5, 0.7, 0.8), origin=(1.0, -2.0, 3.0),
                    axes=((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)))
    store = write_volume(ArraySource(vol, geom, modality="CT"), tmp_path / "v.zarr",
                         progress=False)
    assert store.shape == vol.shape and store.dtype == vol.dtype
    for k in range(vol.shape[0]):
        np.testing.assert_array_equal(store.read_plane(k), vol[k])
    np.testing.assert_array_equal(store.read_band(2, 1, 4), vol[2, 1:4])
    assert store.spacing == (1.5, 0.7, 0.8)
    assert store.geometry.origin == (1.0, -2.0, 3.0)
    assert store.geometry.axes == geom.axes
    assert store.attrs["modality"] == "CT"
    assert store.attrs["value_range"] == [float(vol.min()), float(vol.max())]
    hist = store.attrs["histogram"]
    assert sum(hist["counts"]) == vol.size
    assert store.data.chunks == (1, 6, 7)
    # no temporary folders left beside the store
    assert [p.name for p in tmp_path.iterdir()] == ["v.zarr"]


def test_histogram_exact_for_small_integer_range(tmp_path: Path) -> None:
    vol = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4) % 5
    store = write_volume(ArraySource(vol), tmp_path / "v.zarr", progress=False)
    hist = store.attrs["histogram"]
    assert hist["counts"] == [int((vol == v).sum()) for v in range(5)]
    assert hist["edges"][0] == -0.5 and hist["edges"][-1] == 4.5


def test_histogram_float_volume_second_pass(tmp_path: Path) -> None:
    vol = np.random.default_rng(3).normal(size=(4, 8, 8)).astype(np.float32)
    store = write_volume(ArraySource(vol), tmp_path / "v.zarr", progress=False)
    hist = store.attrs["histogram"]
    counts, _ = np.histogram(vol, bins=np.asarray(hist["edges"]))
    assert hist["counts"] == counts.tolist()


def test_content_key_depends_on_content(tmp_path: Path) -> None:
    a = write_volume(ArraySource(_vol(seed=1)), tmp_path / "a.zarr", progress=False)
    b = write_volume(ArraySource(_vol(seed=1)), tmp_path / "b.zarr", progress=False)
    c = write_volume(ArraySource(_vol(seed=2)), tmp_path / "c.zarr", progress=False)
    assert a.content_key == b.content_key != c.content_key


class _Failing(PlaneSource):
    def __init__(self) -> None:
        self.shape, self.dtype = (4, 3, 3), np.dtype(np.uint8)
        self.geometry, self.provenance = Geometry(spacing=(1, 1, 1)), Provenance("test")

    def read_plane(self, k: int) -> np.ndarray:
        if k == 2:
            raise ValueError("corrupt plane")
        return np.zeros((3, 3), np.uint8)


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    from holostream.errors import InputError

    with pytest.raises(InputError, match="cannot read plane 2"):
        write_volume(_Failing(), tmp_path / "v.zarr", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_missing_planes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="planes were not written"), \
            VolumeWriter(tmp_path / "v.zarr", (3, 2, 2), "uint8", Geometry((1, 1, 1))) as w:
        w.write_plane(0, np.zeros((2, 2), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_existing_output_refused_unless_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "v.zarr"
    write_volume(ArraySource(_vol(seed=1)), out, progress=False)
    with pytest.raises(StoreError, match="exists"):
        write_volume(ArraySource(_vol(seed=2)), out, progress=False)
    store = write_volume(ArraySource(_vol(seed=2)), out, overwrite=True, progress=False)
    np.testing.assert_array_equal(store.read_plane(0), _vol(seed=2)[0])
    # a folder that is not ours is never replaced
    other = tmp_path / "mine"
    other.mkdir()
    (other / "precious.txt").write_text("x")
    with pytest.raises(StoreError, match="not a holostream store"):
        write_volume(ArraySource(_vol()), other, overwrite=True, progress=False)
    assert (other / "precious.txt").exists()


def test_open_errors(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such volume store"):
        open_volume(tmp_path / "absent.zarr")
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(StoreError, match="not a volume store"):
        open_volume(plain)
    foreign = tmp_path / "foreign.zarr"
    zarr.open_group(foreign, mode="w").create_array("data", shape=(2, 2, 2), dtype="u1")
    with pytest.raises(StoreError, match="holostream did not write"):
        open_volume(foreign)
    other = zarr.open_group(tmp_path / "frames.zarr", mode="w")
    other.attrs["holostream"] = {"format": "holostream-frames", "version": 1, "complete": True}
    with pytest.raises(StoreError, match="not a volume store: it is a holostream frames store"):
        open_volume(tmp_path / "frames.zarr")
    # an interrupted write: the marker says incomplete
    store = write_volume(ArraySource(_vol()), tmp_path / "v.zarr", progress=False)
    meta_path = store.path / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["attributes"]["holostream"]["complete"] = False
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="incomplete volume store"):
        open_volume(store.path)


def test_unwritable_output_folder(tmp_path: Path) -> None:
    # /sys refuses new files even to root; a read-only folder does for other users
    ro = Path("/sys") if os.geteuid() == 0 else tmp_path / "ro"
    if ro != Path("/sys"):
        ro.mkdir()
        os.chmod(ro, 0o555)
    with pytest.raises(StoreError, match="not writable"):
        write_volume(ArraySource(_vol()), ro / "v.zarr", progress=False)


def test_output_folder_missing(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="output folder does not exist"):
        write_volume(ArraySource(_vol()), tmp_path / "no" / "v.zarr", progress=False)
