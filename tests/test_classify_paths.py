"""The classify pass's fast paths give the bits of the plain ones: the fused opacity
kernel against numpy, the shared data-plane cache against direct reads, plane writes
against zarr's own empty-chunk handling, occupancy from the slab markers."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
import zarr

from holostream.params import ClassifyParams
from holostream.raycast import derive
from holostream.raycast.gradient import gradient_volume, magnitude
from holostream.raycast.labels import LabelTable
from holostream.raycast.opacity_kernel import has_table, mapped_magnitudes, opacity_from_gradient
from holostream.raycast.transfer import (
    TransferFunction,
    gmag_histogram,
    occupancy_rows,
    opacity_plane,
)
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import blosc, open_volume


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(f"u{a.dtype.itemsize}")


@pytest.mark.parametrize("dtype", [np.uint16, np.uint8, np.int16, np.int8])
@pytest.mark.parametrize("g_ref", [None, 37.5, 1e-3])
def test_fused_opacity_equals_numpy_bit_for_bit(dtype, g_ref) -> None:
    rng = np.random.default_rng(3)
    info = np.iinfo(dtype)
    values = rng.integers(info.min, info.max, size=(64, 70), endpoint=True).astype(dtype)
    vol = np.stack([values, values[::-1], np.roll(values, 3, axis=1)]).astype(np.float32)
    grad = gradient_volume(vol, (1.3, 0.7, 0.9))[1]
    grad[:5] = 0.0  # no gradient: the factor is 0
    lo, hi = float(info.min), float(info.max)
    # breakpoints with opacity 1 (the clamp), a "-0" opacity (np.clip keeps -0.0)
    at = [lo + (hi - lo) * f for f in (0.3, 0.5, 0.6, 0.8)]
    tf = TransferFunction.parse(f"{lo}:0,{at[0]}:-0,{at[1]}:1,{at[2]}:1,{at[3]}:0.4,{hi}:0")
    assert has_table(values, tf)
    got = opacity_from_gradient(values, grad, tf, g_ref)
    want = opacity_plane(values, magnitude(grad), tf, g_ref)
    assert got.dtype == want.dtype == np.float32
    assert np.array_equal(_bits(got), _bits(want))
    assert (got == 1).any() and (got == 0).any() and ((got > 0) & (got < 1)).any()


def test_float_data_and_label_tables_have_no_table() -> None:
    tf = TransferFunction.parse("0:0,100:1")
    assert not has_table(np.zeros((2, 2), np.float32), tf)
    assert not has_table(np.zeros((2, 2), np.uint32), tf)
    labels = LabelTable.from_mapping({"1": {"opacity": 1.0, "colour": [1.0, 0.0, 0.0]}})
    assert not has_table(np.zeros((2, 2), np.uint8), labels)  # labels map by their own lookup


def _volume_store(tmp_path: Path, nz: int = 20) -> Path:
    rng = np.random.default_rng(5)
    vol = rng.integers(0, 4000, size=(nz, 9, 11)).astype(np.uint16)
    path = tmp_path / "v.zarr"
    write_volume(ArraySource(vol, Geometry(spacing=(1.0, 1.0, 1.0))), path, progress=False)
    return path


def test_plane_cache_reads_what_zarr_reads(tmp_path: Path) -> None:
    path = str(_volume_store(tmp_path))
    data = zarr.open_array(f"{path}/data", mode="r")
    want = np.asarray(data[:])
    plane = want[0].nbytes
    cache = derive.PlaneCache(limit=5 * plane)  # evicts: at most 5 planes kept
    rng = np.random.default_rng(0)
    windows = [(k, k + 3) for k in range(0, 18)] + \
        [tuple(sorted(rng.integers(0, 21, 2))) for _ in range(40)]
    for a, b in windows:
        got = cache.read(data, f"{path}/data", a, b)
        assert np.array_equal(got, want[a:b])
        assert cache._bytes <= cache.limit
    errors: list[BaseException] = []

    def reader(offset: int) -> None:
        try:
            for k in range(offset, 18, 2):
                assert np.array_equal(cache.read(data, f"{path}/data", k, k + 3),
                                      want[k:k + 3])
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    cache.clear()
    threads = [threading.Thread(target=reader, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


def test_plane_cache_sees_new_data(tmp_path: Path) -> None:
    """A rewritten data array (new metadata) is not served from the cache."""
    path = str(_volume_store(tmp_path))
    cache = derive.PlaneCache()
    data = zarr.open_array(f"{path}/data", mode="r")
    first = cache.read(data, f"{path}/data", 0, 3)
    new = zarr.create_array(f"{path}/data", shape=data.shape, chunks=data.chunks,
                            dtype=data.dtype, overwrite=True)
    new[:] = 7
    assert np.array_equal(cache.read(new, f"{path}/data", 0, 3), np.full_like(first, 7))


def _chunk_files(path: Path) -> list[str]:
    return sorted(p.relative_to(path).as_posix() for p in path.rglob("*")
                  if p.is_file() and p.name != "zarr.json")


def test_plane_writes_match_zarrs_empty_chunk_handling(tmp_path: Path) -> None:
    planes = np.ones((5, 4, 6, 3), np.float32)
    planes[1] = 0.0  # an empty plane: no chunk, as zarr leaves it
    planes[3] = -0.0  # -0.0 is not the fill value's bits: zarr writes it
    planes[4, 2, 1, 0] = 0.0
    ours, plain = tmp_path / "ours", tmp_path / "plain"
    for where in (ours, plain):
        zarr.create_array(where, shape=planes.shape, chunks=(1, 4, 6, 3), dtype="float32",
                          compressors=blosc("lz4", 4), fill_value=0)
    derive._write_planes(str(ours), 0, planes)
    arr = zarr.open_array(plain, mode="r+")
    for k in range(len(planes)):
        arr[k] = planes[k]
    assert _chunk_files(ours) == _chunk_files(plain)
    assert "c/1/0/0/0" not in _chunk_files(ours) and "c/3/0/0/0" in _chunk_files(ours)
    got = np.asarray(zarr.open_array(ours, mode="r")[:])
    assert np.array_equal(_bits(got), _bits(np.asarray(arr[:])))


def test_occupancy_from_markers_and_from_an_older_pass(tmp_path: Path) -> None:
    """Slabs whose markers carry occupancy and plane maxima, and slabs an earlier version
    marked without them (it wrote the arrays itself), make the same arrays."""
    path = _volume_store(tmp_path, nz=10)
    store = open_volume(path, mode="r+")
    rng = np.random.default_rng(1)
    ops = np.where(rng.random((10, 9, 11)) < 0.3, rng.random((10, 9, 11)), 0).astype(np.float32)
    ops[4] = 0.0
    occ = np.stack([occupancy_rows(p) for p in ops])
    pmax = ops.reshape(10, -1).max(axis=1)
    arrays = {"occupancy": store.group.create_array("occ", shape=(10, 9, 2), chunks=(4, 9, 2),
                                                    dtype="int32", fill_value=-1),
              "plane_max": store.group.create_array("pmax", shape=(10,), chunks=(4,),
                                                    dtype="float32")}
    marker = tmp_path / "markers"
    slabs = [(0, 3), (3, 6), (6, 9), (9, 10)]
    for k0, k1 in slabs:
        if k0 == 3:  # an older pass's slab: values in the arrays, a plain marker
            arrays["occupancy"][k0:k1] = occ[k0:k1]
            arrays["plane_max"][k0:k1] = pmax[k0:k1]
            derive.mark_done(marker, str(k0))
        else:
            derive.mark_done(marker, str(k0), {"occupancy": occ[k0:k1],
                                               "plane_max": pmax[k0:k1]})
    derive._write_summaries(arrays, slabs, str(marker))
    assert np.array_equal(arrays["occupancy"][:], occ)
    assert np.array_equal(arrays["plane_max"][:], pmax)


def test_classified_store_summaries(tmp_path: Path) -> None:
    """Occupancy and plane maxima of a classified store are those of its opacity, in
    chunks of many planes."""
    path = _volume_store(tmp_path, nz=20)
    tf = TransferFunction.parse("0:0,1500:0,2500:1,4000:0.2")
    derive.classify(path, ClassifyParams(tf=tf), progress=False)
    store = open_volume(path)
    ops = store.array("opacity")[:]
    assert np.array_equal(store.array("occupancy")[:],
                          np.stack([occupancy_rows(p) for p in ops]))
    assert np.array_equal(store.array("plane_max")[:], ops.reshape(20, -1).max(axis=1))
    assert store.array("occupancy").chunks[0] == 20


@pytest.mark.parametrize("dtype", [np.uint16, np.int16, np.uint8])
def test_mapped_magnitudes_equal_the_masked_magnitudes(dtype) -> None:
    rng = np.random.default_rng(11)
    info = np.iinfo(dtype)
    values = rng.integers(info.min, info.max, size=(3, 40, 33), endpoint=True).astype(dtype)
    grad = gradient_volume(values.astype(np.float32), (1.0, 0.8, 0.6))
    lo, hi = float(info.min), float(info.max)
    tf = TransferFunction.parse(f"{lo + (hi - lo) * 0.2}:0,{lo + (hi - lo) * 0.6}:1,{hi}:0")
    got = mapped_magnitudes(values, grad, tf)
    want = magnitude(grad)[tf(values) > 0]
    assert 0 < got.size < values.size
    assert np.array_equal(_bits(got), _bits(want))
    assert np.array_equal(derive._histogram(values, grad, tf),
                          gmag_histogram(values, magnitude(grad), tf))
