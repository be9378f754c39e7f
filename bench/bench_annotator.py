"""Annotator latency: click-to-stored and save-to-next-item-ready.

Runs the real viser app on synthetic MCAP episodes (640x480 by default, two steps each) and
drives it over its websocket with an impersonated browser (tests/annotator/viser_ws.py: the
same messages Chromium sends; no rendering, so these are server + transport figures):

* click-to-stored: a SceneNodeClickMessage on the image -> the label row is readable from
  another SQLite connection (ray/plane pixel, session, one WAL transaction, commit); and
  click -> the redrawn overlay and re-coloured 3D mask have reached the browser.
  Baseline beside it: the same session + store work called in-process (no websocket).
* save-to-next-ready: Accept (the hotkey's command message) -> the next item's GUI title
  arrives at the browser (image overlay, point cloud, mask and texts already sent before
  it). Measured with background prefetch of the next items (the default) and, as the
  baseline, without (decode MCAP + fuse cloud on demand). The server-side handler time
  (entry to next item queued) is printed too.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_annotator.py            # 640x480, 10 episodes
    .venv/bin/python bench/bench_annotator.py --width 160 --episodes 5 --clicks 30
"""

from __future__ import annotations

import argparse
import logging
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from annotator.app import AnnotatorApp  # noqa: E402
from annotator.session import LabelingSession, QueueItem  # noqa: E402
from annotator.store import LabelStore  # noqa: E402
from tests.annotator.conftest import make_workspace  # noqa: E402
from tests.annotator.viser_ws import FakeBrowser, wait_until  # noqa: E402


def stats(xs: list[float]) -> str:
    a = np.asarray(xs) * 1e3
    return f"median {np.median(a):7.2f} ms   p90 {np.percentile(a, 90):7.2f} ms   (n={len(a)})"


def join(app: AnnotatorApp, br: FakeBrowser):
    before = set(app.uis)
    br.report_camera()
    (cid,) = wait_until(lambda: list(set(app.uis) - before), timeout=30)
    ui = app.uis[cid]
    wait_until(lambda: ui.image is not None and ui.item is not None, timeout=30)
    return ui


def bench_clicks_ws(app: AnnotatorApp, n: int, rng) -> tuple[list[float], list[float]]:
    br = FakeBrowser(app.port)
    try:
        ui = join(app, br)
        con = sqlite3.connect(f"file:{app.store.path}?mode=ro", uri=True)
        out, shown = [], []
        for _ in range(n):
            u = float(rng.uniform(0, ui.plane.width - 1))
            v = float(rng.uniform(0, ui.plane.height - 1))
            x, y = ui.plane.pixel_to_local(u, v)
            since = len(br.received)
            t0 = time.perf_counter()
            br.click_node("/image", ui.cid, (x, y, -2.0), (0.0, 0.0, 1.0))

            def stored():
                r = con.execute("SELECT u, v FROM labels WHERE item_id=? AND deleted=0",
                                (ui.item.item_id,)).fetchone()
                return r is not None and abs(r[0] - u) < 1e-6 and abs(r[1] - v) < 1e-6

            wait_until(stored, timeout=10, interval=0.0002)
            out.append(time.perf_counter() - t0)
            # ... and the redrawn image (marker + ring) plus the re-coloured mask reach the tab.
            t1, _ = br.wait_for(lambda m: m.get("type") == "SceneNodeUpdateMessage" and m.get("name") == "/cloud",
                                timeout=10, since=since)
            shown.append(t1 - t0)
            time.sleep(0.01)
        con.close()
        return out, shown
    finally:
        br.close()


def bench_clicks_inprocess(labels: Path, n: int, rng) -> list[float]:
    store = LabelStore(labels)
    ids, _ = store.sync_items([])
    item_id = next(iter(store.statuses()))
    s = LabelingSession([QueueItem(item_id, "episode", "bench", "pick up the block", "pick", ((10.0, 10.0),))])
    s.join("c")
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        changes = s.place("c", float(rng.uniform(0, 600)), float(rng.uniform(0, 400)))
        created = store.apply(changes, "bench")
        for ch in changes:
            if ch.draft.key in created:
                s.bind(ch.item_id, ch.draft.key, created[ch.draft.key])
        out.append(time.perf_counter() - t0)
    store.close()
    return out


def bench_accepts(app: AnnotatorApp, n: int) -> list[float]:
    br = FakeBrowser(app.port)
    try:
        ui = join(app, br)
        time.sleep(1.0)  # let the first prefetch finish, as a labeler looks at the first item
        title_uuid = ui.title._impl.uuid
        accept_uuid = ui.commands["Accept"]._impl.uuid
        out = []
        for _ in range(n):
            idx = app.session.index(ui.cid)
            if idx is None or app.session.items[idx].kind != "episode":
                break
            want = f"**Item {idx + 2} /"
            since = len(br.received)
            t0 = time.perf_counter()
            br.send({"type": "CommandTriggerMessage", "uuid": accept_uuid})
            t1, _ = br.wait_for(lambda m: m.get("type") == "GuiUpdateMessage" and m.get("uuid") == title_uuid
                                and str(m.get("updates", {}).get("_markdown", "")).startswith(want),
                                timeout=30, since=since)
            out.append(t1 - t0)
            time.sleep(0.6)  # a labeler's look at the new item; lets prefetch run
        return out
    finally:
        br.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--clicks", type=int, default=50)
    ap.add_argument("--points", type=int, default=8000)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rng = np.random.default_rng(0)
    root = Path(tempfile.mkdtemp(prefix="kite_bench_annot_"))
    ws = make_workspace(root, n_episodes=args.episodes, n_images=0, corrupt=False, width=args.width)
    h = int(round(args.width * 3 / 4))
    print(f"annotator bench: {args.episodes} episodes x 2 steps, {args.width}x{h}, cloud {args.points} points")

    results = {}
    for prefetch in (True, False):
        labels = root / f"labels_prefetch{int(prefetch)}.sqlite"
        app = AnnotatorApp(ws.episodes_dir, labels, port=0, n_points=args.points, prefetch=prefetch).start()
        try:
            if prefetch:
                results["click_ws"], results["click_shown"] = bench_clicks_ws(app, args.clicks, rng)
                results["click_server"] = list(app.metrics["click_to_stored_s"])
            app.metrics["save_to_next_ready_s"].clear()
            results[f"accept_{prefetch}"] = bench_accepts(app, 2 * args.episodes - 2)
            results[f"accept_server_{prefetch}"] = list(app.metrics["save_to_next_ready_s"])
        finally:
            app.stop()
        if prefetch:
            results["click_inproc"] = bench_clicks_inprocess(labels, args.clicks, rng)

    print()
    print("click-to-stored (click message sent -> row readable from another connection)")
    print(f"  websocket, real app        {stats(results['click_ws'])}")
    print(f"  server handler only        {stats(results['click_server'])}")
    print(f"  baseline: in-process       {stats(results['click_inproc'])}   (session.place + store.apply)")
    print(f"  click -> marker+mask sent  {stats(results['click_shown'])}   (overlay redraw, JPEG, mask)")
    print("save-to-next-ready (Accept sent -> next item's title received; image, cloud, mask sent before it)")
    print(f"  with prefetch (default)    {stats(results['accept_True'])}")
    print(f"  baseline: no prefetch      {stats(results['accept_False'])}")
    print(f"  server handler, prefetch   {stats(results['accept_server_True'])}")
    print(f"  server handler, no pref.  {stats(results['accept_server_False'])}")
    ratio = np.median(results["accept_False"]) / np.median(results["accept_True"])
    print(f"  prefetch speed-up (median): {ratio:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
