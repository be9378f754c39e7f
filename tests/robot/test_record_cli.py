"""Recording demos to MCAP: one episode per task read back with EpisodeReader, and the
kite-record console script end to end in a subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kite_data.mcap_reader import EpisodeReader
from kite_data.mcap_writer import WriterOptions
from kite_data.schema import TASK_SKILLS, TASKS
from robot.sim.episode import episode_id_for, record_episode
from robot.sim.scene import CAMERA_NAMES, SceneConfig

RES = (160, 120)
SEEDS = {"pick": 0, "place": 1, "open": 2, "close": 3, "pick_place": 4, "semantic_grasp": 6}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("episodes")
    results = {}
    for task in TASKS:
        cfg = SceneConfig(seed=SEEDS[task], task=task, tier=1, resolution=RES)
        results[task] = record_episode(cfg, out, writer_options=WriterOptions(jpeg_quality=85),
                                       stream_rate_hz=0.5)
    return out, results


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_episode_reads_back(recorded, task):
    out, results = recorded
    res = results[task]
    assert res.success, res.verdicts
    assert res.path == out / f"{episode_id_for(task, 1, SEEDS[task])}.mcap" and res.path.is_file()
    with EpisodeReader(res.path) as rd:
        assert rd.complete and not rd.warnings
        m = rd.meta
        assert (m.episode_id, m.task, m.seed, m.tier) == (res.episode_id, task, SEEDS[task], 1)
        assert m.finished and m.success is True and m.robot == "panda_sim"
        assert m.skills == TASK_SKILLS[task] and m.grounding_camera == "front"
        assert tuple(m.cameras) == CAMERA_NAMES
        assert '"objects"' in m.scene
        instr = rd.instruction()
        assert instr is not None and instr.text == m.instruction == res.instruction
        assert instr.skills == TASK_SKILLS[task] and instr.task == task
        wps = rd.waypoints()
        assert [w.step for w in wps] == list(range(len(TASK_SKILLS[task])))
        assert [w.skill for w in wps] == list(TASK_SKILLS[task])
        times = {cam: rd.frame_times(cam) for cam in m.cameras}
        start = min(times["front"])
        assert wps[0].observation_ns == start  # step 0 observes the episode start
        for w in wps:
            assert w.target
            assert w.observation_ns < w.stamp_ns
            for cam in m.cameras:  # every camera has a frame at the observation and at the mark
                assert w.observation_ns in times[cam] and w.stamp_ns in times[cam]
                frame = rd.frame_at(cam, w.observation_ns)
                assert frame.rgb.shape == (RES[1], RES[0], 3)
                assert np.count_nonzero(frame.depth_m) > 0.5 * frame.depth_m.size
        if len(wps) > 1:
            assert wps[1].observation_ns > wps[0].stamp_ns  # re-observed before the next step
        states = list(rd.robot_states())
        assert len(states) > 10 and all(np.isfinite(s.joint_positions).all() for s in states)
    if task == "open":
        assert wps[0].target.startswith("drawer:")
    if task in ("place", "pick_place"):
        assert wps[1].target in ("bowl",) or wps[1].target.startswith("drawer:")


def _kite_record(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("kite-record")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=600, env=env,
                          cwd=tmp_path)


@pytest.mark.slow
def test_cli_records_episodes_and_prints_summary(tmp_path):
    out = tmp_path / "eps"
    proc = _kite_record(["sim", "--skill", "open", "--episodes", "2", "--seed", "10", "--tier",
                         "2", "--out", str(out), "--resolution", "160x120", "--stream-rate", "1",
                         "--jpeg-quality", "80", "--workers", "2"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    files = sorted(p.name for p in out.iterdir())
    assert files == ["open-t2-s000010.mcap", "open-t2-s000011.mcap"]
    text = proc.stdout
    assert "episodes: 2 recorded, 0 failed to record" in text
    assert "open: " in text and "/2 demos successful" in text
    assert "real-time factor" in text and "MB" in text
    for name in files:
        with EpisodeReader(out / name) as rd:
            assert rd.complete and rd.meta.tier == 2 and rd.meta.task == "open"
            assert len(rd.waypoints()) == 1


def test_cli_rejects_bad_arguments(tmp_path):
    proc = _kite_record(["franka", ], tmp_path)
    assert proc.returncode == 2 and "not implemented" in proc.stderr
    proc = _kite_record(["sim", "--skill", "pick", "--out", str(tmp_path), "--resolution", "big"],
                        tmp_path)
    assert proc.returncode == 2 and "--resolution" in proc.stderr
    proc = _kite_record(["sim", "--skill", "pick", "--out", str(tmp_path), "--templates",
                         str(tmp_path / "missing.jsonl")], tmp_path)
    assert proc.returncode == 2 and "missing.jsonl" in proc.stderr
    assert not list(tmp_path.glob("*.mcap"))


@pytest.mark.slow
def test_same_seed_records_the_same_episode(recorded, tmp_path):
    """Re-recording a seed gives the same messages (file bytes may differ: chunk boundaries
    follow the writer's wall-clock flushes)."""
    out, results = recorded
    again = record_episode(SceneConfig(seed=SEEDS["pick"], task="pick", tier=1, resolution=RES),
                           tmp_path, writer_options=WriterOptions(jpeg_quality=85), stream_rate_hz=0.5)
    with EpisodeReader(results["pick"].path) as a, EpisodeReader(again.path) as b:
        assert a.meta == b.meta and a.instruction() == b.instruction()
        wa, wb = a.waypoints(), b.waypoints()
        assert [(w.stamp_ns, w.observation_ns, w.target) for w in wa] == \
               [(w.stamp_ns, w.observation_ns, w.target) for w in wb]
        for x, y in zip(wa, wb):
            np.testing.assert_array_equal(x.pose.position, y.pose.position)
        sa, sb = list(a.robot_states()), list(b.robot_states())
        assert [s.stamp_ns for s in sa] == [s.stamp_ns for s in sb]
        np.testing.assert_array_equal(np.array([s.joint_positions for s in sa]),
                                      np.array([s.joint_positions for s in sb]))
        t = wa[0].observation_ns
        fa, fb = a.frame_at("front", t), b.frame_at("front", t)
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.depth_m, fb.depth_m)


