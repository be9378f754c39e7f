"""Builders for the episode-log tests: deterministic frames and states, a small episode
written through EpisodeWriter, and a "foreign" MCAP writer that can put any message on any
topic (how a broken or third-party file looks to the reader)."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema as register_pb_schema

from kite_data import mcap_messages as mm
from kite_data import schema
from kite_data.geometry import matrix_to_quat
from kite_data.mcap_writer import EpisodeWriter, WriterOptions
from kite_data.records import (
    CameraCalibration,
    CameraIntrinsics,
    EpisodeMeta,
    Instruction,
    Pose,
    RGBDFrame,
    RobotState,
    WaypointMark,
)

W, H = 80, 60
CAMERAS = ("front", "wrist")
T0 = 1_000_000_000  # episode start, ns
DT = 50_000_000  # 20 Hz


def calibrations(w: int = W, h: int = H) -> list[CameraCalibration]:
    out = []
    for i, name in enumerate(CAMERAS):
        R = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # looking down
        intr = CameraIntrinsics(w, h, 0.9 * w, 0.9 * w, w / 2 - 0.5 + i, h / 2 - 0.5,
                                (0.01 * i, -0.002, 0.0, 0.0, 0.0))
        out.append(CameraCalibration(name, intr, Pose(np.array([0.5, 0.1 * i, 1.2]), matrix_to_quat(R))))
    return out


def make_meta(**kw) -> EpisodeMeta:
    base = dict(episode_id="ep-0001", schema_version=schema.SCHEMA_VERSION, robot="sim_panda",
                cameras=CAMERAS, grounding_camera="front", task="pick", skills=("pick",),
                instruction="pick up the lemon", seed=7, tier=1, scene=json.dumps({"objects": ["lemon"]}),
                extra={"operator": "test"})
    base.update(kw)
    return EpisodeMeta(**base)


def make_frame(camera: str, k: int, stamp_ns: int, w: int = W, h: int = H) -> RGBDFrame:
    """Textured frame ``k``: smooth gradients + a moving square + mild noise; depth a tilted
    plane (0.6-1.4 m) with a box and a few holes. Deterministic in (camera, k)."""
    rng = np.random.default_rng(zlib.crc32(f"{camera}:{k}".encode()))  # not hash(): salted per process
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    rgb = np.stack([(jj * 255 // w), (ii * 255 // h), ((ii + jj + 7 * k) % 256)], axis=-1).astype(np.float32)
    x0 = (5 * k) % (w - 16)
    rgb[10:26, x0:x0 + 16] = (220, 200, 30)
    rgb = np.clip(rgb + rng.normal(0, 2, rgb.shape), 0, 255).astype(np.uint8)
    depth = (0.6 + 0.8 * ii / h + 0.0013 * jj).astype(np.float32)
    depth[10:26, x0:x0 + 16] -= 0.1
    depth[rng.random((h, w)) < 0.03] = 0.0
    return RGBDFrame(camera, stamp_ns, rgb, depth)


def make_state(k: int, stamp_ns: int) -> RobotState:
    a = 0.1 * k
    return RobotState(stamp_ns=stamp_ns, joint_positions=np.linspace(-1, 1, 9) + a,
                      ee_pose=Pose(np.array([0.4 + 0.01 * k, -0.1, 0.3]), np.array([np.sin(a / 2), 0, 0, np.cos(a / 2)])),
                      gripper_width=0.08 - 0.005 * k, gripper_closed=k > 5,
                      joint_names=tuple(f"panda_joint{i}" for i in range(1, 10)))


def make_waypoint(k: int, stamp_ns: int) -> WaypointMark:
    return WaypointMark(index=k, step=0, skill="pick", stamp_ns=stamp_ns,
                        pose=Pose(np.array([0.5, 0.0, 0.1 * k]), np.array([1.0, 0.0, 0.0, 0.0])),
                        gripper_width=0.0, gripper_closed=True, observation_ns=T0, target="lemon")


def write_episode(path: Path, n: int = 6, options: WriterOptions = WriterOptions(color_format="raw"),
                  success: bool | None = True) -> Path:
    """n frames per camera and n states at 20 Hz, one waypoint, one instruction."""
    with EpisodeWriter(path, make_meta(), calibrations(), options, start_ns=T0) as w:
        w.write_instruction(Instruction(T0, "pick up the lemon", ("pick",), "pick"))
        for k in range(n):
            t = T0 + k * DT
            for cam in CAMERAS:
                w.write_frame(make_frame(cam, k, t))
            w.write_robot_state(make_state(k, t))
        w.write_waypoint(make_waypoint(0, T0 + (n - 1) * DT))
        return w.close(success=success)


class ForeignWriter:
    """Plain mcap writer: protobuf or JSON messages on arbitrary topics, for broken files."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb")
        self.w = McapWriter(self._f)
        self.w.start(profile="kite", library="foreign-test")
        self._ch: dict[str, int] = {}

    def pb(self, topic: str, msg, t: int) -> None:
        if topic not in self._ch:
            self._ch[topic] = self.w.register_channel(topic, "protobuf", register_pb_schema(self.w, type(msg)))
        self.w.add_message(self._ch[topic], log_time=t, data=msg.SerializeToString(), publish_time=t)

    def json(self, topic: str, schema_name: str, data: bytes, t: int) -> None:
        if topic not in self._ch:
            sid = self.w.register_schema(schema_name, "jsonschema", json.dumps(mm.JSON_SCHEMAS[schema_name]).encode())
            self._ch[topic] = self.w.register_channel(topic, "json", sid)
        self.w.add_message(self._ch[topic], log_time=t, data=data, publish_time=t)

    def meta(self, meta: EpisodeMeta | dict) -> None:
        self.w.add_metadata(schema.METADATA_EPISODE, meta if isinstance(meta, dict) else mm.meta_to_dict(meta))

    def static(self, cams=CAMERAS, skip_calibration: tuple[str, ...] = ()) -> None:
        """Calibration + extrinsics as EpisodeWriter writes them."""
        tfs = []
        for c in calibrations():
            if c.name not in cams:
                continue
            if c.name not in skip_calibration:
                self.pb(schema.topic_calibration(c.name),
                        mm.calibration_to_pb(c.intrinsics, T0, schema.frame_camera(c.name)), T0)
            tfs.append(mm.pose_to_frame_transform(c.T_world_camera, T0, schema.FRAME_WORLD,
                                                  schema.frame_camera(c.name)))
        self.pb(schema.TOPIC_TF, mm.PbFrameTransforms(transforms=tfs), T0)

    def frames(self, n: int = 2) -> None:
        for k in range(n):
            for cam in CAMERAS:
                f = make_frame(cam, k, T0 + k * DT)
                self.pb(schema.topic_color(cam), mm.encode_color(f.rgb, f.stamp_ns, "", "raw"), f.stamp_ns)
                self.pb(schema.topic_depth(cam), mm.encode_depth(f.depth_m, f.stamp_ns, ""), f.stamp_ns)

    def close(self) -> None:
        self.w.finish()
        self._f.close()
