"""Gradient and opacity volumes: exact against numpy, chunking-independent, cached,
and safe on bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dask.array as da
import numpy as np
import pytest
from scipy import ndimage

from holostream.errors import ParameterError, StoreError
from holostream.params import ClassifyParams, GradientParams
from holostream.raycast.derive import classify, compute_gradient, gradient_graph, require_classified
from holostream.raycast.gradient import gradient_volume
from holostream.raycast.transfer import TransferFunction
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import open_volume

SPACING = (1.5, 0.7, 0.9)


def _numpy_gradient(vol: np.ndarray, spacing=SPACING) -> np.ndarray:
    gz, gy, gx = np.gradient(vol.astype(np.float64), *spacing)
    return np.stack([gx, gy, gz], axis=-1)


def _store(tmp_path: Path, vol: np.ndarray, spacing=SPACING, name="v.zarr") -> Path:
    path = tmp_path / name
    write_volume(ArraySource(vol, Geometry(spacing=spacing)), path, progress=False)
    return path


@pytest.fixture
def vol() -> np.ndarray:
    rng = np.random.default_rng(7)
    v = ndimage.gaussian_filter(rng.normal(size=(12, 17, 19)), 1.5)
    return np.clip(2000 + 4000 * v, 0, 4095).astype(np.uint16)


def test_central_gradient_matches_numpy_incl_borders(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    assert compute_gradient(path, progress=False)[0]
    got = open_volume(path).array("gradient")[:]
    np.testing.assert_allclose(got, _numpy_gradient(vol), rtol=1e-6, atol=1e-3)


def test_forward_gradient_matches_numpy(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    compute_gradient(path, GradientParams(method="forward"), progress=False)
    got = open_volume(path).array("gradient")[:]
    v = vol.astype(np.float64)
    want = np.empty(got.shape)
    for axis, comp, step in ((2, 0, SPACING[2]), (1, 1, SPACING[1]), (0, 2, SPACING[0])):
        d = np.diff(v, axis=axis)
        d = np.concatenate([d, np.take(d, [-1], axis=axis)], axis=axis)  # backward at end
        want[..., comp] = d / step
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-3)


def test_gradient_of_real_mr_head(tmp_path: Path, shared_data: Path) -> None:
    mr = np.fromfile(shared_data / "mr-head" / "HeadMRVolume.raw", np.uint8).reshape(42, 62, 48)
    path = _store(tmp_path, mr, spacing=(4.0, 4.0, 4.0))
    compute_gradient(path, progress=False)
    got = open_volume(path).array("gradient")[:]
    np.testing.assert_allclose(got, _numpy_gradient(mr, (4.0, 4.0, 4.0)), atol=1e-4)


def test_results_do_not_depend_on_chunking(vol: np.ndarray) -> None:
    params = GradientParams(smooth=3)
    base = gradient_graph(da.from_array(vol, chunks=(1, 17, 19)), SPACING, params).compute()
    for chunks in ((5, 17, 19), (12, 17, 19), (3, 17, 19)):
        other = gradient_graph(da.from_array(vol, chunks=chunks), SPACING, params).compute()
        assert np.array_equal(base, other), chunks
    np.testing.assert_array_equal(base, gradient_volume(vol, SPACING, smooth=3))


def test_smoothed_gradient_is_a_box_filter(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    compute_gradient(path, GradientParams(smooth=5), progress=False)
    got = open_volume(path).array("gradient")[:]
    want = ndimage.uniform_filter(_numpy_gradient(vol), size=(5, 5, 5, 1), mode="nearest")
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-2)


def _numpy_opacity(vol: np.ndarray, tf: TransferFunction, g_ref: float | None,
                   spacing=SPACING) -> np.ndarray:
    g = np.linalg.norm(_numpy_gradient(vol, spacing), axis=-1)
    scale = np.ones_like(g) if g_ref is None else np.minimum(1.0, g / g_ref)
    xs, ys = zip(*tf.points, strict=True)
    a = np.interp(vol.astype(np.float64), xs, ys, left=0.0, right=0.0)
    return np.clip(scale * a, 0, 1)


@pytest.mark.parametrize("scale", ["auto", "off", 150.0])
def test_opacity_matches_numpy(tmp_path: Path, vol: np.ndarray, scale) -> None:
    path = _store(tmp_path, vol)
    tf = TransferFunction.parse("0:0,1800:0,2200:0.7,3000:1,4000:0")
    result = classify(path, ClassifyParams(tf=tf, gradient_scale=scale), progress=False)
    store = open_volume(path)
    got = store.array("opacity")[:]
    if scale == "auto":
        g = np.linalg.norm(_numpy_gradient(vol), axis=-1)
        want_ref = np.percentile(g[tf(vol) > 0], 99.5)
        assert result.g_ref == pytest.approx(want_ref, rel=5e-3)
        assert store.array("opacity").attrs["g_ref"] == result.g_ref
    np.testing.assert_allclose(got, _numpy_opacity(vol, tf, result.g_ref), atol=2e-6)
    occ = store.array("occupancy")[:]
    for k in range(vol.shape[0]):
        for j in range(vol.shape[1]):
            cols = np.flatnonzero(got[k, j] > 0)
            expect = [cols[0], cols[-1]] if cols.size else [-1, -1]
            assert occ[k, j].tolist() == expect
    np.testing.assert_array_equal(store.array("plane_max")[:], got.max(axis=(1, 2)))


def test_opacity_smoothing_is_a_box_filter(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    tf = TransferFunction.parse("0:0,1800:0,2200:0.7,3000:1,4000:0")
    r = classify(path, ClassifyParams(tf=tf, gradient_scale=150.0, smooth_opacity=3),
                 progress=False)
    got = open_volume(path).array("opacity")[:]
    want = ndimage.uniform_filter(_numpy_opacity(vol, tf, r.g_ref), size=3, mode="nearest")
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_binary_cube_is_opaque_only_on_its_faces(tmp_path: Path) -> None:
    vol = np.zeros((16, 16, 16), np.uint8)
    vol[4:12, 4:12, 4:12] = 255
    path = _store(tmp_path, vol, spacing=(1.0, 1.0, 1.0))
    classify(path, ClassifyParams(tf=TransferFunction.parse("binary-cube")), progress=False)
    op = open_volume(path).array("opacity")[:]
    assert op.max() > 0
    assert np.all(op[5:11, 5:11, 5:11] == 0), "interior must be transparent"
    assert np.all(op[vol == 0] == 0), "outside must be transparent"
    face = np.zeros_like(vol, bool)
    face[4:12, 4:12, 4:12] = True
    face[5:11, 5:11, 5:11] = False
    assert np.all(op[face] > 0), "every face voxel carries opacity"


def test_changing_the_mapping_does_not_recompute_the_gradient(tmp_path: Path,
                                                             vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    first = classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,2000:1,4000:1")),
                     progress=False)
    assert first.gradient_computed and first.opacity_computed
    chunk = path / "gradient" / "c" / "0" / "0" / "0" / "0"
    stamp = (chunk.stat().st_mtime_ns, (path / "gradient" / "zarr.json").stat().st_mtime_ns)
    second = classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,2500:1,4000:1")),
                      progress=False)
    assert not second.gradient_computed and second.opacity_computed
    assert stamp == (chunk.stat().st_mtime_ns,
                     (path / "gradient" / "zarr.json").stat().st_mtime_ns)
    again = classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,2500:1,4000:1")),
                     progress=False)
    assert not again.opacity_computed


def test_stale_opacity_is_detected(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    classify(path, progress=False)
    require_classified(path)
    compute_gradient(path, GradientParams(method="forward"), progress=False)
    status = {s.name: s for s in open_volume(path).status()}
    assert status["gradient"].current
    assert not status["opacity"].current and "gradient changed" in status["opacity"].reason
    assert not status["occupancy"].current
    with pytest.raises(StoreError, match="stale"):
        require_classified(path)
    # classify now rebuilds it against the new gradient
    classify(path, progress=False)
    require_classified(path)


@pytest.mark.parametrize("text, message", [
    ("0:0,1300:1,1200:0", "must increase"),
    ("0:0,1200:1.5", "outside \\[0, 1\\]"),
    ("0:0,1200:-0.1", "outside \\[0, 1\\]"),
    ("", "empty"),
    ("0:0,abc", "cannot read"),
])
def test_bad_mappings(text: str, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        TransferFunction.parse(text)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", "-q", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_bad_mapping_keeps_previous_opacity(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    assert _cli("classify", str(path), "--preset", "thesis-skull").returncode == 0
    before = open_volume(path).array("opacity")[:]
    key = open_volume(path).key_of("opacity")
    r = _cli("classify", str(path), "--tf", "0:0,1300:1,1200:0")
    assert r.returncode == 2 and "must increase" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    store = open_volume(path)
    assert store.key_of("opacity") == key and np.array_equal(store.array("opacity")[:], before)
    require_classified(path)


def test_cli_store_without_data(tmp_path: Path, vol: np.ndarray) -> None:
    import shutil

    path = _store(tmp_path, vol)
    shutil.rmtree(path / "data")
    r = _cli("classify", str(path), "--preset", "thesis-skull")
    assert r.returncode == 2 and "no 'data' array" in r.stderr
    r = _cli("gradient", str(tmp_path / "absent.zarr"))
    assert r.returncode == 2 and "no such volume store" in r.stderr


def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


@pytest.fixture
def root_mounts():
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a read-only bind or a small tmpfs")
    mounted: list[Path] = []
    yield mounted
    for m in reversed(mounted):
        subprocess.run(["umount", str(m)], capture_output=True)


def test_read_only_store(tmp_path: Path, vol: np.ndarray, root_mounts) -> None:
    path = _store(tmp_path, vol)
    classify(path, progress=False)
    ro = tmp_path / "ro.zarr"
    ro.mkdir()
    if not (_mount("--bind", str(path), str(ro)) and _mount("-o", "remount,ro,bind", str(ro))):
        pytest.skip("this sandbox refuses bind mounts")
    root_mounts.append(ro)
    r = _cli("classify", str(ro), "--tf", "0:0,2500:1,4000:1")
    assert r.returncode == 2 and "read-only" in r.stderr, r.stderr
    require_classified(ro)  # the previous opacity is intact and current


def test_full_disk_mid_write_keeps_previous_opacity(tmp_path: Path, root_mounts) -> None:
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _mount("-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)):
        pytest.skip("this sandbox refuses tmpfs mounts")
    root_mounts.append(disk)
    rng = np.random.default_rng(1)
    vol = rng.integers(0, 4000, size=(40, 64, 64)).astype(np.uint16)  # incompressible
    path = _store(disk, vol)
    first = classify(path, ClassifyParams(gradient_scale="off",
                                          tf=TransferFunction.parse("0:0,3900:0,4000:1")),
                     GradientParams(dtype="float16"), progress=False)
    key = open_volume(path).key_of("opacity")
    # leave 200 KiB free: a second opacity volume of noise (640 KiB) cannot fit
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    (disk / "filler").write_bytes(b"\0" * (free - 200 * 1024))
    r = _cli("classify", str(path), "--tf", "0:0,4000:1", "--gradient-scale", "off")
    assert r.returncode == 2 and "disk is full" in r.stderr, r.stderr
    assert open_volume(path).key_of("opacity") == key == first.key
    require_classified(path)
    assert not [p for p in path.iterdir() if p.name.startswith("_")], "temporary arrays left"
    json.loads((path / "opacity" / "zarr.json").read_text())


def test_store_pass_does_not_depend_on_slab_size(tmp_path: Path, vol: np.ndarray,
                                                 monkeypatch) -> None:
    from holostream.raycast import derive

    big = np.concatenate([vol, vol[::-1], vol])  # 36 planes: several slabs
    results = []
    for size in (1, 5, 36):
        monkeypatch.setattr(derive, "slab_size", lambda *a, size=size, **k: size)
        path = _store(tmp_path, big, name=f"s{size}.zarr")
        classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,1800:0,2200:0.7,4095:1"),
                                      smooth_opacity=3), GradientParams(smooth=3),
                 progress=False)
        s = open_volume(path)
        results.append({n: s.array(n)[:] for n in ("gradient", "opacity", "occupancy",
                                                   "plane_max")})
    for other in results[1:]:
        for name, arr in results[0].items():
            assert np.array_equal(arr, other[name]), name


def test_opacity_of_the_real_ct_head_matches_numpy(tmp_path: Path, shared_data: Path) -> None:
    ct = np.stack([np.fromfile(shared_data / "ct-head-quarter" / f"quarter.{i}", "<u2")
                   .reshape(64, 64) for i in range(1, 94)])
    spacing = (1.5, 3.2, 3.2)
    path = _store(tmp_path, ct, spacing=spacing)
    tf = TransferFunction.parse("thesis-skull")
    r = classify(path, ClassifyParams(tf=tf), progress=False)
    got = open_volume(path).array("opacity")[:]
    np.testing.assert_allclose(got, _numpy_opacity(ct, tf, r.g_ref, spacing), atol=2e-6)
    assert 0 < (got > 0).mean() < 0.5


@pytest.mark.parametrize("value, ok", [(500, True), (500.5, True), ("500", True),
                                       ("auto", True), ("off", True), (-5, False),
                                       (True, False), (float("inf"), False), ("x", False)])
def test_gradient_scale_values(value, ok: bool) -> None:
    if ok:
        p = ClassifyParams(gradient_scale=value)
        assert p.gradient_scale in ("auto", "off") or p.gradient_scale == float(value)
    else:
        with pytest.raises(ParameterError, match="gradient scale"):
            ClassifyParams(gradient_scale=value)


def test_integer_gradient_scale_in_toml_is_used(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[classify]\ntf = "0:0,1800:0,2200:0.7,4095:1"\ngradient_scale = 500\n')
    r = _cli("classify", str(path), "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert open_volume(path).array("opacity").attrs["g_ref"] == 500.0


def test_cli_needs_a_mapping(tmp_path: Path, vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    r = _cli("classify", str(path), "--tf", "")
    assert r.returncode == 2 and "empty" in r.stderr
    r = _cli("classify", str(path))
    assert r.returncode == 2 and "give a mapping" in r.stderr
    assert not open_volume(path).has("opacity")


def test_corrupt_chunk_and_damaged_store_are_one_line_errors(tmp_path: Path,
                                                             vol: np.ndarray) -> None:
    path = _store(tmp_path, vol)
    chunk = path / "data" / "c" / "3" / "0" / "0"
    chunk.write_bytes(b"garbage" * 10)
    r = _cli("classify", str(path), "--preset", "thesis-skull")
    assert r.returncode == 2 and "cannot read data planes" in r.stderr
    assert "Traceback" not in r.stderr
    meta = json.loads((path / "zarr.json").read_text())
    del meta["attributes"]["spacing"]
    (path / "zarr.json").write_text(json.dumps(meta))
    r = _cli("info", str(path))
    assert r.returncode == 2 and "damaged volume store" in r.stderr


def test_read_band_bounds(tmp_path: Path, vol: np.ndarray) -> None:
    s = open_volume(_store(tmp_path, vol))
    with pytest.raises(StoreError, match="outside"):
        s.read_band(-1, 0, 3)
    with pytest.raises(StoreError, match="not a band"):
        s.read_band(0, 5, 2)
    assert s.read_band(2, 1, 4).shape == (3, vol.shape[2])


# ------------------------------------------------------------------ the Sobel gradient


def _scipy_sobel(vol: np.ndarray, spacing=SPACING) -> np.ndarray:
    """Central differences (np.gradient, one-sided at the borders) smoothed by [1, 2, 1]
    / 4 along the two other axes, edge repeated: the 3-D Sobel filter of
    scipy.ndimage.correlate1d with holostream's border rule."""
    v = vol.astype(np.float64)
    d = np.gradient(v, *spacing)  # along z, y, x
    out = []
    for axis in (2, 1, 0):  # gx, gy, gz
        g = d[axis]
        for other in {0, 1, 2} - {axis}:
            g = ndimage.correlate1d(g, [0.25, 0.5, 0.25], axis=other, mode="nearest")
        out.append(g)
    return np.stack(out, axis=-1)


