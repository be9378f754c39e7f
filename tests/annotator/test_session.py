"""The pure labeling session: queue order, leases across clients, drafts, undo, counts."""

from __future__ import annotations

import pytest

from annotator.session import (
    DeleteLabel,
    LabelingSession,
    QueueItem,
    SaveLabel,
    SessionError,
    SetStatus,
    StoredDraft,
)


def _queue(n_episode: int = 3, n_image: int = 2) -> list[QueueItem]:
    items = [QueueItem(10 + i, "episode", f"ep{i} step 0", f"pick up the block {i}", "pick",
                       ((20.0 + i, 30.0),)) for i in range(n_episode)]
    items += [QueueItem(100 + i, "image", f"img{i}.png") for i in range(n_image)]
    return items


def _apply_ids(session: LabelingSession, changes, next_id=[1000]) -> None:
    """Bind ids as the store would for created labels."""
    for ch in changes:
        if isinstance(ch, SaveLabel) and ch.draft.label_id is None:
            next_id[0] += 1
            session.bind(ch.item_id, ch.draft.key, next_id[0])


def test_queue_order_and_navigation():
    s = LabelingSession(_queue())
    assert s.join("a") == 0
    assert [s.next("a") for _ in range(5)] == [1, 2, 3, 4, 4]  # stays at the end
    assert s.previous("a") == 3
    assert s.goto("a", 0) == 0 and s.previous("a") == 0
    assert s.current("a").item_id == 10
    with pytest.raises(SessionError, match="no item 9"):
        s.goto("a", 8)


def test_two_clients_never_hold_the_same_item():
    s = LabelingSession(_queue())
    assert s.join("a") == 0
    assert s.join("b") == 1  # first unlabeled that is free
    assert s.next("a") == 2  # steps over b's item
    assert s.previous("a") == 0
    with pytest.raises(SessionError, match="another tab"):
        s.goto("a", 1)
    for _ in range(10):  # random walk: leases stay exclusive
        s.next("a"); s.next("b")
        assert s.current("a").item_id != s.current("b").item_id
        assert s.holder(s.current("a").item_id) == "a"
    s.leave("b")
    idx_b = [i for i, it in enumerate(s.items) if s.holder(it.item_id) is None]
    assert len(idx_b) == len(s.items) - 1  # b's lease was released on disconnect
    assert s.goto("a", 4) == 4


def test_projected_draft_becomes_corrected_and_is_saved():
    s = LabelingSession(_queue())
    s.join("a")
    (d,) = s.drafts("a")
    assert d.source == "projected" and (d.u, d.v) == (20.0, 30.0)
    assert d.instruction == "pick up the block 0"
    changes = s.place("a", 25.5, 31.25)
    assert len(changes) == 1 and isinstance(changes[0], SaveLabel)
    saved = changes[0].draft
    assert (saved.source, saved.u, saved.v, saved.label_id) == ("corrected", 25.5, 31.25, None)
    _apply_ids(s, changes)
    # A second move updates the same row.
    (ch,) = s.place("a", 26.0, 31.0)
    assert ch.draft.label_id is not None and ch.draft.key == saved.key


def test_human_pair_saved_only_when_complete():
    s = LabelingSession(_queue(n_episode=0, n_image=1))
    s.join("a")
    assert s.drafts("a")[0].source == "human"
    assert s.place("a", 5, 6) == []  # no instruction yet
    with pytest.raises(SessionError, match="instruction"):
        s.accept("a")
    (ch,) = s.set_instruction("a", "the lemon")
    assert ch.draft.complete and ch.draft.instruction == "the lemon"
    _apply_ids(s, [ch])
    s.add_pair("a")
    assert s.active("a") == 1 and len(s.drafts("a")) == 2
    s.set_instruction("a", "the top drawer")
    with pytest.raises(SessionError, match="label 2 needs a keypoint"):
        s.accept("a")
    (ch2,) = s.place("a", 50, 60)
    assert ch2.draft.instruction == "the top drawer" and ch2.draft.key != ch.draft.key
    assert s.accept("a") == [SetStatus(100, "labeled")]


