"""The labeling session: queue, per-client leases, label drafts, undo and counts. Pure logic.

No viser, no SQLite, no files: the app feeds it events (a client connected, clicked a pixel,
typed an instruction, pressed accept) and applies the :class:`Change` records it returns to the
label store, so every rule here is unit-tested in memory.

Model
-----
* The queue is a fixed list of :class:`QueueItem` (built by :mod:`annotator.items`, ids from
  :mod:`annotator.store`). Each item has a status: todo | labeled | rejected | skipped.
* Every client (browser tab) has its own position in the queue and holds a *lease* on the item
  at that position. No two clients ever hold the same item; navigation steps over items leased
  by someone else, and a lease ends when the client moves on or disconnects.
* An item carries :class:`Draft` labels (instruction, skill, keypoint). An episode item starts
  with its auto-projected keypoints (source 'projected', never stored as such); editing one
  turns it into 'corrected'. "Add pair" appends a new 'human' draft. A draft is written to the
  store (a :class:`SaveLabel`) as soon as it is complete — keypoint placed and instruction not
  empty — so closing the tab loses nothing.
* Undo reverts the client's last change (a click, drag, edit, add, accept/reject/skip),
  returning the changes that restore the store to the state before it.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, replace
from typing import Hashable, Mapping, Sequence

from annotator.session_records import (  # re-exported: the session's public records
    STATUSES,
    SOURCE_PROJECTED,
    SOURCE_HUMAN,
    SOURCE_CORRECTED,
    Draft,
    QueueItem,
    StoredDraft,
    SaveLabel,
    DeleteLabel,
    SetStatus,
    Change,
    Counts,
    SessionError,
)

ClientId = Hashable


@dataclass(frozen=True)
class _UndoEntry:
    item_id: int
    drafts: tuple[Draft, ...]
    active: int
    status: str
    coalesce: tuple | None  # consecutive edits with the same tag merge into one entry


@dataclass
class _Client:
    index: int | None = None
    active: int = 0
    undo: list[_UndoEntry] | None = None


class LabelingSession:
    """Thread-safe: every public method takes one lock (viser runs callbacks in a pool)."""

    def __init__(self, items: Sequence[QueueItem], statuses: Mapping[int, str] | None = None,
                 stored: Sequence[StoredDraft] = (), undo_depth: int = 200):
        self._items = list(items)
        self._index_of = {it.item_id: i for i, it in enumerate(self._items)}
        if len(self._index_of) != len(self._items):
            raise ValueError("duplicate item_id in the queue")
        self._status = {it.item_id: "todo" for it in self._items}
        for item_id, st in (statuses or {}).items():
            if item_id in self._status:
                if st not in STATUSES:
                    raise ValueError(f"item {item_id}: unknown status {st!r}")
                self._status[item_id] = st
        self._keys = itertools.count(1)
        self._drafts: dict[int, tuple[Draft, ...]] = {}
        by_item: dict[int, list[StoredDraft]] = {}
        for s in stored:
            by_item.setdefault(s.item_id, []).append(s)
        for it in self._items:
            self._drafts[it.item_id] = self._initial_drafts(it, by_item.get(it.item_id, []))
        self._clients: dict[ClientId, _Client] = {}
        self._lease: dict[int, ClientId] = {}
        self._undo_depth = undo_depth
        self._lock = threading.RLock()

    def _initial_drafts(self, it: QueueItem, stored: list[StoredDraft]) -> tuple[Draft, ...]:
        corrected = [s for s in stored if s.source == SOURCE_CORRECTED]
        out: list[Draft] = []
        # A stored correction stands in for the projected keypoint it replaced (in order).
        for i, (u, v) in enumerate(it.projected):
            if i < len(corrected):
                s = corrected[i]
                out.append(Draft(next(self._keys), s.instruction, s.skill, s.u, s.v, s.source, s.label_id))
            else:
                out.append(Draft(next(self._keys), it.instruction, it.skill, float(u), float(v),
                                 SOURCE_PROJECTED))
        extra = corrected[len(it.projected):] + [s for s in stored if s.source != SOURCE_CORRECTED]
        for s in extra:
            out.append(Draft(next(self._keys), s.instruction, s.skill, s.u, s.v, s.source, s.label_id))
        if not out:
            out.append(Draft(next(self._keys), it.instruction, it.skill, None, None, SOURCE_HUMAN))
        return tuple(out)

    # ------------------------------------------------------------------ queue and leases

    @property
    def items(self) -> list[QueueItem]:
        return list(self._items)

    def join(self, client: ClientId) -> int | None:
        """Register a client and lease it the first unlabeled free item (when all are done,
        the first free one, for review); returns its index, None if every item is taken."""
        with self._lock:
            self._clients.setdefault(client, _Client(undo=[]))
            i = self._first_unlabeled_for(client)
            if i is None:
                i = self._scan(client, range(len(self._items)))
            return self._move(client, i)

    def leave(self, client: ClientId) -> None:
        with self._lock:
            self._release(client)
            self._clients.pop(client, None)

    def index(self, client: ClientId) -> int | None:
        with self._lock:
            return self._client(client).index

    def current(self, client: ClientId) -> QueueItem | None:
        with self._lock:
            i = self._client(client).index
            return None if i is None else self._items[i]

    def holder(self, item_id: int) -> ClientId | None:
        with self._lock:
            return self._lease.get(item_id)

    def next(self, client: ClientId) -> int | None:
        """Move to the next item not leased by another client (stays put at the end)."""
        with self._lock:
            c = self._client(client)
            start = -1 if c.index is None else c.index
            return self._move(client, self._scan(client, range(start + 1, len(self._items))))

    def previous(self, client: ClientId) -> int | None:
        with self._lock:
            c = self._client(client)
            start = len(self._items) if c.index is None else c.index
            return self._move(client, self._scan(client, range(start - 1, -1, -1)))

    def first_unlabeled(self, client: ClientId) -> int | None:
        with self._lock:
            return self._move(client, self._first_unlabeled_for(client))

    def goto(self, client: ClientId, index: int) -> int | None:
        with self._lock:
            if not 0 <= index < len(self._items):
                raise SessionError(f"no item {index + 1} (queue has {len(self._items)})")
            if not self._free_for(client, index):
                raise SessionError(f"item {index + 1} is open in another tab")
            return self._move(client, index)

    def _client(self, client: ClientId) -> _Client:
        try:
            return self._clients[client]
        except KeyError:
            raise SessionError(f"client {client!r} has not joined") from None

    def _free_for(self, client: ClientId, index: int) -> bool:
        holder = self._lease.get(self._items[index].item_id)
        return holder is None or holder == client

    def _scan(self, client: ClientId, indices) -> int | None:
        return next((i for i in indices if self._free_for(client, i)), None)

    def _first_unlabeled_for(self, client: ClientId) -> int | None:
        for wanted in ("todo", "skipped"):
            i = self._scan(client, (j for j, it in enumerate(self._items)
                                    if self._status[it.item_id] == wanted))
            if i is not None:
                return i
        return None

    def _move(self, client: ClientId, index: int | None) -> int | None:
        """Lease ``index`` to the client (None = nothing free: keep the current lease)."""
        c = self._client(client)
        if index is None:
            return c.index
        if index != c.index:
            self._release(client)
            c.index, c.active = index, 0
            self._lease[self._items[index].item_id] = client
        return index

    def _release(self, client: ClientId) -> None:
        c = self._clients.get(client)
        if c is not None and c.index is not None:
            item_id = self._items[c.index].item_id
            if self._lease.get(item_id) == client:
                del self._lease[item_id]
            c.index = None

    # ------------------------------------------------------------------ drafts

    def drafts(self, client: ClientId) -> tuple[Draft, ...]:
        with self._lock:
            return self._drafts[self._leased(client).item_id]

    def active(self, client: ClientId) -> int:
        with self._lock:
            return self._client(client).active

    def status(self, item_id: int) -> str:
        with self._lock:
            return self._status[item_id]

    def drafts_of(self, item_id: int) -> tuple[Draft, ...]:
        with self._lock:
            return self._drafts[item_id]

    def select(self, client: ClientId, active: int) -> None:
        with self._lock:
            item = self._leased(client)
            if not 0 <= active < len(self._drafts[item.item_id]):
                raise SessionError(f"no label {active + 1} on this item")
            self._client(client).active = active

    def _leased(self, client: ClientId) -> QueueItem:
        c = self._client(client)
        if c.index is None:
            raise SessionError("no item is open in this tab")
        return self._items[c.index]

    def place(self, client: ClientId, u: float, v: float, *, draft: int | None = None) -> list[Change]:
        """Put the keypoint of draft ``draft`` (default: the active one) at pixel (u, v)."""
        with self._lock:
            if draft is not None:
                self.select(client, draft)
            return self._edit(client, None, u=float(u), v=float(v))

    def set_instruction(self, client: ClientId, text: str) -> list[Change]:
        with self._lock:
            c = self._client(client)
            return self._edit(client, ("instruction", c.active), instruction=str(text))

    def set_skill(self, client: ClientId, skill: str) -> list[Change]:
        with self._lock:
            return self._edit(client, None, skill=str(skill))

    def add_pair(self, client: ClientId) -> list[Change]:
        """Append a new, empty human label (same skill as the active one) and select it."""
        with self._lock:
            item = self._leased(client)
            c = self._client(client)
            drafts = self._drafts[item.item_id]
            self._push_undo(client, item, None)
            skill = drafts[c.active].skill if drafts else item.skill
            self._drafts[item.item_id] = drafts + (Draft(next(self._keys), "", skill, None, None, SOURCE_HUMAN),)
            c.active = len(drafts)
            return []

    def _edit(self, client: ClientId, coalesce: tuple | None, **fields) -> list[Change]:
        item = self._leased(client)
        c = self._client(client)
        drafts = list(self._drafts[item.item_id])
        old = drafts[c.active]
        new = replace(old, **fields)
        if new == old:
            return []
        if new.source == SOURCE_PROJECTED:
            new = replace(new, source=SOURCE_CORRECTED)
        self._push_undo(client, item, coalesce)
        drafts[c.active] = new
        self._drafts[item.item_id] = tuple(drafts)
        return [SaveLabel(item.item_id, new)] if new.storable else []

    def bind(self, item_id: int, key: int, label_id: int) -> None:
        """Record the store's label_id for a draft the app just created."""
        with self._lock:
            self._drafts[item_id] = tuple(replace(d, label_id=label_id) if d.key == key else d
                                          for d in self._drafts[item_id])

    # ------------------------------------------------------------------ decisions

    def accept(self, client: ClientId) -> list[Change]:
        """Mark the item labeled (its complete drafts are already saved) and move on."""
        with self._lock:
            item = self._leased(client)
            drafts = self._drafts[item.item_id]
            for i, d in enumerate(drafts):
                started = d.u is not None or (d.source == SOURCE_HUMAN and d.instruction.strip())
                if started and not d.complete:
                    what = "a keypoint" if d.u is None else "an instruction"
                    raise SessionError(f"label {i + 1} needs {what} before accepting")
            if not any(d.complete for d in drafts):
                raise SessionError("place a keypoint and write an instruction first "
                                   "(or reject / skip this item)")
            return self._decide(client, item, "labeled")

    def reject(self, client: ClientId) -> list[Change]:
        with self._lock:
            return self._decide(client, self._leased(client), "rejected")

    def skip(self, client: ClientId) -> list[Change]:
        with self._lock:
            item = self._leased(client)
            # Skipping a decided item only moves on; it must not undo the decision.
            if self._status[item.item_id] in ("labeled", "rejected"):
                self.next(client)
                return []
            return self._decide(client, item, "skipped")

    def _decide(self, client: ClientId, item: QueueItem, status: str) -> list[Change]:
        changes: list[Change] = []
        if self._status[item.item_id] != status:
            self._push_undo(client, item, None)
            self._status[item.item_id] = status
            changes.append(SetStatus(item.item_id, status))
        nxt = self._first_unlabeled_for(client)
        self._move(client, nxt)
        return changes

    # ------------------------------------------------------------------ undo

    def _push_undo(self, client: ClientId, item: QueueItem, coalesce: tuple | None) -> None:
        c = self._client(client)
        stack = c.undo
        assert stack is not None
        tag = None if coalesce is None else (item.item_id, *coalesce)
        if tag is not None and stack and stack[-1].coalesce == tag:
            return  # typing one instruction is one undo step
        stack.append(_UndoEntry(item.item_id, self._drafts[item.item_id], c.active,
                                self._status[item.item_id], tag))
        del stack[:-self._undo_depth]

    def can_undo(self, client: ClientId) -> bool:
        with self._lock:
            return bool(self._client(client).undo)

    def undo(self, client: ClientId) -> list[Change]:
        """Revert the client's last change; moves the client back to that item."""
        with self._lock:
            c = self._client(client)
            if not c.undo:
                raise SessionError("nothing to undo")
            entry = c.undo[-1]
            index = self._index_of[entry.item_id]
            if not self._free_for(client, index):
                raise SessionError("cannot undo: that item is open in another tab")
            c.undo.pop()
            self._move(client, index)
            now = {d.key: d for d in self._drafts[entry.item_id]}
            changes: list[Change] = []
            restored: list[Draft] = []
            for d in entry.drafts:
                cur = now.pop(d.key, None)
                label_id = cur.label_id if cur is not None else d.label_id
                d = replace(d, label_id=label_id)
                if label_id is not None and cur != d:
                    if d.storable:
                        changes.append(SaveLabel(entry.item_id, d))
                    else:  # back to the unedited projection / incomplete draft: hide the row
                        changes.append(DeleteLabel(entry.item_id, label_id))
                        d = replace(d, label_id=None)
                restored.append(d)
            for cur in now.values():  # drafts added after the entry
                if cur.label_id is not None:
                    changes.append(DeleteLabel(entry.item_id, cur.label_id))
            self._drafts[entry.item_id] = tuple(restored)
            c.active = min(entry.active, len(restored) - 1)
            if self._status[entry.item_id] != entry.status:
                self._status[entry.item_id] = entry.status
                changes.append(SetStatus(entry.item_id, entry.status))
            return changes

    # ------------------------------------------------------------------ counts

    def counts(self) -> Counts:
        with self._lock:
            st = list(self._status.values())
            return Counts(len(st), st.count("labeled"), st.count("rejected"), st.count("skipped"))
