"""Stores at fsspec URLs: a real S3-compatible server (moto, its own process), ingest
(tasks, worker processes, kill and resume), info, classify, render, kill and resume,
worker processes, exports and the exposure dry run on ``s3://``, ``file://`` URLs, and
the one-line errors of bad URLs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from test_ingest_scale import interrupt_after, make_raw, raw_args

pytest.importorskip("s3fs", reason="s3fs is in the test extras")
pytest.importorskip("moto.server", reason="moto[server] is in the test extras")

from holostream.cli import main  # noqa: E402
from holostream.errors import StoreError  # noqa: E402
from holostream.hw.print_demo import synthetic_frames  # noqa: E402
from holostream.params import (
    ClassifyParams,  # noqa: E402
    RenderParams,  # noqa: E402
)
from holostream.raycast.derive import classify, require_classified  # noqa: E402
from holostream.raycast.render import render  # noqa: E402
from holostream.raycast.transfer import TransferFunction  # noqa: E402
from holostream.store.frames import FrameWriter, open_frames  # noqa: E402
from holostream.store.ingest import ingest  # noqa: E402
from holostream.store.location import Location, locate  # noqa: E402
from holostream.store.preprocess import PreprocessParams  # noqa: E402
from holostream.store.readers import ReaderOptions  # noqa: E402
from holostream.store.volume import open_volume  # noqa: E402

BUCKET = "holo"
TF = "0:0,1500:0,2200:0.4,4095:1"
ARGS = ["--views", "24", "--width", "40", "--view-group", "12", "--band-rows", "8"]
CONFIG = "[render]\nslab = 4\n[render.printer]\nviewing_distance = 80.0\n"
#: a scan of 8 ingest tasks (64 planes of 512 x 32 after the reorientation), an
#: out-of-core reorientation (a prior pass, its scratch transpose) and a 3-D box filter
RAW_SHAPE = (32, 512, 512)
PREPROCESS = ["--axes", "y,z,x", "--box", "3"]
CREDENTIALS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
               "AWS_DEFAULT_REGION": "us-east-1"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def moto_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The S3 server's request log (one line per request)."""
    return tmp_path_factory.mktemp("moto") / "moto.log"


@pytest.fixture(scope="module")
def s3(moto_log: Path) -> Iterator[str]:
    """A moto S3 server in its own process, credentials and endpoint in the environment
    (inherited by subprocesses and cluster workers), and a bucket; yields the endpoint."""
    port = _free_port()
    endpoint = f"http://127.0.0.1:{port}"
    log = moto_log.open("w")
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                               "-p", str(port)], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=1)
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError("the moto S3 server did not start") from None
                time.sleep(0.1)
        with pytest.MonkeyPatch.context() as mp:
            for key, value in {**CREDENTIALS, "AWS_ENDPOINT_URL": endpoint}.items():
                mp.setenv(key, value)
            import fsspec

            fsspec.filesystem("s3", use_listings_cache=False).mkdir(BUCKET)
            yield endpoint
    finally:
        server.terminate()
        server.wait(10)
        log.close()


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small CT-like phantom as a NumPy file (ingested like any scan)."""
    rng = np.random.default_rng(5)
    v = ndimage.gaussian_filter(rng.normal(size=(48, 32, 40)), 1.5)
    path = tmp_path_factory.mktemp("scan") / "phantom.npy"
    np.save(path, np.clip(2000 + 5000 * v, 0, 4095).astype(np.uint16))
    return path


@pytest.fixture(scope="module")
def local(scan: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same pipeline on the local disk: the reference for every URL run."""
    tmp = tmp_path_factory.mktemp("local")
    vol = tmp / "vol.zarr"
    ingest(scan, vol, progress=False)
    classify(vol, _cparams(), progress=False)
    frames = tmp / "frames.zarr"
    render(vol, frames, _params(), group=12, band=8, progress=False)
    return {"vol": vol, "frames": frames, "tmp": tmp}