def test_sobel_gradient_matches_scipy_over_several_slabs(tmp_path: Path, vol: np.ndarray,
                                                         monkeypatch) -> None:
    """The store pass, in slabs of 5 planes (36 planes: several slabs, slab borders
    inside the volume), against scipy: everywhere with the border rule, and inside
    against scipy.ndimage.sobel itself (``gx = sobel(d, x) / (32 sx)``)."""
    from holostream.raycast import derive

    big = np.concatenate([vol, vol[::-1], vol])
    monkeypatch.setattr(derive, "slab_size", lambda *a, **k: 5)
    path = _store(tmp_path, big)
    compute_gradient(path, GradientParams(method="sobel"), progress=False)
    got = open_volume(path).array("gradient")[:]
    np.testing.assert_allclose(got, _scipy_sobel(big), rtol=1e-5, atol=2e-3)
    inner = (slice(1, -1),) * 3
    v = big.astype(np.float64)
    for comp, axis in ((0, 2), (1, 1), (2, 0)):
        want = ndimage.sobel(v, axis=axis) / (32 * SPACING[axis])
        np.testing.assert_allclose(got[..., comp][inner], want[inner], rtol=1e-5, atol=2e-3)
    # it is not central differences (the comparison would hold for any filter otherwise)
    assert np.abs(got - _numpy_gradient(big)).max() > 10
    # and it is gradient_volume's, the in-memory path
    np.testing.assert_array_equal(got, gradient_volume(big, SPACING, "sobel"))


