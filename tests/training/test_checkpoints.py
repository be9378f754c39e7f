"""Checkpoint round trips (weights_only loading, predictors the robot uses), resume, and
seeded reproducibility of a training run on CPU."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from kite_data.dataset_io import load_grounding, load_skill, manifest_hash
from training import checkpoints as ckpt
from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet
from training.pointnet2_model import PointNet2Config, PointNet2Seg
from training.predictors import GroundingPrediction, WaypointPrediction
from training.skill_data import SkillDataConfig
from training.skill_train import SkillTrainConfig, train_skill

TINY_PN = PointNet2Config(npoints=(128, 32, 8, 4), width=0.25, dropout=0.0)


def _save(run_dir, kind, config, model, mhash="abc"):
    ckpt.write_run_config(run_dir, config)
    ckpt.save_checkpoint(run_dir / ckpt.MODEL_FILE, kind=kind, config={**config}, state_dict=model.state_dict(),
                         epoch=3, manifest_hash=mhash, metrics={"px_err_mean": 1.5})


def test_grounding_round_trip_and_predict(tmp_path, synthetic_dataset, minilm_encoder):
    cfg = GroundingModelConfig(width=8, image_height=32, image_width=40)
    torch.manual_seed(0)
    model = TwoStreamGroundingNet(cfg).eval()
    _save(tmp_path, "grounding", {"kind": "grounding", "model": cfg.to_dict()}, model, manifest_hash(synthetic_dataset))
    pred = ckpt.load_grounding_model(tmp_path, text_encoder=minilm_encoder)
    assert pred.epoch == 3 and pred.manifest_hash == manifest_hash(synthetic_dataset)
    for k, v in model.state_dict().items():
        assert torch.equal(v, pred.model.state_dict()[k]), k
    s = load_grounding(synthetic_dataset, "val")[0]
    out = pred.predict(s.rgb, s.depth_m, s.instruction)
    assert isinstance(out, GroundingPrediction)
    u, v, heat = out
    assert heat.shape == s.rgb.shape[:2] and heat.dtype == np.float32 and 0 <= heat.min() <= heat.max() <= 1
    assert -0.5 <= u <= s.rgb.shape[1] - 0.5 and -0.5 <= v <= s.rgb.shape[0] - 0.5
    # the predictor decodes near the heatmap's peak (soft-argmax within the argmax window)
    i, j = np.unravel_index(heat.argmax(), heat.shape)
    assert abs(u - j) <= 8 and abs(v - i) <= 8
    assert pred.predict(s.rgb, None, s.instruction).heatmap.shape == heat.shape  # depth missing: zero-filled
    cfg_json = json.loads((tmp_path / ckpt.CONFIG_FILE).read_text())
    assert cfg_json["schema_version"] and cfg_json["model"]["depth_mode"] == "rgbd"


def test_skill_round_trip_and_predict(tmp_path, synthetic_dataset):
    torch.manual_seed(0)
    model = PointNet2Seg(TINY_PN).eval()
    data = SkillDataConfig(mask_radius_px=5.0)
    _save(tmp_path, "skill", {"kind": "skill", "skill": "pick", "model": TINY_PN.to_dict(), "data": data.to_dict(),
                              "train": {"vote_top_m": 16}}, model)
    policy = ckpt.load_skill_policy(tmp_path)
    assert policy.num_waypoints == 1 and policy.top_m == 16 and policy.data_cfg == data
    s = load_skill(synthetic_dataset, "pick", "val")[0]
    mask = policy.keypoint_mask(s.points_xyz, s.depth_m, s.calibration, s.u, s.v)
    assert mask.any()
    out = policy.predict(s.points_xyz, s.points_rgb, mask)
    assert isinstance(out, WaypointPrediction)
    assert out.positions.shape == (1, 3) and out.quats_xyzw.shape == (1, 4) and out.confidences.shape == (1,)
    assert np.allclose(np.linalg.norm(out.quats_xyzw, axis=1), 1.0) and len(out.poses) == 1
    again = ckpt.load_skill_policy(tmp_path).predict(s.points_xyz, s.points_rgb, mask)
    assert np.array_equal(out.positions, again.positions)  # eval mode + deterministic ops


def test_loading_refuses_pickles_and_wrong_kinds(tmp_path):
    evil = tmp_path / "evil.pt"

    class Payload:
        def __reduce__(self):
            return (print, ("pwned",))

    evil.write_bytes(pickle.dumps({"format": 1, "obj": Payload()}))
    with pytest.raises(ValueError, match="not a loadable"):
        ckpt.load_checkpoint(evil)
    model = PointNet2Seg(TINY_PN)
    _save(tmp_path, "skill", {"kind": "skill", "model": TINY_PN.to_dict(), "data": {}}, model)
    with pytest.raises(ValueError, match="expected 'grounding'"):
        ckpt.load_grounding_model(tmp_path)
    with pytest.raises(FileNotFoundError):
        ckpt.load_skill_policy(tmp_path / "nope")


def test_resume_continues_exactly_and_runs_are_reproducible(tmp_path, synthetic_dataset):
    data = SkillDataConfig(num_points=256, mask_radius_px=5.0)
    two = SkillTrainConfig(epochs=2, batch_size=4, progress=False, seed=7)
    full = train_skill(synthetic_dataset, "pick", tmp_path / "full", TINY_PN, data, two)
    first = train_skill(synthetic_dataset, "pick", tmp_path / "resumed", TINY_PN, data,
                        SkillTrainConfig(epochs=1, batch_size=4, progress=False, seed=7))
    assert first.epochs_run == 1
    resumed = train_skill(synthetic_dataset, "pick", tmp_path / "resumed", TINY_PN, data, two, resume=True)
    assert resumed.epochs_run == 1
    a = ckpt.load_checkpoint(tmp_path / "full" / ckpt.RESUME_FILE)
    b = ckpt.load_checkpoint(tmp_path / "resumed" / ckpt.RESUME_FILE)
    assert a.epoch == b.epoch == 1
    for k in a.state_dict:
        assert torch.equal(a.state_dict[k], b.state_dict[k]), k
    lines = (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
    epochs = [json.loads(x)["epoch"] for x in lines if json.loads(x)["split"] in ("train", "val")]
    assert sorted(epochs) == [0, 0, 1, 1]
    assert full.metrics == pytest.approx({**resumed.metrics, "train_seconds": full.metrics["train_seconds"]})
