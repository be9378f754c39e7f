"""End to end: the real kite-annotate viser server and headless Chromium (Debian ``chromium``
driven by Playwright). Two browser contexts label at once; one clicks a target pixel, drags
the marker, edits the instruction and saves; the stored labels must sit within 1 px of the
targets and on the right items. A screenshot is written for a person to look at
(``$KITE_TEST_ARTIFACTS`` if set, else the test's tmp dir). Finally the dataset builder turns
the episodes + this store into a dataset with the human/corrected labels."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from kite_data.labels import read_labels

from annotator.app import AnnotatorApp
from tests.annotator.viser_ws import wait_until

CHROMIUM = "/usr/bin/chromium"
pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} not installed "
                                 "(.ci/run installs Debian chromium with apt-get)")]
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
INSTRUCTION_INPUT = "//label[normalize-space()='Instruction']/ancestor::div[.//input][1]//input"


def _screen_xy(page, cam, p_world) -> tuple[float, float]:
    """CSS-pixel page coordinates of a world point, from the camera the client reported."""
    import viser.transforms as vtf

    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(p_world, float) - np.asarray(cam.position))
    f = 0.5 * cam.image_height / np.tan(cam.fov / 2)
    sx = cam.image_width / 2 + f * pc[0] / pc[2]
    sy = cam.image_height / 2 + f * pc[1] / pc[2]
    box = page.locator("canvas[data-engine]").bounding_box()
    return box["x"] + sx, box["y"] + sy


def _start_tab(browser, url, width: int):
    """Open a tab without waiting for it (both tabs start up at once)."""
    ctx = browser.new_context(viewport={"width": width, "height": 700})
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return ctx, page, errors


def _finish_tab(app, page):
    """Wait for the tab's viser client and its first item; tabs are told apart by canvas width
    (each context has its own viewport width)."""
    page.wait_for_selector("canvas[data-engine]", timeout=30000)

    def ready():  # the camera must have settled where the app fitted it (fit_view on connect)
        box = page.locator("canvas[data-engine]").bounding_box()  # shrinks once the panel docks
        for ui in list(app.uis.values()):
            try:
                cam = ui.client.camera
                if (ui.home is not None and abs(cam.image_width - box["width"]) < 1.5
                        and ui.home_canvas == (cam.image_width, cam.image_height)  # fitted to this canvas
                        and np.allclose(cam.position, ui.home[0], atol=1e-3)
                        and np.allclose(cam.look_at, ui.home[1], atol=1e-3) and ui.image is not None):
                    wxyz = np.asarray(cam.wxyz)
                    time.sleep(0.3)  # and no report still in flight: the pose stays put
                    if np.allclose(cam.wxyz, wxyz, atol=1e-6) and np.allclose(cam.position, ui.home[0], atol=1e-3):
                        return [ui]
            except AssertionError:  # no camera report yet
                continue
        return None

    (ui,) = wait_until(ready, timeout=30)
    # Close the "software WebGL" toast (it covers the canvas' top-left); plain JS, no waiting.
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
    return ui


def _front(page) -> None:
    """Bring a tab forward and wait until it renders again: a headless page that is not in
    front pauses requestAnimationFrame, and viser turns pointer events into scene clicks in
    its render loop, so a click sent to a paused tab is lost."""
    page.bring_to_front()
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def _pixel_xy(page, ui, u, v, z=0.0):
    x, y = ui.plane.pixel_to_local(u, v)
    return _screen_xy(page, ui.client.camera, (x, y, z))


def _click_pixel(page, ui, u, v) -> None:
    """Click image pixel (u, v) and wait until the server saw the click (screenshot if not)."""
    before = ui.clicks
    x, y = _pixel_xy(page, ui, u, v)
    page.mouse.move(x, y)
    page.mouse.click(x, y)
    try:
        wait_until(lambda: ui.clicks > before, timeout=10)
    except TimeoutError:
        shot = Path(os.environ.get("KITE_TEST_ARTIFACTS") or tempfile.gettempdir()) / "annotator_e2e_lost_click.png"
        page.screenshot(path=str(shot))
        pytest.fail(f"the click on pixel ({u}, {v}) at page ({x:.0f}, {y:.0f}) never reached the server; "
                    f"last click seen {ui.last_click}; screenshot {shot}")


def _label_of(path, item_id):
    rows = [r for r in read_labels(path) if r.item_id == item_id]
    return rows[0] if len(rows) == 1 else None


def test_two_browsers_label_without_collision(workspace, tmp_path):
    from playwright.sync_api import sync_playwright

    t_start = time.monotonic()
    laps = [t_start]

    def lap(what: str) -> None:
        laps.append(time.monotonic())
        print(f"  e2e {what}: +{laps[-1] - laps[-2]:.1f} s")
    app = AnnotatorApp(workspace.episodes_dir, workspace.labels, workspace.images_dir, port=0,
                       labeler="e2e", n_points=2000).start()
    url = f"http://127.0.0.1:{app.port}"
    out_dir = Path(os.environ.get("KITE_TEST_ARTIFACTS") or tmp_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            lap("launch")
            ctx_a, a, errs_a = _start_tab(browser, url, 1024)
            ctx_b, b, errs_b = _start_tab(browser, url, 960)
            ua, ub = _finish_tab(app, a), _finish_tab(app, b)
            lap("two tabs ready")
            item_a, item_b = ua.item, ub.item
            assert item_a.item_id != item_b.item_id  # each tab leases its own item
            assert item_a.kind == item_b.kind == "episode"

            # Both tabs click at once; each label lands on that tab's item at the clicked pixel.
            target_a, target_b = (30.0, 90.0), (120.0, 20.0)
            _front(a)
            _click_pixel(a, ua, *target_a)
            _front(b)
            _click_pixel(b, ub, *target_b)
            try:
                ra = wait_until(lambda: _label_of(workspace.labels, item_a.item_id), timeout=10)
                rb = wait_until(lambda: _label_of(workspace.labels, item_b.item_id), timeout=10)
            except TimeoutError:
                pytest.fail(f"click not stored; server saw a: {ua.last_click}, b: {ub.last_click}; cameras "
                            f"a {ua.client.camera.position} b {ub.client.camera.position} homes {ua.home} {ub.home}")
            err_click = np.hypot(ra.u - target_a[0], ra.v - target_a[1])
            assert err_click < 1.0, f"click stored at ({ra.u:.2f}, {ra.v:.2f}), target {target_a}"
            assert np.hypot(rb.u - target_b[0], rb.v - target_b[1]) < 1.0
            assert ra.source == rb.source == "corrected"  # they moved the projected keypoints
            lap("two clicks stored")

            # Tab a drags its marker to a new target.
            _front(a)
            target_drag = (100.0, 70.0)
            x0, y0 = _pixel_xy(a, ua, ra.u, ra.v, z=-0.004)
            x1, y1 = _pixel_xy(a, ua, *target_drag)
            a.mouse.move(x0, y0)
            a.mouse.down()
            for k in range(1, 11):
                a.mouse.move(x0 + (x1 - x0) * k / 10, y0 + (y1 - y0) * k / 10)
                a.wait_for_timeout(30)
            a.mouse.up()
            ra = wait_until(lambda: (r := _label_of(workspace.labels, item_a.item_id))
                            and np.hypot(r.u - target_drag[0], r.v - target_drag[1]) < 1.0 and r, timeout=10)

            lap("drag stored")
            # Edit the instruction (wait past viser's 50 ms GUI throttle) and save.
            a.locator(f"xpath={INSTRUCTION_INPUT}").fill("the block in the top left")
            b.locator(f"xpath={INSTRUCTION_INPUT}").fill("the block, tab b")
            wait_until(lambda: ua.instruction.value == "the block in the top left"
                       and ub.instruction.value == "the block, tab b", timeout=10)
            a.wait_for_timeout(150)
            shot = out_dir / "annotator_e2e.png"
            a.screenshot(path=str(shot))
            print(f"annotator e2e screenshot: {shot}")
            a.get_by_role("button", name="Accept").click()
            _front(b)
            wait_until(lambda: app.store.statuses()[item_a.item_id] == "labeled", timeout=10)
            # Tab b saves with the hotkey (blur the text field first: hotkeys skip inputs;
            # a click on the canvas corner would hit the axes gizmo and turn the camera).
            b.evaluate("() => document.activeElement && document.activeElement.blur()")
            b.keyboard.press("y")
            wait_until(lambda: app.store.statuses()[item_b.item_id] == "labeled", timeout=10)

            lap("edits + saves")
            # Tab b adds a human (instruction, keypoint) pair on its next item with the hotkeys.
            wait_until(lambda: ub.item.item_id not in (item_a.item_id, item_b.item_id), timeout=10)
            item_h, target_h = ub.item, (40.0, 100.0)
            b.keyboard.press("k")
            wait_until(lambda: len(app.session.drafts(ub.cid)) == 2, timeout=10)
            _click_pixel(b, ub, *target_h)
            try:
                wait_until(lambda: app.session.drafts(ub.cid)[1].u is not None, timeout=10)
            except TimeoutError:
                pytest.fail(f"human-pair click not placed; server saw {ub.last_click}, drafts "
                            f"{app.session.drafts(ub.cid)}, camera {ub.client.camera.position} "
                            f"{ub.client.camera.wxyz}, home {ub.home}")
            b.locator(f"xpath={INSTRUCTION_INPUT}").fill("the blue circle")
            rh = wait_until(lambda: next((r for r in read_labels(workspace.labels)
                                          if r.item_id == item_h.item_id and r.source == "human"), None), timeout=10)
            assert np.hypot(rh.u - target_h[0], rh.v - target_h[1]) < 1.0 and rh.instruction == "the blue circle"

            lap("human pair")
            ra, rb = _label_of(workspace.labels, item_a.item_id), _label_of(workspace.labels, item_b.item_id)
            assert np.hypot(ra.u - target_drag[0], ra.v - target_drag[1]) < 1.0
            assert ra.instruction == "the block in the top left" and ra.labeler == "e2e"
            assert rb.instruction == "the block, tab b" and np.hypot(rb.u - target_b[0], rb.v - target_b[1]) < 1.0
            wait_until(lambda: ua.item.item_id not in (item_a.item_id, item_b.item_id), timeout=10)
            assert not errs_a and not errs_b, (errs_a, errs_b)
            ctx_a.close(); ctx_b.close(); browser.close()
    finally:
        app.stop()
    print(f"annotator e2e browser part: {time.monotonic() - t_start:.1f} s")
    _check_dataset(workspace, tmp_path, [item_a, item_b], item_h)


def _check_dataset(workspace, tmp_path, corrected_items, human_item) -> None:
    """kite-build-dataset --labels: human labels come in with source 'human', and a corrected
    keypoint replaces the projected one of its (episode, step)."""
    import pyarrow.parquet as pq

    from kite_data.dataset_builder import build_dataset

    labels = {r.item_id: r for r in read_labels(workspace.labels) if r.source == "corrected"}
    human = [r for r in read_labels(workspace.labels) if r.source == "human"]
    out = tmp_path / "dataset"
    report = build_dataset(workspace.episodes_dir, out, labels=workspace.labels, images_dir=workspace.images_dir,
                           n_points=256, workers=1, progress=False)
    assert report.written and not report.label_skips, report.label_skips
    g = pq.read_table(out / "grounding").to_pylist()
    for item in corrected_items:
        lb = labels[item.item_id]
        rows = [r for r in g if r["episode_id"] == lb.episode_id and r["step"] == lb.step and r["source"] != "human"]
        assert [r["source"] for r in rows] == ["corrected"], rows  # the projected row is gone
        assert (rows[0]["u"], rows[0]["v"]) == pytest.approx((lb.u, lb.v))
        assert rows[0]["labeler"] == "e2e"
        assert rows[0]["instruction"] == lb.instruction  # the labeler's edited wording is kept
    (h,) = human
    rows = [r for r in g if r["source"] == "human"]
    assert len(rows) == 1 and rows[0]["episode_id"] == h.episode_id and rows[0]["step"] == h.step
    assert (rows[0]["u"], rows[0]["v"], rows[0]["instruction"]) == pytest.approx((h.u, h.v, "the blue circle"))
    # Steps nobody touched keep their projected keypoint.
    assert any(r["source"] == "projected" for r in g)