@pytest.fixture(scope="module")
def volume_url(s3: str, scan: Path, local: dict[str, Path]) -> str:
    """The scan ingested to S3 by the CLI (endpoint from fsspec's environment config),
    then classified there."""
    url = f"s3://{BUCKET}/vol.zarr"
    env = {k: v for k, v in os.environ.items() if k != "AWS_ENDPOINT_URL"}
    env["FSSPEC_S3_ENDPOINT_URL"] = s3
    r = subprocess.run([sys.executable, "-m", "holostream.cli", "-q", "ingest", str(scan),
                        "-o", url], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    classify(url, _cparams(), progress=False)
    return url


def _cparams() -> ClassifyParams:
    return ClassifyParams(tf=TransferFunction.parse(TF))


def _render_cmd(vol: str | Path, out: str | Path, tmp: Path, *extra: str) -> list[str]:
    cfg = tmp / "render.toml"
    cfg.write_text(CONFIG)
    return [sys.executable, "-m", "holostream.cli", "render", str(vol), "-o", str(out), *ARGS,
            "--config", str(cfg), *extra]


def _params() -> RenderParams:
    return RenderParams.from_dict({"slab": 4, "printer": {"views": 24,
                                                          "viewing_distance": 80.0},
                                   "width": 40})


def _same_frames(a: str | Path, b: str | Path) -> bool:
    fa, fb = open_frames(a), open_frames(b)
    return np.array_equal(fa.color[:], fb.color[:]) and \
        np.array_equal(fa.coverage[:], fb.coverage[:])


def _s3fs():
    import fsspec

    return fsspec.filesystem("s3", use_listings_cache=False)


# ---------------------------------------------------------------- volume stores

def test_ingest_info_and_classify_on_s3_equal_local(volume_url: str, local: dict[str, Path],
                                                    capsys: pytest.CaptureFixture) -> None:
    remote, ref = open_volume(volume_url), open_volume(local["vol"])
    assert isinstance(remote.path, Location) and str(remote.path) == volume_url
    assert remote.content_key == ref.content_key
    assert np.array_equal(remote.data[:], ref.data[:])
    assert remote.attrs["histogram"] == ref.attrs["histogram"]
    for name in ("gradient", "opacity", "occupancy", "plane_max"):
        assert np.array_equal(remote.array(name)[:], ref.array(name)[:]), name
        assert remote.key_of(name) == ref.key_of(name), name
    assert all(s.current for s in remote.status())
    # written in place: no temporary arrays, no done markers, no partial sibling left
    fs = _s3fs()
    assert sorted(p.rsplit("/", 1)[-1] for p in fs.ls(f"{BUCKET}/vol.zarr")) == \
        ["data", "gradient", "occupancy", "opacity", "plane_max", "zarr.json"]
    assert not fs.exists(f"{BUCKET}/vol.zarr/opacity/_done")
    assert main(["info", volume_url]) == 0
    out = capsys.readouterr().out
    assert volume_url in out and "48 planes x 32 rows x 40 columns" in out
    # a second classify with the same mapping recomputes nothing
    assert not classify(volume_url, _cparams(), progress=False).opacity_computed


def test_incomplete_derived_array_on_s3_is_refused_and_rebuilt(volume_url: str,
                                                                local: dict[str, Path]) -> None:
    fs = _s3fs()
    # a pass killed before it finished: its first array, marked complete last, is not
    meta_key = f"{BUCKET}/vol.zarr/opacity/zarr.json"
    meta = json.loads(fs.cat_file(meta_key))
    meta["attributes"]["complete"] = False
    fs.pipe_file(meta_key, json.dumps(meta).encode())
    assert not open_volume(volume_url).status()[2].current
    with pytest.raises(StoreError, match="opacity.*stale"):
        require_classified(volume_url)
    result = classify(volume_url, _cparams(), progress=False)
    assert result.opacity_computed and not result.gradient_computed
    require_classified(volume_url)
    assert np.array_equal(open_volume(volume_url).array("occupancy")[:],
                          open_volume(local["vol"]).array("occupancy")[:])


# ---------------------------------------------------------------- ingest tasks

@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A raw scan of :data:`RAW_SHAPE`, and its serial ingest on the local disk."""
    tmp = tmp_path_factory.mktemp("raw")
    path = make_raw(tmp / "v.raw", RAW_SHAPE, repeat=16)
    ingest(path, tmp / "serial.zarr", reader=ReaderOptions(format="raw", shape=RAW_SHAPE,
                                                           dtype="uint16"),
           preprocess=PreprocessParams(axes="y,z,x", box=3), progress=False)
    return path, tmp / "serial.zarr"


def _same_volume(a: str | Path, b: str | Path) -> None:
    """Same data bit for bit, content key, histogram and value range; both complete."""
    va, vb = open_volume(a), open_volume(b)
    assert np.array_equal(va.data[:], vb.data[:])
    for key in ("content_key", "histogram", "value_range", "shape", "spacing", "origin"):
        assert va.attrs[key] == vb.attrs[key], key


def _work_left(fs, key: str) -> list[str]:
    return [n for n in ("_done", "_scratch", "_ingest.json") if fs.exists(f"{key}/{n}")]


def test_ingest_to_s3_on_two_workers_equals_local_serial(s3: str, raw: tuple[Path, Path],
                                                         moto_log: Path) -> None:
    """Tasks on two worker processes write their planes straight into the URL; the
    reorientation's scratch transpose is in the store at the URL, where both see it."""
    url = f"s3://{BUCKET}/ingest-workers.zarr"
    ingest(raw[0], url, reader=ReaderOptions(format="raw", shape=RAW_SHAPE, dtype="uint16"),
           preprocess=PreprocessParams(axes="y,z,x", box=3), progress=False, workers=2)
    _same_volume(url, raw[1])
    assert _work_left(_s3fs(), f"{BUCKET}/ingest-workers.zarr") == []
    puts = [line for line in moto_log.read_text().splitlines() if "PUT /" in line]
    assert any("/ingest-workers.zarr/_scratch/transpose.zarr/c/" in p for p in puts)
    assert any("/ingest-workers.zarr/_done/planes-" in p for p in puts)


def _ingest_cli(*args: object, log: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "HOLOSTREAM_TASK_LOG": str(log)})