@pytest.mark.slow
def test_demo_records_and_builds(tmp_path):
    """``python -m robot.demo`` (what ``make demo`` runs), cut down to two tasks and seeds 4, 5
    (pick-s5 lands in val, both open seeds in train: one skill trains, one is reported)."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "robot.demo", "--out", str(out), "--tasks",
                           "pick,open", "--episodes-per-task", "2", "--seed", "4", "--resolution", "160x120",
                           "--workers", "1", "--points", "512", "--train-epochs", "1"], capture_output=True,
                          text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in (out / "episodes").iterdir()) == [
        "open-t1-s000004.mcap", "open-t1-s000005.mcap", "pick-t1-s000004.mcap", "pick-t1-s000005.mcap"]
    assert (out / "dataset" / "manifest.json").is_file()
    assert list((out / "dataset" / "skills" / "pick").glob("*.parquet"))
    for line in ("== record", "== build", "episodes: 4 built of 4 found", "keypoints projected: 4",
                 str(out / "dataset"), "== train", "grounding: 1 epochs", "pick: 1 epochs", "open: not trained"):
        assert line in proc.stdout, proc.stdout
    for run in ("grounding", "pick"):
        assert json.loads((out / "train" / run / "config.json").read_text())
        assert (out / "train" / run / "model.pt").is_file()
    bad = subprocess.run([sys.executable, "-m", "robot.demo", "--out", str(out), "--tasks", "juggle"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "juggle" in bad.stderr
