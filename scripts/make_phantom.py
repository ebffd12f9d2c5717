"""Write the procedural CT head phantom of any size, plane by plane: the generator of
large test volumes (memory tests, ingest benchmarks).

    python scripts/make_phantom.py OUT --shape Z,Y,X [--format raw|store]
        [--spacing SZ,SY,SX] [--noise 8] [--seed 1988] [--byte-order little|big]
        [--repeat-planes N] [--overwrite]

``raw`` (the default) writes one headerless file of uint16 planes, to be ingested with
``holostream ingest OUT --format raw --shape Z,Y,X --dtype uint16`` (the command is
printed); ``store`` writes a holostream volume store directly. Memory stays at one
plane whatever the size. ``--repeat-planes N`` writes each plane of a phantom of
``ceil(Z / N)`` planes ``N`` times (the same head, N times thicker slices): a quick way
to make gigabytes when the content of each plane matters less than the byte count.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from holostream.phantom import PhantomSource
from holostream.store.source import PlaneSource


class RepeatedPlanes(PlaneSource):
    """A phantom of ``ceil(Z / repeat)`` planes, each plane given ``repeat`` times."""

    def __init__(self, shape: tuple[int, int, int], spacing: tuple[float, float, float] | None,
                 noise: float, seed: int, repeat: int) -> None:
        nz, ny, nx = shape
        self.repeat = int(repeat)
        self.base = PhantomSource((max(2, math.ceil(nz / self.repeat)), ny, nx),
                                  noise=noise, seed=seed)
        self.shape = (nz, ny, nx)
        self.dtype = self.base.dtype
        sp = spacing or tuple(200.0 / n for n in self.shape)
        self.geometry = self.base.geometry.with_(spacing=tuple(float(s) for s in sp))
        self.modality = self.base.modality
        self.provenance = self.base.provenance
        self.provenance.params.update(shape=list(self.shape), repeat_planes=self.repeat,
                                      spacing=list(self.geometry.spacing))
        self.description = (f"procedural CT head phantom {self.shape}"
                            + (f", planes repeated {self.repeat}x" if self.repeat > 1 else ""))
        self._last: tuple[int, np.ndarray] | None = None

    def read_plane(self, k: int) -> np.ndarray:
        j = min(k // self.repeat, self.base.shape[0] - 1)
        if self._last is None or self._last[0] != j:
            self._last = (j, self.base.read_plane(j))
        return self._last[1].copy()


def phantom_source(shape: tuple[int, int, int], spacing: tuple[float, float, float] | None = None,
                   noise: float = 8.0, seed: int = 1988, repeat: int = 1) -> PlaneSource:
    """The phantom as a plane source (``repeat > 1``: see :class:`RepeatedPlanes`)."""
    if repeat < 1:
        raise ValueError("repeat must be at least 1")
    if repeat == 1:
        return PhantomSource(shape, spacing, noise=noise, seed=seed)
    return RepeatedPlanes(shape, spacing, noise, seed, repeat)


def write_raw(source: PlaneSource, out: Path, byte_order: str = "little") -> int:
    """Write every plane of ``source`` to one headerless file, in order; returns bytes."""
    dtype = np.dtype(source.dtype).newbyteorder("<" if byte_order == "little" else ">")
    total = 0
    with out.open("wb") as f:
        for k in range(source.shape[0]):
            plane = np.ascontiguousarray(source.read_plane(k), dtype=dtype)
            f.write(memoryview(plane).cast("B"))
            total += plane.nbytes
    return total


def _triple(text: str, cast: type, what: str) -> tuple:
    try:
        vals = tuple(cast(v) for v in text.replace("x", ",").split(","))
    except ValueError:
        raise SystemExit(f"make_phantom: {what} {text!r} is not three numbers") from None
    if len(vals) != 3 or min(vals) <= 0:
        raise SystemExit(f"make_phantom: {what} {text!r} must be three positive numbers")
    return vals


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="raw file or volume store (folder) to write")
    ap.add_argument("--shape", required=True, help="Z,Y,X voxels")
    ap.add_argument("--format", choices=["raw", "store"], default="raw")
    ap.add_argument("--spacing", help="SZ,SY,SX mm (default: a 200 mm head)")
    ap.add_argument("--noise", type=float, default=8.0, help="tissue noise, CT units")
    ap.add_argument("--seed", type=int, default=1988)
    ap.add_argument("--byte-order", choices=["little", "big"], default="little")
    ap.add_argument("--repeat-planes", type=int, default=1, metavar="N",
                    help="write each plane of a Z/N-plane phantom N times")
    ap.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    args = ap.parse_args(argv)
    shape = _triple(args.shape, int, "--shape")
    spacing = _triple(args.spacing, float, "--spacing") if args.spacing else None
    if min(shape) < 2 or args.repeat_planes < 1:
        raise SystemExit("make_phantom: extents must be at least 2 and --repeat-planes >= 1")
    source = phantom_source(shape, spacing, args.noise, args.seed, args.repeat_planes)
    t0 = time.perf_counter()
    if args.format == "raw":
        if args.out.exists() and not args.overwrite:
            raise SystemExit(f"make_phantom: {args.out} exists (use --overwrite)")
        nbytes = write_raw(source, args.out, args.byte_order)
        dt = time.perf_counter() - t0
        sz, sy, sx = source.geometry.spacing
        print(f"wrote {args.out}: {'x'.join(map(str, shape))} uint16 {args.byte_order}-endian, "
              f"{nbytes} bytes in {dt:.1f} s")
        order = " --byte-order big" if args.byte_order == "big" else ""
        print(f"ingest with: holostream ingest {args.out} --format raw --shape "
              f"{','.join(map(str, shape))} --dtype uint16{order} "
              f"--input-spacing {sz:.10g},{sy:.10g},{sx:.10g} -o OUT.zarr")
    else:
        from holostream.errors import HolostreamError
        from holostream.store.ingest import write_volume

        try:
            store = write_volume(source, args.out, overwrite=args.overwrite, progress=False)
        except HolostreamError as exc:
            print(f"make_phantom: error: {exc}", file=sys.stderr)
            return exc.exit_code
        print(f"wrote volume store {store.path}: {'x'.join(map(str, store.shape))} uint16 in "
              f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
