"""Image quality of resampling and gradient estimates against a ground truth (issue 14).

An analytic, smooth, skull-like object in Hounsfield units, in air (-1000 HU), as a dry
skull: an ellipsoidal shell of bone (semi-axes 52, 48, 46 mm) with a Gaussian radial
profile (peak +1400 HU, sigma 3 mm), and a tilted slab inside it (peak +1000 HU, sigma
2.5 mm, normal (0.35, 1, 0.45)). It is sampled twice, at the points of two grids over
the same 128 x 128 x 120 mm box (x, y, z; z is depth, away from the viewer):

- coarsely, like the CT head: 3.2 mm in-plane, 1.5 mm slices (81 x 41 x 41 samples);
- finely, 0.8 mm: the ground truth (151 x 161 x 161 samples).

Both are written as raw uint16 files stored as HU + 1024 (as VTK's CT head is) and
ingested with ``rescale = (1, -1024)``: the fine one as it is, the coarse one resampled
to 0.8 mm with each interpolation, through ``api.ingest`` with ``isotropic = 0.8`` (the
code of ``holostream ingest --isotropic 0.8 --interpolation NAME``). Each store is
classified and rendered with the ``ct-bone`` preset, with each gradient estimate (central
differences, Sobel), by the same cameras: the centre and the two extreme views of the
default 100-view printer track (rendered as a 3-view track with the same extremes),
200 columns of 0.8 mm. The views are composited over the preset's background and
quantised to 8 bits (``render_view``, the exports' path). Printed per interpolation and
gradient estimate:

- ``RMSE``: root-mean-square difference (8-bit levels, over all pixels and channels)
  against the ground truth rendered with the same gradient estimate, centre view and
  the mean of the two extreme views;
- ``stripes: artefact``: the stripes at the source grid's period along x (3.2 mm = 4
  columns): the root-mean-square amplitude (8-bit levels) of the 4-column Fourier
  component of the luminance error (view - ground truth), by Hann-windowed
  single-frequency DFTs ``A = 2 |sum w[n] e[n] exp(-2 pi i n / 4)| / sum w`` over
  32-column windows tiling each row's longest run of covered pixels (coverage >= 0.9);
- ``4-px level of image``: the same spectral level of the view's own luminance (the
  ground truth's row gives the object's own content at that frequency, the floor a
  stripe adds to).

Aims (issue 14), printed beside the figures: cubic RMSE <= 0.5 x linear RMSE; stripes
(artefact) < 1 level. Then the coverage of each CT preset on the real CT head in HU
(``scripts/preset_coverage.py``, imported).

Run: ``python scripts/bench_quality.py [--data ../shared/data] [--no-coverage]``;
a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

BOX = (120.0, 128.0, 128.0)  # z, y, x extent in mm
COARSE = (1.5, 3.2, 3.2)
FINE = 0.8
WIDTH = 200  # image columns, 0.8 mm each: a multiple of the 4-column source period
PERIOD = 4  # the source grid's period in columns: 3.2 mm / 0.8 mm
INTERPOLATIONS = ("nearest", "linear", "cubic")
GRADIENTS = ("central", "sobel")
PRESET = "ct-bone"
#: the default printer's 100 views, of which the centre and the two extremes are rendered
TRACK_VIEWS = 100


def skull_hu(z: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The analytic object at points ``(z, y, x)`` mm from the box's centre, in HU."""
    rho = np.sqrt((x / 52.0) ** 2 + (y / 48.0) ** 2 + (z / 46.0) ** 2)
    shell = np.exp(-0.5 * ((rho - 1.0) * 48.0 / 3.0) ** 2)
    n = np.array([0.35, 1.0, 0.45])
    n /= np.linalg.norm(n)
    d = n[0] * x + n[1] * y + n[2] * z - 6.0
    inside = 0.5 * (1.0 + np.tanh((0.9 - rho) * 48.0 / 3.0))  # fades out below the shell
    slab = np.exp(-0.5 * (d / 2.5) ** 2) * inside
    return -1000.0 + 2400.0 * shell + 2000.0 * slab


