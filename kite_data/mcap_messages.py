"""Pure conversions between our records and the messages of the episode log.

Protobuf messages are the Foxglove well-known schemas (``foxglove_schemas_protobuf``);
our own channels are JSON with a JSON Schema. No file I/O here: the writer and the reader
(:mod:`kite_data.mcap_writer`, :mod:`kite_data.mcap_reader`) do that, these functions only
build and parse message objects, so they are unit-tested without files.

Image conventions on disk:

* colour: ``foxglove.CompressedImage`` format ``jpeg`` (cv2, BGR order inside the JPEG as
  every decoder expects) or ``foxglove.RawImage`` ``rgb8`` with ``step = 3 * width``;
* depth: ``foxglove.RawImage`` ``16UC1`` little-endian millimetres, ``step = 2 * width``,
  0 = invalid (REP 118). Quantisation: ``round(depth_m * 1000)``, non-finite or <= 0 -> 0,
  clipped to 65535 mm.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as PbFrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbFrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame as PbPoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
from google.protobuf.timestamp_pb2 import Timestamp

from kite_data import schema
from kite_data.records import (
    CameraIntrinsics,
    EpisodeMeta,
    Instruction,
    Pose,
    WaypointMark,
)

__all__ = [
    "PbCameraCalibration", "PbCompressedImage", "PbFrameTransform", "PbFrameTransforms",
    "PbPoseInFrame", "PbRawImage", "JSON_SCHEMAS", "MessageFormatError",
    "quantize_depth_mm", "depth_mm_to_m", "encode_color", "decode_color", "encode_depth",
    "decode_depth", "calibration_to_pb", "calibration_from_pb", "pose_to_frame_transform",
    "frame_transform_pose", "pose_in_frame", "pose_from_pb", "meta_to_dict", "meta_from_dict",
    "joints_to_json", "joints_from_json", "gripper_to_json", "gripper_from_json", "waypoint_to_json", "waypoint_from_json",
    "instruction_to_json", "instruction_from_json",
]


class MessageFormatError(ValueError):
    """A message does not have the layout we write (the reader adds file/topic/time)."""


# ---------------------------------------------------------------------------------------------
# JSON schemas of our own channels (jsonschema encoding; Foxglove shows them as plain JSON)
# ---------------------------------------------------------------------------------------------

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_VEC = lambda n: {"type": "array", "items": _NUM, "minItems": n, "maxItems": n}  # noqa: E731

JSON_SCHEMAS: dict[str, dict] = {
    schema.SCHEMA_JOINTS: {
        "title": schema.SCHEMA_JOINTS, "type": "object",
        "properties": {"stamp_ns": _INT, "names": {"type": "array", "items": {"type": "string"}},
                       "positions": {"type": "array", "items": _NUM}},
        "required": ["stamp_ns", "positions"],
    },
    schema.SCHEMA_GRIPPER: {
        "title": schema.SCHEMA_GRIPPER, "type": "object",
        "properties": {"stamp_ns": _INT, "width": _NUM, "closed": {"type": "boolean"}},
        "required": ["stamp_ns", "width", "closed"],
    },
    schema.SCHEMA_WAYPOINT: {
        "title": schema.SCHEMA_WAYPOINT, "type": "object",
        "properties": {"index": _INT, "step": _INT, "skill": {"type": "string"}, "stamp_ns": _INT,
                       "position": _VEC(3), "quat_xyzw": _VEC(4), "gripper_width": _NUM,
                       "gripper_closed": {"type": "boolean"}, "observation_ns": _INT,
                       "target": {"type": "string"}},
        "required": ["index", "step", "skill", "stamp_ns", "position", "quat_xyzw",
                     "gripper_width", "gripper_closed", "observation_ns"],
    },
    schema.SCHEMA_INSTRUCTION: {
        "title": schema.SCHEMA_INSTRUCTION, "type": "object",
        "properties": {"stamp_ns": _INT, "text": {"type": "string"},
                       "skills": {"type": "array", "items": {"type": "string"}},
                       "task": {"type": "string"}},
        "required": ["stamp_ns", "text", "skills", "task"],
    },
}


def _ts(stamp_ns: int) -> Timestamp:
    t = Timestamp()
    t.FromNanoseconds(int(stamp_ns))
    return t


def _dumps(obj: dict) -> bytes:
    # allow_nan=False: a NaN must never reach the file silently.
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# ---------------------------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------------------------


def quantize_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> (H, W) uint16 mm: round, non-finite/<=0 -> 0, clip to 65535."""
    mm = np.multiply(np.asarray(depth_m, dtype=np.float32), np.float32(1000.0), dtype=np.float32)
    np.rint(mm, out=mm)
    mm[~(mm < np.inf)] = 0.0  # NaN and +inf; in place, this runs per frame in the capture loop
    np.clip(mm, 0.0, 65535.0, out=mm)  # negatives and -inf -> 0
    return mm.astype(np.uint16)