def test_sobel_classify_does_not_depend_on_slab_size(tmp_path: Path, vol: np.ndarray,
                                                     monkeypatch) -> None:
    """``[classify] gradient_method = "sobel"`` (what a preset says): the gradient and
    opacity are bit-identical for slabs of 1, 4 and 36 planes, and the stored gradient
    records the method."""
    from holostream.raycast import derive

    big = np.concatenate([vol, vol[::-1], vol])
    results = []
    for size in (1, 4, 36):
        monkeypatch.setattr(derive, "slab_size", lambda *a, size=size, **k: size)
        path = _store(tmp_path, big, name=f"s{size}.zarr")
        classify(path, ClassifyParams.from_dict({"tf": "0:0,1800:0,2200:0.7,4095:1",
                                                 "gradient_method": "sobel"}),
                 progress=False)
        s = open_volume(path)
        assert s.array("gradient").attrs["params"]["method"] == "sobel"
        results.append({n: s.array(n)[:] for n in ("gradient", "opacity", "occupancy")})
    for other in results[1:]:
        for name, arr in results[0].items():
            assert np.array_equal(arr, other[name]), name
    central = _store(tmp_path, big, name="central.zarr")
    classify(central, ClassifyParams.from_dict({"tf": "0:0,1800:0,2200:0.7,4095:1"}),
             progress=False)
    assert not np.array_equal(open_volume(central).array("opacity")[:], results[0]["opacity"])


