"""One browser tab of the labeling app: its GUI panel, scene nodes (image plane, keypoint
spheres, point cloud) and event handlers. Events are handled one at a time, in the order the
tab sent them, on a worker thread of the tab; every label change goes through the shared
session and store of :class:`annotator.app.AnnotatorApp`."""

from __future__ import annotations

import functools
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np
import viser

from kite_data import schema

from annotator import overlay
from annotator.items import ItemView, cloud_mask
from annotator.overlay import initial_view
from annotator.session import QueueItem, SessionError

if TYPE_CHECKING:
    from annotator.app import AnnotatorApp

log = logging.getLogger(__name__)

IMAGE_NODE = "/image"
CLOUD_NODE = "/cloud"
MARKER_RADIUS = 0.015  # scene units (the image is 1 unit tall)
FOV = float(np.deg2rad(50.0))  # vertical field of view of every tab's camera

# (label, hotkey, hint) of every action; each is a button and a command-palette entry.
# Hotkeys avoid W A S D Q E and the arrow keys: viser's camera controls move on those.
ACTIONS = (
    ("Accept", "Y", "accept the labels and go to the next unlabeled item"),
    ("Reject", "R", "reject this frame (bad image) and go on"),
    ("Skip", "L", "skip for now (label later)"),
    ("Undo", "U", "undo the last change"),
    ("Previous", "P", "previous item"),
    ("Next", "N", "next item"),
    ("First unlabeled", "F", "jump to the first unlabeled item"),
    ("Add pair", "K", "add another (instruction, keypoint) pair to this image"),
)


def _guarded(method):
    """Run a client's handler under its lock (the test and prefetch threads touch the UI
    too), ignore echoes of server-side assignments, and turn errors into notifications."""

    @functools.wraps(method)
    def run(self: "ClientUI", *args):
        if any(getattr(a, "client", "n/a") is None for a in args):
            return None  # our own `handle.value = ...` calls the update callbacks too
        with self.lock:
            try:
                return method(self, *args)
            except SessionError as e:
                self.client.add_notification("Not done", str(e), auto_close_seconds=4.0, color="yellow")
            except Exception as e:
                log.exception("client %s: %s failed", self.client.client_id, method.__name__)
                self.client.add_notification("Error", f"{type(e).__name__}: {e}", auto_close_seconds=8.0,
                                             color="red")
        return None

    return run


