"""Typed read API over a KITE Parquet dataset, plus the low-level writers the builder uses.

Layout of a dataset directory (names from :mod:`kite_data.schema`)::

    manifest.json                      # see DatasetManifest / read_manifest
    grounding/{train,val,test}.parquet # GroundingColumns, one row per (image, instruction, keypoint)
    skills/<skill>/{train,val,test}.parquet  # SkillColumns, one row per demo step

Every split file exists (possibly with zero rows) so globs and schema inference always work.
Images are Hugging Face ``Image`` structs ``{bytes: PNG, path}``; depth is a 16-bit PNG in
millimetres in the same struct (0 = invalid). The Parquet schema metadata carries the
``"huggingface"`` key (so ``datasets`` decodes both columns as Image features) and a ``"kite"``
key with the schema version. Rows are sorted by (episode_id, step) and row groups are small
(:data:`GROUNDING_ROW_GROUP`, :data:`SKILL_ROW_GROUP`) for fast random access; schemas and
codecs live in :mod:`kite_data.dataset_layout` and are re-exported here.

Lists are variable-length Arrow lists whose lengths are fixed by the columns' docs
(intrinsics 9, T_world_camera 16, points 3N, waypoints 3K/4K/K); plain lists read the same in
pyarrow, DuckDB, Polars and ``datasets``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from kite_data import schema
from kite_data.dataset_layout import (  # noqa: F401 - re-exported: the layout is part of this API
    GROUNDING_ROW_GROUP,
    IMAGE_STRUCT,
    NOMINAL_HFOV_DEG,
    SKILL_ROW_GROUP,
    decode_depth_png,
    decode_rgb_png,
    encode_depth_png,
    encode_rgb_png,
    grounding_schema,
    nominal_intrinsics,
    skill_schema,
)
from kite_data.records import CameraCalibration, CameraIntrinsics, Pose

G = schema.GroundingColumns
S = schema.SkillColumns

MANIFEST_VOLATILE_KEYS = ("created_utc",)
"""Manifest keys left out of :func:`manifest_hash`, so identical content hashes identically."""


# --------------------------------------------------------------------------------------------
# Typed samples
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GroundingSample:
    """One grounding row. rgb (H, W, 3) uint8; depth_m (H, W) float32 metres (0 = invalid) or
    None when unknown / not decoded; (u, v) pixel keypoint in the geometry convention."""

    sample_id: str
    episode_id: str
    split: str
    rgb: np.ndarray
    depth_m: np.ndarray | None
    camera: str
    intrinsics: CameraIntrinsics
    T_world_camera: Pose | None
    instruction: str
    skill: str
    task: str
    u: float
    v: float
    in_frame: bool
    visible: bool
    source: str
    labeler: str
    step: int
    frame_time_ns: int = 0


@dataclass(frozen=True)
class SkillSample:
    """One skill demo step. points_xyz (N, 3) float32 world metres, points_rgb (N, 3) uint8;
    rgb/depth_m of the grounding camera; waypoint_positions (K, 3) world metres,
    waypoint_quats (K, 4) xyzw, waypoint_gripper (K,) gripper width in metres."""

    sample_id: str
    episode_id: str
    split: str
    skill: str
    task: str
    step: int
    instruction: str
    points_xyz: np.ndarray
    points_rgb: np.ndarray
    rgb: np.ndarray
    depth_m: np.ndarray
    calibration: CameraCalibration
    u: float
    v: float
    waypoint_positions: np.ndarray
    waypoint_quats: np.ndarray
    waypoint_gripper: np.ndarray
    success: bool
    seed: int = 0
    tier: int = 0


@dataclass(frozen=True)
class SkippedEpisode:
    """An input the builder could not use: file relative to the episodes dir, and why."""

    file: str
    reason: str
    episode_id: str = ""


@dataclass(frozen=True)
class SourceEpisode:
    """An episode file that went into the dataset (sha256 of its bytes)."""

    file: str
    episode_id: str
    sha256: str
    split: str
    task: str
    success: bool | None


@dataclass(frozen=True)
class DatasetManifest:
    """Parsed ``manifest.json``. ``counts`` = {"grounding": {"total", "by_split", "by_source",
    "by_skill"}, "skills": {skill: {split: n}}}; ``raw`` is the JSON as read."""

    schema_version: str
    created_utc: str
    parameters: dict
    counts: dict
    episodes: tuple[SourceEpisode, ...]
    skipped: tuple[SkippedEpisode, ...]
    excluded_failed: tuple[str, ...]
    files: dict
    raw: dict

    def grounding_count(self, split: str | None = None) -> int:
        g = self.counts.get("grounding", {})
        return int(g.get("total", 0) if split is None else g.get("by_split", {}).get(split, 0))

    def skill_count(self, skill: str, split: str | None = None) -> int:
        per = self.counts.get("skills", {}).get(skill, {})
        return int(sum(per.values()) if split is None else per.get(split, 0))


# --------------------------------------------------------------------------------------------

def _intrinsics(row: Mapping, path: Path) -> CameraIntrinsics:
    K = row[G.INTRINSICS]
    if K is None or len(K) != 9:
        raise ValueError(f"{path}: sample {row[G.SAMPLE_ID]}: intrinsics must have 9 values, got {K}")
    return CameraIntrinsics.from_K(np.array(K), row[G.WIDTH], row[G.HEIGHT])


def _pose(values) -> Pose | None:
    return None if values is None else Pose.from_matrix(np.array(values, dtype=np.float64).reshape(4, 4))


def _image_struct(data: bytes | None, path: str) -> dict | None:
    return None if data is None else {"bytes": data, "path": path}


def grounding_record(s: GroundingSample) -> dict:
    """Encode a sample as one Arrow row (column -> value) of :func:`grounding_schema`."""
    stem = s.sample_id.replace("/", "_").replace(":", "_")
    return {
        G.SAMPLE_ID: s.sample_id, G.EPISODE_ID: s.episode_id, G.SPLIT: s.split,
        G.IMAGE: _image_struct(encode_rgb_png(s.rgb), f"{stem}.png"),
        G.DEPTH: _image_struct(None if s.depth_m is None else encode_depth_png(s.depth_m), f"{stem}_depth.png"),
        G.CAMERA: s.camera, G.WIDTH: s.intrinsics.width, G.HEIGHT: s.intrinsics.height,
        G.INTRINSICS: s.intrinsics.K.reshape(-1).tolist(),
        G.T_WORLD_CAMERA: None if s.T_world_camera is None else s.T_world_camera.matrix().reshape(-1).tolist(),
        G.INSTRUCTION: s.instruction, G.SKILL: s.skill, G.TASK: s.task, G.U: float(s.u), G.V: float(s.v),
        G.IN_FRAME: bool(s.in_frame), G.VISIBLE: bool(s.visible), G.SOURCE: s.source,
        G.LABELER: s.labeler, G.STEP: int(s.step), G.FRAME_TIME_NS: int(s.frame_time_ns),
        G.SCHEMA_VERSION: schema.SCHEMA_VERSION,
    }


def skill_record(s: SkillSample) -> dict:
    """Encode a sample as one Arrow row of :func:`skill_schema`."""
    stem = s.sample_id.replace("/", "_").replace(":", "_")
    k = len(s.waypoint_gripper)
    intr = s.calibration.intrinsics
    return {
        S.SAMPLE_ID: s.sample_id, S.EPISODE_ID: s.episode_id, S.SPLIT: s.split, S.SKILL: s.skill,
        S.TASK: s.task, S.STEP: int(s.step), S.INSTRUCTION: s.instruction,
        S.POINTS_XYZ: np.asarray(s.points_xyz, np.float32).reshape(-1),
        S.POINTS_RGB: np.asarray(s.points_rgb, np.uint8).reshape(-1),
        S.NUM_POINTS: int(len(s.points_xyz)),
        S.IMAGE: _image_struct(encode_rgb_png(s.rgb), f"{stem}.png"),
        S.DEPTH: _image_struct(encode_depth_png(s.depth_m), f"{stem}_depth.png"),
        S.CAMERA: s.calibration.name, S.WIDTH: intr.width, S.HEIGHT: intr.height,
        S.INTRINSICS: intr.K.reshape(-1).tolist(),
        S.T_WORLD_CAMERA: s.calibration.T_world_camera.matrix().reshape(-1).tolist(),
        S.U: float(s.u), S.V: float(s.v), S.NUM_WAYPOINTS: k,
        S.WAYPOINT_POSITIONS: np.asarray(s.waypoint_positions, np.float64).reshape(-1).tolist(),
        S.WAYPOINT_QUATS: np.asarray(s.waypoint_quats, np.float64).reshape(-1).tolist(),
        S.WAYPOINT_GRIPPER: np.asarray(s.waypoint_gripper, np.float64).reshape(-1).tolist(),
        S.SUCCESS: bool(s.success), S.SEED: int(s.seed), S.TIER: int(s.tier),
        S.SCHEMA_VERSION: schema.SCHEMA_VERSION,
    }


# --------------------------------------------------------------------------------------------
# Writers (atomic per file)
# --------------------------------------------------------------------------------------------


def _sort_key(rec: Mapping) -> tuple:
    return (rec[G.EPISODE_ID], rec[G.STEP], rec[G.SAMPLE_ID])


def write_records(path: str | Path, records: Iterable[Mapping], arrow_schema: pa.Schema,
                  row_group_size: int) -> int:
    """Write encoded rows, sorted by (episode_id, step, sample_id), to ``path`` atomically.

    Returns the row count. An empty ``records`` writes a valid zero-row file.
    """
    path = Path(path)
    rows = sorted(records, key=_sort_key)
    cols = {f.name: [r[f.name] for r in rows] for f in arrow_schema}
    table = pa.table(cols, schema=arrow_schema)
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, tmp, row_group_size=row_group_size, compression="zstd")
    tmp.replace(path)
    return len(rows)


def write_grounding(path: str | Path, samples: Iterable[GroundingSample]) -> int:
    """Write grounding samples to one Parquet file (tests, importers); returns the row count."""
    return write_records(path, (grounding_record(s) for s in samples), grounding_schema(), GROUNDING_ROW_GROUP)


def write_skill(path: str | Path, samples: Iterable[SkillSample]) -> int:
    """Write skill samples to one Parquet file; returns the row count."""
    return write_records(path, (skill_record(s) for s in samples), skill_schema(), SKILL_ROW_GROUP)


def canonical_manifest_bytes(manifest: Mapping) -> bytes:
    """The manifest minus :data:`MANIFEST_VOLATILE_KEYS`, as sorted compact JSON."""
    stable = {k: v for k, v in manifest.items() if k not in MANIFEST_VOLATILE_KEYS}
    return json.dumps(stable, sort_keys=True, separators=(",", ":")).encode()


def write_manifest(dataset_dir: str | Path, manifest: Mapping) -> Path:
    path = Path(dataset_dir) / schema.DATASET_MANIFEST
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------------------------


def read_manifest(dataset_dir: str | Path) -> DatasetManifest:
    """Parse ``manifest.json``; raises ValueError when its schema major differs from ours."""
    path = Path(dataset_dir) / schema.DATASET_MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"not a KITE dataset (no {schema.DATASET_MANIFEST}): {path}")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: invalid JSON ({e})") from e
    version = str(raw.get("schema_version", ""))
    if version.split(".")[0] != schema.SCHEMA_VERSION.split(".")[0]:
        raise ValueError(f"{path}: schema_version={version!r} is incompatible with this toolkit's "
                         f"{schema.SCHEMA_VERSION!r} (major versions differ); rebuild the dataset")
    return DatasetManifest(
        schema_version=version, created_utc=str(raw.get("created_utc", "")),
        parameters=dict(raw.get("parameters", {})), counts=dict(raw.get("counts", {})),
        episodes=tuple(SourceEpisode(**e) for e in raw.get("episodes", [])),
        skipped=tuple(SkippedEpisode(**e) for e in raw.get("skipped", [])),
        excluded_failed=tuple(raw.get("excluded_failed", [])), files=dict(raw.get("files", {})), raw=raw)


def manifest_hash(dataset_dir: str | Path) -> str:
    """sha256 hex of the manifest's content (without the creation time, see
    :data:`MANIFEST_VOLATILE_KEYS`); the manifest lists every data file's sha256, so this
    identifies the dataset's content. Training stores it in checkpoints."""
    path = Path(dataset_dir) / schema.DATASET_MANIFEST
    return hashlib.sha256(canonical_manifest_bytes(json.loads(path.read_text()))).hexdigest()


