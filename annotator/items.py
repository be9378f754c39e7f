"""Building the labeling queue from an episodes directory and an images directory, and loading
what the app shows for one item.

* Episode items: one per skill step of each ``*.mcap`` episode directly in the directory — the grounding-camera frame of
  the step's observation, with the step's waypoints projected into it as keypoints (the free
  labels a correction may replace).
* Image items: each ``*.png`` / ``*.jpg`` / ``*.jpeg`` under the images directory (recursive), referenced by
  its path relative to that directory plus the sha256 of its bytes.

Only files under the given directories are read: every path is resolved and checked to lie
inside its root (a symlink pointing out is listed as unreadable, not followed). A file that
cannot be read is listed as :class:`Unreadable` with the reason, and the rest still load.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from tqdm import tqdm

from kite_data.keypoints import keypoint_mask, project_keypoint
from kite_data.mcap_reader import EpisodeReader
from kite_data.pointcloud import PointCloud, WorkspaceBox, fuse_frames
from kite_data.records import CameraCalibration

from annotator.store import ItemRef, sha256_file

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_EVERYWHERE = WorkspaceBox((-1e3, -1e3, -1e3), (1e3, 1e3, 1e3))


class UnsafePath(ValueError):
    """A path that resolves outside the directory it must stay in."""


@dataclass(frozen=True)
class ItemSpec:
    """One queue entry before it has a store id.

    projected: (u, v) pixels of the step's waypoints that fall inside the frame;
    observation_ns: log time of the step's observation (all cameras), episode items only.
    """

    ref: ItemRef
    title: str
    instruction: str = ""
    skill: str = ""
    projected: tuple[tuple[float, float], ...] = ()
    observation_ns: int | None = None


@dataclass(frozen=True)
class Unreadable:
    path: str  # relative to its root when possible
    reason: str


@dataclass(frozen=True)
class ItemScan:
    items: list[ItemSpec]
    unreadable: list[Unreadable] = field(default_factory=list)


@dataclass(frozen=True)
class ItemView:
    """What the app shows for an item. rgb (H, W, 3) uint8; depth_m (H, W) float32 metres or
    None (plain images); calib of the grounding camera or None; cloud: fused world-frame cloud
    of the step's observation or None."""

    rgb: np.ndarray
    depth_m: np.ndarray | None = None
    calib: CameraCalibration | None = None
    cloud: PointCloud | None = None


def resolve_under(root: Path, rel: str | Path) -> Path:
    """``root / rel`` resolved, refusing anything (``..``, absolute paths, symlinks) that
    ends up outside ``root``."""
    root_r = Path(root).resolve()
    p = (root_r / rel).resolve()
    if not p.is_relative_to(root_r):
        raise UnsafePath(f"{rel}: resolves to {p}, outside {root_r}")
    return p


def _files_under(root: Path, suffixes: Sequence[str], unreadable: list[Unreadable], *,
                 recursive: bool) -> list[tuple[str, Path]]:
    root_r = root.resolve()
    out = []
    for p in sorted(root_r.rglob("*") if recursive else root_r.glob("*")):
        if p.suffix.lower() not in suffixes or p.is_dir():
            continue
        rel = p.relative_to(root_r).as_posix()
        try:
            out.append((rel, resolve_under(root_r, rel)))
        except UnsafePath as e:
            log.warning("skipping %s: %s", p, e)
            unreadable.append(Unreadable(rel, f"outside the directory ({e})"))
    return out


def scan_episode(rel: str, path: Path) -> list[ItemSpec]:
    """Items of one episode (one per step with waypoints). Raises on a corrupt file."""
    out = []
    with EpisodeReader(path) as ep:
        meta = ep.meta
        cam = meta.grounding_camera
        calib = ep.calibrations[cam]
        times = np.asarray(ep.frame_times(cam), dtype=np.int64)
        if len(times) == 0:
            raise ValueError(f"no frames on the grounding camera {cam!r}")
        instr = ep.instruction()
        text = instr.text if instr is not None else meta.instruction
        steps: dict[int, list] = {}
        for wp in ep.waypoints():
            steps.setdefault(wp.step, []).append(wp)
        status = "" if ep.complete else " (incomplete)"
        if meta.success is False:
            status += " (failed)"
        for step, wps in sorted(steps.items()):
            obs = wps[0].observation_ns
            # The observation frame, chosen as EpisodeReader.frame_at does (nearest log time).
            i = int(np.searchsorted(times, obs, side="left"))
            cands = [int(times[j]) for j in (i - 1, i) if 0 <= j < len(times)]
            frame_ns = min(cands, key=lambda t: (abs(t - obs), t))
            projected = []
            for wp in sorted(wps, key=lambda w: w.index):
                kp = project_keypoint(wp.pose.position, calib, None)
                if kp.in_frame:
                    projected.append((kp.u, kp.v))
            ref = ItemRef("episode", episode_file=rel, episode_id=meta.episode_id, step=step,
                          frame_time_ns=frame_ns, camera=cam)
            out.append(ItemSpec(ref, f"{rel} · step {step} ({wps[0].skill}){status}", text,
                                wps[0].skill, tuple(projected), obs))
    if not out:
        raise ValueError("episode has no waypoint marks")
    return out


