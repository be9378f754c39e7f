"""The labeling web app on viser: a thin wiring layer between browser events and
:class:`annotator.session.LabelingSession` + :class:`annotator.store.LabelStore`.

:class:`AnnotatorApp` owns the server, the queue, the store and a cache of decoded items.
Each browser tab is a viser client with its own GUI, scene and queue position (its own
:class:`annotator.client_ui.ClientUI`). The image is a textured plane in the 3D scene; a click on it gives a
world ray that we intersect with the plane, which yields the exact pixel at any zoom
(:mod:`annotator.overlay`). Keypoints are drawn into the image and are also small draggable
spheres; beside the image the step's fused point cloud shows, in red, the points the keypoint
would mask for the skill policy.

Safety: binds 127.0.0.1 unless told otherwise, hides viser's share (public tunnel) button, and
reads only files under the episodes/images directories (see :mod:`annotator.items`).
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import viser

from kite_data import schema

from annotator.client_ui import FOV, ClientUI
from annotator.items import ItemView, load_view, scan_items
from annotator.overlay import initial_view
from annotator.session import LabelingSession, QueueItem, SessionError
from annotator.store import LabelStore

log = logging.getLogger(__name__)

class AnnotatorApp:
    """``AnnotatorApp(episodes_dir, labels_path, images_dir=None, host, port).start()``."""

    def __init__(self, episodes_dir: str | Path, labels_path: str | Path, images_dir: str | Path | None = None,
                 host: str = "127.0.0.1", port: int = 8080, *, labeler: str = "", mask_radius_px: float = 10.0,
                 n_points: int = 8000, prefetch: bool = True, progress: bool = False):
        self.episodes_dir = Path(episodes_dir).resolve()
        self.images_dir = None if images_dir is None else Path(images_dir).resolve()
        self.host, self.port = host, int(port)
        self.labeler, self.mask_radius_px, self.n_points = labeler, float(mask_radius_px), int(n_points)
        self.prefetch_enabled = prefetch  # decode the next items in the background while labeling
        scan = scan_items(self.episodes_dir, self.images_dir, progress=progress)
        self.unreadable = scan.unreadable
        self.store = LabelStore(labels_path)
        refs = [s.ref for s in scan.items]
        ids, self.changed_images = self.store.sync_items(refs)
        self.orphans = self.store.orphans(refs)
        self.specs = dict(zip(ids, scan.items))
        queue = [QueueItem(i, s.ref.kind, s.title, s.instruction, s.skill or schema.SKILLS[0], s.projected)
                 for i, s in zip(ids, scan.items)]
        self.session = LabelingSession(queue, self.store.statuses(ids), self.store.stored_drafts(ids))
        self._views: OrderedDict[int, ItemView | Exception] = OrderedDict()
        self._views_lock = threading.Lock()
        self._loading: dict[int, threading.Event] = {}
        self._prefetcher = ThreadPoolExecutor(1, thread_name_prefix="kite-prefetch")
        self.uis: dict[int, ClientUI] = {}
        self._clients_lock = threading.Lock()
        self._gone: set[int] = set()  # client ids are never reused by a server
        self.metrics: dict[str, list[float]] = {"save_to_next_ready_s": [], "click_to_stored_s": []}
        self.server: viser.ViserServer | None = None
        log.info("queue: %d items (%d unreadable files, %d changed images, %d orphaned store items)",
                 len(queue), len(self.unreadable), len(self.changed_images), len(self.orphans))

    # ------------------------------------------------------------------ server

    def start(self) -> "AnnotatorApp":
        server = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        self.server = server
        self.port = server.get_port()
        server.gui.configure_theme(show_share_button=False, dark_mode=False)
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("-y")  # image rows grow downwards
        cam = server.initial_camera
        cam.fov = FOV
        cam.up = (0.0, -1.0, 0.0)
        cam.position, cam.look_at = initial_view("Both")
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        log.info("kite-annotate serving on %s", self.url)
        return self

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        self._prefetcher.shutdown(wait=False, cancel_futures=True)
        self.store.close()

    def _connect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        ui = ClientUI(self, client)
        with self._clients_lock:
            if cid in self._gone:  # the tab closed while we were building its GUI
                self.session.leave(cid)
                return
            self.uis[cid] = ui
        try:
            ui.show_item()
            ui.fit_view("Both")
        except SessionError:
            log.debug("client %s left while its first item was loading", cid)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            self._gone.add(client.client_id)
            ui = self.uis.pop(client.client_id, None)
            self.session.leave(client.client_id)
        if ui is not None:
            ui.close()

    # ------------------------------------------------------------------ shared services

    def view(self, item_id: int) -> ItemView:
        """Decoded image/depth/cloud of an item (LRU cache; concurrent loads of one item wait)."""
        while True:
            with self._views_lock:
                if item_id in self._views:
                    self._views.move_to_end(item_id)
                    v = self._views[item_id]
                    if isinstance(v, Exception):
                        raise v
                    return v
                ev = self._loading.get(item_id)
                if ev is None:
                    ev = self._loading[item_id] = threading.Event()
                    break
            ev.wait()
        try:
            spec = self.specs[item_id]
            v = load_view(spec, self.episodes_dir, self.images_dir, n_points=self.n_points, seed=item_id)
        except Exception as e:  # the file broke after the scan: show the error, keep going
            log.warning("cannot load item %d (%s): %s", item_id, self.specs[item_id].title, e)
            v = e
        with self._views_lock:
            self._views[item_id] = v
            while len(self._views) > 32:
                self._views.popitem(last=False)
            self._loading.pop(item_id).set()
        if isinstance(v, Exception):
            raise v
        return v

    def prefetch(self, item_ids) -> None:
        if not self.prefetch_enabled:
            return
        for i in item_ids:
            with self._views_lock:
                if i in self._views or i in self._loading:
                    continue
            self._prefetcher.submit(self._quiet_view, i)

    def _quiet_view(self, item_id: int) -> None:
        try:
            self.view(item_id)
        except Exception:
            pass  # logged in view(); shown when the item is opened

    def commit(self, changes, labeler: str) -> None:
        created = self.store.apply(changes, labeler)
        for ch in changes:
            lid = created.get(getattr(getattr(ch, "draft", None), "key", None))
            if lid is not None:
                self.session.bind(ch.item_id, ch.draft.key, lid)

    def refresh_progress(self) -> None:
        for ui in list(self.uis.values()):
            ui.show_progress()

    def problems_markdown(self) -> str:
        roots = [str(r) for r in (self.episodes_dir, self.images_dir) if r is not None]

        def short(reason: str) -> str:  # the GUI names files relative to their directory
            for r in roots:
                reason = reason.replace(r + "/", "")
            return reason[:200]

        lines = [f"- unreadable: `{u.path}` ({short(u.reason)})" for u in self.unreadable]
        lines += [f"- changed since queued: `{c.image_path}`" for c in self.changed_images]
        unreadable = {u.path for u in self.unreadable}
        lines += [f"- no file any more (moved/deleted): `{r.episode_file or r.image_path}`"
                  for _, r in self.orphans if (r.episode_file or r.image_path) not in unreadable]
        return "\n".join(lines)