def sample(spacing: tuple[float, float, float]) -> np.ndarray:
    """The object at the points ``k * spacing`` of the box (z, y, x), as uint16 HU+1024."""
    axes = [np.arange(int(round(e / s)) + 1) * s - e / 2 for e, s in zip(BOX, spacing,
                                                                          strict=True)]
    planes = [skull_hu(z, axes[1][:, None], axes[2][None, :]) for z in axes[0]]
    return np.clip(np.rint(np.stack(planes) + 1024.0), 0, 65535).astype(np.uint16)


def luminance(image: np.ndarray) -> np.ndarray:
    return image.astype(np.float64).mean(axis=-1)


def _runs(mask: np.ndarray) -> list[tuple[int, int, int]]:
    """Per row, the longest run ``(row, start, stop)`` of ``mask`` of >= 32 columns."""
    out = []
    for r, m in enumerate(mask):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(np.int8), [0]])))
        runs = list(zip(edges[::2], edges[1::2], strict=True))
        if runs:
            a, b = max(runs, key=lambda ab: ab[1] - ab[0])
            if b - a >= 32:
                out.append((r, int(a), int(b)))
    return out


def _dft(seg: np.ndarray, period: float) -> complex:
    """``2 sum w[n] (s[n] - mean) exp(-2 pi i n / period) / sum w``, Hann ``w``: the
    amplitude (and phase) of the ``period``-column component of ``seg``."""
    w = np.hanning(len(seg))
    return complex(2 * np.sum(w * (seg - seg.mean()) * np.exp(-2j * np.pi * np.arange(
        len(seg)) / period)) / w.sum())


def stripes(image: np.ndarray, truth: np.ndarray, mask: np.ndarray,
            period: int = PERIOD, window: int = 32) -> tuple[float, float]:
    """``(artefact, image)`` in 8-bit levels: the root-mean-square amplitude of the
    ``period``-column component of the luminance, over windows of ``window`` columns
    tiling each row's longest run of ``mask`` (pixels covered >= 0.9 in both):

    - artefact: of the error ``image - truth``, what the resampling adds at the source
      period (the stripes);
    - image: of the image itself, the spectral level there (the truth's own is printed
      on its row: the object's content at that frequency).

    Windows rather than whole rows: the stripes' phase flips where the shading's slope
    changes sign (across a highlight), which would cancel them in a whole-row DFT."""
    lum, ref = luminance(image), luminance(truth)
    err2 = img2 = 0.0
    count = 0
    for r, a, b in _runs(mask):
        for s0 in range(a, b - window + 1, window):
            cut = slice(s0, s0 + window)
            err2 += abs(_dft(lum[r, cut] - ref[r, cut], period)) ** 2
            img2 += abs(_dft(lum[r, cut], period)) ** 2
            count += 1
    if not count:
        return float("nan"), float("nan")
    return float(np.sqrt(err2 / count)), float(np.sqrt(img2 / count))


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)))


def figures(views: list, truth: list) -> tuple[float, ...]:
    """RMSE centre, RMSE extremes (mean), stripes (artefact, peak) centre and extremes
    (the larger of the two views)."""
    def one(v: int) -> tuple[float, float, float]:
        (img, cov), (ref, rcov) = views[v], truth[v]
        return (rmse(img, ref), *stripes(img, ref, (cov >= 0.9) & (rcov >= 0.9)))

    c, left, right = one(1), one(0), one(2)
    return (c[0], (left[0] + right[0]) / 2, c[1], max(left[1], right[1]), c[2],
            max(left[2], right[2]))