def depth_mm_to_m(mm: np.ndarray) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W) float32 metres (0 stays 0 = invalid)."""
    return mm.astype(np.float32) * np.float32(1e-3)


def encode_color(rgb: np.ndarray, stamp_ns: int, frame_id: str, fmt: str, jpeg_quality: int = 90
                 ) -> PbCompressedImage | PbRawImage:
    """(H, W, 3) uint8 RGB -> CompressedImage (fmt "jpeg" or "png") or RawImage rgb8 (fmt "raw")."""
    if fmt == "raw":
        h, w = rgb.shape[:2]
        return PbRawImage(timestamp=_ts(stamp_ns), frame_id=frame_id, width=w, height=h,
                          encoding=schema.ENCODING_RGB8, step=3 * w,
                          data=np.ascontiguousarray(rgb).tobytes())
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"unknown colour format {fmt!r} (expected 'jpeg', 'png' or 'raw')")
    if not ok:
        raise ValueError(f"cv2 failed to encode a {rgb.shape} image as {fmt}")
    return PbCompressedImage(timestamp=_ts(stamp_ns), frame_id=frame_id, data=buf.tobytes(), format=fmt)


def decode_color(msg: PbCompressedImage | PbRawImage) -> np.ndarray:
    """CompressedImage jpeg/png or RawImage rgb8/bgr8 -> (H, W, 3) uint8 RGB."""
    if isinstance(msg, PbCompressedImage):
        if msg.format not in (schema.FORMAT_JPEG, "png"):
            raise MessageFormatError(f"colour format {msg.format!r} (expected 'jpeg' or 'png')")
        bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise MessageFormatError(f"undecodable {msg.format} data ({len(msg.data)} bytes)")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if msg.encoding not in (schema.ENCODING_RGB8, "bgr8"):
        raise MessageFormatError(f"colour encoding {msg.encoding!r} (expected 'rgb8')")
    _check_raw(msg, 3)
    img = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :3 * msg.width]
    img = img.reshape(msg.height, msg.width, 3)
    return np.ascontiguousarray(img[..., ::-1] if msg.encoding == "bgr8" else img)


def encode_depth(depth_m: np.ndarray, stamp_ns: int, frame_id: str) -> PbRawImage:
    """(H, W) float32 metres -> RawImage 16UC1 little-endian mm."""
    mm = quantize_depth_mm(depth_m)
    h, w = mm.shape
    return PbRawImage(timestamp=_ts(stamp_ns), frame_id=frame_id, width=w, height=h,
                      encoding=schema.ENCODING_DEPTH_MM, step=2 * w, data=mm.astype("<u2").tobytes())


def decode_depth(msg: PbRawImage) -> np.ndarray:
    """RawImage 16UC1 mm -> (H, W) float32 metres."""
    if msg.encoding != schema.ENCODING_DEPTH_MM:
        raise MessageFormatError(f"depth encoding {msg.encoding!r} (expected {schema.ENCODING_DEPTH_MM!r})")
    _check_raw(msg, 2)
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :2 * msg.width]
    return depth_mm_to_m(np.ascontiguousarray(rows).view("<u2").reshape(msg.height, msg.width))


def _check_raw(msg: PbRawImage, bytes_per_px: int) -> None:
    if msg.width <= 0 or msg.height <= 0 or msg.step < bytes_per_px * msg.width:
        raise MessageFormatError(f"{msg.encoding} image {msg.width}x{msg.height} with step {msg.step}")
    if len(msg.data) != msg.step * msg.height:
        raise MessageFormatError(f"{msg.encoding} image {msg.width}x{msg.height} step {msg.step}: "
                                 f"{len(msg.data)} data bytes, expected {msg.step * msg.height}")


# ---------------------------------------------------------------------------------------------
# Calibration and poses
# ---------------------------------------------------------------------------------------------


def calibration_to_pb(intr: CameraIntrinsics, stamp_ns: int, frame_id: str) -> PbCameraCalibration:
    """Intrinsics -> CameraCalibration (plumb_bob, R = identity, P = [K | 0])."""
    K = intr.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return PbCameraCalibration(timestamp=_ts(stamp_ns), frame_id=frame_id, width=intr.width,
                               height=intr.height, distortion_model="plumb_bob",
                               D=[float(d) for d in intr.distortion], K=K.reshape(-1).tolist(),
                               R=np.eye(3).reshape(-1).tolist(), P=P.reshape(-1).tolist())


def calibration_from_pb(msg: PbCameraCalibration) -> CameraIntrinsics:
    if len(msg.K) != 9:
        raise MessageFormatError(f"CameraCalibration.K has {len(msg.K)} values, expected 9")
    if msg.distortion_model not in ("plumb_bob", ""):
        raise MessageFormatError(f"distortion_model {msg.distortion_model!r} (expected 'plumb_bob')")
    K = np.asarray(msg.K, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise MessageFormatError(f"non-finite K {K.reshape(-1).tolist()}")
    dist = tuple(float(d) for d in msg.D) or (0.0,) * 5
    try:
        return CameraIntrinsics.from_K(K, msg.width, msg.height, dist)
    except ValueError as e:
        raise MessageFormatError(str(e)) from e


def pose_to_frame_transform(pose: Pose, stamp_ns: int, parent: str, child: str) -> PbFrameTransform:
    """``T_parent_child`` -> FrameTransform (Foxglove: the child frame's pose in the parent)."""
    x, y, z = pose.position.tolist()
    qx, qy, qz, qw = pose.quat_xyzw.tolist()
    return PbFrameTransform(timestamp=_ts(stamp_ns), parent_frame_id=parent, child_frame_id=child,
                            translation={"x": x, "y": y, "z": z},
                            rotation={"x": qx, "y": qy, "z": qz, "w": qw})


def _pose(position, orientation) -> Pose:
    p = [position.x, position.y, position.z]
    q = [orientation.x, orientation.y, orientation.z, orientation.w]
    if not all(math.isfinite(v) for v in p + q):
        raise MessageFormatError(f"non-finite pose: position={p} quat_xyzw={q}")
    try:
        return Pose(np.array(p), np.array(q))
    except ValueError as e:
        raise MessageFormatError(str(e)) from e


def frame_transform_pose(msg: PbFrameTransform) -> Pose:
    return _pose(msg.translation, msg.rotation)


def pose_in_frame(pose: Pose, stamp_ns: int, frame_id: str) -> PbPoseInFrame:
    x, y, z = pose.position.tolist()
    qx, qy, qz, qw = pose.quat_xyzw.tolist()
    return PbPoseInFrame(timestamp=_ts(stamp_ns), frame_id=frame_id,
                         pose={"position": {"x": x, "y": y, "z": z},
                               "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}})


def pose_from_pb(msg: PbPoseInFrame) -> Pose:
    return _pose(msg.pose.position, msg.pose.orientation)


# ---------------------------------------------------------------------------------------------
# Metadata record `kite.episode`
# ---------------------------------------------------------------------------------------------


def meta_to_dict(meta: EpisodeMeta) -> dict[str, str]:
    """EpisodeMeta -> the string map of metadata ``kite.episode`` (keys schema.METADATA_KEYS;
    ``extra`` entries are added under their own keys and may not shadow those)."""
    clash = set(meta.extra) & set(schema.METADATA_KEYS)
    if clash:
        raise ValueError(f"EpisodeMeta.extra keys {sorted(clash)} shadow kite.episode keys")
    for name in ("cameras", "skills"):
        bad = [s for s in getattr(meta, name) if "," in s or not s]
        if bad:
            raise ValueError(f"EpisodeMeta.{name} entries must be non-empty without commas: {bad}")
    d = {
        "episode_id": meta.episode_id, "schema_version": meta.schema_version, "robot": meta.robot,
        "cameras": ",".join(meta.cameras), "grounding_camera": meta.grounding_camera,
        "task": meta.task, "skills": ",".join(meta.skills), "instruction": meta.instruction,
        "seed": str(int(meta.seed)), "tier": str(int(meta.tier)), "scene": meta.scene,
        "success": "" if meta.success is None else ("true" if meta.success else "false"),
        "finished": "true" if meta.finished else "false",
    }
    assert tuple(d) == schema.METADATA_KEYS
    return {**d, **{str(k): str(v) for k, v in meta.extra.items()}}


def _bool(key: str, value: str, allow_empty: bool) -> bool | None:
    if value == "true":
        return True
    if value == "false":
        return False
    if value == "" and allow_empty:
        return None
    raise MessageFormatError(f"metadata {schema.METADATA_EPISODE}.{key}={value!r} "
                             f"(expected 'true', 'false'{' or empty' if allow_empty else ''})")


def meta_from_dict(d: dict[str, str]) -> EpisodeMeta:
    missing = [k for k in schema.METADATA_KEYS if k not in d]
    if missing:
        raise MessageFormatError(f"metadata {schema.METADATA_EPISODE} lacks keys {missing}")
    ints = {}
    for key in ("seed", "tier"):
        try:
            ints[key] = int(d[key])
        except ValueError as e:
            raise MessageFormatError(f"metadata {schema.METADATA_EPISODE}.{key}={d[key]!r} "
                                     "is not an integer") from e
    split = lambda s: tuple(x for x in s.split(",") if x)  # noqa: E731
    return EpisodeMeta(
        episode_id=d["episode_id"], schema_version=d["schema_version"], robot=d["robot"],
        cameras=split(d["cameras"]), grounding_camera=d["grounding_camera"], task=d["task"],
        skills=split(d["skills"]), instruction=d["instruction"], seed=ints["seed"],
        tier=ints["tier"], scene=d["scene"], success=_bool("success", d["success"], True),
        finished=bool(_bool("finished", d["finished"], False)),
        extra={k: v for k, v in d.items() if k not in schema.METADATA_KEYS},
    )


# ---------------------------------------------------------------------------------------------
# JSON channels
# ---------------------------------------------------------------------------------------------


def joints_to_json(stamp_ns: int, positions: np.ndarray, names: tuple[str, ...]) -> bytes:
    pos = np.asarray(positions, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{schema.TOPIC_JOINTS} at {stamp_ns}: non-finite joint positions {pos.tolist()}")
    return _dumps({"stamp_ns": int(stamp_ns), "names": list(names), "positions": pos.tolist()})


def gripper_to_json(stamp_ns: int, width: float, closed: bool) -> bytes:
    if not math.isfinite(float(width)):
        raise ValueError(f"{schema.TOPIC_GRIPPER} at {stamp_ns}: non-finite gripper width {width}")
    return _dumps({"stamp_ns": int(stamp_ns), "width": float(width), "closed": bool(closed)})


def waypoint_to_json(mark: WaypointMark) -> bytes:
    return _dumps({
        "index": int(mark.index), "step": int(mark.step), "skill": mark.skill,
        "stamp_ns": int(mark.stamp_ns), "position": mark.pose.position.tolist(),
        "quat_xyzw": mark.pose.quat_xyzw.tolist(), "gripper_width": float(mark.gripper_width),
        "gripper_closed": bool(mark.gripper_closed), "observation_ns": int(mark.observation_ns),
        "target": mark.target,
    })


def _loads(data: bytes) -> dict:
    try:
        # parse_constant catches the NaN/Infinity literals other writers may emit.
        obj = json.loads(data, parse_constant=lambda c: float(c))
    except ValueError as e:
        raise MessageFormatError(f"invalid JSON: {e}") from e
    if not isinstance(obj, dict):
        raise MessageFormatError(f"JSON message is a {type(obj).__name__}, expected an object")
    return obj


def joints_from_json(data: bytes) -> tuple[np.ndarray, tuple[str, ...]]:
    """-> ((n,) float64 positions, joint names)."""
    d = _loads(data)
    try:
        pos = np.asarray([float(v) for v in d["positions"]], dtype=np.float64)
        return pos, tuple(str(n) for n in d.get("names", ()))
    except (KeyError, TypeError, ValueError) as e:
        raise MessageFormatError(f"bad {schema.SCHEMA_JOINTS}: {e!r}") from e


def gripper_from_json(data: bytes) -> tuple[float, bool]:
    """-> (width m, closed)."""
    d = _loads(data)
    try:
        return float(d["width"]), bool(d["closed"])
    except (KeyError, TypeError, ValueError) as e:
        raise MessageFormatError(f"bad {schema.SCHEMA_GRIPPER}: {e!r}") from e


def waypoint_from_json(data: bytes) -> WaypointMark:
    d = _loads(data)
    try:
        p, q = [float(v) for v in d["position"]], [float(v) for v in d["quat_xyzw"]]
        if not all(math.isfinite(v) for v in p + q):
            raise MessageFormatError(f"non-finite waypoint pose: position={p} quat_xyzw={q}")
        return WaypointMark(index=int(d["index"]), step=int(d["step"]), skill=str(d["skill"]),
                            stamp_ns=int(d["stamp_ns"]), pose=Pose(np.array(p), np.array(q)),
                            gripper_width=float(d["gripper_width"]),
                            gripper_closed=bool(d["gripper_closed"]),
                            observation_ns=int(d["observation_ns"]), target=str(d.get("target", "")))
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, MessageFormatError):
            raise
        raise MessageFormatError(f"bad {schema.SCHEMA_WAYPOINT}: {e!r}") from e


def instruction_to_json(instr: Instruction) -> bytes:
    return _dumps({"stamp_ns": int(instr.stamp_ns), "text": instr.text,
                   "skills": list(instr.skills), "task": instr.task})


def instruction_from_json(data: bytes) -> Instruction:
    d = _loads(data)
    try:
        return Instruction(stamp_ns=int(d["stamp_ns"]), text=str(d["text"]),
                           skills=tuple(str(s) for s in d["skills"]), task=str(d["task"]))
    except (KeyError, TypeError, ValueError) as e:
        raise MessageFormatError(f"bad {schema.SCHEMA_INSTRUCTION}: {e!r}") from e