def scan_items(episodes_dir: str | Path, images_dir: str | Path | None = None, *,
               progress: bool = False) -> ItemScan:
    """All items of both directories, episodes first (sorted by path), then images."""
    unreadable: list[Unreadable] = []
    items: list[ItemSpec] = []
    episodes_dir = Path(episodes_dir)
    if not episodes_dir.is_dir():
        raise NotADirectoryError(f"episodes directory not found: {episodes_dir}")
    # Not recursive, like kite-build-dataset, so every queued episode is one the builder reads.
    # (Unfinished recordings, *.mcap.part, are not queued: the builder skips them.)
    files = _files_under(episodes_dir, (".mcap",), unreadable, recursive=False)
    for rel, path in tqdm(files, desc="episodes", unit="file", disable=not progress):
        try:
            items.extend(scan_episode(rel, path))
        except Exception as e:  # a corrupt episode is listed, never fatal
            log.warning("unreadable episode %s: %s", path, e)
            unreadable.append(Unreadable(rel, f"{type(e).__name__}: {e}"))
    if images_dir is not None:
        images_dir = Path(images_dir)
        if not images_dir.is_dir():
            raise NotADirectoryError(f"images directory not found: {images_dir}")
        for rel, path in _files_under(images_dir, IMAGE_SUFFIXES, unreadable, recursive=True):
            try:
                sha = sha256_file(path)
            except OSError as e:
                unreadable.append(Unreadable(rel, f"{type(e).__name__}: {e}"))
                continue
            items.append(ItemSpec(ItemRef("image", image_path=rel, image_sha256=sha), rel))
    return ItemScan(items, unreadable)


def load_view(spec: ItemSpec, episodes_dir: Path, images_dir: Path | None, *,
              n_points: int = 8000, seed: int = 0) -> ItemView:
    """Decode the item's image (and, for episodes, depth + fused cloud of the observation)."""
    ref = spec.ref
    if ref.kind == "image":
        if images_dir is None:
            raise ValueError(f"{ref.image_path}: image item but no images directory given")
        path = resolve_under(images_dir, ref.image_path)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        return ItemView(np.ascontiguousarray(bgr[:, :, ::-1]))
    path = resolve_under(episodes_dir, ref.episode_file)
    with EpisodeReader(path) as ep:
        calibs = ep.calibrations
        frame = ep.frame_at(ref.camera, ref.frame_time_ns)
        frames = [frame] + [ep.frame_at(c, spec.observation_ns) for c in calibs if c != ref.camera]
    rng = np.random.default_rng(seed)
    try:
        cloud = fuse_frames(frames, calibs, n_points=n_points, rng=rng)
    except ValueError:  # scene outside the default table-top box (e.g. a real cell): keep all
        cloud = fuse_frames(frames, calibs, box=_EVERYWHERE, n_points=n_points, rng=rng)
    return ItemView(frame.rgb, frame.depth_m, calibs[ref.camera], cloud)


def cloud_mask(view: ItemView, uv: Sequence[tuple[float, float]], radius_px: float,
               match_m: float = 0.01) -> np.ndarray:
    """(N,) bool over view.cloud: points the skill policy would see masked for these keypoints."""
    if view.cloud is None or view.depth_m is None or view.calib is None:
        return np.zeros(0, dtype=bool)
    mask = np.zeros(len(view.cloud.xyz), dtype=bool)
    for u, v in uv:
        mask |= keypoint_mask(view.cloud.xyz, view.depth_m, view.calib, u, v,
                              radius_px=radius_px, match_m=match_m)
    return mask
