"""Presets that fit real data: CT presets in Hounsfield units (after 3D Slicer's and
VTK's), percentile presets resolved against the store's histogram, the refusal of a HU
mapping on a raw store, the report of a mapping that leaves (almost) nothing or
everything opaque, and the presets ``info`` lists as fitting."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import clitools
import numpy as np
import pytest
import zarr
from dicomtools import new_dataset
from pydicom.uid import CTImageStorage, generate_uid
from scipy import ndimage

from holostream.config import PRESET_NAMES, fitting_presets, preset
from holostream.params import ClassifyParams, RenderParams, matching_preset
from holostream.raycast.transfer import TransferFunction
from holostream.store.frames import FrameStore
from holostream.store.histogram import percentile_values, stored_counts
from holostream.store.volume import open_volume

CT_PRESETS = ("ct-bone", "ct-lung", "ct-muscle", "ct-skin", "ct-vessels")
#: the bone shell of the synthetic head: inner and outer radius, mm
SHELL = (20.0, 24.0)
SHAPE = (48, 64, 64)  # planes, rows, columns; 1 mm voxels


def run_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    """The CLI with what a user's terminal shows without -v (warnings and up)."""
    return clitools.run_cli(capsys, *args, level=logging.WARNING)


def info(capsys: pytest.CaptureFixture[str], store: Path) -> dict:
    rc, out, err = run_cli(capsys, "info", "--json", store)
    assert rc == 0, err
    return json.loads(out)


def radius(shape: tuple[int, int, int] = SHAPE) -> np.ndarray:
    """Distance (mm) of each voxel centre from the volume centre."""
    z, y, x = np.indices(shape, dtype=np.float64)
    c = [(n - 1) / 2 for n in shape]
    return np.sqrt((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2)


def head_hu(shape: tuple[int, int, int] = SHAPE) -> np.ndarray:
    """A skull-like head in HU: water (0) inside a 1000 HU shell, a 3 mm water scalp,
    air (-1000) outside; blurred (σ 0.8 mm) as a scanner's partial volume would."""
    r = radius(shape)
    hu = np.where(r < SHELL[0], 0.0, np.where(r <= SHELL[1], 1000.0,
                                               np.where(r <= 27.0, 0.0, -1000.0)))
    return np.rint(ndimage.gaussian_filter(hu, 0.8))


def write_ct_series(folder: Path, hu: np.ndarray) -> None:
    """A CT DICOM series storing ``hu + 1024`` with RescaleIntercept -1024 (as scanners do)."""
    folder.mkdir()
    series = generate_uid()
    for k, plane in enumerate(hu):
        ds = new_dataset(CTImageStorage)
        ds.SeriesInstanceUID = series
        ds.Modality = "CT"
        ds.ImagePositionPatient = [0.0, 0.0, float(k)]
        ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        ds.PixelSpacing = [1.0, 1.0]
        ds.SliceThickness = 1.0
        ds.set_pixel_data((plane + 1024).astype(np.uint16), "MONOCHROME2", 12)
        ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
        ds.save_as(folder / f"ct{k:03d}.dcm", enforce_file_format=True)


@pytest.fixture
def ct_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    write_ct_series(tmp_path / "dicom", head_hu())
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "dicom", "-o", tmp_path / "ct.zarr")
    assert rc == 0, err
    return tmp_path / "ct.zarr"


@pytest.fixture
def raw_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    """The same head as VTK stores its CT: raw uint16 slices, HU + 1024, no units."""
    folder = tmp_path / "slices"
    folder.mkdir()
    for k, plane in enumerate(head_hu() + 1024):
        plane.astype("<u2").tofile(folder / f"head.{k + 1}")
    rc, _, err = run_cli(capsys, "ingest", folder, "--format", "raw-slices", "--shape",
                         f"{SHAPE[1]},{SHAPE[2]}", "--dtype", "uint16", "--input-spacing",
                         "1,1,1", "-o", tmp_path / "raw.zarr")
    assert rc == 0, err
    return tmp_path / "raw.zarr"


def opacity(store: Path) -> tuple[np.ndarray, dict]:
    arr = zarr.open_group(store, mode="r")["opacity"]
    return np.asarray(arr[:]), dict(arr.attrs)


# ------------------------------------------------------------------ the presets


