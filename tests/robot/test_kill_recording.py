"""SIGKILL kite-record mid-episode: the finished episode is intact, the killed one is a
readable ``.mcap.part`` (complete=False), and the dataset builder skips it with its reason
while building the finished one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kite_data.dataset_builder import build_dataset
from kite_data.mcap_reader import EpisodeReader

PART_MIN_BYTES = 40_000  # well past the start-of-episode flush (metadata + calibrations)


@pytest.mark.slow
def test_sigkill_mid_episode_leaves_a_readable_part_the_builder_skips(tmp_path):
    eps = tmp_path / "episodes"
    exe = Path(sys.executable).with_name("kite-record")
    proc = subprocess.Popen(
        [str(exe), "sim", "--skill", "pick_place", "--episodes", "3", "--seed", "0", "--out",
         str(eps), "--resolution", "160x120", "--stream-rate", "6"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env=dict(os.environ, OMP_NUM_THREADS="1"))
    part = None
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            done = list(eps.glob("*.mcap")) if eps.is_dir() else []
            parts = list(eps.glob("*.mcap.part")) if eps.is_dir() else []
            if done and parts and parts[0].stat().st_size > PART_MIN_BYTES:
                part = parts[0]
                break
            time.sleep(0.05)
        assert part is not None, "the recorder never reached its second episode"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    finished = sorted(eps.glob("*.mcap"))
    assert [p.name for p in finished] == ["pick_place-t1-s000000.mcap"]
    assert part.name == "pick_place-t1-s000001.mcap.part"

    with EpisodeReader(part) as rd:
        assert not rd.complete and not rd.meta.finished and rd.meta.success is None
        assert rd.meta.episode_id == "pick_place-t1-s000001"
        assert set(rd.calibrations) == {"front", "left", "right"}
        assert rd.frame_times("front"), "the flushed chunks hold frames"
    with EpisodeReader(finished[0]) as rd:
        assert rd.complete and rd.meta.finished

    report = build_dataset(eps, tmp_path / "dataset", n_points=512, workers=1, progress=False)
    skipped = {s.file: s.reason for s in report.skipped}
    assert part.name in skipped and "did not finish" in skipped[part.name]
    assert report.n_episodes_found == 2
    assert report.n_episodes_built + len(report.excluded_failed) == 1
