"""The annotator's writer side of the SQLite label store (layout: :mod:`kite_data.labels`).

Every write is one ``BEGIN IMMEDIATE`` transaction that changes the rows and appends to
``label_history`` together, so a crash loses at most the change in flight and the audit log
never disagrees with the labels. The store is shared by the threads of one app (one SQLite
connection per thread; WAL lets readers run beside the writer) and by several processes
(SQLite's file lock, with a busy timeout, serialises writers).
"""

from __future__ import annotations

import hashlib
import json
import logging
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from kite_data import labels as label_layout
from kite_data import schema

from annotator.session import Change, DeleteLabel, SaveLabel, SetStatus, StoredDraft

log = logging.getLogger(__name__)

ITEMS = schema.LABELS_TABLE_ITEMS
LABELS = schema.LABELS_TABLE_LABELS
HISTORY = schema.LABELS_TABLE_HISTORY


@dataclass(frozen=True)
class ItemRef:
    """Where an item's image comes from: an episode step frame or a plain image file."""

    kind: str  # 'episode' | 'image'
    episode_file: str | None = None  # relative to the episodes dir
    episode_id: str | None = None
    step: int | None = None
    frame_time_ns: int | None = None
    camera: str | None = None
    image_path: str | None = None  # relative to the images dir
    image_sha256: str | None = None


@dataclass(frozen=True)
class ImageChanged:
    """A plain image whose bytes no longer match the hash recorded when it was first queued."""

    item_id: int
    image_path: str
    stored_sha256: str
    current_sha256: str


@dataclass(frozen=True)
class HistoryRow:
    history_id: int
    label_id: int | None
    item_id: int | None
    action: str
    before: dict | None
    after: dict | None
    labeler: str
    created_ns: int


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _now_ns() -> int:
    return time.time_ns()


