"""Ingest: a scan, read and preprocessed plane by plane, into a new volume store."""

from __future__ import annotations

import shutil
import struct
import uuid
import zlib
from pathlib import Path

from holostream.errors import HolostreamError, InputError
from holostream.progress import Progress
from holostream.store.limits import check_volume_size
from holostream.store.readers import ReaderOptions, exists, open_source
from holostream.store.source import PlaneSource
from holostream.store.volume import DEFAULT_COMPRESSOR, VolumeStore, VolumeWriter, check_output

#: errors that libraries raise on corrupt files, turned into one-line input errors
_READ_ERRORS = (ValueError, OSError, EOFError, zlib.error, struct.error, KeyError, IndexError)


def _naming(exc: InputError, where: str | Path | None) -> InputError:
    """``exc``, or the same error naming ``where`` when it names no file (a stage's)."""
    return exc if exc.path is not None or where is None else InputError(str(exc), where)


def write_volume(source: PlaneSource, out: str | Path, *, overwrite: bool = False,
                 compressor: str = DEFAULT_COMPRESSOR, progress: bool = True,
                 where: str | Path | None = None) -> VolumeStore:
    """Drain ``source`` plane by plane into a new volume store at ``out``."""
    out = Path(out)
    check_output(out, overwrite)
    check_volume_size(source.shape, source.dtype, where or out, out.absolute().parent)
    with VolumeWriter(out, source.shape, source.dtype, source.geometry,
                      modality=source.modality, provenance=source.provenance,
                      description=source.description, overwrite=overwrite,
                      compressor=compressor) as writer, \
            Progress(f"writing {out.name}", source.shape[0], enabled=progress) as bar:
        for k in range(source.shape[0]):
            try:
                plane = source.read_plane(k)
            except InputError as exc:
                raise _naming(exc, where) from None
            except HolostreamError:
                raise
            except _READ_ERRORS as exc:
                raise InputError(f"cannot read plane {k}: {exc}", where or "input") from exc
            writer.write_plane(k, plane)
            bar.update()
    return VolumeStore(out)


def ingest(src: str | Path, out: str | Path, *, reader: ReaderOptions | None = None,
           preprocess: object | None = None, overwrite: bool = False,
           compressor: str = DEFAULT_COMPRESSOR, progress: bool = True) -> VolumeStore:
    """Read ``src`` (any supported format), preprocess it and write a volume store.

    ``reader`` tells the reader what the file cannot (raw shapes, DICOM series ...);
    ``preprocess`` is a :class:`~holostream.store.preprocess.PreprocessParams`.
    Nothing is left at ``out`` unless the whole volume was written.
    """
    from holostream.store.preprocess import PreprocessParams, build_pipeline

    src, out = str(src), Path(out)
    check_output(out, overwrite)
    if not exists(src) and not Path(src).parent.is_dir():  # else maybe a slice prefix
        raise InputError("no such file or folder", src)
    opts = reader or ReaderOptions()
    opts.out_dir = str(out.absolute().parent)
    params = preprocess if preprocess is not None else PreprocessParams()
    scratch = out.absolute().parent / f".{out.name}.scratch-{uuid.uuid4().hex[:8]}"
    try:
        source = open_source(src, opts)
    except HolostreamError:
        raise
    except _READ_ERRORS as exc:
        raise InputError(f"cannot read: {exc}", src) from exc
    try:
        try:
            pipeline = build_pipeline(source, params, scratch)
        except InputError as exc:
            raise _naming(exc, src) from None
        return write_volume(pipeline, out, overwrite=overwrite, compressor=compressor,
                            progress=progress, where=src)
    finally:
        source.close()
        shutil.rmtree(scratch, ignore_errors=True)
