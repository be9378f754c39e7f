"""The real viser app driven over its websocket by impersonated browsers (no Chromium):
clicks land on the exact pixel and item, two tabs never share an item, hotkey commands,
drag, undo, safety settings."""

from __future__ import annotations

import numpy as np
import pytest

from kite_data.labels import read_labels

from annotator.app import AnnotatorApp
from tests.annotator.viser_ws import FakeBrowser, wait_until


@pytest.fixture
def app(workspace):
    a = AnnotatorApp(workspace.episodes_dir, workspace.labels, workspace.images_dir, port=0,
                     labeler="ws-test", n_points=2000).start()
    yield a
    a.stop()


def _join(app, browser: FakeBrowser):
    before = set(app.uis)
    browser.report_camera()  # viser calls on_client_connect after the first camera report
    (cid,) = wait_until(lambda: list(set(app.uis) - before))  # ids start at 0: not a truth test
    ui = app.uis[cid]
    wait_until(lambda: ui.image is not None)
    return ui


def _click_pixel(browser, ui, u, v):
    x, y = ui.plane.pixel_to_local(u, v)
    # An oblique ray: the pixel must come from the ray/plane intersection, not from x, y alone.
    origin = np.array([x + 0.3, y - 0.2, -1.5])
    browser.click_node("/image", ui.cid, origin, np.array([x, y, 0.0]) - origin)


def test_two_tabs_label_different_items(app, workspace):
    a, b = FakeBrowser(app.port), FakeBrowser(app.port)
    try:
        ua, ub = _join(app, a), _join(app, b)
        assert ua.item.item_id != ub.item.item_id
        assert app.session.holder(ua.item.item_id) == ua.cid
        item_a, item_b = ua.item, ub.item
        _click_pixel(a, ua, 12.25, 80.75)
        _click_pixel(b, ub, 140.5, 10.0)
        rows = wait_until(lambda: (r := read_labels(workspace.labels)) and len(r) == 2 and r)
        by_item = {r.item_id: r for r in rows}
        assert set(by_item) == {item_a.item_id, item_b.item_id}
        ra, rb = by_item[item_a.item_id], by_item[item_b.item_id]
        assert (ra.u, ra.v) == pytest.approx((12.25, 80.75), abs=1e-6)
        assert (rb.u, rb.v) == pytest.approx((140.5, 10.0), abs=1e-6)
        assert ra.source == rb.source == "corrected" and ra.labeler == "ws-test"
        # Edit the instruction in tab a only, accept with the hotkey command.
        a.gui_update(ua.instruction._impl.uuid, "the red block, left corner")
        wait_until(lambda: any(r.instruction == "the red block, left corner" for r in read_labels(workspace.labels)))
        a.send({"type": "CommandTriggerMessage", "uuid": ua.commands["Accept"]._impl.uuid})
        wait_until(lambda: app.store.statuses()[item_a.item_id] == "labeled")
        wait_until(lambda: ua.item is not None and ua.item.item_id not in (item_a.item_id, item_b.item_id))
        rows = {r.item_id: r for r in read_labels(workspace.labels)}
        assert rows[item_b.item_id].instruction == item_b.instruction  # b's label untouched
        assert rows[item_a.item_id].instruction == "the red block, left corner"
        wait_until(lambda: "**1** labeled" in ub.counts.content)  # progress is shared
        # Closing tab b releases its lease: a can open that item.
        b.close()
        wait_until(lambda: app.session.holder(item_b.item_id) is None)
        a.gui_update(ua.buttons["First unlabeled"]._impl.uuid, True)
        wait_until(lambda: ua.item.item_id == item_b.item_id)
    finally:
        a.close(); b.close()


def test_drag_undo_and_add_pair_on_an_image(app, workspace):
    br = FakeBrowser(app.port)
    try:
        ui = _join(app, br)
        img_index = next(i for i, it in enumerate(app.session.items) if it.kind == "image")
        br.send({"type": "GuiUpdateMessage", "uuid": ui.buttons["Next"]._impl.uuid, "updates": {"value": True}})
        wait_until(lambda: app.session.index(ui.cid) == 1)
        with ui.lock:
            app.session.goto(ui.cid, img_index)
            ui.show_item()
        assert ui.item.kind == "image"
        _click_pixel(br, ui, 50.0, 60.0)
        wait_until(lambda: 0 in ui.markers)
        assert read_labels(workspace.labels) == []  # a human label needs an instruction first
        br.gui_update(ui.instruction._impl.uuid, "the yellow circle")
        (row,) = wait_until(lambda: read_labels(workspace.labels))
        assert (row.u, row.v, row.source, row.kind) == (50.0, 60.0, "human", "image")
        assert row.image_path == "extra_0.png" and len(row.image_sha256) == 64
        # Drag the marker to (70, 30): the server reads the pixel from the camera ray.
        cam = np.array(ui.client.camera.position)
        x, y = ui.plane.pixel_to_local(70.0, 30.0)
        end = cam + 0.6 * (np.array([x, y, 0.0]) - cam)  # a point on the ray, off the image plane
        for phase in ("start", "update", "end"):
            br.send({"type": "SceneNodeDragMessage", "phase": phase, "name": "/image/kp0", "instance_index": None,
                     "start_position": [0.0, 0.0, 0.0], "start_screen_pos": [0.0, 0.0],
                     "end_position": [float(c) for c in end], "end_screen_pos": [0.0, 0.0], "button": "left",
                     "modifier": None, "owner": str(ui.cid)})
        wait_until(lambda: read_labels(workspace.labels)[0].u != 50.0)
        row = read_labels(workspace.labels)[0]
        assert (row.u, row.v) == pytest.approx((70.0, 30.0), abs=1e-6)
        # Add a second pair, then undo the drag: the first label goes back to (50, 60).
        br.gui_update(ui.buttons["Add pair"]._impl.uuid, True)
        wait_until(lambda: len(app.session.drafts(ui.cid)) == 2)
        wait_until(lambda: ui.pair.value == "2")  # the new pair is selected in the GUI
        br.gui_update(ui.buttons["Undo"]._impl.uuid, True)  # undoes the add
        wait_until(lambda: len(app.session.drafts(ui.cid)) == 1)
        br.gui_update(ui.buttons["Undo"]._impl.uuid, True)  # undoes the drag
        wait_until(lambda: read_labels(workspace.labels)[0].u == 50.0)
        assert [h.action for h in app.store.history()] == ["create", "update", "update"]
    finally:
        br.close()


def test_safety_defaults(workspace):
    app = AnnotatorApp(workspace.episodes_dir, workspace.labels, workspace.images_dir, port=0)
    assert app.host == "127.0.0.1"
    app.start()
    br = FakeBrowser(app.port)
    try:
        _, theme = br.wait_for(lambda m: m.get("type") == "ThemeConfigurationMessage")
        assert theme["show_share_button"] is False
        ui = _join(app, br)
        assert "zz_corrupt.mcap" in app.problems_markdown()
        assert [u.path for u in app.unreadable] == ["zz_corrupt.mcap"]
        assert ui.item is not None  # the corrupt file did not stop the app
    finally:
        br.close()
        app.stop()
