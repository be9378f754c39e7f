"""Import the original KITE code's grounding data into our grounding Parquet layout.

The original layout (one folder per split; the test split is the sibling ``<dir>_test``)::

    <dir>/images/00000.jpg       square RGB image
    <dir>/keypoints/00000.npy    int array (K, 2) of (x = column, y = row) pixels
    <dir>/lang/00000.npy         0-d unicode string: the instruction

Choices (also in the manifest):

* Rows: by default one row per image with its **first** keypoint as the target (the original
  data has one target per instruction; extra keypoints are counted in the report).
  ``all_keypoints=True`` writes one row per keypoint instead (sample ids ``...:kp<i>``).
* Keypoints outside the image are reported (count + files) and dropped (``out_of_image="drop"``,
  the row goes when its target goes) or clipped into the image (``"clip"``) — never silently.
* Pixel convention: the original (x, y) are integer pixel indices, i.e. our (u, v) directly.
* Camera unknown: intrinsics are :func:`kite_data.dataset_io.nominal_intrinsics`, depth and
  T_world_camera are null, camera = "kite", source = 'imported', episode_id = "".
* Skill: inferred from the instruction by the earliest keyword (pick/grab/grasp/take/lift ->
  pick, put/place/drop -> place, open -> open, close/shut -> close), "" when none matches.
  Grounding training does not use it; it only helps filtering.
* Splits: ``<dir>`` gives train, with ``val_fraction`` of its images carved out as val by a
  hash of the file stem (deterministic); ``<dir>_test`` (if it exists) gives test.
* ``.npy`` files are read with ``allow_pickle=False``. A file that cannot be used (missing
  partner file, unreadable image, bad array) is reported and skipped; the rest import.
"""

from __future__ import annotations

import logging
import re
import shutil
from collections import Counter
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from kite_data import dataset_io as dio
from kite_data import schema
from kite_data.dataset_output import prepare_out_dir, sha256_file, swap_in, temp_dir_for
from kite_data.dataset_io import GroundingSample, SkippedEpisode
from kite_data.splits import split_for_key

log = logging.getLogger(__name__)

OUT_OF_IMAGE_POLICIES = ("drop", "clip")
CAMERA = "kite"
_SKILL_WORDS = [(re.compile(r"\b(pick|grab|grasp|take|lift)\b"), "pick"),
                (re.compile(r"\b(put|place|drop)\b"), "place"),
                (re.compile(r"\bopen\b"), "open"), (re.compile(r"\b(close|shut)\b"), "close")]


def infer_skill(instruction: str) -> str:
    """The skill of the earliest skill keyword in the instruction, "" if none."""
    text, best = instruction.lower(), (len(instruction) + 1, "")
    for pattern, skill in _SKILL_WORDS:
        m = pattern.search(text)
        if m and m.start() < best[0]:
            best = (m.start(), skill)
    return best[1]


@dataclass(frozen=True)
class ImportReport:
    """counts: {split: rows}; skipped: files not imported (relative to the source parent)."""

    out_dir: Path
    counts: dict
    n_images: int
    skipped: tuple[SkippedEpisode, ...]
    out_of_image_count: int
    out_of_image_files: tuple[str, ...]
    out_of_image_policy: str
    n_extra_keypoints: int
    manifest_path: Path

    @property
    def n_rows(self) -> int:
        return sum(self.counts.values())


def _load_lang(path: Path) -> str:
    arr = np.load(path, allow_pickle=False)
    if arr.size != 1 or arr.dtype.kind not in "US":
        raise ValueError(f"expected a 0-d string array, got dtype {arr.dtype} shape {arr.shape}")
    val = arr.reshape(-1)[0]
    return val.decode() if isinstance(val, bytes) else str(val)


