"""EpisodeReader: typed access to one episode log written by :mod:`kite_data.mcap_writer`.

Opening a file reads only the metadata, calibrations, camera extrinsics (the first ``/tf``
messages), waypoint marks and instruction, plus one frame per camera to check image
encodings; frames and robot states are decoded lazily, and topic/time filters only
decompress the chunks that can hold matching messages (:mod:`kite_data.mcap_index`).

A file without a usable footer/summary (a killed recorder's ``<path>.part``, a cut copy) is
salvaged up to its last complete chunk: ``complete`` is False and ``warnings`` (also logged)
says what was dropped. Everything else that is wrong raises :class:`EpisodeReadError`, whose
message names the file, the topic or field, and the bad value: at open for the metadata,
calibrations, extrinsics, waypoints, instruction and the first frame of each camera; when
iteration reaches it for later frames and robot states (e.g. a NaN ``/robot/ee_pose``).

Time ranges are ``[start_ns, end_ns)`` in log time. Frames come back with ``stamp_ns`` = their
log time (the observation stamp the recorder used; ``WaypointMark.observation_ns`` refers to it).
Camera extrinsics are static: the first world->camera transform in ``/tf`` is used.
"""

from __future__ import annotations

import bisect
import logging
from pathlib import Path
from typing import Iterator

from kite_data import mcap_messages as mm
from kite_data import schema
from kite_data.mcap_index import McapIndex, McapIndexError
from kite_data.records import (
    CameraCalibration,
    EpisodeMeta,
    Instruction,
    RGBDFrame,
    RobotState,
    WaypointMark,
)

log = logging.getLogger(__name__)

_PB = {schema.FOXGLOVE_RAW_IMAGE: mm.PbRawImage, schema.FOXGLOVE_COMPRESSED_IMAGE: mm.PbCompressedImage,
       schema.FOXGLOVE_CAMERA_CALIBRATION: mm.PbCameraCalibration,
       schema.FOXGLOVE_FRAME_TRANSFORMS: mm.PbFrameTransforms,
       schema.FOXGLOVE_POSE_IN_FRAME: mm.PbPoseInFrame}


class EpisodeReadError(ValueError):
    """An episode file cannot be used; the message names file, topic/field and bad value."""


