"""One episode (+ the labels that refer to it) -> grounding and skill samples.

This is the per-episode half of :mod:`kite_data.dataset_builder`, run in worker processes.
For every skill step (the waypoint marks sharing a ``step``):

* the observation is each camera's frame at the marks' ``observation_ns`` (frames more than
  ``max_frame_offset_ns`` away are refused: the wrong moment would give a wrong label);
* the keypoint is the step's first waypoint (end-effector position) projected into the
  grounding camera (:func:`kite_data.keypoints.project_keypoint`). Single-step look-ahead
  falls out of this: in pick -> place the pick keypoint is on the object, and the place step's
  observation (object in hand) gets the place target;
* a 'corrected' label for the step replaces that keypoint (source 'corrected'); otherwise a
  keypoint outside the image drops the step (counted, reported);
* the grounding row is the grounding-camera RGB-D + calibration + keypoint; steps whose skill is
  in ``schema.SKILLS`` also give a skill row: the fused cloud of all cameras (seeded by episode
  id + step, so rebuilds are identical), K waypoints, success.

'human' labels on the episode add grounding rows from the frame they were placed on.
Episodes: success None (never finished) -> skipped; success False -> excluded unless
``include_failed`` (then skill rows carry success=false). Failed demos are also kept out of
the grounding rows by default: where a failed demo went is not evidence of where the target is.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from kite_data import schema
from kite_data.dataset_io import GroundingSample, SkillSample
from kite_data.keypoints import keypoint_mask, project_keypoint
from kite_data.labels import StoredLabel
from kite_data.mcap_reader import EpisodeReader
from kite_data.pointcloud import WorkspaceBox, fuse_frames
from kite_data.records import RGBDFrame, WaypointMark
from kite_data.splits import episode_split, sample_seed

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuildParams:
    """Build parameters that shape the rows (all recorded in the manifest)."""

    n_points: int = 20000
    voxel_m: float = 0.004
    box: WorkspaceBox = WorkspaceBox()
    split_fractions: tuple[float, float, float] = schema.DEFAULT_SPLIT_FRACTIONS
    include_failed: bool = False
    mask_radius_px: float = 10.0
    # Measured on 15 scripted sim demos (pick, pick_place, open, semantic_grasp; 320x240): the
    # target's own surface sat 0.4-3.2 cm in front of the grasp point, so 3 cm (the
    # project_keypoint default) called one unoccluded eggplant hidden; 4 cm does not.
    visibility_tolerance_m: float = 0.04
    max_frame_offset_ns: int = 100_000_000


@dataclass(frozen=True)
class LabelSkip:
    """A label the builder did not use: where it points (file or image) and why."""

    label_id: int
    where: str
    reason: str


@dataclass
class EpisodeSamples:
    """What one episode gave. status: 'built' | 'skipped' | 'excluded_failed'."""

    status: str
    reason: str = ""
    episode_id: str = ""
    split: str = ""
    task: str = ""
    success: bool | None = None
    grounding: list[GroundingSample] = field(default_factory=list)
    skills: dict[str, list[SkillSample]] = field(default_factory=lambda: defaultdict(list))
    n_projected: int = 0
    n_in_frame: int = 0
    n_visible: int = 0
    n_not_in_frame: int = 0
    n_corrected: int = 0
    n_human: int = 0
    mask_points: list[int] = field(default_factory=list)
    step_issues: list[str] = field(default_factory=list)
    label_skips: list[LabelSkip] = field(default_factory=list)


def _inside(u: float, v: float, width: int, height: int) -> bool:
    return bool(np.isfinite(u) and np.isfinite(v) and -0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5)


def _frames_at(ep: EpisodeReader, ns: int, params: BuildParams) -> dict[str, RGBDFrame]:
    out = {}
    for cam in ep.meta.cameras:
        f = ep.frame_at(cam, ns)
        if abs(f.stamp_ns - ns) > params.max_frame_offset_ns:
            raise ValueError(f"camera {cam!r} has no frame within {params.max_frame_offset_ns / 1e6:.0f} ms "
                             f"of observation time {ns} (nearest {f.stamp_ns})")
        out[cam] = f
    return out


def _skip_labels(labels: Sequence[StoredLabel], where: str, reason: str) -> list[LabelSkip]:
    return [LabelSkip(lb.label_id, where, reason) for lb in labels]


def episode_samples(ep: EpisodeReader, where: str, labels: Sequence[StoredLabel],
                    params: BuildParams) -> EpisodeSamples:
    """All samples of one open episode; ``where`` names it in messages; ``labels`` are the
    episode-item labels whose ``episode_file`` is this file. Raises ValueError on a broken
    episode (the builder reports it and skips the file)."""
    meta = ep.meta
    res = EpisodeSamples(status="built", episode_id=meta.episode_id, task=meta.task, success=meta.success)
    if meta.schema_version.split(".")[0] != schema.SCHEMA_VERSION.split(".")[0]:
        raise ValueError(f"schema_version {meta.schema_version!r} incompatible with {schema.SCHEMA_VERSION!r}")
    if meta.success is None:
        res.status, res.reason = "skipped", "recording did not finish (success unknown)"
    elif meta.success is False and not params.include_failed:
        res.status, res.reason = "excluded_failed", "failed demo (success=false)"
    if res.status != "built":
        res.label_skips = _skip_labels(labels, where, f"episode not built: {res.reason}")
        return res
    gcam = meta.grounding_camera
    if not gcam or gcam not in ep.calibrations:
        raise ValueError(f"grounding camera {gcam!r} has no calibration (cameras: {sorted(ep.calibrations)})")
    res.split = episode_split(meta.episode_id, params.split_fractions)
    marks = ep.waypoints()
    if not marks:
        raise ValueError("no waypoint marks on the waypoints topic")
    steps: dict[int, list[WaypointMark]] = defaultdict(list)
    for m in sorted(marks, key=lambda m: (m.step, m.index)):
        steps[m.step].append(m)
    instruction = meta.instruction or (ep.instruction().text if ep.instruction() else "")

    corrected: dict[int, StoredLabel] = {}
    human: list[StoredLabel] = []
    for lb in labels:
        if lb.episode_id and lb.episode_id != meta.episode_id:
            res.label_skips.append(LabelSkip(lb.label_id, where, f"label is for episode {lb.episode_id!r} "
                                                                  f"but the file holds {meta.episode_id!r}"))
        elif lb.source == schema.SOURCE_CORRECTED:
            if lb.camera and lb.camera != meta.grounding_camera:
                res.label_skips.append(LabelSkip(lb.label_id, where, f"corrected label on camera {lb.camera!r}; "
                                                                      f"keypoints live in {meta.grounding_camera!r}"))
            elif lb.step not in steps:
                res.label_skips.append(LabelSkip(lb.label_id, where, f"corrected label for step {lb.step}, "
                                                                      f"which the episode does not have"))
            else:
                if lb.step in corrected:  # read_labels is oldest first: the newest correction wins
                    res.label_skips.append(LabelSkip(corrected[lb.step].label_id, where,
                                                     f"superseded by label {lb.label_id}"))
                corrected[lb.step] = lb
        else:
            human.append(lb)

    calib = ep.calibrations[gcam]
    intr = calib.intrinsics
    for step, ms in steps.items():
        first = ms[0]
        try:
            frames = _frames_at(ep, first.observation_ns, params)
        except ValueError as e:
            res.step_issues.append(f"step {step}: {e}")
            if step in corrected:
                res.label_skips.append(LabelSkip(corrected[step].label_id, where, f"step {step} not built: {e}"))
            continue
        g = frames[gcam]
        kp = project_keypoint(first.pose.position, calib, g.depth_m, tolerance_m=params.visibility_tolerance_m)
        res.n_projected += 1
        res.n_in_frame += kp.in_frame
        res.n_visible += kp.visible
        u, v, in_frame, visible, source, labeler = kp.u, kp.v, kp.in_frame, kp.visible, schema.SOURCE_PROJECTED, ""
        step_instruction, grounding_skill = instruction, first.skill
        fix = corrected.get(step)
        if fix is not None and not _inside(fix.u, fix.v, intr.width, intr.height):
            res.label_skips.append(LabelSkip(fix.label_id, where, f"corrected keypoint ({fix.u}, {fix.v}) "
                                                                   f"outside the {intr.width}x{intr.height} image"))
            fix = None
        if fix is not None:
            u, v, in_frame, visible, source, labeler = fix.u, fix.v, True, True, schema.SOURCE_CORRECTED, fix.labeler
            # A labeler may also reword the instruction (or relabel the skill) of a projected keypoint.
            step_instruction = fix.instruction or instruction
            grounding_skill = fix.skill or first.skill
            res.n_corrected += 1
        elif not kp.in_frame:
            res.n_not_in_frame += 1
            res.step_issues.append(f"step {step}: projected keypoint ({kp.u:.1f}, {kp.v:.1f}) is out of frame")
            continue
        sid = f"{meta.episode_id}:step{step}"
        res.grounding.append(GroundingSample(
            sample_id=sid, episode_id=meta.episode_id, split=res.split, rgb=g.rgb, depth_m=g.depth_m,
            camera=gcam, intrinsics=intr, T_world_camera=calib.T_world_camera, instruction=step_instruction,
            skill=grounding_skill, task=meta.task, u=u, v=v, in_frame=in_frame, visible=visible, source=source,
            labeler=labeler, step=step, frame_time_ns=g.stamp_ns))
        if first.skill not in schema.SKILLS:
            res.step_issues.append(f"step {step}: skill {first.skill!r} not in {schema.SKILLS}; no skill row")
            continue
        k = schema.SKILL_NUM_WAYPOINTS[first.skill]
        if len(ms) != k:
            res.step_issues.append(f"step {step}: {len(ms)} waypoint marks, skill {first.skill!r} needs {k}")
            continue
        try:
            cloud = fuse_frames(list(frames.values()), ep.calibrations, box=params.box, voxel_m=params.voxel_m,
                                n_points=params.n_points, rng=np.random.default_rng(sample_seed(meta.episode_id, step)))
        except ValueError as e:
            res.step_issues.append(f"step {step}: {e}")
            continue
        res.mask_points.append(int(keypoint_mask(cloud.xyz, g.depth_m, calib, u, v,
                                                 radius_px=params.mask_radius_px).sum()))
        res.skills[first.skill].append(SkillSample(
            sample_id=sid, episode_id=meta.episode_id, split=res.split, skill=first.skill, task=meta.task,
            step=step, instruction=step_instruction, points_xyz=cloud.xyz, points_rgb=cloud.rgb, rgb=g.rgb,
            depth_m=g.depth_m, calibration=calib, u=u, v=v,
            waypoint_positions=np.stack([m.pose.position for m in ms]),
            waypoint_quats=np.stack([m.pose.quat_xyzw for m in ms]),
            waypoint_gripper=np.array([m.gripper_width for m in ms]), success=bool(meta.success),
            seed=meta.seed, tier=meta.tier))

    for lb in human:
        cam = lb.camera or gcam
        if cam not in ep.calibrations:
            res.label_skips.append(LabelSkip(lb.label_id, where, f"camera {cam!r} not in the episode"))
            continue
        want_ns = lb.frame_time_ns if lb.frame_time_ns is not None else (
            steps[lb.step][0].observation_ns if lb.step in steps else None)
        if want_ns is None:
            res.label_skips.append(LabelSkip(lb.label_id, where, "label has neither frame_time_ns nor a known step"))
            continue
        frame = ep.frame_at(cam, want_ns)
        if abs(frame.stamp_ns - want_ns) > params.max_frame_offset_ns:
            res.label_skips.append(LabelSkip(lb.label_id, where, f"no {cam!r} frame near the labeled time "
                                                                  f"{want_ns} (nearest {frame.stamp_ns})"))
            continue
        c = ep.calibrations[cam]
        if not _inside(lb.u, lb.v, c.intrinsics.width, c.intrinsics.height):
            res.label_skips.append(LabelSkip(lb.label_id, where, f"keypoint ({lb.u}, {lb.v}) outside the image"))
            continue
        step = lb.step if lb.step is not None else 0
        res.grounding.append(GroundingSample(
            sample_id=f"{meta.episode_id}:step{step}:label{lb.label_id}", episode_id=meta.episode_id,
            split=res.split, rgb=frame.rgb, depth_m=frame.depth_m, camera=cam, intrinsics=c.intrinsics,
            T_world_camera=c.T_world_camera, instruction=lb.instruction, skill=lb.skill, task=meta.task,
            u=lb.u, v=lb.v, in_frame=True, visible=True, source=schema.SOURCE_HUMAN, labeler=lb.labeler,
            step=step, frame_time_ns=frame.stamp_ns))
        res.n_human += 1
    if not res.grounding and not any(res.skills.values()):
        raise ValueError("no usable step: " + "; ".join(res.step_issues or ["nothing to build"]))
    return res
