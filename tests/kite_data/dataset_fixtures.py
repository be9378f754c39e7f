"""Synthetic scenes for the dataset tests: a table plane with boxes, ray-cast exactly through
known pinhole cameras, so projected keypoints, fused clouds and occlusion have known answers.
(Sim-recorded episodes are exercised in test_sim_projection.py.)"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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

TABLE_Z = 0.625
TABLE_RGB = (120, 120, 120)
W, H = 160, 120


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    rgb: tuple[int, int, int] = (200, 30, 30)


DEFAULT_BOX = Box((0.55, 0.0, TABLE_Z + 0.05), (0.05, 0.05, 0.05))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> Pose:
    """T_world_camera of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return Pose(eye, matrix_to_quat(R))


def make_calibration(name: str, eye, target, width: int = W, height: int = H, fov_deg: float = 60.0) -> CameraCalibration:
    f = height / (2.0 * np.tan(np.radians(fov_deg) / 2.0))
    intr = CameraIntrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    return CameraCalibration(name, intr, look_at(eye, target))


def two_cameras() -> dict[str, CameraCalibration]:
    """A front camera (the grounding camera) and a side camera over the table."""
    return {
        "front": make_calibration("front", (1.30, 0.0, 1.30), (0.55, 0.0, TABLE_Z)),
        "side": make_calibration("side", (0.55, -0.75, 1.25), (0.55, 0.0, TABLE_Z)),
    }


def render(calib: CameraCalibration, boxes=(DEFAULT_BOX,), stamp_ns: int = 0,
           table_z: float = TABLE_Z) -> RGBDFrame:
    """Ray-cast the table plane (infinite, z = table_z) and axis-aligned boxes."""
    intr = calib.intrinsics
    jj, ii = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    d_cam = np.stack([(jj - intr.cx) / intr.fx, (ii - intr.cy) / intr.fy, np.ones_like(jj, float)], -1)
    R = calib.T_world_camera.matrix()[:3, :3]
    o = calib.T_world_camera.position
    d = d_cam @ R.T  # world direction per pixel, scaled so the parameter s is the camera z
    s_best = np.full(d.shape[:2], np.inf)
    rgb = np.zeros(d.shape, np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_plane = (table_z - o[2]) / d[..., 2]
    hit = np.isfinite(s_plane) & (s_plane > 0)
    s_best[hit] = s_plane[hit]
    rgb[hit] = TABLE_RGB
    for b in boxes:
        lo = np.asarray(b.center) - np.asarray(b.half)
        hi = np.asarray(b.center) + np.asarray(b.half)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / d, (hi - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hitb = (tmax >= tmin) & (tmin > 0) & (tmin < s_best)
        s_best[hitb] = tmin[hitb]
        rgb[hitb] = b.rgb
    depth = np.where(np.isfinite(s_best), s_best, 0.0).astype(np.float32)
    return RGBDFrame(calib.name, stamp_ns, rgb, depth)


# --------------------------------------------------------------------------------------------
# Synthetic MCAP episodes (written with the real EpisodeWriter)
# --------------------------------------------------------------------------------------------

T0 = 1_000_000_000
STEP_NS = 1_000_000_000
GRASP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # xyzw: 180 deg about x, gripper pointing down
PLACE_POINT = np.array([0.45, 0.15, TABLE_Z + 0.06])


def box_grasp_point(box: Box = DEFAULT_BOX) -> np.ndarray:
    """Where a top grasp of the box puts the end-effector point: 1 cm under its top face."""
    return np.array(box.center) + [0.0, 0.0, box.half[2] - 0.01]


@dataclass(frozen=True)
class StepSpec:
    skill: str
    position: np.ndarray
    boxes: tuple = (DEFAULT_BOX,)  # scene at this step's observation
    gripper_width: float = 0.08


def pick_steps(box: Box = DEFAULT_BOX) -> tuple[StepSpec, ...]:
    return (StepSpec("pick", box_grasp_point(box), (box,)),)


def pick_place_steps(box: Box = DEFAULT_BOX) -> tuple[StepSpec, ...]:
    # At the place observation the box is in the hand (off the table in this synthetic scene).
    return (StepSpec("pick", box_grasp_point(box), (box,)), StepSpec("place", PLACE_POINT, (), 0.0))


class _MissingCalibrationWriter(EpisodeWriter):
    """Writes no calibration message for the last camera (a broken recorder)."""

    def _write_static(self, start_ns: int) -> None:  # test double of the writer's private hook
        cams = self.meta.cameras
        for cam in cams[:-1]:
            c = self._calibs[cam]
            self._add(schema.topic_calibration(cam), start_ns,
                      mm.calibration_to_pb(c.intrinsics, start_ns, schema.frame_camera(cam)).SerializeToString())
        tfs = [mm.pose_to_frame_transform(self._calibs[c].T_world_camera, start_ns, schema.FRAME_WORLD,
                                          schema.frame_camera(c)) for c in cams]
        self._add(schema.TOPIC_TF, start_ns, mm.PbFrameTransforms(transforms=tfs).SerializeToString())


def write_episode(path, episode_id: str, *, task: str = "pick", steps=None, success: bool | None = True,
                  instruction: str = "pick up the red block", cameras=None, seed: int = 0,
                  broken: str = "") -> Path:
    """Write one synthetic episode with EpisodeWriter (raw colour, exact pixels).

    broken: "" | "missing_calibration" | "nan_pose" | "unfinished" (aborted -> .part kept).
    """
    cams = cameras or two_cameras()
    steps = steps if steps is not None else (pick_place_steps() if task == "pick_place" else pick_steps())
    meta = EpisodeMeta(episode_id=episode_id, schema_version=schema.SCHEMA_VERSION, robot="synthetic",
                       cameras=tuple(cams), grounding_camera="front", task=task,
                       skills=tuple(s.skill for s in steps), instruction=instruction, seed=seed, tier=1)
    cls = _MissingCalibrationWriter if broken == "missing_calibration" else EpisodeWriter
    w = cls(path, meta, list(cams.values()), WriterOptions(color_format="raw"), start_ns=T0 - 1)
    w.write_instruction(Instruction(T0 - 1, instruction, meta.skills, task))
    for k, spec in enumerate(steps):
        obs = T0 + k * STEP_NS
        for calib in cams.values():
            w.write_frame(render(calib, boxes=spec.boxes, stamp_ns=obs))
        pose = Pose(spec.position, GRASP_DOWN)
        w.write_robot_state(RobotState(obs, np.zeros(9), pose, spec.gripper_width, False))
        mark = WaypointMark(index=k, step=k, skill=spec.skill, stamp_ns=obs + STEP_NS // 2, pose=pose,
                            gripper_width=spec.gripper_width, gripper_closed=spec.skill == "pick",
                            observation_ns=obs, target="block")
        if broken == "nan_pose":
            d = json.loads(mm.waypoint_to_json(mark))
            d["position"][0] = float("nan")
            w._add(schema.TOPIC_WAYPOINTS, mark.stamp_ns, json.dumps(d).encode())  # bypasses the writer's NaN guard
        else:
            w.write_waypoint(mark)
    if broken == "unfinished":
        return w.abort("killed")
    return w.close(success=success)