class EpisodeReader:
    """Read one episode (``.mcap`` or a salvaged ``.mcap.part``). Context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        try:
            self._idx = McapIndex(self.path)
        except FileNotFoundError as e:
            raise EpisodeReadError(f"{self.path}: no such file") from e
        except McapIndexError as e:
            raise EpisodeReadError(str(e)) from e
        except OSError as e:
            raise EpisodeReadError(f"{self.path}: cannot read: {e}") from e
        try:
            self._open()
        except BaseException:
            self._idx.close()
            raise

    def _open(self) -> None:
        self.complete = self._idx.complete
        if not self.complete:
            self._warn("no footer/summary (killed recorder or cut file); salvaged the complete "
                       f"chunks: {'; '.join(self._idx.problems)}")
        elif self._idx.problems:
            self._warn("; ".join(self._idx.problems))
        self.meta = self._read_meta()
        ours, theirs = schema.SCHEMA_VERSION.split(".")[0], self.meta.schema_version.split(".")[0]
        if ours != theirs:
            raise self._err(f"{schema.METADATA_EPISODE}.schema_version={self.meta.schema_version!r}; this "
                            f"reader understands {schema.SCHEMA_VERSION} (major {ours})")
        if self.meta.schema_version != schema.SCHEMA_VERSION:
            self._warn(f"schema_version {self.meta.schema_version} != {schema.SCHEMA_VERSION}")
        if not self.meta.finished:
            self._warn(f"{schema.METADATA_EPISODE}.finished=false: the recording did not finish"
                       + (f" (aborted: {self.meta.extra['aborted']})" if "aborted" in self.meta.extra else ""))
        for cam in self.meta.cameras:
            self._check_schema(schema.topic_color(cam),
                               (schema.FOXGLOVE_COMPRESSED_IMAGE, schema.FOXGLOVE_RAW_IMAGE), required=False)
            self._check_schema(schema.topic_depth(cam), (schema.FOXGLOVE_RAW_IMAGE,), required=False)
        self.calibrations = self._read_calibrations()
        self._waypoints = self._read_waypoints()
        self._instruction = self._read_instruction()
        self._frame_times: dict[str, list[int]] = {}
        for cam in self.meta.cameras:  # decode one frame per camera: catches bad encodings now
            next(self.frames(cam), None)

    def _warn(self, msg: str) -> None:
        msg = f"{self.path}: {msg}"
        self.warnings.append(msg)
        log.warning("%s", msg)

    def _err(self, what: str) -> EpisodeReadError:
        return EpisodeReadError(f"{self.path}: {what}")

    # -- opening ----------------------------------------------------------------------------

    def _read_meta(self) -> EpisodeMeta:
        recs = [m for m in self._idx.metadata if m.name == schema.METADATA_EPISODE]
        if not recs:
            raise self._err(f"no {schema.METADATA_EPISODE!r} metadata record "
                            f"(found {sorted({m.name for m in self._idx.metadata})}); not a KITE episode")
        try:
            return mm.meta_from_dict(dict(recs[-1].metadata))  # the last one is the final word
        except mm.MessageFormatError as e:
            raise self._err(str(e)) from e

    def _check_schema(self, topic: str, allowed: tuple[str, ...], *, required: bool) -> None:
        ch = self._idx.topics.get(topic)
        if ch is None:
            if required:
                raise self._err(f"missing topic {topic}")
            return
        name = self._idx.schema_name(topic)
        if ch.message_encoding != "protobuf" or name not in allowed:
            raise self._err(f"topic {topic} has schema {name!r} ({ch.message_encoding}), expected "
                            f"{' or '.join(allowed)} (protobuf)")

    def _decode(self, topic: str, msg):
        name = self._idx.schema_name(topic)
        try:
            return _PB[name].FromString(msg.data)
        except Exception as e:
            raise self._err(f"{topic} at log time {msg.log_time}: undecodable {name}: {e}") from e

    def _messages(self, topics, start_ns=None, end_ns=None):
        try:
            yield from self._idx.messages(topics, start_ns, end_ns)
        except McapIndexError as e:
            raise EpisodeReadError(str(e)) from e

    def _read_calibrations(self) -> dict[str, CameraCalibration]:
        intr = {}
        for cam in self.meta.cameras:
            topic = schema.topic_calibration(cam)
            if topic not in self._idx.topics:
                raise self._err(f"camera {cam!r} is listed in {schema.METADATA_EPISODE}.cameras but "
                                f"has no calibration topic {topic}")
            self._check_schema(topic, (schema.FOXGLOVE_CAMERA_CALIBRATION,), required=True)
            first = next(self._messages([topic]), None)
            if first is None:
                raise self._err(f"calibration topic {topic} has no message")
            try:
                intr[cam] = mm.calibration_from_pb(self._decode(topic, first[1]))
            except mm.MessageFormatError as e:
                raise self._err(f"{topic} at log time {first[1].log_time}: {e}") from e
        # Extrinsics: the first world->camera/<name> transform of each camera in /tf.
        self._check_schema(schema.TOPIC_TF, (schema.FOXGLOVE_FRAME_TRANSFORMS,), required=bool(intr))
        want = {schema.frame_camera(c): c for c in self.meta.cameras}
        poses = {}
        for _, msg in self._messages([schema.TOPIC_TF]) if want else ():
            for tf in self._decode(schema.TOPIC_TF, msg).transforms:
                cam = want.get(tf.child_frame_id)
                if cam is None or cam in poses:
                    continue
                if tf.parent_frame_id != schema.FRAME_WORLD:
                    raise self._err(f"{schema.TOPIC_TF} at log time {msg.log_time}: {tf.child_frame_id} "
                                    f"has parent {tf.parent_frame_id!r}, expected {schema.FRAME_WORLD!r}")
                try:
                    poses[cam] = mm.frame_transform_pose(tf)
                except mm.MessageFormatError as e:
                    raise self._err(f"{schema.TOPIC_TF} at log time {msg.log_time} "
                                    f"({tf.child_frame_id}): {e}") from e
            if len(poses) == len(want):
                break
        missing = [c for c in self.meta.cameras if c not in poses]
        if missing:
            raise self._err(f"no {schema.FRAME_WORLD}->camera transform in {schema.TOPIC_TF} for cameras {missing}")
        return {c: CameraCalibration(c, intr[c], poses[c]) for c in self.meta.cameras}

    def _json_topic(self, topic: str, schema_name: str):
        ch = self._idx.topics.get(topic)
        if ch is None:
            return
        name = self._idx.schema_name(topic)
        if ch.message_encoding != "json" or name != schema_name:
            raise self._err(f"topic {topic} has schema {name!r} ({ch.message_encoding}), expected {schema_name} (json)")
        yield from self._messages([topic])

    def _read_waypoints(self) -> list[WaypointMark]:
        out = []
        for _, msg in self._json_topic(schema.TOPIC_WAYPOINTS, schema.SCHEMA_WAYPOINT):
            try:
                out.append(mm.waypoint_from_json(msg.data))
            except mm.MessageFormatError as e:
                raise self._err(f"{schema.TOPIC_WAYPOINTS} at log time {msg.log_time}: {e}") from e
        return out

    def _read_instruction(self) -> Instruction | None:
        found = None
        for _, msg in self._json_topic(schema.TOPIC_INSTRUCTION, schema.SCHEMA_INSTRUCTION):
            try:
                found = mm.instruction_from_json(msg.data)  # the last one wins
            except mm.MessageFormatError as e:
                raise self._err(f"{schema.TOPIC_INSTRUCTION} at log time {msg.log_time}: {e}") from e
        return found

    # -- public queries ---------------------------------------------------------------------

    def waypoints(self) -> list[WaypointMark]:
        """Waypoint marks in log-time order."""
        return list(self._waypoints)

    def instruction(self) -> Instruction | None:
        return self._instruction

    def _camera(self, camera: str) -> None:
        if camera not in self.meta.cameras:
            raise self._err(f"unknown camera {camera!r} (cameras: {list(self.meta.cameras)})")

    def frame_times(self, camera: str) -> list[int]:
        """Sorted log times at which ``camera`` has both colour and depth (no image decoding)."""
        self._camera(camera)
        if camera not in self._frame_times:
            try:
                c = set(self._idx.log_times(schema.topic_color(camera)))
                d = self._idx.log_times(schema.topic_depth(camera))
            except McapIndexError as e:
                raise EpisodeReadError(str(e)) from e
            self._frame_times[camera] = sorted(c.intersection(d))
        return self._frame_times[camera]

    def frames(self, camera: str | None = None, *, start_ns: int | None = None,
               end_ns: int | None = None) -> Iterator[RGBDFrame]:
        """RGB-D frames (colour and depth with the same log time) in log-time order."""
        cams = list(self.meta.cameras) if camera is None else [camera]
        for c in cams:
            self._camera(c)
        topic_cam = {}
        for c in cams:
            topic_cam[schema.topic_color(c)] = (c, 0)
            topic_cam[schema.topic_depth(c)] = (c, 1)
        pending: dict[tuple[str, int], list] = {}
        for topic, msg in self._messages(topic_cam, start_ns, end_ns):
            cam, slot = topic_cam[topic]
            pair = pending.setdefault((cam, msg.log_time), [None, None])
            pair[slot] = (topic, msg)
            if pair[0] is not None and pair[1] is not None:
                del pending[(cam, msg.log_time)]
                yield self._frame(cam, msg.log_time, *pair)
        if pending:
            self._warn(f"{len(pending)} colour/depth messages without their pair skipped "
                       f"(first: camera {min(pending)[0]!r} at log time {min(pending)[1]})")

    def _frame(self, cam: str, t: int, color, depth) -> RGBDFrame:
        try:
            rgb = mm.decode_color(self._decode(*color))
        except mm.MessageFormatError as e:
            raise self._err(f"{color[0]} at log time {t}: {e}") from e
        try:
            dep = mm.decode_depth(self._decode(*depth))
        except mm.MessageFormatError as e:
            raise self._err(f"{depth[0]} at log time {t}: {e}") from e
        intr = self.calibrations[cam].intrinsics
        for topic, shape in ((color[0], rgb.shape[:2]), (depth[0], dep.shape)):
            if shape != (intr.height, intr.width):
                raise self._err(f"{topic} at log time {t}: image is {shape[1]}x{shape[0]}, "
                                f"calibration says {intr.width}x{intr.height}")
        return RGBDFrame(camera=cam, stamp_ns=t, rgb=rgb, depth_m=dep)

    def frame_at(self, camera: str, stamp_ns: int) -> RGBDFrame:
        """The frame logged at ``stamp_ns``, else the one nearest in time."""
        times = self.frame_times(camera)
        if not times:
            raise self._err(f"camera {camera!r} has no frames")
        i = bisect.bisect_left(times, stamp_ns)
        cands = [times[j] for j in (i - 1, i) if 0 <= j < len(times)]
        t = min(cands, key=lambda x: (abs(x - stamp_ns), x))
        frame = next(self.frames(camera, start_ns=t, end_ns=t + 1), None)
        if frame is None:
            raise self._err(f"camera {camera!r}: indexed frame at log time {t} could not be read")
        return frame

    def robot_states(self, *, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[RobotState]:
        """Robot states (ee_pose + joints + gripper logged at the same time) in log-time order."""
        topics = {schema.TOPIC_EE_POSE: 0, schema.TOPIC_JOINTS: 1, schema.TOPIC_GRIPPER: 2}
        if schema.TOPIC_EE_POSE in self._idx.topics:
            self._check_schema(schema.TOPIC_EE_POSE, (schema.FOXGLOVE_POSE_IN_FRAME,), required=True)
        pending: dict[int, list] = {}
        for topic, msg in self._messages(topics, start_ns, end_ns):
            parts = pending.setdefault(msg.log_time, [None, None, None])
            try:
                if topic == schema.TOPIC_EE_POSE:
                    parts[0] = mm.pose_from_pb(self._decode(topic, msg))
                elif topic == schema.TOPIC_JOINTS:
                    parts[1] = mm.joints_from_json(msg.data)
                else:
                    parts[2] = mm.gripper_from_json(msg.data)
            except mm.MessageFormatError as e:
                raise self._err(f"{topic} at log time {msg.log_time}: {e}") from e
            if all(p is not None for p in parts):
                del pending[msg.log_time]
                (pos, names), (width, closed) = parts[1], parts[2]
                yield RobotState(stamp_ns=msg.log_time, joint_positions=pos, ee_pose=parts[0],
                                 gripper_width=width, gripper_closed=closed, joint_names=names)
        if pending:
            self._warn(f"{len(pending)} incomplete robot states skipped (first at log time {min(pending)})")

    def close(self) -> None:
        self._idx.close()

    def __enter__(self) -> "EpisodeReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