@pytest.mark.parametrize("name", CT_PRESETS)
def test_ct_presets_parse_in_hu(name: str) -> None:
    doc = preset(name)
    params = ClassifyParams.from_dict(doc["classify"])
    assert params.units == "HU" and not params.tf.percentiles
    xs = [v for v, _ in params.tf.points]
    assert xs == sorted(xs) and xs[0] >= -1024 and xs[-1] <= 3071  # a 12-bit CT's range
    shading = RenderParams.from_dict(doc["render"]).shading
    values, colours = shading.tissue_table()
    assert values.size >= 3 and np.all(np.diff(values) > 0) and colours.shape[1] == 3
    assert "presets.xml" in preset_text(name) or "FixedPointVolumeRayCastMapperCT" in \
        preset_text(name)


def preset_text(name: str) -> str:
    return (Path(__file__).parents[1] / "holostream" / "presets" / f"{name}.toml").read_text()


def test_bone_and_skin_ramps_are_monotone() -> None:
    """Denser tissue is never less opaque on the rising ramp: bone from soft tissue up
    to dense cortical bone, skin from air up to tissue."""
    for name, lo, hi in (("ct-bone", -16.4458, 641.385), ("ct-skin", -1000.0, -500.0),
                         ("ct-muscle", -155.407, 419.736)):
        tf = ClassifyParams.from_dict(preset(name)["classify"]).tf
        a = tf(np.linspace(lo, hi, 500))
        assert np.all(np.diff(a) >= 0) and a[0] == 0 and a[-1] > 0.5, name
    bone = ClassifyParams.from_dict(preset("ct-bone")["classify"]).tf
    assert bone.points == ((-16.4458, 0.0), (641.385, 0.715686), (3071.0, 0.705882))  # Slicer


def test_thesis_presets_keep_their_values() -> None:
    assert {"thesis-skull", "thesis-mri-opaque-heart", "thesis-mri-transparent-heart",
            "binary-cube"} <= set(PRESET_NAMES)
    assert preset("thesis-skull")["classify"]["tf"] == "0:0,1200:0,1300:1,3000:1,4000:0"
    assert preset("thesis-mri-opaque-heart")["classify"]["tf"] == "0:0,80:0,90:0.5,100:1,255:1"
    assert preset("thesis-mri-transparent-heart")["classify"]["tf"] == \
        "0:0,80:0,90:0.0015,255:0.0015"
    assert preset("thesis-skull")["render"]["shading"]["material"] == \
        {"k_a": 0.0025, "k_d": 0.15, "k_s": 0.9, "n": 20}
    assert "units" not in preset("thesis-skull")["classify"]


def test_percentile_text_parses_and_refuses_mixtures() -> None:
    tf = TransferFunction.parse("p60:0,p90:1,p100:1")
    assert tf.percentiles and tf.points == ((60.0, 0.0), (90.0, 1.0), (100.0, 1.0))
    assert tf.text() == "p60:0,p90:1,p100:1"
    with pytest.raises(Exception, match="mixes values and percentiles"):
        TransferFunction.parse("p60:0,900:1")
    with pytest.raises(Exception, match="outside 0 … 100"):
        TransferFunction.parse("p60:0,p120:1")
    with pytest.raises(Exception, match="resolve it"):
        tf(np.array([1.0]))


# ------------------------------------------------------------------ a CT in HU


