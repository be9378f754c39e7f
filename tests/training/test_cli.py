"""Smoke tests of ``kite-train grounding`` / ``kite-train skill`` on real sim data and on a
dataset converted from the original KITE folder layout (no depth), checking what they write."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from kite_data.dataset_io import load_grounding, load_skill, manifest_hash
from tests.training.synthetic_scenes import camera, render_scene
from training import checkpoints as ckpt
from training.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _records(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def _check_common(run: Path, dataset: Path, kind: str, epochs: int) -> dict:
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["kind"] == kind and cfg["dataset"]["manifest_hash"] == manifest_hash(dataset)
    assert cfg["schema_version"] and cfg["train"]["seed"] == 0
    for name in ("model.pt", "checkpoint.pt", "curves.png", "final_metrics.json"):
        assert (run / name).is_file(), name
    assert (run / "curves.png").read_bytes()[:8] == PNG_MAGIC
    recs = _records(run)
    split = cfg["dataset"]["eval_split"]
    assert sorted(r["epoch"] for r in recs if r["split"] == split) == list(range(epochs))
    assert sorted(r["epoch"] for r in recs if r["split"] == "train") == list(range(epochs))
    assert any(r["split"] == f"final_{split}" for r in recs)
    return cfg


def test_installed_console_script_runs():
    out = subprocess.run([str(Path(sys.executable).parent / "kite-train"), "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "grounding" in out.stdout and "skill" in out.stdout


def test_grounding_cli_on_sim_dataset(sim_dataset, tmp_path, capsys):
    run = tmp_path / "g"
    rc = main(["grounding", "--data", str(sim_dataset), "--out", str(run), "--epochs", "2", "--resolution", "80x60",
               "--width", "8", "--batch-size", "2", "--no-progress"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cfg = _check_common(run, sim_dataset, "grounding", 2)
    assert cfg["model"]["depth_mode"] == "rgbd" and cfg["model"]["image_width"] == 80
    assert cfg["dataset"]["eval_split"] == "val" and printed["eval_split"] == "val"
    final = json.loads((run / "final_metrics.json").read_text())
    for key in ("px_err_median", "px_err_mean", "pck@5", "pck@10", "pck@20"):
        assert key in final and final[key] == pytest.approx(printed[key])
    assert final["n"] == 2  # the two val episodes, never the training rows
    assert (run / "val_grid.png").read_bytes()[:8] == PNG_MAGIC
    assert ckpt.load_checkpoint(run / "model.pt").epoch == final["best_epoch"]


def test_skill_cli_on_sim_dataset(sim_dataset, tmp_path, capsys):
    run = tmp_path / "s"
    args = ["skill", "--skill", "pick", "--data", str(sim_dataset), "--out", str(run), "--epochs", "2",
            "--points", "1024", "--width", "0.25", "--npoints", "256,64,16,4", "--batch-size", "3", "--no-progress"]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cfg = _check_common(run, sim_dataset, "skill", 2)
    assert cfg["skill"] == "pick" and cfg["model"]["num_waypoints"] == 1 and cfg["data"]["num_points"] == 1024
    for key in ("pos_err_cm_mean", "rot_err_deg_mean", "class_acc", "wp0_pos_err_cm", "wp0_rot_err_deg"):
        assert key in printed
    policy = ckpt.load_skill_policy(run)
    demo = load_skill(sim_dataset, "pick", "val")[0]
    mask = policy.keypoint_mask(demo.points_xyz, demo.depth_m, demo.calibration, demo.u, demo.v)
    wp = policy.predict(demo.points_xyz, demo.points_rgb, mask)
    assert wp.positions.shape == (1, 3) and np.isfinite(wp.positions).all()
    # resume after the last epoch: nothing left to run, same outputs
    assert main(args + ["--resume"]) == 0
    assert len([r for r in _records(run) if r["split"] == "val"]) == 2


def test_skill_cli_reports_bad_input(sim_dataset, tmp_path, capsys):
    assert main(["skill", "--skill", "open", "--data", str(sim_dataset), "--out", str(tmp_path / "x")]) == 2
    assert "no 'open' demos" in capsys.readouterr().err
    assert main(["skill", "--skill", "fly", "--data", str(sim_dataset), "--out", str(tmp_path / "y")]) == 2


def _write_kite_folder(folder: Path, n: int, seed: int) -> None:
    """The original KITE code's layout: images/%05d.jpg, keypoints/%05d.npy (K, 2) (x, y) ints,
    lang/%05d.npy 0-d unicode."""
    for sub in ("images", "keypoints", "lang"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    calib = camera(64, 64)
    rng = np.random.default_rng(seed)
    for i in range(n):
        rgb, _, boxes = render_scene(rng, calib)
        name, c, _, _, hb = boxes[0]
        from kite_data.geometry import project_world

        uv, _ = project_world(np.array([[c[0], c[1], hb]]), calib)
        cv2.imwrite(str(folder / "images" / f"{i:05d}.jpg"), rgb[:, :, ::-1])
        np.save(folder / "keypoints" / f"{i:05d}.npy", np.round(uv).astype(np.int64))
        np.save(folder / "lang" / f"{i:05d}.npy", np.array(f"pick up the {name} block"))


def test_grounding_cli_on_imported_kite_folder_without_depth(tmp_path, capsys):
    src = tmp_path / "kite_data"
    _write_kite_folder(src, 8, 0)
    _write_kite_folder(tmp_path / "kite_data_test", 3, 1)
    ds = tmp_path / "imported"
    conv = subprocess.run([str(Path(sys.executable).parent / "kite-build-dataset"), "import-kite", str(src),
                           "--out", str(ds), "--no-progress"], capture_output=True, text=True, timeout=120)
    assert conv.returncode == 0, conv.stderr
    run = tmp_path / "g_rgb"
    rc = main(["grounding", "--data", str(ds), "--out", str(run), "--epochs", "1", "--resolution", "64x64",
               "--width", "8", "--batch-size", "4", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    cfg = _check_common(run, ds, "grounding", 1)
    assert cfg["model"]["depth_mode"] == "off"  # no depth in imported data: RGB-only spatial stream
    assert cfg["dataset"]["eval_split"] in ("val", "test")
    pred = ckpt.load_grounding_model(run)
    img = cv2.imread(str(src / "images" / "00000.jpg"))[:, :, ::-1].copy()
    u, v, heat = pred.predict(img, None, "pick up the red block")
    assert heat.shape == (64, 64) and 0 <= u < 64 and 0 <= v < 64
    # asking for the depth stream on a dataset without depth still trains (zero-filled, recorded)
    run2 = tmp_path / "g_rgbd"
    assert main(["grounding", "--data", str(ds), "--out", str(run2), "--epochs", "1", "--resolution", "64x64",
                 "--width", "8", "--depth", "rgbd", "--no-progress"]) == 0
    cfg2 = json.loads((run2 / "config.json").read_text())
    assert cfg2["model"]["depth_mode"] == "rgbd" and cfg2["dataset"]["depth_zero_filled"] > 0


def test_grounding_cli_with_local_clip_encoders(synthetic_dataset, tiny_clip_dir, tmp_path):
    run = tmp_path / "g_clip"
    assert main(["grounding", "--data", str(synthetic_dataset), "--out", str(run), "--epochs", "1", "--resolution",
                 "80x64", "--width", "8", "--image-encoder", "clip", "--text-encoder", "clip", "--clip-dir",
                 str(tiny_clip_dir), "--no-progress"]) == 0
    cfg = _check_common(run, synthetic_dataset, "grounding", 1)
    assert cfg["model"]["image_encoder"] == "clip" and cfg["model"]["text_dim"] == 24
    pred = ckpt.load_grounding_model(run)
    assert pred.mean == (0.5, 0.5, 0.5)  # the checkpoint's own preprocessing statistics
    s = load_grounding(synthetic_dataset, "val")[0]
    assert pred.predict(s.rgb, s.depth_m, s.instruction).heatmap.shape == (64, 80)