def test_ingest_to_s3_killed_resumes_refuses_changes_and_restarts(
        s3: str, raw: tuple[Path, Path], tmp_path: Path, moto_log: Path) -> None:
    url = f"s3://{BUCKET}/ingest-killed.zarr"
    key = f"{BUCKET}/ingest-killed.zarr"
    base = [*raw_args(raw[0], RAW_SHAPE), *PREPROCESS]
    log1, log2 = tmp_path / "run1.log", tmp_path / "run2.log"
    proc = interrupt_after(["-q", "ingest", *base, "-o", url], log1, signal.SIGKILL, after=2)
    assert proc.returncode == -signal.SIGKILL
    finished = _lines(log1)
    assert 2 <= len(finished) < 8
    fs = _s3fs()
    assert fs.exists(f"{key}/_ingest.json") and len(fs.ls(f"{key}/_done")) >= 2
    with pytest.raises(StoreError, match="incomplete volume store"):
        open_volume(url)  # written in place, marked complete: false

    changed = _ingest_cli("-q", "ingest", *raw_args(raw[0], RAW_SHAPE), "--axes", "y,z,x",
                          "--box", "5", "-o", url, log=tmp_path / "changed.log")
    lines = changed.stderr.strip().splitlines()
    assert changed.returncode == 2 and len(lines) == 1, changed.stderr
    assert url in lines[0] and "preprocess option box changed" in lines[0]
    assert "--restart" in lines[0]
    assert len(fs.ls(f"{key}/_done")) >= len(finished)  # refused, not touched

    rerun = _ingest_cli("ingest", *base, "-o", url, log=log2)
    assert rerun.returncode == 0, rerun.stderr
    assert "resuming" in rerun.stderr
    again = _lines(log2)
    assert not set(finished) & set(again)  # no finished task was recomputed
    assert len(set(finished) | set(again)) == 8 and len(again) == len(set(again))
    _same_volume(url, raw[1])
    assert _work_left(fs, key) == []
    # without a cluster the scratch transpose is local: never uploaded
    assert not any(f"PUT /{key}/_scratch/" in line for line in
                   moto_log.read_text().splitlines())

    # Ctrl-C keeps the finished planes; --restart discards them for other inputs
    other = f"s3://{BUCKET}/ingest-restart.zarr"
    proc = interrupt_after(["ingest", *base, "-o", other], tmp_path / "run3.log",
                           signal.SIGINT, after=1)
    err = proc.stderr.read()
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err.strip().splitlines()[-1]
    fresh = _ingest_cli("-q", "ingest", *raw_args(raw[0], RAW_SHAPE), "--axes", "y,z,x",
                        "--box", "5", "--restart", "-o", other, log=tmp_path / "run4.log")
    assert fresh.returncode == 0, fresh.stderr
    assert len(_lines(tmp_path / "run4.log")) == 8  # all of it, nothing of the old run
    vol = open_volume(other)
    assert vol.attrs["provenance"]["params"]["preprocess"]["box"] == 5
    assert vol.shape == (512, 32, 512) and _work_left(fs, f"{BUCKET}/ingest-restart.zarr") == []