def _load_keypoints(path: Path) -> np.ndarray:
    arr = np.load(path, allow_pickle=False)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"expected a numeric (K, 2) array, got dtype {arr.dtype}")
    arr = arr.reshape(1, 2) if arr.shape == (2,) else arr
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) == 0:
        raise ValueError(f"expected shape (K, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("non-finite keypoint values")
    return arr.astype(np.float64)


def _folder_rows(folder: Path, split_of, all_keypoints: bool, policy: str, stats: dict, skipped: list,
                 progress: bool) -> list[dict]:
    records = []
    images = sorted((folder / "images").glob("*.jpg")) + sorted((folder / "images").glob("*.png"))
    for img_path in tqdm(images, desc=f"import {folder.name}", unit="img", disable=not progress):
        stem, rel = img_path.stem, f"{folder.name}/images/{img_path.name}"
        try:
            kp_path, lang_path = folder / "keypoints" / f"{stem}.npy", folder / "lang" / f"{stem}.npy"
            for p in (kp_path, lang_path):
                if not p.is_file():
                    raise ValueError(f"missing {p.relative_to(folder.parent)}")
            kps, text = _load_keypoints(kp_path), _load_lang(lang_path)
            bgr = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError("not a decodable image")
        except ValueError as e:
            skipped.append(SkippedEpisode(rel, str(e)))
            log.warning("skipped %s: %s", rel, e)
            continue
        stats["images"] += 1
        h, w = bgr.shape[:2]
        chosen = kps if all_keypoints else kps[:1]
        stats["extra"] += len(kps) - len(chosen)
        outside = [(x, y) for x, y in chosen if not (-0.5 <= x < w - 0.5 and -0.5 <= y < h - 0.5)]
        if outside:
            stats["outside"] += len(outside)
            stats["outside_files"].append(f"{folder.name}/keypoints/{stem}.npy")
            log.warning("%s: %d keypoint(s) outside the %dx%d image: %s (%s)", kp_path, len(outside), w, h,
                        outside, policy)
        split, rgb = split_of(stem), bgr[..., ::-1].copy()
        for i, (x, y) in enumerate(chosen):
            inside = -0.5 <= x < w - 0.5 and -0.5 <= y < h - 0.5
            if not inside and policy == "drop":
                continue
            u, v = (x, y) if inside else (float(np.clip(x, 0, w - 1)), float(np.clip(y, 0, h - 1)))
            sid = f"kite:{folder.name}/{stem}" + (f":kp{i}" if all_keypoints else "")
            records.append(dio.grounding_record(GroundingSample(
                sample_id=sid, episode_id="", split=split, rgb=rgb, depth_m=None, camera=CAMERA,
                intrinsics=dio.nominal_intrinsics(w, h), T_world_camera=None, instruction=text,
                skill=infer_skill(text), task="", u=float(u), v=float(v), in_frame=True, visible=True,
                source=schema.SOURCE_IMPORTED, labeler="", step=0, frame_time_ns=0)))
    return records


def import_kite(src_dir: str | Path, out_dir: str | Path, *, out_of_image: str = "drop",
                all_keypoints: bool = False, val_fraction: float = 0.1, progress: bool = True) -> ImportReport:
    """Convert ``src_dir`` (+ ``<src_dir>_test``) into a grounding dataset at ``out_dir``
    (replaced atomically, as :func:`kite_data.dataset_builder.build_dataset` does)."""
    src, out_dir = Path(src_dir), Path(out_dir)
    if out_of_image not in OUT_OF_IMAGE_POLICIES:
        raise ValueError(f"out_of_image={out_of_image!r}; expected one of {OUT_OF_IMAGE_POLICIES}")
    if not (src / "images").is_dir():
        raise FileNotFoundError(f"not a KITE grounding folder (no images/ inside): {src}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction={val_fraction} must be in [0, 1)")
    prepare_out_dir(out_dir)
    stats = {"images": 0, "extra": 0, "outside": 0, "outside_files": []}
    skipped: list[SkippedEpisode] = []
    fr = (1.0 - val_fraction, val_fraction, 0.0)
    records = _folder_rows(src, lambda stem: split_for_key(f"kite-import:{stem}", fr), all_keypoints,
                           out_of_image, stats, skipped, progress)
    test_dir = src.with_name(src.name + "_test")
    if (test_dir / "images").is_dir():
        records += _folder_rows(test_dir, lambda stem: "test", all_keypoints, out_of_image, stats, skipped,
                                progress)
    tmp = temp_dir_for(out_dir)
    try:
        counts, files = {}, {}
        for split in schema.SPLITS:
            path = tmp / schema.DATASET_GROUNDING_DIR / f"{split}.parquet"
            counts[split] = dio.write_records(path, [r for r in records if r[schema.GroundingColumns.SPLIT] == split],
                                              dio.grounding_schema(), dio.GROUNDING_ROW_GROUP)
            files[path.relative_to(tmp).as_posix()] = sha256_file(path)
        manifest = {
            "schema_version": schema.SCHEMA_VERSION,
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "parameters": {"importer": "kite", "source": src.name, "test_source": test_dir.name if
                           (test_dir / "images").is_dir() else None, "out_of_image": out_of_image,
                           "all_keypoints": all_keypoints, "val_fraction": val_fraction},
            "counts": {"grounding": {"total": sum(counts.values()), "by_split": counts,
                                     "by_source": {schema.SOURCE_IMPORTED: sum(counts.values())},
                                     "by_skill": dict(sorted(Counter(r[schema.GroundingColumns.SKILL]
                                                                     for r in records).items()))},
                       "skills": {}},
            "episodes": [], "skipped": [asdict(s) for s in skipped], "excluded_failed": [],
            "imported": {"images": stats["images"], "extra_keypoints": stats["extra"],
                         "out_of_image": {"count": stats["outside"], "files": stats["outside_files"]}},
            "files": files,
        }
        dio.write_manifest(tmp, manifest)
        swap_in(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return ImportReport(out_dir, counts, stats["images"], tuple(skipped), stats["outside"],
                        tuple(stats["outside_files"]), out_of_image, stats["extra"], out_dir / schema.DATASET_MANIFEST)