def _split_files(folder: Path, split: str | None) -> list[Path]:
    if split is not None and split not in schema.SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {schema.SPLITS}")
    if not folder.is_dir():
        raise FileNotFoundError(f"dataset folder not found: {folder}")
    return sorted(folder.glob("*.parquet"))


def _iter_rows(folder: Path, split: str | None, extra_filter=None) -> Iterator[tuple[Path, dict]]:
    for path in _split_files(folder, split):
        expr = None if split is None else (pads.field(G.SPLIT) == split)
        if extra_filter is not None:
            expr = extra_filter if expr is None else (expr & extra_filter)
        try:
            batches = pads.dataset(path, format="parquet").to_batches(filter=expr, batch_size=GROUNDING_ROW_GROUP)
            for batch in batches:
                rows = batch.to_pylist()
                yield from ((path, row) for row in rows)
        except (pa.ArrowException, OSError) as e:
            raise ValueError(f"{path}: unreadable Parquet file ({e})") from e


def _grounding_sample(row: dict, path: Path, decode_depth: bool) -> GroundingSample:
    depth = row[G.DEPTH]
    try:
        return GroundingSample(
            sample_id=row[G.SAMPLE_ID], episode_id=row[G.EPISODE_ID], split=row[G.SPLIT],
            rgb=decode_rgb_png(row[G.IMAGE]["bytes"]),
            depth_m=decode_depth_png(depth["bytes"]) if (decode_depth and depth is not None) else None,
            camera=row[G.CAMERA], intrinsics=_intrinsics(row, path), T_world_camera=_pose(row[G.T_WORLD_CAMERA]),
            instruction=row[G.INSTRUCTION], skill=row[G.SKILL], task=row[G.TASK], u=row[G.U], v=row[G.V],
            in_frame=row[G.IN_FRAME], visible=row[G.VISIBLE], source=row[G.SOURCE], labeler=row[G.LABELER],
            step=row[G.STEP], frame_time_ns=row[G.FRAME_TIME_NS])
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{path}: bad grounding row {row.get(G.SAMPLE_ID)!r}: {e}") from e


