"""The SQLite label store: round trip through kite_data.labels.read_labels, two writer
processes at once, a writer killed inside a transaction, changed/moved image detection."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest

from kite_data.labels import read_labels

from annotator.session import DeleteLabel, Draft, SaveLabel, SetStatus
from annotator.store import ItemRef, LabelStore, sha256_file


def _refs(n: int) -> list[ItemRef]:
    return [ItemRef("episode", episode_file=f"ep{i}.mcap", episode_id=f"ep{i}", step=0,
                    frame_time_ns=1000 + i, camera="front") for i in range(n)]


def _human(key: int, text: str, u: float, v: float, label_id=None) -> Draft:
    return Draft(key, text, "pick", u, v, "human", label_id)


def test_round_trip_history_and_read_labels(tmp_path):
    path = tmp_path / "labels.sqlite"
    store = LabelStore(path)
    ids, changed = store.sync_items(_refs(3) + [ItemRef("image", image_path="a.png", image_sha256="ab")])
    assert len(ids) == 4 and changed == []
    assert store.sync_items(_refs(3))[0] == ids[:3]  # idempotent: same ids, no duplicates
    created = store.apply([SaveLabel(ids[0], _human(1, "the lemon", 10.5, 20.25)),
                           SaveLabel(ids[1], Draft(2, "open the drawer", "open", 3, 4, "corrected"))],
                          labeler="ann")
    assert set(created) == {1, 2}
    store.apply([SaveLabel(ids[0], _human(1, "the yellow lemon", 11.0, 21.0, created[1]))], "ann")
    store.apply([SetStatus(ids[2], "rejected"), SaveLabel(ids[2], _human(3, "x", 1, 1))], "ann")
    store.apply([SaveLabel(ids[3], _human(4, "the mug", 5, 6))], "ann")
    lid_mug = store.stored_drafts([ids[3]])[0].label_id
    store.apply([DeleteLabel(ids[3], lid_mug)], "ann")

    rows = read_labels(path)  # rejected item and deleted label are left out
    assert [(r.item_id, r.instruction, r.u, r.v, r.source, r.labeler) for r in rows] == [
        (ids[0], "the yellow lemon", 11.0, 21.0, "human", "ann"),
        (ids[1], "open the drawer", 3.0, 4.0, "corrected", "ann")]
    assert rows[0].episode_file == "ep0.mcap" and rows[0].step == 0 and rows[0].camera == "front"
    hist = store.history(ids[0])
    assert [h.action for h in hist] == ["create", "update"]
    assert hist[1].before["instruction"] == "the lemon" and hist[1].after["instruction"] == "the yellow lemon"
    assert [h.action for h in store.history(ids[3])] == ["create", "delete"]
    assert store.statuses()[ids[2]] == "rejected"
    with pytest.raises(ValueError, match="does not belong"):
        store.apply([SaveLabel(ids[1], _human(1, "crossed", 0, 0, created[1]))])
    assert read_labels(path)[0].instruction == "the yellow lemon"  # failed transaction left nothing


def _writer_process(path: str, labeler: str, item_ids: list[int], n: int, barrier) -> None:
    store = LabelStore(path)
    barrier.wait(30)  # start together so the writers really contend
    for k in range(n):
        item = item_ids[k % len(item_ids)]
        store.apply([SaveLabel(item, _human(k + 1, f"{labeler} {k}", float(k), float(k) + 0.5))], labeler)
        time.sleep(0.0005)  # a labeler pauses between saves; without it one writer can hog the lock


def test_two_writer_processes(tmp_path):
    path = tmp_path / "labels.sqlite"
    ids, _ = LabelStore(path).sync_items(_refs(4))
    n = 200
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_writer_process, args=(str(path), who, ids, n, barrier))
             for who in ("alice", "bob")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    rows = read_labels(path)
    assert len(rows) == 2 * n
    for who in ("alice", "bob"):
        mine = sorted((r for r in rows if r.labeler == who), key=lambda r: r.u)
        assert [r.instruction for r in mine] == [f"{who} {k}" for k in range(n)]
        assert [r.item_id for r in mine] == [ids[k % len(ids)] for k in range(n)]  # nothing crossed
    order = [r.labeler for r in rows]  # created_ns order
    switches = sum(a != b for a, b in zip(order, order[1:]))
    print(f"writer interleaving: {switches} switches between processes")
    assert switches > 1, "the two writers did not overlap; the test checked nothing concurrent"
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert con.execute("SELECT COUNT(*) FROM label_history WHERE action='create'").fetchone()[0] == 2 * n


_CRASH = textwrap.dedent("""
    import sys, time
    from annotator import store as st
    from annotator.session import Draft, SaveLabel
    s = st.LabelStore(sys.argv[1])
    ids = [int(x) for x in sys.argv[2].split(",")]
    s.apply([SaveLabel(ids[0], Draft(1, "committed", "pick", 1.0, 2.0, "human"))], "crash")
    real = st.LabelStore._history
    calls = []
    def slow_history(self, con, *a):
        real(self, con, *a)
        calls.append(1)
        if len(calls) == 3:  # two label rows written inside the open transaction
            print("IN_TRANSACTION", flush=True)
            time.sleep(60)
    st.LabelStore._history = slow_history
    s.apply([SaveLabel(ids[1], Draft(2, "lost-a", "pick", 3.0, 4.0, "human")),
             SaveLabel(ids[1], Draft(3, "lost-b", "pick", 5.0, 6.0, "human")),
             SaveLabel(ids[1], Draft(4, "lost-c", "pick", 7.0, 8.0, "human"))], "crash")
""")


def test_writer_killed_inside_a_transaction(tmp_path):
    path = tmp_path / "labels.sqlite"
    ids, _ = LabelStore(path).sync_items(_refs(2))
    proc = subprocess.Popen([sys.executable, "-c", _CRASH, str(path), ",".join(map(str, ids))],
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout.readline().strip() == "IN_TRANSACTION"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    rows = read_labels(path)
    assert [r.instruction for r in rows] == ["committed"]
    store = LabelStore(path)  # the store opens and takes writes after the crash
    store.apply([SaveLabel(ids[1], _human(9, "after crash", 1, 1))], "x")
    assert [r.instruction for r in read_labels(path)] == ["committed", "after crash"]
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert con.execute("SELECT COUNT(*) FROM label_history").fetchone()[0] == 2


def test_changed_and_moved_images_are_reported(tmp_path):
    img = tmp_path / "images" / "a.png"
    img.parent.mkdir()
    img.write_bytes(b"\x89PNG first version")
    path = tmp_path / "labels.sqlite"
    store = LabelStore(path)
    sha1 = sha256_file(img)
    ids, changed = store.sync_items([ItemRef("image", image_path="a.png", image_sha256=sha1),
                                     ItemRef("image", image_path="b.png", image_sha256="00")])
    assert changed == []
    img.write_bytes(b"\x89PNG second version")
    sha2 = sha256_file(img)
    assert sha2 != sha1
    ids2, changed = store.sync_items([ItemRef("image", image_path="a.png", image_sha256=sha2)])
    assert ids2 == ids[:1]
    assert [(c.item_id, c.image_path, c.stored_sha256, c.current_sha256) for c in changed] == [
        (ids[0], "a.png", sha1, sha2)]
    # b.png is gone from the directory: the store item is an orphan.
    orphans = store.orphans([ItemRef("image", image_path="a.png", image_sha256=sha2)])
    assert [(i, r.image_path) for i, r in orphans] == [(ids[1], "b.png")]