# ---------------------------------------------------------------- renders

def test_render_s3_to_s3_equals_local_and_exports(volume_url: str, local: dict[str, Path],
                                                  tmp_path: Path) -> None:
    url = f"s3://{BUCKET}/frames.zarr"
    frames = render(volume_url, url, _params(), group=12, band=8, progress=False)
    assert str(frames.path) == url and frames.complete
    assert _same_frames(url, local["frames"])
    fs = _s3fs()
    assert not fs.exists(f"{BUCKET}/frames.zarr/_done")
    assert not fs.exists(f"{BUCKET}/frames.zarr/_checkpoints")
    # outputs read the frame store URL and write local files
    assert main(["-q", "export", url, "--format", "png", "-o", str(tmp_path / "png")]) == 0
    assert len(list((tmp_path / "png").glob("*.png"))) == 24
    assert main(["-q", "view", url, "-o", str(tmp_path / "viewer")]) == 0
    assert "frames.zarr" in (tmp_path / "viewer" / "index.html").read_text()
    # an existing render is replaced only with --overwrite; --restart never deletes it
    with pytest.raises(StoreError, match="output exists"):
        render(volume_url, url, _params(), group=12, band=8, progress=False, restart=True)
    assert open_frames(url).complete


def test_sigkill_on_s3_then_resume_gives_identical_frames(volume_url: str,
                                                          local: dict[str, Path],
                                                          tmp_path: Path) -> None:
    url = f"s3://{BUCKET}/killed.zarr"
    log1, log2 = tmp_path / "run1.log", tmp_path / "run2.log"
    env = {**os.environ, "HOLOSTREAM_TASK_LOG": str(log1)}
    proc = subprocess.Popen(_render_cmd(volume_url, url, tmp_path, "-q"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    fs = _s3fs()
    ckpts = f"{BUCKET}/killed.zarr/_checkpoints"

    def progressed() -> bool:
        writes = sum(line.startswith("write ") for line in _lines(log1))
        return writes >= 2 and bool(fs.exists(ckpts) and fs.ls(ckpts))

    deadline = time.monotonic() + 120
    while not progressed() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the render finished before it could be killed"
    with pytest.raises(StoreError, match="incomplete frames store"):
        open_frames(url)
    written = {line.split()[1] for line in _lines(log1) if line.startswith("write ")}
    # a chain marked done in the store just before the kill has no "write" line yet
    done = f"{BUCKET}/killed.zarr/_done"
    written |= {p.rsplit("/", 1)[-1] for p in fs.ls(done)} if fs.exists(done) else set()
    env["HOLOSTREAM_TASK_LOG"] = str(log2)
    r = subprocess.run(_render_cmd(volume_url, url, tmp_path), env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    again = {line.split()[1] for line in _lines(log2)}
    assert not again & written  # no finished chain ran again, not even one step
    assert len(again | written) == 2 * 4
    assert _same_frames(url, local["frames"])
    assert not fs.exists(f"{BUCKET}/killed.zarr/_done") and not fs.exists(ckpts)


def _lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()] \
        if path.exists() else []


def test_restart_discards_only_an_interrupted_render_on_s3(s3: str) -> None:
    url = f"s3://{BUCKET}/restart.zarr"
    FrameWriter(url, 2, 3, 4, 3, {"render_key": "a"}, resume=True).mark_done(["t0"])
    with pytest.raises(StoreError, match="different inputs.*--restart"):
        FrameWriter(url, 2, 3, 4, 3, {"render_key": "b"}, resume=True)
    FrameWriter.discard_partial(url)
    assert not _s3fs().exists(f"{BUCKET}/restart.zarr")
    done = FrameWriter(url, 2, 3, 4, 3, {"render_key": "b"}, resume=True).publish()
    FrameWriter.discard_partial(url)
    assert open_frames(url).complete and done.shape == (2, 3, 4)


def test_two_worker_processes_render_from_s3_like_threads(volume_url: str,
                                                          local: dict[str, Path]) -> None:
    url = f"s3://{BUCKET}/workers.zarr"
    render(volume_url, url, _params(), group=12, band=8, progress=False, workers=2)
    assert _same_frames(url, local["frames"])


# ---------------------------------------------------------------- exposure jobs

def test_expose_dry_run_reads_frames_from_s3(s3: str, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture) -> None:
    url = f"s3://{BUCKET}/expose.zarr"
    synthetic_frames(url, views=100)
    monkeypatch.chdir(tmp_path)
    assert main(["expose", url, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"300 exposures of {url}" in out and "no device was touched" in out
    assert not list(tmp_path.iterdir())  # a dry run writes no journal
    from holostream.hw.expose import default_journal

    assert default_journal(url, "rainbow") == tmp_path / "expose.zarr.rainbow.journal.jsonl"
    err = _one_line_error(["expose", url, "--dry-run", "--journal", f"s3://{BUCKET}/j.jsonl"],
                          capsys)
    assert "journal must be a local file" in err and f"s3://{BUCKET}/j.jsonl" in err
    # an interrupted render there is refused naming its missing views
    partial = f"s3://{BUCKET}/expose-partial.zarr"
    tasks = [{"name": f"t{v}", "v0": v, "v1": v + 1, "y0": 0, "y1": 8} for v in range(4)]
    writer = FrameWriter(partial, 4, 8, 8, band=8, attrs={"render_key": "k", "tasks": tasks})
    writer.mark_done(["t0", "t2"])
    err = _one_line_error(["expose", partial, "--dry-run"], capsys)
    assert partial in err and "views 1, 3 (2 of 4) are missing" in err


# ---------------------------------------------------------------- file:// and errors

def test_file_urls_are_local_paths(scan: Path, local: dict[str, Path], tmp_path: Path) -> None:
    vol_url = (tmp_path / "vol.zarr").as_uri()
    assert locate(vol_url) == tmp_path / "vol.zarr"
    ingest(scan, vol_url, progress=False)
    classify(vol_url, _cparams(), progress=False)
    frames_url = (tmp_path / "frames.zarr").as_uri()
    render(vol_url, frames_url, _params(), group=12, band=8, progress=False)
    assert (tmp_path / "frames.zarr" / "zarr.json").is_file()
    assert _same_frames(frames_url, local["frames"])


def _one_line_error(args: list[str], capsys: pytest.CaptureFixture) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    return err


def test_bad_urls_fail_with_one_line_naming_them(s3: str, scan: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture) -> None:
    import fsspec

    err = _one_line_error(["info", "nosuch://bucket/vol.zarr"], capsys)
    assert "nosuch://bucket/vol.zarr" in err and "unknown storage protocol" in err
    err = _one_line_error(["info", "s3://no-such-bucket/vol.zarr"], capsys)
    assert "s3://no-such-bucket/vol.zarr" in err and "bucket 'no-such-bucket' does not" in err
    err = _one_line_error(["-q", "ingest", str(scan), "-o", "s3://no-such-bucket/v.zarr"],
                          capsys)
    assert "s3://no-such-bucket/v.zarr" in err and "does not exist" in err
    # an endpoint nothing listens on (fsspec config, one attempt instead of retries)
    monkeypatch.setitem(fsspec.config.conf, "s3", {
        "endpoint_url": f"http://127.0.0.1:{_free_port()}",
        "config_kwargs": {"retries": {"max_attempts": 1}}})
    err = _one_line_error(["info", f"s3://{BUCKET}/vol.zarr"], capsys)
    assert f"s3://{BUCKET}/vol.zarr" in err and "cannot reach the storage" in err
    monkeypatch.delitem(fsspec.config.conf, "s3")
    # s3fs missing: fsspec cannot import its S3 file system
    from holostream.store import location

    monkeypatch.setitem(sys.modules, "s3fs", None)
    monkeypatch.delitem(sys.modules["fsspec.registry"]._registry, "s3", raising=False)
    location._filesystem_class.cache_clear()
    try:
        err = _one_line_error(["info", f"s3://{BUCKET}/vol.zarr"], capsys)
    finally:
        location._filesystem_class.cache_clear()
    assert f"s3://{BUCKET}/vol.zarr" in err and "s3fs" in err
