"""The append-only exposure journal: replay, torn tails, refusals."""

from __future__ import annotations

import json

import pytest

from holostream.hw.journal import Journal, JournalError


def _journal(tmp_path, n=3):
    return Journal.create(tmp_path / "j.jsonl", {"plan_digest": "sha256:abc", "exposures": n})


def test_replay_done_pending_and_decisions(tmp_path):
    j = _journal(tmp_path)
    j.append({"event": "session", "session": 1})
    j.append({"event": "start", "i": 0})
    j.append({"event": "done", "i": 0})
    j.append({"event": "start", "i": 1})
    st = j.state()
    assert st.done == [0] and st.pending == 1 and st.next_index == 1
    j.append({"event": "fault", "i": 1, "during_exposure": True})
    j.append({"event": "decision", "i": 1, "decision": "redo"})
    assert j.state().pending is None and j.state().next_index == 1
    j.append({"event": "start", "i": 1})
    j.append({"event": "decision", "i": 1, "decision": "assume-exposed"})
    j.append({"event": "start", "i": 2})
    j.append({"event": "done", "i": 2})
    j.append({"event": "complete"})
    j.close()
    st = Journal.open(tmp_path / "j.jsonl").state()
    assert st.done == [0, 1, 2] and st.complete and st.sessions == 1 and len(st.faults) == 1
    lines = (tmp_path / "j.jsonl").read_text().splitlines()
    assert [json.loads(x)["seq"] for x in lines] == list(range(len(lines)))


def test_an_existing_journal_is_never_overwritten(tmp_path):
    _journal(tmp_path).close()
    with pytest.raises(JournalError, match="already exists"):
        _journal(tmp_path)


def test_torn_last_line_is_dropped_and_recorded(tmp_path):
    j = _journal(tmp_path)
    j.append({"event": "start", "i": 0})
    j.append({"event": "done", "i": 0})
    j.close()
    path = tmp_path / "j.jsonl"
    with open(path, "ab") as f:
        f.write(b'{"event":"start","i":1,"se')  # killed mid-write: fsync never returned
    with Journal.open(path, repair=False) as j:  # a dry run: read, nothing written
        assert j.state().pending == 1
    j = Journal.open(path)
    st = j.state()
    # the start may have reached the shutter: "started, not finished", never "never
    # happened" (issue 12: a torn start read as nothing exposed the slit twice)
    assert st.done == [0] and st.pending == 1
    assert j.records[-1]["event"] == "repair" and j.records[-1]["started"] == 1
    j.close()
    assert path.read_text().endswith("\n")
    assert Journal.open(path).state().pending == 1


@pytest.mark.parametrize("records", [
    [{"event": "done", "i": 0}],
    [{"event": "start", "i": 1}],
    [{"event": "start", "i": 0}, {"event": "start", "i": 1}],
    [{"event": "start", "i": 0}, {"event": "done", "i": 0}, {"event": "start", "i": 0}],
    [{"event": "decision", "i": 0, "decision": "redo"}],
    [{"event": "complete"}],
])
def test_inconsistent_journals_are_refused(tmp_path, records):
    j = _journal(tmp_path)
    for r in records:
        j.records.append({**r, "seq": len(j.records)})
    with pytest.raises(JournalError, match="inconsistent"):
        j.state()
    j.close()


def test_damage_inside_the_file_is_refused(tmp_path):
    j = _journal(tmp_path)
    j.append({"event": "start", "i": 0})
    j.close()
    path = tmp_path / "j.jsonl"
    text = path.read_text().splitlines()
    path.write_text(text[0] + "\n{garbage\n" + text[1] + "\n")
    with pytest.raises(JournalError, match="line 2 is damaged"):
        Journal.open(path)
    path.write_text('{"event": "start"}\n')
    with pytest.raises(JournalError, match="not an exposure journal"):
        Journal.open(path)
    with pytest.raises(JournalError, match="no journal"):
        Journal.open(tmp_path / "missing.jsonl")


@pytest.mark.parametrize("torn, pending", [
    (b'{"event":"done","i":0,"sec', 0),       # the done is lost: exposure 0 stays pending
    (b'{"event":"fault","i":null', None),     # a fault announces nothing
    (b'{"ev', 1),                             # too short to tell: may have been a start
])
def test_torn_records_of_each_kind(tmp_path, torn, pending):
    j = _journal(tmp_path)
    j.append({"event": "start", "i": 0})
    if pending != 0:
        j.append({"event": "done", "i": 0})
    j.close()
    path = tmp_path / "j.jsonl"
    with open(path, "ab") as f:
        f.write(torn)
    with Journal.open(path) as j:
        assert j.state().pending == pending


def _append_under_file_size_limit(path, limit: int) -> None:
    """In a child process with RLIMIT_FSIZE = ``limit`` bytes: append a start record
    (the issue's reproduction: ``os.write`` returned a short count without raising)."""
    import subprocess
    import sys
    code = (
        "import resource, sys\n"
        "from holostream.hw.journal import Journal, JournalWriteError\n"
        f"j = Journal.open({str(path)!r})\n"
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))\n"
        "try:\n"
        "    j.append({'event': 'start', 'i': 1, 'digest': 'sha256:' + 'f' * 64})\n"
        "except JournalWriteError as exc:\n"
        "    print(exc.written, exc); sys.exit(7)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 7, done.stderr
    assert "cannot write the journal (start record)" in done.stdout
    assert 0 < int(done.stdout.split()[0]) < 100  # a part of it reached the file


def test_a_short_write_raises_and_resumes_as_started(tmp_path):
    j = _journal(tmp_path)
    j.append({"event": "start", "i": 0})
    j.append({"event": "done", "i": 0})
    j.close()
    path = tmp_path / "j.jsonl"
    size = path.stat().st_size
    _append_under_file_size_limit(path, size + 44)
    assert path.stat().st_size == size + 44  # torn: 44 bytes of the record
    with Journal.open(path) as j:
        st = j.state()
        assert st.pending == 1 and st.done == [0]


def test_no_record_after_a_failed_write(tmp_path):
    import errno
    import os
    j = _journal(tmp_path)
    j.append({"event": "start", "i": 0})
    real = os.write
    calls = []

    def short_then_full(fd, data):  # a disk that fills: a short write, then ENOSPC
        calls.append(len(data))
        if len(calls) > 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, bytes(data)[:10])
    try:
        os.write = short_then_full  # type: ignore[assignment]
        with pytest.raises(JournalError, match="cannot write the journal .*No space") as err:
            j.append({"event": "done", "i": 0})
    finally:
        os.write = real  # type: ignore[assignment]
    assert err.value.written == 20  # the loop went on after the first short write
    with pytest.raises(JournalError, match="failed an earlier write"):
        j.append({"event": "fault", "i": 0})
    j.close()
    with Journal.open(tmp_path / "j.jsonl") as j:
        assert j.state().pending == 0
