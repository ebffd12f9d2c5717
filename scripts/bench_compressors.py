"""Measure the plane compressors of the volume store: ratio, and decode/encode speed
relative to an uncompressed store measured in the same run.

    python scripts/bench_compressors.py [--size 256] [--repeat 3]

Volumes: the procedural head phantom (uint16) and, when ../shared/data is present,
the real CT head slices and MR head (as ingested, one plane per chunk).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from holostream.phantom import PhantomSource

CANDIDATES = {
    "none": [],
    "lz4 bitshuffle": [BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle")],
    "lz4 shuffle": [BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")],
    "zstd-1 bitshuffle": [BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle")],
    "zstd-3 bitshuffle": [BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")],
    "zstd-5 bitshuffle": [BloscCodec(cname="zstd", clevel=5, shuffle="bitshuffle")],
}


def volumes(size: int) -> dict[str, np.ndarray]:
    out = {}
    ph = PhantomSource((size, size, size))
    out[f"phantom {size}^3 uint16"] = np.stack([ph.read_plane(k) for k in range(size)])
    data = Path(__file__).resolve().parents[2] / "shared" / "data"
    ct = data / "ct-head-quarter"
    if ct.is_dir():
        out["CT head 93x64x64 uint16"] = np.stack([
            np.fromfile(ct / f"quarter.{i}", "<u2").reshape(64, 64) for i in range(1, 94)])
    mr = data / "mr-head" / "HeadMRVolume.raw"
    if mr.is_file():
        out["MR head 42x62x48 uint8"] = np.fromfile(mr, np.uint8).reshape(42, 62, 48)
    return out


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("c/*") if p.is_file()) or sum(
        p.stat().st_size for p in path.rglob("*") if p.is_file())


def measure(vol: np.ndarray, codecs: list, tmp: Path, repeat: int) -> tuple[float, float, float]:
    path = tmp / "a.zarr"
    best_w = best_r = np.inf
    for _ in range(repeat):
        shutil.rmtree(path, ignore_errors=True)
        arr = zarr.create_array(store=path, shape=vol.shape, chunks=(1, *vol.shape[1:]),
                                dtype=vol.dtype, compressors=codecs, fill_value=0)
        t = time.perf_counter()
        for k in range(vol.shape[0]):
            arr[k] = vol[k]
        best_w = min(best_w, time.perf_counter() - t)
        arr = zarr.open_array(path, mode="r")
        t = time.perf_counter()
        for k in range(vol.shape[0]):
            np.asarray(arr[k])
        best_r = min(best_r, time.perf_counter() - t)
    return vol.nbytes / du(path), best_w, best_r


def codec_only(vol: np.ndarray, codecs: list, repeat: int) -> tuple[float, float]:
    """Encode and decode seconds of the codec alone (numcodecs Blosc, no zarr)."""
    import numcodecs

    if not codecs:
        return np.nan, np.nan
    c = codecs[0]
    shuffle = {"bitshuffle": numcodecs.Blosc.BITSHUFFLE, "shuffle": numcodecs.Blosc.SHUFFLE}
    blosc = numcodecs.Blosc(cname=c.cname.value, clevel=c.clevel,
                            shuffle=shuffle[c.shuffle.value])
    planes = [np.ascontiguousarray(p) for p in vol]
    te = td = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        enc = [blosc.encode(p) for p in planes]
        te = min(te, time.perf_counter() - t)
        t = time.perf_counter()
        for e in enc:
            blosc.decode(e)
        td = min(td, time.perf_counter() - t)
    return te, td


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    try:
        for name, vol in volumes(args.size).items():
            print(f"\n{name} ({vol.nbytes / 2**20:.1f} MiB), best of {args.repeat}")
            print(f"{'codec':<20}{'ratio':>7}{'zarr write':>12}{'zarr read':>11}"
                  f"{'read / none':>13}{'encode':>9}{'decode':>9}   (MB/s; codec alone)")
            base = None
            for cname, codecs in CANDIDATES.items():
                ratio, tw, tr = measure(vol, codecs, tmp, args.repeat)
                base = tr if base is None else base
                te, td = codec_only(vol, codecs, args.repeat)
                mb = vol.nbytes / 1e6
                print(f"{cname:<20}{ratio:>7.2f}{mb / tw:>12.0f}{mb / tr:>11.0f}"
                      f"{tr / base:>13.2f}{mb / te:>9.0f}{mb / td:>9.0f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
