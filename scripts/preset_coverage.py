"""How much of a real CT each CT preset makes opaque, and how much of the picture it covers.

The CT head of ``../shared/data/ct-head-quarter`` (VTK's "headsq": raw uint16 slices, HU
+ 1024) is ingested as the README does (0.8 mm isotropic, turned to face the viewer with
``--axes y,z,x``) and converted to Hounsfield units with ``--rescale 1,-1024``. Each CT
preset (and, for comparison, the thesis's raw-value ``thesis-skull``) classifies it and
renders the left, centre and right stereogram views (``--views 3``, 260 columns, the
preset's shading). Printed per preset:

- ``mapped``: the share of voxels with ``α_tf > 0`` read off the stored histogram (what
  classify's report uses; the gradient factor is not in it);
- ``opacity>0`` and ``opacity≥0.05``: the share of voxels of the opacity volume;
- ``cover>0`` and ``cover≥0.5``: the share of pixels of the centre view's coverage.

Run: ``python scripts/preset_coverage.py [--data ../shared/data] [--work DIR]``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PRESETS = ("ct-bone", "ct-skin", "ct-skin-bone", "ct-muscle", "ct-vessels", "ct-lung",
           "thesis-skull")


def coverage(data: Path, isotropic: float = 0.8, work: Path | None = None
             ) -> tuple[str, list[dict]]:
    """Ingest the CT head in HU (as the README does) and classify and render it with each
    of :data:`PRESETS`: ``(header line, one row per preset)``, each row with ``preset``,
    ``mapped``, ``opacity>0``, ``opacity≥0.05``, ``cover>0``, ``cover≥0.5`` (fractions)
    and ``finding`` (None or the one-line report)."""
    from holostream import api
    from holostream.params import ingest_params
    from holostream.raycast.fit import fit_mapping
    from holostream.store.units import value_units

    scratch = Path(tempfile.mkdtemp(dir=work))
    try:
        store = scratch / "head-hu.zarr"
        t0 = time.monotonic()
        api.ingest(data / "ct-head-quarter", store, ingest_params(
            format="raw-slices", shape=(64, 64), dtype="uint16",
            input_spacing=(1.5, 3.2, 3.2), isotropic=isotropic, axes="y,z,x",
            rescale=(1.0, -1024.0)), progress=False)
        vol = api.open_volume(store)
        lo, hi = vol.attrs["value_range"]
        prov = vol.attrs.get("provenance", {}).get("params", {})
        how = {s["stage"]: s.get("interpolation")
               for s in prov.get("preprocess_stages", [])}.get("inplane_resample")
        header = (f"CT head (ct-head-quarter), --rescale 1,-1024, {isotropic:g} mm "
                  f"isotropic{f' ({how})' if how else ''}, --axes y,z,x: "
                  f"{' x '.join(map(str, vol.shape))} voxels, units {value_units(vol)}, "
                  f"values {lo:g} .. {hi:g} (ingest {time.monotonic() - t0:.1f} s)")
        rows = []
        for name in PRESETS:
            params, cparams = api.render_params(preset=name, views=3, width=260)
            assert cparams is not None
            fit = fit_mapping(cparams, api.open_volume(store))
            api.classify(store, cparams, progress=False)
            op = np.asarray(api.open_volume(store).array("opacity")[:])
            frames = api.render(store, scratch / f"{name}.zarr", params, overwrite=True,
                                progress=False)
            _, cov = frames.read_view(frames.views // 2)
            rows.append({"preset": name, "mapped": fit.mapped or 0.0,
                         "opacity>0": float((op > 0).mean()),
                         "opacity≥0.05": float((op >= 0.05).mean()),
                         "cover>0": float((cov > 0).mean()),
                         "cover≥0.5": float((cov >= 0.5).mean()), "finding": fit.finding})
        return header, rows
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def print_coverage(header: str, rows: list[dict]) -> None:
    """The table of :func:`coverage`, as printed."""
    print(header)
    print(f"{'preset':<14}{'mapped':>9}{'opacity>0':>11}{'opacity≥0.05':>14}"
          f"{'cover>0':>9}{'cover≥0.5':>11}  finding")
    for r in rows:
        print(f"{r['preset']:<14}{100 * r['mapped']:>8.3f}%{100 * r['opacity>0']:>10.3f}%"
              f"{100 * r['opacity≥0.05']:>13.3f}%{100 * r['cover>0']:>8.2f}%"
              f"{100 * r['cover≥0.5']:>10.2f}%  "
              f"{'reported: ' + r['finding'] if r['finding'] else '-'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp)")
    ap.add_argument("--isotropic", type=float, default=0.8, help="voxel size, mm")
    args = ap.parse_args()
    print_coverage(*coverage(args.data, args.isotropic, args.work))


if __name__ == "__main__":
    main()
