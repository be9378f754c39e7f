"""Projected waypoints land on what the demo acted on, in the grounding camera.

Records a seeded episode, projects its waypoint through the *recorded* calibration with
kite_data's keypoint projection (the dataset builder's path), and checks the pixel against
PyBullet's segmentation of the same scene at observation time (the scene is rebuilt from the
seed: builds are bit-identical, and the step-0 observation is taken right after the build, which
the recorded depth confirms).
"""

from __future__ import annotations

import numpy as np
import pytest

from kite_data.keypoints import project_keypoint
from kite_data.mcap_reader import EpisodeReader
from robot.sim.demonstrators import ScriptedDemonstrator
from robot.sim.episode import record_episode
from robot.sim.scene import SceneConfig, Workcell

RES = (320, 240)


def _near(mask: np.ndarray, u: float, v: float, radius_px: int = 1) -> bool:
    """Any pixel within radius_px (Chebyshev) of (u, v) set in mask."""
    i, j = int(round(v)), int(round(u))
    h, w = mask.shape
    win = mask[max(0, i - radius_px):min(h, i + radius_px + 1), max(0, j - radius_px):min(w, j + radius_px + 1)]
    return bool(win.any())


@pytest.mark.slow
@pytest.mark.parametrize("task,seed", [("pick", 0), ("semantic_grasp", 6), ("open", 2)])
def test_projected_waypoint_hits_the_target_segment(tmp_path, task, seed):
    cfg = SceneConfig(seed=seed, task=task, tier=1, resolution=RES)
    res = record_episode(cfg, tmp_path, stream_rate_hz=0.0)
    assert res.success, res.verdicts
    with EpisodeReader(res.path) as rd:
        wp = rd.waypoints()[0]
        calib = rd.calibrations["front"]
        obs = rd.frame_at("front", wp.observation_ns)
    with Workcell(cfg) as cell:
        cam = cell.cameras["front"]
        frame = cam.capture()
        obj_seg, link_seg = cam.capture_segmentation()
        # Same scene as the recorded observation (depth is stored in whole millimetres).
        np.testing.assert_allclose(obs.depth_m, np.round(frame.depth_m * 1000) / 1000, atol=1.5e-3)
        kp = project_keypoint(wp.pose.position, calib, obs.depth_m)
        assert kp.in_frame and kp.visible, kp
        t = cell.target
        if task == "open":
            body, link = cell.cabinet_id, cell.handle_link_index(t.drawer)
            assert wp.target == f"drawer:{t.drawer}"
        else:
            body = cell.objects[t.object].body
            part = ScriptedDemonstrator(cell).grasp_part()
            link = cell.part_link_index(t.object, part.name)
            assert wp.target.split(":")[0] == t.object
    on_link = (obj_seg == body) & (link_seg == link)
    assert _near(on_link, kp.u, kp.v, 1), (task, kp.u, kp.v)
    if task == "pick":  # household objects: the whole body is the target
        assert _near(obj_seg == body, kp.u, kp.v, 0)
