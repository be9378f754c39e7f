"""EpisodeWriter: one MCAP file per episode, crash-safe.

Layout (topics and schema names from :mod:`kite_data.schema`; see DESIGN.md "Episode log"):
protobuf Foxglove schemas for images, calibration, /tf and the end-effector pose, JSON-schema
channels for joints, gripper, waypoint marks and the instruction; zstd chunks of ~1 MiB.

Durability:

* The file is written as ``<path>.part`` and renamed to ``<path>`` (after ``finish()`` and
  ``fsync``) only by :meth:`EpisodeWriter.close`, so ``*.mcap`` only ever names complete,
  indexed episodes.
* Metadata ``kite.episode`` (finished=false), the calibrations and the world->camera
  transforms are written first and flushed + fsynced at once, so even a file killed a moment
  later has them.
* The open chunk is flushed to the OS at most every ``flush_interval_s`` of **wall-clock**
  time (checked after each write; wall time because what we bound is the data a SIGKILL or
  crash loses, whatever the sim clock does). A killed writer therefore leaves a footerless
  ``.part`` missing about the last second; :class:`kite_data.mcap_reader.EpisodeReader`
  reads it. (Power loss can lose more: we fsync only at the start and on close.)

Exception inside ``with EpisodeWriter(...)``: the file is finalised (indexed, fsynced) with
``finished=false``, ``success=""`` and ``aborted="<ExcType>: <message>"`` in the metadata and
kept under the ``.part`` name, i.e. it is readable but never mistaken for a recorded demo.
Leaving the block without calling :meth:`close` closes with ``success=None``.

Log times: every message's MCAP ``log_time`` (= ``publish_time``) is the record's
``stamp_ns`` (the robot clock: sim time in sim, wall time on hardware); a frame may be
logged at an explicit ``log_time_ns`` (the recorder uses one observation stamp for all
cameras) while its header ``timestamp`` keeps the sensor stamp.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema as register_pb_schema

from kite_data import mcap_messages as mm
from kite_data import schema
from kite_data.records import (
    CameraCalibration,
    EpisodeMeta,
    Instruction,
    RGBDFrame,
    RobotState,
    WaypointMark,
)

log = logging.getLogger(__name__)

PART_SUFFIX = ".part"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True)
class WriterOptions:
    """color_format: "jpeg" (CompressedImage, ``jpeg_quality``) or "raw" (RawImage rgb8, lossless).
    chunk_size bytes (uncompressed) before a chunk closes; flush_interval_s of wall time between
    flushes (0 = flush after every write).

    compression: zstd (default) spends about half the writer's CPU compressing depth; when the
    recording core is saturated, lz4 writes ~1.5-2x faster for ~1.6x larger files (figures:
    ``bench/bench_record.py``). Raw colour at 640x480 x 3 cameras x 30 Hz does not keep up on one
    core; use it for low-rate sim streams or lossless needs."""

    color_format: Literal["jpeg", "raw"] = "jpeg"
    jpeg_quality: int = 90
    chunk_size: int = 1 << 20
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    flush_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if self.color_format not in ("jpeg", "raw"):
            raise ValueError(f"WriterOptions.color_format={self.color_format!r} (expected 'jpeg' or 'raw')")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"WriterOptions.jpeg_quality={self.jpeg_quality} (expected 1..100)")
        if self.compression not in _COMPRESSION:
            raise ValueError(f"WriterOptions.compression={self.compression!r} (expected {list(_COMPRESSION)})")
        if self.chunk_size <= 0 or self.flush_interval_s < 0:
            raise ValueError(f"WriterOptions: chunk_size={self.chunk_size}, "
                             f"flush_interval_s={self.flush_interval_s} must be positive")


def part_path(path: str | Path) -> Path:
    """Where an episode is written until it is closed: ``<path>.part``."""
    path = Path(path)
    return path.with_name(path.name + PART_SUFFIX)


class EpisodeWriter:
    """Writes one episode; see the module docstring for layout and durability.

    ``calibrations`` must name exactly the cameras of ``meta.cameras``; ``start_ns`` is the log
    time of the calibration and extrinsics messages (the episode start on the robot clock).
    An existing ``<path>`` or ``<path>.part`` is replaced (with a warning) unless
    ``overwrite=False``, which raises FileExistsError instead.
    """

    def __init__(self, path: str | Path, meta: EpisodeMeta, calibrations: Sequence[CameraCalibration],
                 options: WriterOptions = WriterOptions(), *, start_ns: int, overwrite: bool = True) -> None:
        self.path = Path(path)
        self.part = part_path(self.path)
        self.options = options
        self.meta = meta
        self._calibs = {c.name: c for c in calibrations}
        if len(self._calibs) != len(calibrations) or set(self._calibs) != set(meta.cameras):
            raise ValueError(f"{self.path}: calibrations for {[c.name for c in calibrations]} "
                             f"but meta.cameras={list(meta.cameras)}")
        if meta.grounding_camera and meta.grounding_camera not in self._calibs:
            raise ValueError(f"{self.path}: grounding_camera {meta.grounding_camera!r} "
                             f"not in cameras {list(meta.cameras)}")
        self._meta_dict = mm.meta_to_dict(meta)  # validate before creating any file
        for existing in (self.path, self.part):
            if existing.exists():
                if not overwrite:
                    raise FileExistsError(f"{existing} exists (pass overwrite=True to replace it)")
                log.warning("%s exists; recording %s replaces it", existing, meta.episode_id)
        self.messages_written = 0
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part, "wb")
        try:
            self._mcap = McapWriter(self._file, chunk_size=options.chunk_size,
                                    compression=_COMPRESSION[options.compression])
            self._mcap.start(profile=schema.MCAP_PROFILE,
                             library=f"{schema.MCAP_LIBRARY} schema {schema.SCHEMA_VERSION}")
            self._channels: dict[str, int] = {}
            self._register_channels()
            self._mcap.add_metadata(schema.METADATA_EPISODE,
                                    {**self._meta_dict, "finished": "false", "success": ""})
            self._write_static(int(start_ns))
            self._mcap.flush()
            os.fsync(self._file.fileno())
        except BaseException:
            self._file.close()
            self.part.unlink(missing_ok=True)  # holds nothing but a header
            raise
        self._last_flush = time.monotonic()

    # -- setup ------------------------------------------------------------------------------

    def _register_channels(self) -> None:
        pb_ids: dict[type, int] = {}

        def pb(topic: str, cls: type) -> None:
            if cls not in pb_ids:
                pb_ids[cls] = register_pb_schema(self._mcap, cls)
            self._channels[topic] = self._mcap.register_channel(topic, MessageEncoding.Protobuf, pb_ids[cls])

        color_cls = mm.PbRawImage if self.options.color_format == "raw" else mm.PbCompressedImage
        for cam in self.meta.cameras:
            pb(schema.topic_calibration(cam), mm.PbCameraCalibration)
            pb(schema.topic_color(cam), color_cls)
            pb(schema.topic_depth(cam), mm.PbRawImage)
        pb(schema.TOPIC_TF, mm.PbFrameTransforms)
        pb(schema.TOPIC_EE_POSE, mm.PbPoseInFrame)
        for topic, name in ((schema.TOPIC_JOINTS, schema.SCHEMA_JOINTS),
                            (schema.TOPIC_GRIPPER, schema.SCHEMA_GRIPPER),
                            (schema.TOPIC_WAYPOINTS, schema.SCHEMA_WAYPOINT),
                            (schema.TOPIC_INSTRUCTION, schema.SCHEMA_INSTRUCTION)):
            sid = self._mcap.register_schema(name, SchemaEncoding.JSONSchema,
                                             json.dumps(mm.JSON_SCHEMAS[name]).encode())
            self._channels[topic] = self._mcap.register_channel(topic, MessageEncoding.JSON, sid)

    def _write_static(self, start_ns: int) -> None:
        tfs = []
        for cam in self.meta.cameras:
            c = self._calibs[cam]
            self._add(schema.topic_calibration(cam), start_ns,
                      mm.calibration_to_pb(c.intrinsics, start_ns, schema.frame_camera(cam)).SerializeToString())
            tfs.append(mm.pose_to_frame_transform(c.T_world_camera, start_ns, schema.FRAME_WORLD,
                                                  schema.frame_camera(cam)))
        self._add(schema.TOPIC_TF, start_ns, mm.PbFrameTransforms(transforms=tfs).SerializeToString())

    # -- writing ----------------------------------------------------------------------------

    def _add(self, topic: str, log_time: int, data: bytes) -> None:
        if self._closed:
            raise RuntimeError(f"{self.path}: write after close")
        if log_time < 0:
            raise ValueError(f"{self.path}: {topic}: negative log time {log_time}")
        self._mcap.add_message(self._channels[topic], log_time=log_time, data=data, publish_time=log_time)
        self.messages_written += 1

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.options.flush_interval_s:
            self._mcap.flush()
            self._last_flush = now

    def write_frame(self, frame: RGBDFrame, *, log_time_ns: int | None = None) -> None:
        """Colour + depth of one camera at ``log_time_ns`` (default ``frame.stamp_ns``)."""
        calib = self._calibs.get(frame.camera)
        if calib is None:
            raise ValueError(f"{self.path}: frame from unknown camera {frame.camera!r} "
                             f"(cameras: {list(self.meta.cameras)})")
        h, w = frame.rgb.shape[:2]
        if (w, h) != (calib.intrinsics.width, calib.intrinsics.height):
            raise ValueError(f"{self.path}: camera {frame.camera!r} frame is {w}x{h}, calibration "
                             f"says {calib.intrinsics.width}x{calib.intrinsics.height}")
        t = frame.stamp_ns if log_time_ns is None else int(log_time_ns)
        fid = schema.frame_camera(frame.camera)
        color = mm.encode_color(frame.rgb, frame.stamp_ns, fid, self.options.color_format,
                                self.options.jpeg_quality).SerializeToString()
        depth = mm.encode_depth(frame.depth_m, frame.stamp_ns, fid).SerializeToString()
        # Encode everything before adding anything: a bad input never leaves half a frame.
        self._add(schema.topic_color(frame.camera), t, color)
        self._add(schema.topic_depth(frame.camera), t, depth)
        self._maybe_flush()

    def write_robot_state(self, state: RobotState) -> None:
        """/robot/ee_pose, /robot/joints, /robot/gripper and /tf world->ee, all at ``state.stamp_ns``."""
        t = int(state.stamp_ns)
        tf = mm.pose_to_frame_transform(state.ee_pose, t, schema.FRAME_WORLD, schema.FRAME_EE)
        msgs = ((schema.TOPIC_EE_POSE, mm.pose_in_frame(state.ee_pose, t, schema.FRAME_WORLD).SerializeToString()),
                (schema.TOPIC_JOINTS, mm.joints_to_json(t, state.joint_positions, state.joint_names)),
                (schema.TOPIC_GRIPPER, mm.gripper_to_json(t, state.gripper_width, state.gripper_closed)),
                (schema.TOPIC_TF, mm.PbFrameTransforms(transforms=[tf]).SerializeToString()))
        for topic, data in msgs:  # all encoded first: a bad state is rejected whole
            self._add(topic, t, data)
        self._maybe_flush()

    def write_waypoint(self, mark: WaypointMark) -> None:
        self._add(schema.TOPIC_WAYPOINTS, int(mark.stamp_ns), mm.waypoint_to_json(mark))
        self._maybe_flush()

    def write_instruction(self, instr: Instruction) -> None:
        self._add(schema.TOPIC_INSTRUCTION, int(instr.stamp_ns), mm.instruction_to_json(instr))
        self._maybe_flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS now (no fsync)."""
        self._mcap.flush()
        self._last_flush = time.monotonic()

    # -- closing ----------------------------------------------------------------------------

    def _finalize(self, final_meta: dict[str, str]) -> None:
        self._closed = True
        try:
            self._mcap.add_metadata(schema.METADATA_EPISODE, final_meta)
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def close(self, *, success: bool | None) -> Path:
        """Write the final ``kite.episode`` (finished=true, success), index, fsync, rename
        ``<path>.part`` -> ``<path>``; returns ``<path>``."""
        if self._closed:
            raise RuntimeError(f"{self.path}: already closed")
        ok = "" if success is None else ("true" if success else "false")
        self._finalize({**self._meta_dict, "finished": "true", "success": ok})
        os.replace(self.part, self.path)
        _fsync_dir(self.path.parent)
        log.info("wrote episode %s (%d messages, %.1f MB)", self.path, self.messages_written,
                 self.path.stat().st_size / 1e6)
        return self.path

    def abort(self, reason: str) -> Path:
        """Finalise as an unfinished episode (finished=false) and keep it at ``<path>.part``."""
        if not self._closed:
            self._finalize({**self._meta_dict, "finished": "false", "success": "", "aborted": reason})
            log.warning("episode %s aborted (%s); kept as %s", self.path, reason, self.part)
        return self.part

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc_type is not None:
            try:
                self.abort(f"{exc_type.__name__}: {exc}")
            except Exception:  # don't mask the exception that got us here
                log.exception("%s: could not finalise the aborted episode; %s left as is",
                              self.path, self.part)
        else:
            log.warning("%s: left `with` without close(); closing with success=None", self.path)
            self.close(success=None)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not every platform opens directories
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
