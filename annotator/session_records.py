"""Records the labeling session hands to the app and the store: label drafts, queue items,
store changes (save / delete / status), counts, and the session's error type. Pure data."""

from __future__ import annotations

from dataclasses import dataclass

from kite_data.schema import SOURCE_CORRECTED, SOURCE_HUMAN, SOURCE_PROJECTED  # noqa: F401 (re-exported)

STATUSES = ("todo", "labeled", "rejected", "skipped")  # the label store's items.status values



@dataclass(frozen=True)
class Draft:
    """One (instruction, skill, keypoint) label of an item as the labeler sees it.

    key: session-local identity (stable across edits and undo); label_id: the store row once
    saved, else None; u, v: pixel (column, row) in the kite_data.geometry convention, None until
    placed; source: 'projected' | 'corrected' | 'human'.
    """

    key: int
    instruction: str
    skill: str
    u: float | None
    v: float | None
    source: str
    label_id: int | None = None

    @property
    def complete(self) -> bool:
        return self.u is not None and self.v is not None and bool(self.instruction.strip())

    @property
    def storable(self) -> bool:
        return self.source != SOURCE_PROJECTED and self.complete


@dataclass(frozen=True)
class QueueItem:
    """An item to label. ``projected``: the auto-projected (u, v) keypoints (episode items)."""

    item_id: int
    kind: str  # 'episode' | 'image'
    title: str
    instruction: str = ""
    skill: str = ""
    projected: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class StoredDraft:
    """A label already in the store, to seed the session on start-up."""

    label_id: int
    item_id: int
    instruction: str
    skill: str
    u: float
    v: float
    source: str


@dataclass(frozen=True)
class SaveLabel:
    """Create (draft.label_id is None) or update a label row of item_id."""

    item_id: int
    draft: Draft


@dataclass(frozen=True)
class DeleteLabel:
    """Hide a stored label (deleted = 1); used when undo removes a label that was created."""

    item_id: int
    label_id: int


@dataclass(frozen=True)
class SetStatus:
    item_id: int
    status: str


Change = SaveLabel | DeleteLabel | SetStatus


@dataclass(frozen=True)
class Counts:
    total: int
    labeled: int
    rejected: int
    skipped: int

    @property
    def left(self) -> int:
        return self.total - self.labeled - self.rejected

    @property
    def fraction_done(self) -> float:
        return 1.0 if self.total == 0 else (self.labeled + self.rejected) / self.total


class SessionError(RuntimeError):
    """A labeler action that cannot be done now (shown to that labeler, not fatal)."""