class ClientUI:
    """GUI, scene nodes and event handlers of one browser tab."""

    def __init__(self, app: AnnotatorApp, client: viser.ClientHandle):
        self.app, self.client, self.cid = app, client, client.client_id
        self.session = app.session
        self.lock = threading.RLock()
        self.item: QueueItem | None = None
        self.view: ItemView | None = None
        self.plane: overlay.ImagePlane | None = None
        self.image = None
        self.markers: dict[int, object] = {}
        self.cloud = None
        self.placement: overlay.CloudPlacement | None = None
        self.dragging: int | None = None
        self.last_click: tuple[float, float] | None = None  # pixel of the last click ray (debugging)
        self.clicks = 0  # image clicks received from this tab
        self.home: tuple[tuple, tuple] | None = None  # camera (position, look_at) last fitted
        self.home_canvas: tuple[int, int] | None = None  # canvas size (CSS px) it was fitted to
        self.home_view = "Both"
        # One worker per tab, fed by async callbacks in message order: viser runs sync
        # callbacks in a shared pool where a text edit could otherwise run after the "Next"
        # that followed it (and land on the next item), or a drag update after its end.
        self._serial = ThreadPoolExecutor(1, thread_name_prefix=f"kite-client-{self.cid}")
        client.camera.on_update(self._in_order(self._on_camera))
        self.session.join(self.cid)
        self._build_gui()

    def _in_order(self, handler):
        async def enqueue(event) -> None:
            if getattr(event, "client", "n/a") is None:
                return  # our own `handle.value = ...` calls the update callbacks too
            try:
                self._serial.submit(handler, event)
            except RuntimeError:  # the tab disconnected; its worker is shut down
                pass

        return enqueue

    def close(self) -> None:
        self._serial.shutdown(wait=False, cancel_futures=True)

    def _canvas(self) -> tuple[int, int] | None:
        try:
            return int(self.client.camera.image_width), int(self.client.camera.image_height)
        except AssertionError:  # no camera report yet
            return None

    @_guarded
    def _on_camera(self, camera) -> None:
        """Re-fit when the canvas changes size (the panel docks after the first camera report,
        the window is resized) while the camera still sits where we put it."""
        if self.home is None or self._canvas() in (None, self.home_canvas):
            return
        if np.allclose(self.client.camera.position, self.home[0], atol=1e-3):
            self.fit_view(self.home_view)

    # ------------------------------------------------------------------ layout

    def _build_gui(self) -> None:
        gui = self.client.gui
        self.title = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, color="green")
        self.counts = gui.add_markdown("")
        with gui.add_folder("Label"):
            self.pair = gui.add_dropdown("Pair", ("1",), initial_value="1")
            self.instruction = gui.add_text("Instruction", "")
            # The library's skills, plus any other skill label the recorded episodes carry.
            extra = sorted({it.skill for it in self.session.items if it.skill} - set(schema.SKILLS))
            self.skill = gui.add_dropdown("Skill", tuple(schema.SKILLS) + tuple(extra),
                                          initial_value=schema.SKILLS[0])
            self.keypoint = gui.add_markdown("")
            self.radius = gui.add_slider("Mask radius px", 1.0, 40.0, 1.0, self.app.mask_radius_px)
        self.buttons, self.commands = {}, {}
        for label, key, hint in ACTIONS:
            b = gui.add_button(label, hint=f"{hint} [{key}]")
            b.on_click(self._in_order(functools.partial(self._action, label)))
            self.buttons[label] = b
            cmd = gui.add_command(label, description=hint, hotkey=key)
            cmd.on_trigger(self._in_order(functools.partial(self._action, label)))
            self.commands[label] = cmd
        self.view_buttons = gui.add_button_group("View", ("Both", "Image", "3D"))
        self.view_buttons.on_click(self._in_order(self._on_view))
        with gui.add_folder("Settings", expand_by_default=False):
            self.labeler = gui.add_text("Labeler", self.app.labeler)
        problems = self.app.problems_markdown()
        if problems:
            with gui.add_folder("Problems"):
                gui.add_markdown(problems)
        self.pair.on_update(self._in_order(self._on_pair))
        self.instruction.on_update(self._in_order(self._on_instruction))
        self.skill.on_update(self._in_order(self._on_skill))
        self.radius.on_update(self._in_order(self._on_radius))
        self.labeler.on_update(self._in_order(self._on_labeler))

    # ------------------------------------------------------------------ showing

    def show_item(self) -> None:
        with self.lock:
            item = self.session.current(self.cid)
            self.item = item
            self.view = None
            for h in self.markers.values():
                h.remove()
            self.markers = {}
            if self.cloud is not None:
                self.cloud.remove()
                self.cloud = None
            if item is None:
                self.title.content = "**Nothing to label here.** Every item is done or open in another tab."
                self._set_image(np.full((120, 160, 3), 235, np.uint8))
                self.show_progress()
                return
            try:
                self.view = self.app.view(item.item_id)
                rgb = self.view.rgb
            except Exception as e:
                self.client.add_notification("Cannot load item", f"{item.title}: {e}", color="red")
                rgb = np.full((120, 160, 3), 60, np.uint8)
            self._set_image(rgb)
            if self.view is not None and self.view.cloud is not None and self.view.calib is not None:
                self.placement = overlay.place_cloud(self.view.cloud.xyz, self.view.calib, self.plane)
                self.cloud = self.client.scene.add_point_cloud(
                    CLOUD_NODE, self.placement.to_node(self.view.cloud.xyz), self.view.cloud.rgb,
                    point_size=0.008, position=tuple(self.placement.offset), wxyz=self.placement.wxyz)
            self.refresh(fields=True)
            self.show_progress()
        i = self.session.index(self.cid)
        items = self.session.items
        self.app.prefetch([items[j].item_id for j in (i + 1, i + 2) if j < len(items)])

    def _set_image(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        plane = overlay.ImagePlane(w, h)
        if self.image is not None and plane == self.plane:
            return
        if self.image is not None:
            self.image.remove()
        self.plane = plane
        self.image = self.client.scene.add_image(IMAGE_NODE, rgb, plane.render_width, plane.render_height,
                                                 format="jpeg", jpeg_quality=92)
        self.image.on_click(self._in_order(self._on_image_click))

    def refresh(self, *, fields: bool = False) -> None:
        """Redraw overlay, markers, mask and texts from the session's drafts."""
        item = self.item
        if item is None or self.plane is None:
            return
        drafts = self.session.drafts(self.cid)
        active = self.session.active(self.cid)
        radius = float(self.radius.value)
        marks = [overlay.Marker(d.u, d.v, i + 1, i == active, d.source == "projected")
                 for i, d in enumerate(drafts) if d.u is not None]
        if self.view is not None:
            self.image.image = overlay.draw_overlay(self.view.rgb, marks, radius)
        for i, d in enumerate(drafts):
            if d.u is None:
                continue
            x, y = self.plane.pixel_to_local(d.u, d.v)
            colour = overlay.ACTIVE if i == active else overlay.OTHER
            if i not in self.markers:
                h = self.client.scene.add_icosphere(f"{IMAGE_NODE}/kp{i}", radius=MARKER_RADIUS, color=colour,
                                                    position=(x, y, -0.004))
                h.on_drag(self._in_order(functools.partial(self._on_drag, i)))
                self.markers[i] = h
            elif self.dragging != i:
                self.markers[i].position = (x, y, -0.004)
                self.markers[i].color = colour
        for i in [k for k in self.markers if k >= len(drafts) or drafts[k].u is None]:
            self.markers.pop(i).remove()
        if self.cloud is not None and self.view is not None:
            d = drafts[active]
            mask = cloud_mask(self.view, [] if d.u is None else [(d.u, d.v)], radius)
            self.cloud.colors = overlay.highlight(self.view.cloud.rgb, mask)
        d = drafts[active]
        where = "not placed — click the image" if d.u is None else f"(u, v) = ({d.u:.1f}, {d.v:.1f}) px"
        self.keypoint.content = f"**Keypoint {active + 1}:** {where} · source `{d.source}`"
        options = tuple(str(i + 1) for i in range(len(drafts)))
        if self.pair.options != options:
            self.pair.options = options
        self.pair.value = str(active + 1)
        if fields:  # never while the labeler types: it would overwrite newer keystrokes
            self.instruction.value = d.instruction
            if d.skill in self.skill.options:
                self.skill.value = d.skill
        status = self.session.status(item.item_id)
        idx = self.session.index(self.cid)
        self.title.content = (f"**Item {idx + 1} / {len(self.session.items)}** · `{status}`  \n{item.title}")

    def show_progress(self) -> None:
        c = self.session.counts()
        self.progress.value = 100.0 * c.fraction_done
        self.counts.content = (f"**{c.labeled}** labeled · **{c.rejected}** rejected · **{c.left}** left"
                               f" (of {c.total}; {c.skipped} skipped)")

    # ------------------------------------------------------------------ events

    def _labeler(self) -> str:
        return str(self.labeler.value).strip() or self.app.labeler

    @_guarded
    def _on_image_click(self, event) -> None:
        t0 = time.perf_counter()
        if self.plane is None or self.item is None:
            return
        uv = self.plane.ray_to_pixel(event.ray_origin, event.ray_direction)
        self.last_click = uv
        self.clicks += 1
        if uv is None or not self.plane.contains(*uv):
            log.debug("client %s: click outside the image (%s)", self.cid, uv)
            return
        self.app.commit(self.session.place(self.cid, *uv), self._labeler())
        self.app.metrics["click_to_stored_s"].append(time.perf_counter() - t0)
        self.refresh()

    def _drag_pixel(self, event) -> tuple[float, float] | None:
        cam = np.asarray(event.client.camera.position, float)
        return self.plane.ray_to_pixel(cam, np.asarray(event.end_position, float) - cam)

    @_guarded
    def _on_drag(self, index: int, event) -> None:
        if self.plane is None or index not in self.markers:
            return
        if event.phase == "start":
            self.dragging = index
            self.session.select(self.cid, index)
            return
        if self.dragging != index:
            return  # an update processed after its drag ended
        uv = self._drag_pixel(event)
        if uv is None:
            return
        uv = self.plane.clamp(*uv)
        if event.phase == "update":
            x, y = self.plane.pixel_to_local(*uv)
            self.markers[index].position = (x, y, -0.004)
            return
        self.dragging = None
        self.app.commit(self.session.place(self.cid, *uv, draft=index), self._labeler())
        self.refresh()

    @_guarded
    def _on_instruction(self, event) -> None:
        self.app.commit(self.session.set_instruction(self.cid, self.instruction.value), self._labeler())
        self.refresh()

    @_guarded
    def _on_skill(self, event) -> None:
        self.app.commit(self.session.set_skill(self.cid, self.skill.value), self._labeler())
        self.refresh()

    @_guarded
    def _on_pair(self, event) -> None:
        self.session.select(self.cid, int(self.pair.value) - 1)
        self.refresh(fields=True)

    @_guarded
    def _on_radius(self, event) -> None:
        self.refresh()

    @_guarded
    def _on_labeler(self, event) -> None:
        pass  # read at each write

    @_guarded
    def _on_view(self, event) -> None:
        self.fit_view(self.view_buttons.value)

    def fit_view(self, which: str = "Both") -> None:
        """Point this tab's camera so the image / cloud / both fill its canvas."""
        aspect = self.plane.render_width if self.plane is not None else 4 / 3
        cam = self.client.camera
        try:
            canvas = cam.image_width / max(cam.image_height, 1)
        except AssertionError:  # no camera report yet
            canvas = 1.6
        position, look_at = initial_view(which, aspect, canvas_aspect=canvas, fov=FOV)
        self.home = (position, look_at)
        self.home_canvas = self._canvas()
        self.home_view = which
        with self.client.atomic():
            self.client.camera.up_direction = (0.0, -1.0, 0.0)
            self.client.camera.position = position
            self.client.camera.look_at = look_at

    @_guarded
    def _action(self, label: str, event) -> None:
        t0 = time.perf_counter()
        before = self.session.current(self.cid)
        s, cid = self.session, self.cid
        if label in ("Accept", "Reject", "Skip"):
            changes = {"Accept": s.accept, "Reject": s.reject, "Skip": s.skip}[label](cid)
            self.app.commit(changes, self._labeler())
        elif label == "Undo":
            self.app.commit(s.undo(cid), self._labeler())
        elif label == "Add pair":
            s.add_pair(cid)
        else:
            {"Previous": s.previous, "Next": s.next, "First unlabeled": s.first_unlabeled}[label](cid)
        if s.current(cid) != before:
            self.show_item()
            if label in ("Accept", "Reject", "Skip"):
                self.app.metrics["save_to_next_ready_s"].append(time.perf_counter() - t0)
        else:
            self.refresh(fields=True)
        self.app.refresh_progress()
