"""Build the Parquet dataset from an episodes directory (+ an optional label store).

:func:`build_dataset` reads every ``*.mcap`` and ``*.mcap.part`` in the episodes directory
(sorted; not recursive), turns each episode into rows in a process pool
(:mod:`kite_data.episode_samples`), adds label-store rows, and writes the layout described in
:mod:`kite_data.dataset_io` plus ``manifest.json``.

* A bad episode (unreadable/truncated file, missing calibration, NaN pose, wrong encoding, any
  exception in its worker) is logged with file + reason, listed under ``skipped`` in the
  manifest and the report, and the rest still build. Unfinished recordings (success unknown)
  are skipped the same way; failed demos are listed under ``excluded_failed``.
* Labels: 'corrected' replaces the projected keypoint of its (episode, step), 'human' adds a
  grounding row (episode items: the frame it was placed on; image items: the file under
  ``images_dir``, checked against its recorded sha256). Unusable labels are reported.
* Splits by episode (:mod:`kite_data.splits`). Rows sorted by (episode_id, step); image-only
  rows (episode_id "") come first.
* The output is replaced atomically: everything is built in a temporary directory next to
  ``out_dir``, then the old one is renamed away, the new one renamed in, the old one deleted.
  An existing ``out_dir`` that is not a KITE dataset is never replaced.

Workers run with the 'spawn' start method (safe with open3d/pyarrow threads). A spawned worker
pays 2-5 s of imports (open3d alone ~2 s), so a build with fewer than
:data:`MIN_EPISODES_PER_WORKER` episodes per worker uses fewer workers, and ``workers <= 1`` (or
a handful of episodes) builds in-process (bench/bench_dataset.py: 8 small episodes took 2.3 s
in-process vs 15 s with 2 spawned workers on a loaded 2-core box). Memory per worker is one
episode's rows.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import shutil
import statistics
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import cv2
import pyarrow.parquet as pq
from tqdm import tqdm

from kite_data import dataset_io as dio
from kite_data import schema
from kite_data.dataset_io import GroundingSample, SkippedEpisode, SourceEpisode
from kite_data.dataset_output import RowGroupWriter, prepare_out_dir, sha256_file, swap_in, temp_dir_for
from kite_data.episode_samples import BuildParams, LabelSkip, episode_samples
from kite_data.labels import StoredLabel, read_labels
from kite_data.mcap_reader import EpisodeReader
from kite_data.pointcloud import WorkspaceBox
from kite_data.splits import check_fractions, image_split

log = logging.getLogger(__name__)

EPISODE_PATTERNS = ("*.mcap", "*.mcap.part")
MIN_EPISODES_PER_WORKER = 8


@dataclass(frozen=True)
class ProjectionStats:
    """Waypoint -> keypoint projection over all built steps (one keypoint per step)."""

    n_projected: int = 0
    n_in_frame: int = 0
    n_visible: int = 0
    n_dropped_out_of_frame: int = 0
    n_corrected: int = 0

    @property
    def fraction_in_frame(self) -> float:
        return self.n_in_frame / self.n_projected if self.n_projected else 0.0

    @property
    def fraction_visible(self) -> float:
        return self.n_visible / self.n_projected if self.n_projected else 0.0


@dataclass(frozen=True)
class BuildReport:
    """What a build did. ``written`` is False when nothing was built (then ``out_dir`` was left
    as it was). grounding_counts: {"by_split"|"by_source"|"by_skill": {key: n}};
    skill_counts: {skill: {split: n}}."""

    out_dir: Path
    written: bool
    n_episodes_found: int
    n_episodes_built: int
    grounding_counts: dict
    skill_counts: dict
    projection: ProjectionStats
    skipped: tuple[SkippedEpisode, ...]
    excluded_failed: tuple[str, ...]
    label_skips: tuple[LabelSkip, ...]
    step_issues: tuple[str, ...]
    mask_points_median: float
    files: tuple[Path, ...] = ()
    manifest_path: Path | None = None

    @property
    def n_grounding(self) -> int:
        return sum(self.grounding_counts.get("by_split", {}).values())


@dataclass(frozen=True)
class _Job:
    index: int
    path: str
    rel: str
    labels: tuple[StoredLabel, ...]
    params: BuildParams
    parts_dir: str


@dataclass
class _Outcome:
    rel: str
    status: str  # built | skipped | excluded_failed
    reason: str = ""
    sha256: str = ""
    episode_id: str = ""
    split: str = ""
    task: str = ""
    success: bool | None = None
    grounding_part: str | None = None
    grounding_keys: list[tuple[str, str]] = field(default_factory=list)  # (source, skill) per row
    skill_parts: dict[str, str] = field(default_factory=dict)
    skill_rows: dict[str, int] = field(default_factory=dict)
    stats: tuple[int, int, int, int, int] = (0, 0, 0, 0, 0)
    mask_points: list[int] = field(default_factory=list)
    step_issues: list[str] = field(default_factory=list)
    label_skips: list[LabelSkip] = field(default_factory=list)


def _run_job(job: _Job) -> _Outcome:
    """Worker: one episode file -> part files; never raises (a failure is an outcome)."""
    out = _Outcome(rel=job.rel, status="skipped")
    try:
        out.sha256 = sha256_file(Path(job.path))
        with EpisodeReader(job.path) as ep:
            res = episode_samples(ep, job.rel, job.labels, job.params)
        out.status, out.reason, out.episode_id = res.status, res.reason, res.episode_id
        out.split, out.task, out.success, out.label_skips = res.split, res.task, res.success, res.label_skips
        if res.status != "built":
            return out
        parts = Path(job.parts_dir)
        if res.grounding:
            out.grounding_part = str(parts / f"{job.index:06d}.grounding.parquet")
            dio.write_grounding(out.grounding_part, res.grounding)
            out.grounding_keys = [(s.source, s.skill) for s in res.grounding]
        for skill, rows in res.skills.items():
            if rows:
                out.skill_parts[skill] = str(parts / f"{job.index:06d}.{skill}.parquet")
                out.skill_rows[skill] = dio.write_skill(out.skill_parts[skill], rows)
        out.stats = (res.n_projected, res.n_in_frame, res.n_visible, res.n_not_in_frame, res.n_corrected)
        out.mask_points, out.step_issues = res.mask_points, res.step_issues
    except Exception as e:  # noqa: BLE001 - any failure of one episode must not stop the batch
        msg = str(e).replace(f"{job.path}: ", "").replace(job.path, job.rel)  # the report names the file
        out.status, out.reason = "skipped", f"{type(e).__name__}: {msg}"
    return out


def _image_label_rows(labels: Sequence[StoredLabel], images_dir: Path | None,
                      fractions: Sequence[float]) -> tuple[list[GroundingSample], list[LabelSkip]]:
    rows, skips = [], []
    for lb in labels:
        where = lb.image_path or "<no image_path>"
        if lb.source != schema.SOURCE_HUMAN:
            skips.append(LabelSkip(lb.label_id, where, f"source {lb.source!r} on a plain image (only 'human')"))
            continue
        if images_dir is None:
            skips.append(LabelSkip(lb.label_id, where, "image label but no images directory given (--images)"))
            continue
        path = (images_dir / (lb.image_path or "")).resolve()
        if not path.is_relative_to(images_dir.resolve()):  # a label store must not point elsewhere
            skips.append(LabelSkip(lb.label_id, where, f"image path resolves outside {images_dir}"))
            continue
        if not lb.image_path or not path.is_file():
            skips.append(LabelSkip(lb.label_id, where, f"image file not found: {path}"))
            continue
        sha = sha256_file(path)
        if sha != lb.image_sha256:
            skips.append(LabelSkip(lb.label_id, where, f"image changed since labeling: sha256 {sha[:12]}... "
                                                       f"!= recorded {str(lb.image_sha256)[:12]}..."))
            continue
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            skips.append(LabelSkip(lb.label_id, where, "not a decodable image"))
            continue
        h, w = bgr.shape[:2]
        if not (-0.5 <= lb.u < w - 0.5 and -0.5 <= lb.v < h - 0.5):
            skips.append(LabelSkip(lb.label_id, where, f"keypoint ({lb.u}, {lb.v}) outside the {w}x{h} image"))
            continue
        rows.append(GroundingSample(
            sample_id=f"image:{lb.image_path}:label{lb.label_id}", episode_id="",
            split=image_split(lb.image_path, fractions), rgb=bgr[..., ::-1].copy(), depth_m=None,
            camera=lb.camera or "", intrinsics=dio.nominal_intrinsics(w, h), T_world_camera=None,
            instruction=lb.instruction, skill=lb.skill, task="", u=lb.u, v=lb.v, in_frame=True, visible=True,
            source=schema.SOURCE_HUMAN, labeler=lb.labeler, step=0, frame_time_ns=0))
    return rows, skips


def build_dataset(episodes_dir: str | Path, out_dir: str | Path, *, labels: str | Path | None = None,
                  images_dir: str | Path | None = None, n_points: int = 20000, workers: int = 2,
                  split_fractions: Sequence[float] = schema.DEFAULT_SPLIT_FRACTIONS, include_failed: bool = False,
                  box: WorkspaceBox = WorkspaceBox(), voxel_m: float = 0.004, mask_radius_px: float = 10.0,
                  progress: bool = True) -> BuildReport:
    """Build the dataset; see the module docstring. Returns a :class:`BuildReport`."""
    episodes_dir, out_dir = Path(episodes_dir), Path(out_dir)
    if not episodes_dir.is_dir():
        raise FileNotFoundError(f"episodes directory not found: {episodes_dir}")
    if n_points <= 0:
        raise ValueError(f"n_points={n_points} must be positive")
    params = BuildParams(n_points=n_points, voxel_m=voxel_m, box=box, split_fractions=check_fractions(split_fractions),
                         include_failed=include_failed, mask_radius_px=mask_radius_px)
    prepare_out_dir(out_dir)
    files = sorted({p for pat in EPISODE_PATTERNS for p in episodes_dir.glob(pat) if p.is_file()})
    rels = [p.relative_to(episodes_dir).as_posix() for p in files]

    stored = read_labels(labels) if labels is not None else []
    by_file: dict[str, list[StoredLabel]] = defaultdict(list)
    label_skips: list[LabelSkip] = []
    for lb in (x for x in stored if x.kind == "episode"):
        rel = Path(lb.episode_file or "").as_posix()
        if rel in rels:
            by_file[rel].append(lb)
        else:
            label_skips.append(LabelSkip(lb.label_id, lb.episode_file or "<no episode_file>",
                                         "episode file not found in the episodes directory"))
    image_rows, skips = _image_label_rows([x for x in stored if x.kind == "image"],
                                          Path(images_dir) if images_dir else None, params.split_fractions)
    label_skips += skips

    tmp = temp_dir_for(out_dir)
    parts = tmp / "_parts"
    parts.mkdir(parents=True)
    try:
        jobs = [_Job(i, str(p), r, tuple(by_file.get(r, ())), params, str(parts)) for i, (p, r) in enumerate(zip(files, rels))]
        outcomes = _run_jobs(jobs, workers, progress)
        report = _assemble(tmp, out_dir, outcomes, image_rows, label_skips, params, labels, len(files))
        if report.written:
            swap_in(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    for s in report.skipped:
        log.warning("skipped %s: %s", s.file, s.reason)
    for s in report.label_skips:
        log.warning("label %d (%s) not used: %s", s.label_id, s.where, s.reason)
    return report


def _run_jobs(jobs: list[_Job], workers: int, progress: bool) -> list[_Outcome]:
    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress)
    out = []
    workers = min(workers, len(jobs) // MIN_EPISODES_PER_WORKER)
    try:
        if workers <= 1:
            for j in jobs:
                out.append(_run_job(j))
                bar.update()
        else:
            with mp.get_context("spawn").Pool(workers) as pool:
                for o in pool.imap(_run_job, jobs):
                    out.append(o)
                    bar.update()
    finally:
        bar.close()
    return out


def _assemble(tmp: Path, out_dir: Path, outcomes: list[_Outcome], image_rows: list[GroundingSample],
              label_skips: list[LabelSkip], params: BuildParams, labels, n_found: int) -> BuildReport:
    skipped, excluded, built, seen = [], [], [], {}
    for o in outcomes:
        label_skips += o.label_skips
        if o.status == "built" and o.episode_id in seen:
            skipped.append(SkippedEpisode(o.rel, f"duplicate episode_id {o.episode_id!r} (built from {seen[o.episode_id]})",
                                          o.episode_id))
        elif o.status == "built":
            seen[o.episode_id] = o.rel
            built.append(o)
        elif o.status == "excluded_failed":
            excluded.append(o.episode_id)
        else:
            skipped.append(SkippedEpisode(o.rel, o.reason, o.episode_id))
    built.sort(key=lambda o: (o.episode_id, o.rel))
    by_split, by_source, by_skill = Counter(), Counter(), Counter()
    skill_counts: dict[str, Counter] = defaultdict(Counter)
    stats = [sum(o.stats[i] for o in built) for i in range(5)]
    projection = ProjectionStats(*stats)
    masks = [m for o in built for m in o.mask_points]
    common = dict(out_dir=out_dir, n_episodes_found=n_found, n_episodes_built=len(built), projection=projection,
                  skipped=tuple(skipped), excluded_failed=tuple(sorted(excluded)), label_skips=tuple(label_skips),
                  step_issues=tuple(f"{o.rel}: {i}" for o in built for i in o.step_issues),
                  mask_points_median=float(statistics.median(masks)) if masks else 0.0)
    if not built and not image_rows:
        return BuildReport(written=False, grounding_counts={}, skill_counts={}, **common)

    image_part = tmp / "_parts" / "images.grounding.parquet"
    dio.write_grounding(image_part, image_rows)
    written: list[Path] = []
    for split in schema.SPLITS:
        w = RowGroupWriter(tmp / schema.DATASET_GROUNDING_DIR / f"{split}.parquet", dio.grounding_schema(),
                            dio.GROUNDING_ROW_GROUP)
        w.add(pq.read_table(image_part, filters=[(schema.GroundingColumns.SPLIT, "=", split)]))
        for o in built:
            if o.split == split and o.grounding_part:
                w.add(pq.read_table(o.grounding_part))
        by_split[split] = w.close()
        written.append(w.path)
    for s in image_rows:
        by_source[s.source] += 1
        by_skill[s.skill] += 1
    for o in built:
        for source, skill in o.grounding_keys:
            by_source[source] += 1
            by_skill[skill] += 1
    for skill in schema.SKILLS:
        for split in schema.SPLITS:
            w = RowGroupWriter(tmp / schema.DATASET_SKILLS_DIR / skill / f"{split}.parquet", dio.skill_schema(),
                                dio.SKILL_ROW_GROUP)
            for o in built:
                if o.split == split and skill in o.skill_parts:
                    w.add(pq.read_table(o.skill_parts[skill]))
            skill_counts[skill][split] = w.close()
            written.append(w.path)
    shutil.rmtree(tmp / "_parts")
    grounding_counts = {"total": sum(by_split.values()), "by_split": dict(by_split),
                        "by_source": dict(sorted(by_source.items())), "by_skill": dict(sorted(by_skill.items()))}
    skill_counts_d = {k: dict(v) for k, v in skill_counts.items()}
    manifest = {
        "schema_version": schema.SCHEMA_VERSION,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "parameters": {**asdict(params), "box": {"lo": list(params.box.lo), "hi": list(params.box.hi)},
                       "split_fractions": list(params.split_fractions),
                       "labels": None if labels is None else {"file": Path(labels).name,
                                                              "sha256": sha256_file(Path(labels))}},
        "counts": {"grounding": grounding_counts, "skills": skill_counts_d},
        "projection": {**asdict(projection), "fraction_in_frame": projection.fraction_in_frame,
                       "fraction_visible": projection.fraction_visible,
                       "mask_points_median": common["mask_points_median"]},
        "episodes": [asdict(SourceEpisode(o.rel, o.episode_id, o.sha256, o.split, o.task, o.success)) for o in built],
        "skipped": [asdict(s) for s in skipped],
        "excluded_failed": sorted(excluded),
        "skipped_labels": [asdict(s) for s in label_skips],
        "files": {p.relative_to(tmp).as_posix(): sha256_file(p) for p in written},
    }
    dio.write_manifest(tmp, manifest)
    final = [out_dir / p.relative_to(tmp) for p in written]
    return BuildReport(written=True, grounding_counts=grounding_counts, skill_counts=skill_counts_d, files=tuple(final),
                       manifest_path=out_dir / schema.DATASET_MANIFEST, **common)