def iter_grounding(dataset_dir: str | Path, split: str | None = None, *,
                   decode_depth: bool = True) -> Iterator[GroundingSample]:
    """Stream grounding samples (all splits when ``split`` is None), file by file in row order."""
    for path, row in _iter_rows(Path(dataset_dir) / schema.DATASET_GROUNDING_DIR, split):
        yield _grounding_sample(row, path, decode_depth)


def load_grounding(dataset_dir: str | Path, split: str | None = None, *,
                   decode_depth: bool = True) -> list[GroundingSample]:
    return list(iter_grounding(dataset_dir, split, decode_depth=decode_depth))


def _skill_sample(row: dict, path: Path) -> SkillSample:
    try:
        n, k = row[S.NUM_POINTS], row[S.NUM_WAYPOINTS]
        intr = _intrinsics(row, path)
        calib = CameraCalibration(row[S.CAMERA], intr, _pose(row[S.T_WORLD_CAMERA]))
        return SkillSample(
            sample_id=row[S.SAMPLE_ID], episode_id=row[S.EPISODE_ID], split=row[S.SPLIT],
            skill=row[S.SKILL], task=row[S.TASK], step=row[S.STEP], instruction=row[S.INSTRUCTION],
            points_xyz=np.asarray(row[S.POINTS_XYZ], np.float32).reshape(n, 3),
            points_rgb=np.asarray(row[S.POINTS_RGB], np.uint8).reshape(n, 3),
            rgb=decode_rgb_png(row[S.IMAGE]["bytes"]), depth_m=decode_depth_png(row[S.DEPTH]["bytes"]),
            calibration=calib, u=row[S.U], v=row[S.V],
            waypoint_positions=np.asarray(row[S.WAYPOINT_POSITIONS], np.float64).reshape(k, 3),
            waypoint_quats=np.asarray(row[S.WAYPOINT_QUATS], np.float64).reshape(k, 4),
            waypoint_gripper=np.asarray(row[S.WAYPOINT_GRIPPER], np.float64).reshape(k),
            success=row[S.SUCCESS], seed=row[S.SEED], tier=row[S.TIER])
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{path}: bad skill row {row.get(S.SAMPLE_ID)!r}: {e}") from e


def iter_skill(dataset_dir: str | Path, skill: str, split: str | None = None, *,
               include_failed: bool = False) -> Iterator[SkillSample]:
    """Stream one skill's demo steps; failed demos (success false) only with include_failed."""
    folder = Path(dataset_dir) / schema.DATASET_SKILLS_DIR / skill
    if not folder.is_dir():
        known = sorted(p.name for p in folder.parent.glob("*") if p.is_dir()) if folder.parent.is_dir() else []
        raise FileNotFoundError(f"no skill {skill!r} in dataset {dataset_dir} (has: {known})")
    flt = None if include_failed else (pads.field(S.SUCCESS) == True)  # noqa: E712 (Arrow expression)
    for path, row in _iter_rows(folder, split, flt):
        yield _skill_sample(row, path)


def load_skill(dataset_dir: str | Path, skill: str, split: str | None = None, *,
               include_failed: bool = False) -> list[SkillSample]:
    return list(iter_skill(dataset_dir, skill, split, include_failed=include_failed))