def test_ct_bone_on_a_hu_series_shows_the_shell(ct_store: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert info(capsys, ct_store)["units"] == "HU"
    rc, out, err = run_cli(capsys, "classify", ct_store, "--preset", "ct-bone")
    assert rc == 0, err
    assert "warning" not in err  # a mapping that fits: nothing to report
    op, attrs = opacity(ct_store)
    assert attrs["params"]["units"] == "HU"
    r = radius()
    shell = (r >= SHELL[0]) & (r <= SHELL[1])
    opaque = op >= 0.05
    frac = opaque.mean()
    assert 0.5 * shell.mean() < frac < 2.0 * shell.mean(), (frac, shell.mean())
    near = (r >= SHELL[0] - 2) & (r <= SHELL[1] + 2)
    assert opaque[near].sum() >= 0.95 * opaque.sum()  # the opaque voxels are the shell's
    assert opaque[shell].mean() > 0.5
    rc, _, err = run_cli(capsys, "render", ct_store, "-o", tmp_path / "f.zarr", "--preset",
                         "ct-bone", "--views", "3", "--width", "256")
    assert rc == 0, err
    frames = FrameStore(tmp_path / "f.zarr")
    for v in range(3):
        _, cov = frames.read_view(v)
        assert (cov > 0.5).mean() > 0.05, v  # a visible skull, not a blank frame


def test_thesis_mapping_on_hu_is_reported_as_empty(ct_store: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's finding: the thesis's raw breakpoints (1200 … 3000) on a CT in HU give
    (almost) no voxel opacity, and classify says so in one line with the numbers."""
    rc, out, err = run_cli(capsys, "classify", ct_store, "--preset", "thesis-skull")
    assert rc == 0, err
    lines = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(lines) == 1, err
    line = lines[0]
    assert "(almost) nothing" in line and "0:0,1200:0,1300:1,3000:1,4000:0" in line
    lo, hi = info(capsys, ct_store)["value_range"]
    assert f"{lo:g} .. {hi:g} HU" in line
    assert (opacity(ct_store)[0] > 0).mean() < 0.001  # the report is true


def test_nearly_everything_opaque_is_reported(ct_store: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run_cli(capsys, "classify", ct_store, "--tf=-2000:1,4000:1",
                         "--gradient-scale", "off")
    assert rc == 0, err
    line = next(ln for ln in err.splitlines() if ln.startswith("warning:"))
    assert "(almost) everything" in line and "-2000:1,4000:1" in line and "100 %" in line
    assert (opacity(ct_store)[0] > 0).mean() > 0.95


def test_hu_preset_on_a_raw_store_is_refused(raw_store: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run_cli(capsys, "classify", raw_store, "--preset", "ct-bone")
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("holostream: error: "), err
    assert str(raw_store) in lines[0] and "raw / unknown" in lines[0]
    assert "holostream ingest" in lines[0] and "--rescale 1,-1024" in lines[0]
    assert not open_volume(raw_store).has("opacity")  # nothing half-written
    # a render that would classify first is refused the same way, writing no frames
    rc, _, err = run_cli(capsys, "render", raw_store, "-o", tmp_path / "f.zarr", "--preset",
                         "ct-bone", "--views", "3")
    assert rc == 2 and "--rescale 1,-1024" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "f.zarr").exists()
    # the conversion it names makes the same head fit
    rc, _, err = run_cli(capsys, "ingest", raw_store, "--rescale", "1,-1024", "-o",
                         tmp_path / "hu.zarr")
    assert rc == 0, err
    rc, _, err = run_cli(capsys, "classify", tmp_path / "hu.zarr", "--preset", "ct-bone")
    assert rc == 0 and "warning" not in err, err


def test_info_lists_the_presets_that_fit(ct_store: Path, raw_store: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    hu = info(capsys, ct_store)["presets"]
    assert set(CT_PRESETS) <= set(hu) and "mr-surface" in hu and "thesis-skull" not in hu
    raw = info(capsys, raw_store)["presets"]
    assert {"thesis-skull", "thesis-mri-opaque-heart", "mr-surface"} <= set(raw)
    assert not set(CT_PRESETS) & set(raw)
    assert fitting_presets("Gy") == ["mr-surface"]
    rc, out, _ = run_cli(capsys, "info", ct_store)
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("presets"))
    assert "ct-bone" in line and "thesis-skull" not in line


# ------------------------------------------------------------------ percentiles


def test_percentile_preset_resolves_against_the_histogram(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An MR-like uint8 volume (dark background, a bright blurred blob): ``mr-surface``'s
    p60/p90/p100 become the values at those percentiles of the stored histogram, are
    recorded in the opacity's attributes, and classify exactly as those values would."""
    rng = np.random.default_rng(3)
    r = radius()
    mr = np.clip(ndimage.gaussian_filter(np.where(r < 18, 180.0, 15.0), 1.5)
                 + rng.normal(0, 6, SHAPE), 0, 255).astype(np.uint8)
    np.save(tmp_path / "mr.npy", mr)
    store = tmp_path / "mr.zarr"
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "mr.npy", "-o", store)
    assert rc == 0, err
    rc, out, err = run_cli(capsys, "classify", store, "--preset", "mr-surface")
    assert rc == 0, err
    op, attrs = opacity(store)
    assert attrs["tf_percentiles"] == "p60:0,p90:1,p100:1"
    got = [v for v, _ in attrs["params"]["tf"]["points"]]
    assert f"transfer function p60:0,p90:1,p100:1 = {got[0]:g}:0," in out
    # frames rendered from it are named after the preset (the viewer's summary)
    shading = RenderParams.from_dict(preset("mr-surface")["render"]).shading
    assert matching_preset(shading, attrs) == "mr-surface"
    assert matching_preset(shading, {**attrs, "tf_percentiles": "p50:0,p90:1"}) is None
    assert "percentiles" not in attrs["params"]["tf"]
    # the same as numpy's percentiles of the data, within one value (the bin width)
    want = np.percentile(mr, [60, 90, 100])
    np.testing.assert_allclose(got, want, atol=1.0)
    edges, counts = stored_counts(open_volume(store).attrs["histogram"])
    np.testing.assert_allclose(got, percentile_values(edges, counts, np.array([60, 90, 100])))
    # classifying with the resolved values by hand gives the same opacity, bit for bit
    text = ",".join(f"{v!r}:{a}" for v, a in zip(got, (0, 1, 1), strict=True))
    rc, _, err = run_cli(capsys, "classify", store, "--tf", text, "--force")
    assert rc == 0, err
    assert np.array_equal(opacity(store)[0], op)
    assert 0.01 < (op > 0).mean() < 0.6


# ------------------------------------------------------------------ skin over bone


def centre_pixel(capsys: pytest.CaptureFixture[str], store: Path, out: Path
                 ) -> tuple[np.ndarray, float]:
    """Colour and coverage of the centre view's central 5 × 5 pixels (a ray through the
    front skin, the bone shell and what lies behind), rendered with ``ct-skin-bone``."""
    rc, _, err = run_cli(capsys, "render", store, "-o", out, "--preset", "ct-skin-bone",
                         "--views", "3", "--width", "256")
    assert rc == 0, err
    color, cov = FrameStore(out).read_view(1)
    h, w = cov.shape
    win = (slice(h // 2 - 2, h // 2 + 3), slice(w // 2 - 2, w // 2 + 3))
    return color[win].reshape(-1, 3).mean(axis=0), float(cov[win].mean())


def test_skin_bone_shows_the_bone_through_the_skin(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The thesis's "opaque inside transparent" case in HU: on the synthetic head (bone
    shell 20–24 mm, a 3 mm scalp, air outside; 64 planes deep so that the whole scalp is
    in the volume), ``ct-skin-bone`` makes the skin's boundary partly transparent and the
    bone opaque; a ray through both shows the bone."""
    shape = (64, 64, 64)
    head = head_hu(shape)
    r = radius(shape)
    scalp_only = np.rint(ndimage.gaussian_filter(np.where(r <= 27.0, 0.0, -1000.0), 0.8))
    stores = {}
    for name, hu in (("both", head), ("skin", scalp_only)):
        write_ct_series(tmp_path / name, hu)
        rc, _, err = run_cli(capsys, "ingest", tmp_path / name, "-o", tmp_path / f"{name}.zarr")
        assert rc == 0, err
        stores[name] = tmp_path / f"{name}.zarr"
    assert "ct-skin-bone" in info(capsys, stores["both"])["presets"]  # fits an HU store
    rc, _, err = run_cli(capsys, "classify", stores["both"], "--preset", "ct-skin-bone")
    assert rc == 0 and "warning" not in err, err
    op, _ = opacity(stores["both"])
    skin = (r > 25.5) & (r < 28.5) & (head < -100)  # the scalp's boundary with the air
    # the shell's two surfaces (its homogeneous core is hidden by the gradient factor)
    bone = ((r > 19.75) & (r < 20.75)) | ((r > 23.0) & (r < 24.0))
    assert 0.05 < op[skin].max() < 0.4  # skin: a veil
    assert op[bone].mean() > 0.6 and op[bone].max() > 0.8  # bone: (nearly) opaque
    both_c, both_a = centre_pixel(capsys, stores["both"], tmp_path / "both-f.zarr")
    skin_c, skin_a = centre_pixel(capsys, stores["skin"], tmp_path / "skin-f.zarr")
    # the skin alone (front and back boundaries) leaves most of the light through
    assert 0.1 < skin_a < 0.8, skin_a
    # behind the same skin the bone stops the ray, and it is the bone that is seen:
    # the pixel takes more than half its colour from behind the skin
    assert both_a > 0.97, both_a
    front = 1.0 - np.sqrt(1.0 - skin_a)  # one of the two equal skin crossings
    assert front < 0.5
    assert both_c.sum() > 2.0 * skin_c.sum() * front / skin_a, (both_c, skin_c)
