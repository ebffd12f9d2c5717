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
    j = Journal.open(path)
    st = j.state()
    assert st.done == [0] and st.pending is None
    assert j.records[-1]["event"] == "repair"
    j.close()
    assert path.read_text().endswith("\n")
    assert Journal.open(path).state().done == [0]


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