def test_gradient_method_is_checked() -> None:
    with pytest.raises(ParameterError, match="gradient_method 'gauss' is not one of central"):
        ClassifyParams.from_dict({"tf": "0:0,1:1", "gradient_method": "gauss"})
    with pytest.raises(ParameterError, match="gradient method 'gauss' is not one of"):
        GradientParams(method="gauss")


def test_cli_gradient_method_and_the_presets_choice(tmp_path: Path, vol: np.ndarray) -> None:
    """``classify --gradient-method sobel`` stores a Sobel gradient; the HU CT presets
    name Sobel, the thesis's presets name nothing (central differences, as in 1988)."""
    from holostream.params import classify_params

    path = _store(tmp_path, vol)
    r = _cli("classify", str(path), "--tf", "0:0,1800:0,2200:0.7,4095:1",
             "--gradient-method", "sobel")
    assert r.returncode == 0, r.stderr
    s = open_volume(path)
    assert s.array("gradient").attrs["params"]["method"] == "sobel"
    np.testing.assert_array_equal(s.array("gradient")[:], gradient_volume(vol, SPACING, "sobel"))
    for name in ("ct-bone", "ct-skin", "ct-muscle", "ct-vessels", "ct-lung"):
        assert classify_params(preset=name).gradient_method == "sobel"
    for name in ("thesis-skull", "thesis-mri-opaque-heart", "thesis-mri-transparent-heart"):
        assert classify_params(preset=name).gradient_method is None