def test_accept_reject_skip_counts_and_first_unlabeled():
    s = LabelingSession(_queue())
    s.join("a")
    assert s.counts().left == 5
    assert s.accept("a") == [SetStatus(10, "labeled")]  # projected keypoint accepted as is
    assert s.index("a") == 1
    assert s.reject("a") == [SetStatus(11, "rejected")]
    assert s.skip("a") == [SetStatus(12, "skipped")]
    c = s.counts()
    assert (c.total, c.labeled, c.rejected, c.skipped, c.left) == (5, 1, 1, 1, 3)
    assert s.index("a") == 3
    s.goto("a", 0)
    assert s.first_unlabeled("a") == 3  # todo before skipped
    s.goto("a", 3); s.reject("a")
    s.goto("a", 4); s.reject("a")
    assert s.first_unlabeled("a") == 2  # only the skipped one is left
    assert 0.0 < s.counts().fraction_done < 1.0


def test_statuses_and_stored_labels_seed_the_session():
    stored = [StoredDraft(7, 10, "grab the cube", "pick", 1.0, 2.0, "corrected"),
              StoredDraft(8, 10, "the lemon", "pick", 3.0, 4.0, "human")]
    s = LabelingSession(_queue(), statuses={10: "labeled", 11: "rejected"}, stored=stored)
    s.join("a")
    assert s.index("a") == 2
    s.goto("a", 0)
    d = s.drafts("a")
    assert [(x.source, x.label_id) for x in d] == [("corrected", 7), ("human", 8)]  # no projected


def test_undo_reverts_edits_adds_and_decisions():
    s = LabelingSession(_queue())
    s.join("a")
    ch = s.place("a", 40, 41)
    _apply_ids(s, ch)
    lid = s.drafts("a")[0].label_id
    s.set_instruction("a", "p")
    s.set_instruction("a", "pi")
    s.set_instruction("a", "pick the red block")  # one undo step for the whole typing
    s.accept("a")
    assert s.index("a") == 1
    assert s.undo("a") == [SetStatus(10, "todo")]
    assert s.index("a") == 0  # undo goes back to the item
    (c1,) = s.undo("a")
    assert isinstance(c1, SaveLabel) and c1.draft.instruction == "pick up the block 0"
    assert c1.draft.label_id == lid and (c1.draft.u, c1.draft.v) == (40.0, 41.0)
    (c2,) = s.undo("a")  # back to the unedited projection: the corrected row is hidden
    assert c2 == DeleteLabel(10, lid)
    assert s.drafts("a")[0].source == "projected" and s.drafts("a")[0].label_id is None
    with pytest.raises(SessionError, match="nothing to undo"):
        s.undo("a")
    # Undo of an added pair deletes its row.
    s.add_pair("a"); s.set_instruction("a", "the bowl")
    ch = s.place("a", 3, 3)
    _apply_ids(s, ch)
    lid2 = s.drafts("a")[1].label_id
    s.undo("a")  # the place
    s.undo("a")  # the typing
    assert s.undo("a") == []  # the add: an unsaved draft disappears
    assert len(s.drafts("a")) == 1
    assert lid2 is not None


def test_undo_refused_while_another_client_holds_the_item():
    s = LabelingSession(_queue())
    s.join("a"); s.join("b")
    s.reject("a")  # a moves to item 2
    s.leave("b"); s.join("b")  # b now takes the first unlabeled free item
    s.goto("b", 0)
    with pytest.raises(SessionError, match="another tab"):
        s.undo("a")
    s.next("b")
    assert s.undo("a") == [SetStatus(10, "todo")]


def test_join_when_everything_is_done_or_taken():
    s = LabelingSession(_queue(2, 0), statuses={10: "labeled", 11: "rejected"})
    assert s.join("a") == 0  # all done: open the first item for review
    assert s.join("b") == 1
    assert s.join("c") is None and s.current("c") is None  # every item is open elsewhere
    s.leave("a")
    assert s.next("c") == 0