def render_views(store: Path, out: Path, gradient: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Classify ``store`` with the preset and ``gradient``, render the three views: per
    view ``(8-bit image, coverage)``."""
    import dataclasses

    from holostream import api
    from holostream.outputs.postprocess import render_view
    from holostream.params import PrinterGeometry

    base = PrinterGeometry()
    # three views with the extremes of the 100-view track: e = +-(N-1)/2 * p
    printer = dataclasses.replace(base, views=3,
                                  slit_width=base.slit_width * (TRACK_VIEWS - 1) / 2)
    params, cparams = api.render_params(preset=PRESET, printer=printer, width=WIDTH)
    assert cparams is not None
    cparams = dataclasses.replace(cparams, gradient_method=gradient)
    api.classify(store, cparams, progress=False)
    frames = api.render(store, out, params, overwrite=True, progress=False)
    post = api.post_params()
    return [(render_view(frames, v, post), frames.read_view(v)[1]) for v in range(3)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp)")
    ap.add_argument("--no-coverage", action="store_true",
                    help="skip the CT head's preset coverage table")
    args = ap.parse_args()

    from holostream import api
    from holostream.params import ingest_params

    work = Path(tempfile.mkdtemp(dir=args.work))
    t0 = time.monotonic()
    try:
        coarse, fine = sample(COARSE), sample((FINE,) * 3)
        coarse.tofile(work / "coarse.raw")
        fine.tofile(work / "fine.raw")
        common = {"format": "raw", "dtype": "uint16", "rescale": (1.0, -1024.0)}
        api.ingest(work / "fine.raw", work / "truth.zarr", ingest_params(
            shape=fine.shape, input_spacing=(FINE,) * 3, **common), progress=False)
        print(f"object: skull-like shell + tilted slab in air, {' x '.join(map(str, BOX))}"
              f" mm (z, y, x); coarse {' x '.join(map(str, coarse.shape))} samples at "
              f"{COARSE[0]:g} x {COARSE[1]:g} x {COARSE[2]:g} mm, ground truth "
              f"{' x '.join(map(str, fine.shape))} at {FINE:g} mm; preset {PRESET}, views: "
              f"centre and extremes of a {TRACK_VIEWS}-view track, {WIDTH} columns of "
              f"{FINE:g} mm; source period {PERIOD} columns")
        truth = {g: render_views(work / "truth.zarr", work / f"truth-{g}.frames", g)
                 for g in GRADIENTS}
        rows = []
        for how in INTERPOLATIONS:
            store = work / f"{how}.zarr"
            api.ingest(work / "coarse.raw", store, ingest_params(
                shape=coarse.shape, input_spacing=COARSE, isotropic=FINE, interpolation=how,
                **common), progress=False)
            shape = api.open_volume(store).shape
            assert shape == fine.shape, (shape, fine.shape)
            for g in GRADIENTS:
                views = render_views(store, work / f"{how}-{g}.frames", g)
                rows.append((how, g, *figures(views, truth[g])))
        for g in GRADIENTS:
            rows.append(("truth", g, *figures(truth[g], truth[g])))
        print(f"{'':<23}{'RMSE (levels)':^20}{'stripes: artefact':^20}{'4-px level of image':^20}")
        print(f"{'interpolation':<14}{'gradient':<9}" + f"{'centre':>9}{'extremes':>11}" * 3
              + "   aims")
        for how, g, rc, re, ac, ae, pc, pe in rows:
            aims = []
            if how == "cubic":
                lin = next(r for r in rows if r[0] == "linear" and r[1] == g)
                ratio, ratio_x = rc / lin[2], re / lin[3]
                aims.append(f"RMSE {ratio:.2f} / {ratio_x:.2f} x linear "
                            f"({'met' if max(ratio, ratio_x) <= 0.5 else 'NOT met'}: <= 0.5)")
            if how != "truth":
                worst = max(ac, ae)
                aims.append(f"stripes {'met' if worst < 1 else 'NOT met'} (< 1)")
            print(f"{how:<14}{g:<9}{rc:>9.2f}{re:>11.2f}{ac:>9.2f}{ae:>11.2f}{pc:>9.2f}"
                  f"{pe:>11.2f}   {'; '.join(aims)}")
        print(f"ground truth, sobel against central: RMSE centre "
              f"{rmse(truth['sobel'][1][0], truth['central'][1][0]):.2f}, extremes "
              f"{(rmse(truth['sobel'][0][0], truth['central'][0][0]) + rmse(truth['sobel'][2][0], truth['central'][2][0])) / 2:.2f}")  # noqa: E501
        print(f"(object part: {time.monotonic() - t0:.0f} s)")
    finally:
        shutil.rmtree(work, ignore_errors=True)

    if not args.no_coverage:
        from preset_coverage import coverage, print_coverage

        t1 = time.monotonic()
        print()
        print_coverage(*coverage(args.data, 0.8, args.work))
        print(f"(coverage part: {time.monotonic() - t1:.0f} s)")


if __name__ == "__main__":
    main()