class LabelStore:
    """Writer for one label store file. Safe to share between threads."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._local = threading.local()
        self._write_lock = threading.Lock()  # one writer per process; SQLite locks across processes
        self._con()  # create the file and tables now, so a bad path fails at start-up

    def _con(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            try:
                con = label_layout.connect(self.path)
            except sqlite3.DatabaseError as e:
                raise ValueError(f"{self.path}: cannot open as a label store ({e})") from e
            self._local.con = con
        return con

    def close(self) -> None:
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
            self._local.con = None

    # ------------------------------------------------------------------ items

    def sync_items(self, refs: Sequence[ItemRef]) -> tuple[list[int], list[ImageChanged]]:
        """Insert the items not yet in the store; return their ids (in order) and images whose
        content changed since they were queued (their labels may no longer fit the image).

        SQLite treats NULLs as distinct in UNIQUE constraints, so we look items up by their
        identity with ``IS`` rather than relying on the table's UNIQUE clause.
        """
        ids: list[int] = []
        changed: list[ImageChanged] = []
        with self._write_lock:
            con = self._con()
            con.execute("BEGIN IMMEDIATE")
            try:
                for r in refs:
                    if r.kind == "episode":
                        row = con.execute(
                            f"SELECT item_id, image_sha256 FROM {ITEMS} WHERE kind='episode' "
                            "AND episode_file IS ? AND step IS ?", (r.episode_file, r.step)).fetchone()
                    elif r.kind == "image":
                        row = con.execute(
                            f"SELECT item_id, image_sha256 FROM {ITEMS} WHERE kind='image' "
                            "AND image_path IS ?", (r.image_path,)).fetchone()
                    else:
                        raise ValueError(f"item kind must be 'episode' or 'image', got {r.kind!r}")
                    if row is None:
                        cur = con.execute(
                            f"INSERT INTO {ITEMS} (kind, episode_file, episode_id, step, frame_time_ns,"
                            " camera, image_path, image_sha256, status, updated_ns)"
                            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'todo', ?)",
                            (r.kind, r.episode_file, r.episode_id, r.step, r.frame_time_ns, r.camera,
                             r.image_path, r.image_sha256, _now_ns()))
                        ids.append(int(cur.lastrowid))
                        continue
                    ids.append(int(row[0]))
                    if r.kind == "image" and row[1] != r.image_sha256:
                        changed.append(ImageChanged(int(row[0]), str(r.image_path), str(row[1]),
                                                    str(r.image_sha256)))
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise
        for c in changed:
            log.warning("%s: image %s changed since it was queued (sha256 %s -> %s); check its labels",
                        self.path, c.image_path, c.stored_sha256[:12], c.current_sha256[:12])
        return ids, changed

    def orphans(self, refs: Sequence[ItemRef]) -> list[tuple[int, ItemRef]]:
        """Stored items that no current file backs (episode or image moved, renamed, deleted)."""
        live = {(r.kind, r.episode_file, r.step, r.image_path) for r in refs}
        rows = self._con().execute(
            f"SELECT item_id, kind, episode_file, episode_id, step, frame_time_ns, camera,"
            f" image_path, image_sha256 FROM {ITEMS} ORDER BY item_id").fetchall()
        out = []
        for row in rows:
            ref = ItemRef(*row[1:])
            if (ref.kind, ref.episode_file, ref.step, ref.image_path) not in live:
                out.append((int(row[0]), ref))
        return out

    def statuses(self, item_ids: Iterable[int] | None = None) -> dict[int, str]:
        rows = self._con().execute(f"SELECT item_id, status FROM {ITEMS}").fetchall()
        wanted = None if item_ids is None else set(item_ids)
        return {int(i): s for i, s in rows if wanted is None or i in wanted}

    def item_ref(self, item_id: int) -> ItemRef:
        row = self._con().execute(
            f"SELECT kind, episode_file, episode_id, step, frame_time_ns, camera, image_path,"
            f" image_sha256 FROM {ITEMS} WHERE item_id = ?", (item_id,)).fetchone()
        if row is None:
            raise KeyError(f"{self.path}: no item {item_id}")
        return ItemRef(*row)

    # ------------------------------------------------------------------ labels

    def stored_drafts(self, item_ids: Iterable[int] | None = None) -> list[StoredDraft]:
        """Live labels (any item status), oldest first, to seed a session."""
        rows = self._con().execute(
            f"SELECT label_id, item_id, instruction, skill, u, v, source FROM {LABELS}"
            " WHERE deleted = 0 ORDER BY created_ns, label_id").fetchall()
        wanted = None if item_ids is None else set(item_ids)
        return [StoredDraft(int(a), int(b), c, d, float(e), float(f), g)
                for a, b, c, d, e, f, g in rows if wanted is None or b in wanted]

    def apply(self, changes: Sequence[Change], labeler: str = "") -> dict[int, int]:
        """Apply session changes in one transaction; returns {draft key: new label_id} for
        the labels it created."""
        created: dict[int, int] = {}
        if not changes:
            return created
        with self._write_lock:
            con = self._con()
            con.execute("BEGIN IMMEDIATE")
            try:
                for ch in changes:
                    if isinstance(ch, SaveLabel):
                        lid = self._save(con, ch, labeler)
                        if ch.draft.label_id is None:
                            created[ch.draft.key] = lid
                    elif isinstance(ch, DeleteLabel):
                        self._delete(con, ch, labeler)
                    elif isinstance(ch, SetStatus):
                        self._set_status(con, ch, labeler)
                    else:
                        raise TypeError(f"unknown change {ch!r}")
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise
        return created

    def _history(self, con, label_id, item_id, action, before, after, labeler) -> None:
        con.execute(
            f"INSERT INTO {HISTORY} (label_id, item_id, action, before_json, after_json, labeler,"
            " created_ns) VALUES (?, ?, ?, ?, ?, ?, ?)",
            (label_id, item_id, action, None if before is None else json.dumps(before),
             None if after is None else json.dumps(after), labeler, _now_ns()))

    def _row(self, con, label_id: int) -> dict | None:
        row = con.execute(f"SELECT item_id, instruction, skill, u, v, source, labeler, deleted"
                          f" FROM {LABELS} WHERE label_id = ?", (label_id,)).fetchone()
        if row is None:
            return None
        keys = ("item_id", "instruction", "skill", "u", "v", "source", "labeler", "deleted")
        return dict(zip(keys, row))

    def _save(self, con, ch: SaveLabel, labeler: str) -> int:
        d = ch.draft
        if d.u is None or d.v is None:
            raise ValueError(f"item {ch.item_id}: label without a keypoint cannot be stored")
        if d.source not in ("human", "corrected"):
            raise ValueError(f"item {ch.item_id}: label source must be human|corrected, got {d.source!r}")
        now = _now_ns()
        vals = {"item_id": ch.item_id, "instruction": d.instruction, "skill": d.skill,
                "u": float(d.u), "v": float(d.v), "source": d.source, "labeler": labeler, "deleted": 0}
        if d.label_id is None:
            cur = con.execute(
                f"INSERT INTO {LABELS} (item_id, instruction, skill, u, v, source, labeler,"
                " created_ns, updated_ns, deleted) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 0)",
                (ch.item_id, d.instruction, d.skill, float(d.u), float(d.v), d.source, labeler, now, now))
            lid = int(cur.lastrowid)
            self._history(con, lid, ch.item_id, "create", None, vals, labeler)
            return lid
        before = self._row(con, d.label_id)
        if before is None or before["item_id"] != ch.item_id:
            raise ValueError(f"{self.path}: label {d.label_id} does not belong to item {ch.item_id}")
        con.execute(
            f"UPDATE {LABELS} SET instruction=?, skill=?, u=?, v=?, source=?, labeler=?, updated_ns=?,"
            " deleted=0 WHERE label_id=?",
            (d.instruction, d.skill, float(d.u), float(d.v), d.source, labeler, now, d.label_id))
        self._history(con, d.label_id, ch.item_id, "update", before, vals, labeler)
        return d.label_id

    def _delete(self, con, ch: DeleteLabel, labeler: str) -> None:
        before = self._row(con, ch.label_id)
        if before is None or before["item_id"] != ch.item_id:
            raise ValueError(f"{self.path}: label {ch.label_id} does not belong to item {ch.item_id}")
        con.execute(f"UPDATE {LABELS} SET deleted=1, updated_ns=? WHERE label_id=?",
                    (_now_ns(), ch.label_id))
        self._history(con, ch.label_id, ch.item_id, "delete", before, {**before, "deleted": 1}, labeler)

    def _set_status(self, con, ch: SetStatus, labeler: str) -> None:
        row = con.execute(f"SELECT status FROM {ITEMS} WHERE item_id=?", (ch.item_id,)).fetchone()
        if row is None:
            raise ValueError(f"{self.path}: no item {ch.item_id}")
        con.execute(f"UPDATE {ITEMS} SET status=?, updated_ns=? WHERE item_id=?",
                    (ch.status, _now_ns(), ch.item_id))
        self._history(con, None, ch.item_id, "status", {"status": row[0]}, {"status": ch.status}, labeler)

    # ------------------------------------------------------------------ audit

    def history(self, item_id: int | None = None) -> list[HistoryRow]:
        q = (f"SELECT history_id, label_id, item_id, action, before_json, after_json, labeler,"
             f" created_ns FROM {HISTORY}")
        args: tuple = ()
        if item_id is not None:
            q, args = q + " WHERE item_id = ?", (item_id,)
        rows = self._con().execute(q + " ORDER BY history_id", args).fetchall()
        return [HistoryRow(a, b, c, d, None if e is None else json.loads(e),
                           None if f is None else json.loads(f), g, h) for a, b, c, d, e, f, g, h in rows]
