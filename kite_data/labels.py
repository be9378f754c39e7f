"""The label store layout (SQLite) shared by the annotator (writer) and the dataset builder
(reader). The annotator owns writing; this module owns the table layout and reading, so
``kite_data`` never imports ``annotator``.

Tables (see :data:`DDL`):

* ``items`` — one row per thing to label. ``kind`` = 'episode' (the grounding-camera frame of a
  recorded episode step; referenced by ``episode_file`` relative to the episodes directory,
  ``episode_id``, ``step`` and ``frame_time_ns``, no image copy) or 'image' (a plain RGB image;
  ``image_path`` relative to the images directory plus ``image_sha256`` of its bytes, so a
  moved or changed file is detected).
* ``labels`` — one row per (item, instruction, keypoint). ``source`` is 'human' (a new label) or
  'corrected' (a projected keypoint moved by a person; it replaces the projected keypoint of the
  same episode ``step``). ``deleted`` = 1 hides a label without losing it.
* ``label_history`` — append-only audit log of every change (JSON before/after), used for undo.
"""

from __future__ import annotations

import logging
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from kite_data import schema

log = logging.getLogger(__name__)

DDL = f"""
CREATE TABLE IF NOT EXISTS {schema.LABELS_TABLE_ITEMS} (
    item_id        INTEGER PRIMARY KEY,
    kind           TEXT NOT NULL CHECK (kind IN ('episode', 'image')),
    episode_file   TEXT,          -- relative to the episodes dir (kind='episode')
    episode_id     TEXT,
    step           INTEGER,       -- skill segment of the episode
    frame_time_ns  INTEGER,       -- log time of the grounding-camera frame
    camera         TEXT,
    image_path     TEXT,          -- relative to the images dir (kind='image')
    image_sha256   TEXT,
    status         TEXT NOT NULL DEFAULT 'todo' CHECK (status IN ('todo', 'labeled', 'rejected', 'skipped')),
    updated_ns     INTEGER NOT NULL DEFAULT 0,
    UNIQUE (kind, episode_file, step, image_path)
);
CREATE TABLE IF NOT EXISTS {schema.LABELS_TABLE_LABELS} (
    label_id     INTEGER PRIMARY KEY,
    item_id      INTEGER NOT NULL REFERENCES {schema.LABELS_TABLE_ITEMS}(item_id),
    instruction  TEXT NOT NULL,
    skill        TEXT NOT NULL,
    u            REAL NOT NULL,   -- pixel column, kite_data.geometry convention
    v            REAL NOT NULL,   -- pixel row
    source       TEXT NOT NULL CHECK (source IN ('human', 'corrected')),
    labeler      TEXT NOT NULL DEFAULT '',
    created_ns   INTEGER NOT NULL,
    updated_ns   INTEGER NOT NULL,
    deleted      INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS {schema.LABELS_TABLE_HISTORY} (
    history_id   INTEGER PRIMARY KEY,
    label_id     INTEGER,
    item_id      INTEGER,
    action       TEXT NOT NULL,   -- create | update | delete | status
    before_json  TEXT,
    after_json   TEXT,
    labeler      TEXT NOT NULL DEFAULT '',
    created_ns   INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS labels_item ON {schema.LABELS_TABLE_LABELS}(item_id);
"""


@dataclass(frozen=True)
class StoredLabel:
    """A live (not deleted) label joined with its item."""

    label_id: int
    item_id: int
    kind: str  # 'episode' | 'image'
    episode_file: str | None
    episode_id: str | None
    step: int | None
    frame_time_ns: int | None
    camera: str | None
    image_path: str | None
    image_sha256: str | None
    item_status: str
    instruction: str
    skill: str
    u: float
    v: float
    source: str  # 'human' | 'corrected'
    labeler: str
    created_ns: int


def connect(path: str | Path) -> sqlite3.Connection:
    """Open (creating if needed) a label store in WAL mode with the layout above."""
    con = sqlite3.connect(str(path), timeout=30.0, isolation_level=None)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
    con.execute("PRAGMA foreign_keys=ON")
    con.executescript(DDL)
    return con


def read_labels(path: str | Path) -> list[StoredLabel]:
    """All live labels of items that are not rejected, oldest first.

    Raises FileNotFoundError naming the path when the store does not exist (we never create
    an empty store on the read side, so a typo is not silently a dataset without labels).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"label store not found: {path}")
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
    try:
        rows = con.execute(
            f"""SELECT l.label_id, l.item_id, i.kind, i.episode_file, i.episode_id, i.step,
                       i.frame_time_ns, i.camera, i.image_path, i.image_sha256, i.status,
                       l.instruction, l.skill, l.u, l.v, l.source, l.labeler, l.created_ns
                FROM {schema.LABELS_TABLE_LABELS} l
                JOIN {schema.LABELS_TABLE_ITEMS} i ON i.item_id = l.item_id
                WHERE l.deleted = 0 AND i.status != 'rejected'
                ORDER BY l.created_ns, l.label_id"""
        ).fetchall()
    except sqlite3.DatabaseError as e:
        raise ValueError(f"{path}: not a KITE label store ({e})") from e
    finally:
        con.close()
    return [StoredLabel(*r) for r in rows]
