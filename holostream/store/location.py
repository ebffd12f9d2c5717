"""Where stores live: a local path, or any fsspec URL (``s3://bucket/vol.zarr``).

Local paths (also written as ``file://`` URLs) stay :class:`pathlib.Path`, so local
stores behave exactly as they always did (written beside their place and renamed into
it). Any other URL becomes a :class:`Location`: an fsspec file system and a path in it,
with the few operations of :class:`~pathlib.Path` that the stores use (``/``, ``name``,
``exists``, ``is_dir``, ``iterdir``, ``read_text``, ``write_bytes``, ``unlink`` ...), so
store code is written once for both. Object stores cannot rename a folder (a rename is
a copy of every object), so stores there are written in place and marked complete last.

Tasks are given ``str`` of a place, which pickles and opens the same store in any worker
process, here or on another machine. Remote file systems are opened the fsspec way:
endpoints and credentials come from fsspec's configuration (``~/.config/fsspec/*.json``,
or environment variables ``FSSPEC_<PROTOCOL>_<OPTION>``, e.g. ``FSSPEC_S3_ENDPOINT_URL``,
``FSSPEC_S3_KEY``, ``FSSPEC_S3_SECRET``) or from the provider's own (for S3 through
s3fs and botocore: ``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_PROFILE``, ``AWS_MAX_ATTEMPTS`` ...).
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

from holostream.errors import HolostreamError, StoreError

_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*)://")
#: protocols whose first path component is a bucket (or container) that must exist
BUCKET_PROTOCOLS = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "oss"})
#: the package an fsspec protocol needs, for the install hint
_PACKAGES = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs",
             "abfs": "adlfs", "abfss": "adlfs"}
T = TypeVar("T")


def locate(where: str | os.PathLike[str] | Location) -> Path | Location:
    """A local :class:`Path` (for paths and ``file://`` URLs) or a :class:`Location`."""
    if isinstance(where, Location | Path):
        return where
    text = os.fspath(where)
    match = _URL.match(text)
    if match is None:
        return Path(text)
    protocol = match.group(1).lower()
    if protocol in ("file", "local"):
        from fsspec.implementations.local import LocalFileSystem

        return Path(LocalFileSystem._strip_protocol(text))
    return Location(protocol, text[match.end():].rstrip("/"))


def is_remote(where: str | os.PathLike[str] | Location) -> bool:
    """Whether ``where`` names a place on a non-local file system."""
    return isinstance(locate(where), Location)


@functools.lru_cache(maxsize=32)
def _filesystem_class(protocol: str, url: str) -> type:
    import fsspec

    try:
        return fsspec.get_filesystem_class(protocol)
    except ValueError:
        raise StoreError(f"unknown storage protocol {protocol}:// (neither a local path nor "
                         "a file system fsspec knows)", url) from None
    except ImportError as exc:
        package = _PACKAGES.get(protocol)
        hint = f" (pip install {package}, or holostream[s3])" if package == "s3fs" else \
            f" (pip install {package})" if package else ""
        raise StoreError(f"{protocol}:// URLs need a package that is not installed: "
                         f"{exc}{hint}", url) from None


def storage_error(exc: BaseException, where: object, writing: bool = False) -> StoreError:
    """A one-line :class:`StoreError` for what a remote file system raised at ``where``."""
    if isinstance(exc, StoreError):
        return exc
    if isinstance(exc, PermissionError):
        return StoreError(f"access denied ({exc}); check the credentials", where)
    if isinstance(exc, FileNotFoundError) and writing:
        return StoreError(f"cannot write: {exc} (does the bucket exist?)", where)
    if type(exc).__module__.split(".")[0] in ("botocore", "aiobotocore", "aiohttp") or \
            isinstance(exc, ConnectionError | TimeoutError):
        return StoreError(f"cannot reach the storage: {exc}", where)
    return StoreError(f"storage error: {type(exc).__name__}: {exc}", where)


@dataclass(frozen=True)
class Location:
    """A file or folder on a remote fsspec file system: ``protocol://path``."""

    protocol: str
    path: str

    def __str__(self) -> str:
        return f"{self.protocol}://{self.path}"

    def __truediv__(self, name: str) -> Location:
        return Location(self.protocol, f"{self.path}/{str(name).strip('/')}")

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    @property
    def parent(self) -> Location:
        return Location(self.protocol, self.path.rsplit("/", 1)[0] if "/" in self.path
                        else self.path)

    @property
    def root(self) -> str:
        """The bucket (first component of the path)."""
        return self.path.split("/", 1)[0]

    @property
    def fs(self) -> Any:
        """The fsspec file system (one per process and thread, fsspec caches them). Its
        listing cache is off: other processes write the same folders."""
        cls = _filesystem_class(self.protocol, str(self))
        return self._call(lambda: cls(use_listings_cache=False))

    def _call(self, fn: Callable[[], T], writing: bool = False,
              missing_ok: bool = True) -> T:
        """``fn()``, with remote failures turned into one-line errors naming this place
        (a missing file stays :class:`FileNotFoundError` when ``missing_ok``)."""
        try:
            return fn()
        except HolostreamError:
            raise
        except FileNotFoundError as exc:
            if missing_ok and not writing:
                raise
            raise storage_error(exc, self, writing) from None
        except Exception as exc:
            raise storage_error(exc, self, writing) from None

    # ------------------------------------------------------------ Path's operations

    def exists(self) -> bool:
        return self._call(lambda: bool(self.fs.exists(self.path)))

    def is_file(self) -> bool:
        return self._call(lambda: bool(self.fs.isfile(self.path)))

    def is_dir(self) -> bool:
        return self._call(lambda: bool(self.fs.isdir(self.path)))

    def iterdir(self) -> Iterator[Location]:
        names = self._call(lambda: self.fs.ls(self.path, detail=False))
        for full in names:
            if full.rstrip("/") != self.path:
                yield Location(self.protocol, full.rstrip("/"))

    def mkdir(self, parents: bool = False, exist_ok: bool = False) -> None:
        """Nothing to do: object stores have no folders, only keys with prefixes."""

    def read_bytes(self) -> bytes:
        return self._call(lambda: self.fs.cat_file(self.path))

    def read_text(self, encoding: str = "utf-8") -> str:
        return self.read_bytes().decode(encoding)

    def write_bytes(self, data: bytes) -> int:
        """Write one object (one request: whole or not at all)."""
        self._call(lambda: self.fs.pipe_file(self.path, bytes(data)), writing=True)
        return len(data)

    def write_text(self, text: str, encoding: str = "utf-8") -> int:
        return self.write_bytes(text.encode(encoding))

    def unlink(self, missing_ok: bool = False) -> None:
        try:
            self._call(lambda: self.fs.rm_file(self.path))
        except FileNotFoundError:
            if not missing_ok:
                raise

    def open(self, mode: str = "rb") -> IO[bytes]:
        return self._call(lambda: self.fs.open(self.path, mode), writing="w" in mode)

    # ------------------------------------------------------------ beyond Path

    def rmtree(self) -> None:
        """Delete every object under this prefix (none: nothing to do)."""
        with contextlib.suppress(FileNotFoundError):
            self._call(lambda: self.fs.rm(self.path, recursive=True))

    def check_root(self) -> None:
        """Refuse, naming this place, a bucket that does not exist or cannot be reached."""
        if self.protocol not in BUCKET_PROTOCOLS:
            return
        try:
            self._call(lambda: self.fs.info(self.root))
        except FileNotFoundError:
            raise StoreError(f"the bucket {self.root!r} does not exist", self) from None

    def stamp(self) -> str:
        """A token that changes whenever this object is rewritten (its ETag)."""
        info = self._call(lambda: self.fs.info(self.path))
        return str(info.get("ETag") or info.get("mtime") or info.get("LastModified")
                   or info.get("size"))

    def zarr_store(self, read_only: bool = False) -> Any:
        """A :class:`zarr.storage.FsspecStore` rooted here (asynchronous file system).

        On S3 a chunk is one GET: s3fs would first ask every object's size (a HEAD) to
        download large ones in parallel pieces, unless ``max_concurrency`` is configured."""
        import fsspec.config
        from zarr.storage import FsspecStore

        _filesystem_class(self.protocol, str(self))
        options: dict[str, Any] = {"use_listings_cache": False}
        if self.protocol in ("s3", "s3a") and \
                "max_concurrency" not in fsspec.config.conf.get(self.protocol, {}):
            options["max_concurrency"] = 1
        return self._call(lambda: FsspecStore.from_url(str(self), storage_options=options,
                                                       read_only=read_only))


# ---------------------------------------------------------------- both kinds of place

def zarr_store(where: str | os.PathLike[str] | Location, read_only: bool = False) -> Any:
    """A zarr store for ``where``: ``LocalStore`` for local paths, ``FsspecStore`` else."""
    p = locate(where)
    if isinstance(p, Location):
        return p.zarr_store(read_only)
    from zarr.storage import LocalStore

    return LocalStore(p, read_only=read_only)


def _zarr_open(kind: str, where: str | os.PathLike[str] | Location, mode: str,
               kwargs: dict[str, Any]) -> Any:
    import zarr

    opener = zarr.open_group if kind == "group" else zarr.open_array
    p = locate(where)
    if isinstance(p, Location):
        kwargs.setdefault("zarr_format", 3)  # holostream's stores: no probes for v2 keys
        return opener(p.zarr_store(read_only=mode == "r"), mode=mode, **kwargs)
    return opener(p, mode=mode, **kwargs)


def open_group(where: str | os.PathLike[str] | Location, mode: str = "r", **kwargs: Any
               ) -> Any:
    """``zarr.open_group`` on a local path or a URL."""
    return _zarr_open("group", where, mode, kwargs)


def open_array(where: str | os.PathLike[str] | Location, mode: str = "r", **kwargs: Any
               ) -> Any:
    """``zarr.open_array`` on a local path or a URL."""
    return _zarr_open("array", where, mode, kwargs)


def partial_place(final: str | os.PathLike[str] | Location, sibling: str, *,
                  absolute: bool = False) -> Path | Location:
    """Where a store bound for ``final`` is written before it is complete: on a local
    disk the hidden sibling ``sibling`` (``{name}`` is ``final``'s name), renamed into
    place when finished; on an object store, where a rename copies every object,
    ``final`` itself (written in place, marked complete last). ``absolute``: the local
    sibling as an absolute path."""
    p = locate(final)
    if isinstance(p, Location):
        return p
    return (p.absolute() if absolute else p).parent / sibling.format(name=p.name)


def local_folder(where: str | os.PathLike[str] | Location) -> Path | None:
    """The local folder that holds ``where`` (for free-space checks); None for a URL."""
    p = locate(where)
    return None if isinstance(p, Location) else p.absolute().parent


def stamp(where: str | os.PathLike[str] | Location) -> object:
    """A token that changes whenever the file at ``where`` is rewritten: its ETag on an
    object store, its modification time and inode on a disk; ``(0, 0)`` if missing."""
    p = locate(where)
    try:
        if isinstance(p, Location):
            return p.stamp()
        st = os.stat(p)
        return (st.st_mtime_ns, st.st_ino)
    except OSError:
        return (0, 0)


def place_name(where: str | os.PathLike[str] | Location) -> str:
    """``where`` for a message: "at this URL" for a URL, else "in NAME"."""
    p = locate(where)
    return "at this URL" if isinstance(p, Location) else f"in {p.name}"


def rmtree(where: Path | Location) -> None:
    """Delete a folder (or prefix) and everything in it; nothing there is no error."""
    if isinstance(where, Location):
        where.rmtree()
    else:
        shutil.rmtree(where, ignore_errors=True)


def write_atomic(where: Path | Location, data: bytes) -> None:
    """Write a whole file that readers see complete or not at all (locally: a temporary
    sibling renamed over it; on object stores a single object write is atomic)."""
    if isinstance(where, Location):
        where.write_bytes(data)
        return
    tmp = where.with_name(f".{where.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, where)


class _Stream:
    """A write-only, unseekable view of a remote file (zipfile then writes a stream)."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f, self._n = f, 0

    def write(self, data: Any) -> int:
        n = self._f.write(data)
        self._n += len(memoryview(data).cast("B"))
        return n

    def tell(self) -> int:
        return self._n

    def flush(self) -> None:
        """Nothing: the object is written when complete."""


@contextlib.contextmanager
def atomic_writer(where: Path | Location) -> Iterator[Any]:
    """``with atomic_writer(p) as f: f.write(...)``: ``p`` appears only when the block
    ends without an error (locally: a temporary sibling, synced, renamed over ``p``;
    remotely: one object upload, abandoned on an error). The remote stream cannot seek."""
    if isinstance(where, Location):
        f = where.open("wb")
        try:
            yield _Stream(f)
        except BaseException:
            with contextlib.suppress(Exception):
                f.discard()  # type: ignore[attr-defined]
            f.closed = True  # type: ignore[misc]  # never upload what was cut short
            raise
        where._call(f.close, writing=True)
        return
    tmp = where.with_suffix(f".{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, where)
