"""Smoke tests of the kite-build-dataset console script (a real subprocess)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from kite_data import dataset_io as dio
from tests.kite_data.dataset_fixtures import write_episode

CLI = str(Path(sys.executable).parent / "kite-build-dataset")


def _run(*args):
    return subprocess.run([CLI, *map(str, args)], capture_output=True, text=True, timeout=120)


def test_build_prints_summary_and_writes_the_dataset(tmp_path):
    eps = tmp_path / "episodes"
    eps.mkdir()
    write_episode(eps / "a.mcap", "ep-a")
    write_episode(eps / "b.mcap", "ep-b", task="pick_place")
    (eps / "garbage.mcap").write_bytes(b"\x00" * 64)
    out = tmp_path / "dataset"
    res = _run(eps, "--out", out, "--points", 256, "--workers", 1, "--no-progress", "--split-fractions", "1,0,0")
    assert res.returncode == 0, res.stderr
    text = res.stdout
    assert "episodes: 2 built of 3 found, 1 skipped" in text
    assert "grounding rows: 3  (train 3, val 0, test 0)" in text and "by source: projected 3" in text
    assert "keypoints projected: 3, in frame 100.0%, visible 100.0%" in text
    assert "skipped garbage.mcap: EpisodeReadError" in text
    assert f"wrote {out}" in text
    pick_line = next(line for line in text.splitlines() if line.strip().startswith("pick "))
    assert sum(int(x) for x in pick_line.split()[1:]) == 2
    m = dio.read_manifest(out)
    assert m.grounding_count() == 3 and m.skill_count("pick") == 2 and m.skill_count("place") == 1
    assert m.parameters["n_points"] == 256
    assert len(dio.load_skill(out, "place")[0].points_xyz) == 256


def test_exit_codes_when_nothing_builds_and_on_bad_input(tmp_path):
    eps = tmp_path / "episodes"
    eps.mkdir()
    (eps / "junk.mcap").write_bytes(b"junk")
    res = _run(eps, "--out", tmp_path / "ds", "--no-progress", "--workers", 1)
    assert res.returncode == 1
    assert "skipped junk.mcap" in res.stdout and "nothing built" in res.stdout
    assert not (tmp_path / "ds").exists()
    res = _run(eps, "--out", tmp_path / "ds", "--labels", tmp_path / "nope.sqlite")
    assert res.returncode == 2 and "label store not found" in res.stderr
    res = _run(tmp_path / "missing", "--out", tmp_path / "ds")
    assert res.returncode == 2 and "episodes directory not found" in res.stderr
    res = _run(eps, "--out", tmp_path / "ds", "--split-fractions", "0.5,0.6,0.1")
    assert res.returncode == 2 and "must be 3 non-negative numbers summing to 1" in res.stderr
