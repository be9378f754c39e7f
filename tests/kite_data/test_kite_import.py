"""Importing the original KITE grounding folder layout (images/, keypoints/, lang/ + DIR_test)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from kite_data import dataset_io as dio
from kite_data import schema
from kite_data.kite_import import import_kite, infer_skill

SIZE = 64


def _write_item(folder: Path, idx: int, keypoints, text, *, lang=True):
    for sub in ("images", "keypoints", "lang"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(idx)
    img = np.zeros((SIZE, SIZE, 3), np.uint8)
    img[:] = rng.integers(0, 255, 3)
    cv2.imwrite(str(folder / "images" / f"{idx:05d}.jpg"), img)
    np.save(folder / "keypoints" / f"{idx:05d}.npy", np.asarray(keypoints, dtype=np.int64))
    if lang:
        np.save(folder / "lang" / f"{idx:05d}.npy", np.array(text))


@pytest.fixture()
def kite_dir(tmp_path):
    train, test = tmp_path / "kite" / "train", tmp_path / "kite" / "train_test"
    for i in range(12):
        _write_item(train, i, [[5 + i, 10 + 2 * i]], f"pick up the block number {i}")
    _write_item(train, 12, [[20, 30], [40, 50]], "open the top drawer")  # K = 2
    _write_item(train, 13, [[70, 10]], "grab the mug by the handle")  # x outside the 64-px image
    _write_item(train, 14, [[1, 1]], "no language file", lang=False)
    np.save(train / "lang" / "00015.npy", np.array([{"evil": 1}], dtype=object))  # needs pickle
    _write_item(train, 15, [[3, 3]], "", lang=False)
    for i in range(3):
        _write_item(test, 100 + i, [[30, 31 + i]], "put the block in the drawer")
    return train


def test_import_reports_and_reads_back(kite_dir, tmp_path):
    out = tmp_path / "ds"
    rep = import_kite(kite_dir, out, progress=False)
    reasons = {s.file: s.reason for s in rep.skipped}
    assert set(reasons) == {"train/images/00014.jpg", "train/images/00015.jpg"}
    assert "missing train/lang/00014.npy" in reasons["train/images/00014.jpg"]
    assert "allow_pickle" in reasons["train/images/00015.jpg"]
    assert rep.n_images == 14 + 3  # 16 train images minus the two skipped, + 3 test images
    assert rep.out_of_image_count == 1 and rep.out_of_image_files == ("train/keypoints/00013.npy",)
    assert rep.n_extra_keypoints == 1
    assert rep.counts["test"] == 3 and rep.counts["train"] + rep.counts["val"] == 13  # 00013 dropped
    assert rep.counts["val"] >= 1  # 10% carved out of 13, by a hash of the file stem

    rows = dio.load_grounding(out)
    assert len(rows) == 16 and {r.source for r in rows} == {schema.SOURCE_IMPORTED}
    by_id = {r.sample_id: r for r in rows}
    r3 = by_id["kite:train/00003"]
    assert (r3.u, r3.v) == (8.0, 16.0) and r3.instruction == "pick up the block number 3"
    assert r3.skill == "pick" and r3.depth_m is None and r3.T_world_camera is None
    assert r3.intrinsics.width == SIZE and r3.rgb.shape == (SIZE, SIZE, 3)
    assert np.array_equal(r3.rgb, cv2.imread(str(kite_dir / "images" / "00003.jpg"))[..., ::-1])
    assert (by_id["kite:train/00012"].u, by_id["kite:train/00012"].skill) == (20.0, "open")  # first keypoint
    assert all(r.split == "test" and r.skill == "place" for r in rows if "train_test" in r.sample_id)
    assert "kite:train/00013" not in by_id
    again = tmp_path / "again"
    import_kite(kite_dir, again, progress=False)
    assert [r.split for r in dio.load_grounding(again)] == [r.split for r in rows]  # deterministic
    m = dio.read_manifest(out)
    assert m.grounding_count() == 16 and m.raw["imported"]["out_of_image"]["count"] == 1


def test_cli_import_with_clip_and_all_keypoints(kite_dir, tmp_path):
    cli = str(Path(sys.executable).parent / "kite-build-dataset")
    out = tmp_path / "ds"
    res = subprocess.run([cli, "import-kite", str(kite_dir), "--out", str(out), "--out-of-image", "clip",
                          "--all-keypoints", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "imported 18 grounding rows from 17 images" in res.stdout
    assert "1 keypoints outside their image (clipped) in: train/keypoints/00013.npy" in res.stdout
    assert "skipped train/images/00014.jpg" in res.stdout and f"wrote {out}" in res.stdout
    rows = {r.sample_id: r for r in dio.iter_grounding(out)}
    assert (rows["kite:train/00013:kp0"].u, rows["kite:train/00013:kp0"].v) == (SIZE - 1, 10.0)
    assert rows["kite:train/00012:kp1"].u == 40.0


def test_infer_skill_by_earliest_keyword():
    assert infer_skill("Pick up the lemon and put it in the drawer") == "pick"
    assert infer_skill("put the lemon into the cabinet") == "place"
    assert infer_skill("Pls shut the drawer") == "close"
    assert infer_skill("open the top drawer") == "open"
    assert infer_skill("the elephant's ear") == ""
