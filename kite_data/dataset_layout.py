"""The physical Parquet layout of a KITE dataset: Arrow schemas (with the Hugging Face and
kite schema metadata), row-group sizes, and the image codecs of the ``{bytes, path}`` struct
columns. :mod:`kite_data.dataset_io` builds the typed read/write API on top of it.

* Images: PNG (lossless, level 1 for speed) in a Hugging Face ``Image`` struct.
* Depth: 16-bit single-channel PNG in millimetres in the same struct, 0 = invalid; values
  beyond 65.535 m or non-finite are written as 0.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import cv2
import numpy as np
import pyarrow as pa

from kite_data import schema
from kite_data.records import CameraIntrinsics

G = schema.GroundingColumns
S = schema.SkillColumns

GROUNDING_ROW_GROUP = 64
SKILL_ROW_GROUP = 16
IMAGE_STRUCT = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def _hf_metadata(image_columns: Sequence[str]) -> bytes:
    feats = {c: {"_type": "Image"} for c in image_columns}
    return json.dumps({"info": {"features": feats}}).encode()


def _kite_metadata(table: str) -> bytes:
    return json.dumps({"schema_version": schema.SCHEMA_VERSION, "table": table}).encode()


def grounding_schema() -> pa.Schema:
    """Arrow schema of ``grounding/*.parquet`` (with HF + kite schema metadata)."""
    f64, i32 = pa.float64(), pa.int32()
    fields = [
        (G.SAMPLE_ID, pa.string()), (G.EPISODE_ID, pa.string()), (G.SPLIT, pa.string()),
        (G.IMAGE, IMAGE_STRUCT), (G.DEPTH, IMAGE_STRUCT), (G.CAMERA, pa.string()),
        (G.WIDTH, i32), (G.HEIGHT, i32), (G.INTRINSICS, pa.list_(f64)),
        (G.T_WORLD_CAMERA, pa.list_(f64)), (G.INSTRUCTION, pa.string()), (G.SKILL, pa.string()),
        (G.TASK, pa.string()), (G.U, f64), (G.V, f64), (G.IN_FRAME, pa.bool_()),
        (G.VISIBLE, pa.bool_()), (G.SOURCE, pa.string()), (G.LABELER, pa.string()),
        (G.STEP, i32), (G.FRAME_TIME_NS, pa.int64()), (G.SCHEMA_VERSION, pa.string()),
    ]
    return pa.schema(fields, metadata={b"huggingface": _hf_metadata([G.IMAGE, G.DEPTH]),
                                       b"kite": _kite_metadata("grounding")})


def skill_schema() -> pa.Schema:
    """Arrow schema of ``skills/<skill>/*.parquet`` (with HF + kite schema metadata)."""
    f64, i32 = pa.float64(), pa.int32()
    fields = [
        (S.SAMPLE_ID, pa.string()), (S.EPISODE_ID, pa.string()), (S.SPLIT, pa.string()),
        (S.SKILL, pa.string()), (S.TASK, pa.string()), (S.STEP, i32),
        (S.INSTRUCTION, pa.string()), (S.POINTS_XYZ, pa.list_(pa.float32())),
        (S.POINTS_RGB, pa.list_(pa.uint8())), (S.NUM_POINTS, i32), (S.IMAGE, IMAGE_STRUCT),
        (S.DEPTH, IMAGE_STRUCT), (S.CAMERA, pa.string()), (S.WIDTH, i32), (S.HEIGHT, i32),
        (S.INTRINSICS, pa.list_(f64)), (S.T_WORLD_CAMERA, pa.list_(f64)), (S.U, f64), (S.V, f64),
        (S.NUM_WAYPOINTS, i32), (S.WAYPOINT_POSITIONS, pa.list_(f64)),
        (S.WAYPOINT_QUATS, pa.list_(f64)), (S.WAYPOINT_GRIPPER, pa.list_(f64)),
        (S.SUCCESS, pa.bool_()), (S.SEED, pa.int64()), (S.TIER, i32),
        (S.SCHEMA_VERSION, pa.string()),
    ]
    return pa.schema(fields, metadata={b"huggingface": _hf_metadata([S.IMAGE, S.DEPTH]),
                                       b"kite": _kite_metadata("skill")})


def encode_rgb_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes (level 1: fast, lossless)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError(f"PNG encoding failed for rgb of shape {rgb.shape}")
    return buf.tobytes()


def decode_rgb_png(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("image bytes are not a decodable PNG/JPEG")
    return np.ascontiguousarray(img[..., ::-1])


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """(H, W) float metres -> 16-bit PNG millimetres; non-finite, <= 0 or > 65.535 m -> 0."""
    d = np.asarray(depth_m, dtype=np.float64)
    mm = np.where(np.isfinite(d) & (d > 0) & (d <= 65.535), np.round(d * 1000.0), 0.0).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError(f"PNG encoding failed for depth of shape {d.shape}")
    return buf.tobytes()


def decode_depth_png(data: bytes) -> np.ndarray:
    mm = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if mm is None or mm.dtype != np.uint16 or mm.ndim != 2:
        raise ValueError("depth bytes are not a 16-bit single-channel PNG")
    return mm.astype(np.float32) / 1000.0


NOMINAL_HFOV_DEG = 60.0


def nominal_intrinsics(width: int, height: int) -> CameraIntrinsics:
    """A stand-in pinhole for images whose camera is unknown (plain labeled images, imported
    KITE data): square pixels, horizontal field of view :data:`NOMINAL_HFOV_DEG`, principal
    point at the image centre. Only the image size is meaningful; such rows have no depth and
    no T_world_camera, so nothing metric is derived from it."""
    f = width / (2.0 * np.tan(np.radians(NOMINAL_HFOV_DEG) / 2.0))
    return CameraIntrinsics(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0)
