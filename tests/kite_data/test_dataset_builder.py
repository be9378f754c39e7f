"""The Parquet dataset builder on real MCAP episodes written with EpisodeWriter in tmp_path,
and the dataset_io read API over its output (pyarrow and DuckDB)."""

from __future__ import annotations

import hashlib
import json
import shutil

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest

from kite_data import dataset_io as dio
from kite_data import labels as label_store
from kite_data import schema
from kite_data.dataset_builder import build_dataset
from kite_data.keypoints import keypoint_mask, project_keypoint
from kite_data.splits import episode_split, image_split
from tests.kite_data.dataset_fixtures import (
    DEFAULT_BOX,
    PLACE_POINT,
    T0,
    box_grasp_point,
    render,
    two_cameras,
    write_episode,
)

G, S = schema.GroundingColumns, schema.SkillColumns
N_POINTS = 2048
GOOD = [f"ep-{i:03d}" for i in range(17)]  # > 16 pick rows overall: exercises row-group splitting
FRONT = two_cameras()["front"]


def _good_and_bad(d):
    d.mkdir(parents=True, exist_ok=True)
    for i, eid in enumerate(GOOD):
        write_episode(d / f"{eid}.mcap", eid, task="pick_place" if i % 4 == 0 else "pick", seed=i,
                      instruction="put the red block on the left" if i % 4 == 0 else "pick up the red block")
    write_episode(d / "failed.mcap", "ep-failed", success=False)
    write_episode(d / "nocalib.mcap", "ep-nocalib", broken="missing_calibration")
    write_episode(d / "nanpose.mcap", "ep-nan", broken="nan_pose")
    write_episode(d / "killed.mcap", "ep-killed", broken="unfinished")  # -> killed.mcap.part
    good = (d / f"{GOOD[1]}.mcap").read_bytes()
    (d / "truncated.mcap").write_bytes(good[: len(good) // 3])
    (d / "garbage.mcap").write_bytes(b"not an mcap file at all")
    return d


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    return _good_and_bad(tmp_path_factory.mktemp("episodes"))


@pytest.fixture(scope="module")
def built(episodes, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dataset"
    report = build_dataset(episodes, out, n_points=N_POINTS, workers=1, progress=False)
    return out, report


def test_report_lists_every_bad_file_and_builds_the_rest(episodes, built):
    out, report = built
    assert report.written and report.n_episodes_built == len(GOOD)
    assert report.n_episodes_found == len(GOOD) + 6
    reasons = {s.file: s.reason for s in report.skipped}
    assert set(reasons) == {"nocalib.mcap", "nanpose.mcap", "killed.mcap.part", "truncated.mcap", "garbage.mcap"}
    assert "calibration" in reasons["nocalib.mcap"]
    assert "non-finite" in reasons["nanpose.mcap"] and "nan" in reasons["nanpose.mcap"]
    assert "did not finish" in reasons["killed.mcap.part"]
    assert "bad magic" in reasons["garbage.mcap"]
    assert report.excluded_failed == ("ep-failed",)
    manifest = dio.read_manifest(out)
    assert {s.file for s in manifest.skipped} == set(reasons)
    assert manifest.excluded_failed == ("ep-failed",)
    assert [e.episode_id for e in manifest.episodes] == GOOD
    for e in manifest.episodes:
        assert e.sha256 == hashlib.sha256((episodes / e.file).read_bytes()).hexdigest()
    n_place = sum(1 for i in range(len(GOOD)) if i % 4 == 0)
    assert report.grounding_counts["by_skill"] == {"pick": len(GOOD), "place": n_place}
    assert report.grounding_counts["by_source"] == {"projected": len(GOOD) + n_place}
    assert sum(report.skill_counts["pick"].values()) == len(GOOD)
    assert sum(report.skill_counts["place"].values()) == n_place
    assert report.projection.n_projected == len(GOOD) + n_place
    assert report.projection.fraction_in_frame == 1.0 and report.projection.fraction_visible == 1.0
    assert report.mask_points_median > 0


def test_columns_types_and_hf_metadata(built):
    out, _ = built
    for folder, expected, cols in ((out / "grounding", dio.grounding_schema(), G),
                                   (out / "skills" / "pick", dio.skill_schema(), S)):
        for split in schema.SPLITS:
            sch = pq.read_schema(folder / f"{split}.parquet")
            assert sch.equals(expected, check_metadata=False)
            names = {v for k, v in vars(cols).items() if k.isupper()}
            assert names == set(sch.names)
            hf = json.loads(sch.metadata[b"huggingface"])
            assert hf["info"]["features"] == {"image": {"_type": "Image"}, "depth": {"_type": "Image"}}
            assert json.loads(sch.metadata[b"kite"])["schema_version"] == schema.SCHEMA_VERSION


def test_rows_sorted_small_row_groups_and_split_by_episode(built):
    out, _ = built
    total_pick = 0
    for split in schema.SPLITS:
        for path, limit in ((out / "grounding" / f"{split}.parquet", dio.GROUNDING_ROW_GROUP),
                            (out / "skills" / "pick" / f"{split}.parquet", dio.SKILL_ROW_GROUP)):
            f = pq.ParquetFile(path)
            sizes = [f.metadata.row_group(i).num_rows for i in range(f.num_row_groups)]
            assert all(n <= limit for n in sizes)
            t = f.read(columns=[G.EPISODE_ID, G.STEP, G.SPLIT]).to_pylist()
            keys = [(r[G.EPISODE_ID], r[G.STEP]) for r in t]
            assert keys == sorted(keys)
            assert all(r[G.SPLIT] == split == episode_split(r[G.EPISODE_ID]) for r in t)
        total_pick += pq.ParquetFile(out / "skills" / "pick" / f"{split}.parquet").metadata.num_rows
    assert total_pick == len(GOOD)


def test_duckdb_reads_the_dataset(built):
    out, _ = built
    g = duckdb.sql(f"SELECT count(*), min(len(intrinsics)), bool_and(image.bytes[1:4] = '\\x89PNG'::BLOB) "
                   f"FROM read_parquet('{out}/grounding/*.parquet')").fetchall()[0]
    assert g[0] == len(GOOD) + sum(1 for i in range(len(GOOD)) if i % 4 == 0) and g[1] == 9 and g[2]
    s = duckdb.sql(f"SELECT count(*), min(len(points_xyz)), max(num_points), bool_and(success) "
                   f"FROM read_parquet('{out}/skills/pick/*.parquet')").fetchall()[0]
    assert s == (len(GOOD), 3 * N_POINTS, N_POINTS, True)
    by_split = dict(duckdb.sql(f"SELECT split, count(*) FROM read_parquet('{out}/grounding/*.parquet') "
                               "GROUP BY split").fetchall())
    assert by_split == {k: v for k, v in dio.read_manifest(out).counts["grounding"]["by_split"].items() if v}


def test_reader_api_gives_the_projected_keypoints_and_clouds(built):
    out, _ = built
    samples = dio.load_grounding(out)
    assert len(samples) == dio.read_manifest(out).grounding_count()
    first = next(s for s in samples if s.episode_id == GOOD[1] and s.step == 0)
    expected = project_keypoint(box_grasp_point(), FRONT, render(FRONT).depth_m)
    assert abs(first.u - expected.u) < 1e-9 and abs(first.v - expected.v) < 1e-9
    assert first.visible and first.in_frame and first.source == schema.SOURCE_PROJECTED
    assert first.instruction == "pick up the red block" and first.skill == "pick" and first.task == "pick"
    assert np.array_equal(first.rgb, render(FRONT).rgb)  # raw colour in the MCAP: exact pixels
    assert np.abs(first.depth_m - render(FRONT).depth_m).max() <= 0.0005 + 1e-6  # mm quantisation
    assert np.allclose(first.T_world_camera.matrix(), FRONT.T_world_camera.matrix(), atol=1e-9)
    assert first.frame_time_ns == T0
    place = next(s for s in samples if s.episode_id == GOOD[0] and s.step == 1)
    exp_place = project_keypoint(PLACE_POINT, FRONT, None)
    assert place.skill == "place" and abs(place.u - exp_place.u) < 1e-9
    assert next(dio.iter_grounding(out, decode_depth=False)).depth_m is None

    picks = dio.load_skill(out, "pick")
    assert len(picks) == len(GOOD)
    p = next(s for s in picks if s.episode_id == GOOD[1])
    assert p.points_xyz.shape == (N_POINTS, 3) and p.points_rgb.shape == (N_POINTS, 3)
    assert np.allclose(p.waypoint_positions, [box_grasp_point()]) and p.waypoint_quats.shape == (1, 4)
    assert p.waypoint_gripper.shape == (1,) and p.success and p.seed == 1
    assert (p.u, p.v) == (first.u, first.v)
    mask = keypoint_mask(p.points_xyz, p.depth_m, p.calibration, p.u, p.v, radius_px=4.0)
    assert mask.any()
    top = DEFAULT_BOX.center[2] + DEFAULT_BOX.half[2]
    assert np.allclose(p.points_xyz[mask, 2], top, atol=0.01)  # the mask sits on the block's top
    # Rebuilds draw the same cloud: the seed is a hash of (episode id, step).
    assert not np.array_equal(p.points_xyz, next(s for s in picks if s.episode_id == GOOD[2]).points_xyz)
    with pytest.raises(ValueError, match="unknown split"):
        next(dio.iter_grounding(out, "training"))
    with pytest.raises(FileNotFoundError, match="no skill 'pour'"):
        next(dio.iter_skill(out, "pour"))


def test_failed_demo_kept_only_with_include_failed(episodes, tmp_path):
    report = build_dataset(episodes, tmp_path / "ds", n_points=256, workers=1, progress=False, include_failed=True,
                           split_fractions=(1.0, 0.0, 0.0))
    assert report.excluded_failed == ()
    # All 18 pick rows in train: packed across episodes into row groups of 16 + 2.
    train = pq.ParquetFile(tmp_path / "ds" / "skills" / "pick" / "train.parquet")
    sizes = [train.metadata.row_group(i).num_rows for i in range(train.num_row_groups)]
    assert sizes == [dio.SKILL_ROW_GROUP, len(GOOD) + 1 - dio.SKILL_ROW_GROUP]
    failed = [s for s in dio.load_skill(tmp_path / "ds", "pick", include_failed=True) if s.episode_id == "ep-failed"]
    assert len(failed) == 1 and failed[0].success is False
    assert all(s.success for s in dio.load_skill(tmp_path / "ds", "pick"))  # default read skips it


def test_rebuild_is_identical_replaces_output_and_splits_are_stable(episodes, built, tmp_path):
    out, _ = built
    copy = tmp_path / "again"
    shutil.copytree(out, copy)
    (copy / "stale.txt").write_text("left over from an older build")
    build_dataset(episodes, copy, n_points=N_POINTS, workers=2, progress=False)  # pool path, same rows
    assert not (copy / "stale.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["again"]  # no temp/old dirs left behind
    assert dio.manifest_hash(copy) == dio.manifest_hash(out)
    assert dio.read_manifest(copy).files == dio.read_manifest(out).files  # byte-identical Parquet

    # Adding an episode moves no existing episode between splits.
    more = tmp_path / "more_eps"
    shutil.copytree(episodes, more)
    write_episode(more / "zz-new.mcap", "ep-new")
    build_dataset(more, tmp_path / "more", n_points=64, workers=1, progress=False)
    old = {e.episode_id: e.split for e in dio.read_manifest(out).episodes}
    new = {e.episode_id: e.split for e in dio.read_manifest(tmp_path / "more").episodes}
    assert {k: new[k] for k in old} == old and new["ep-new"] == episode_split("ep-new")
    assert dio.manifest_hash(tmp_path / "more") != dio.manifest_hash(out)


def test_refuses_to_replace_a_directory_that_is_not_a_dataset(episodes, tmp_path):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("do not delete")
    with pytest.raises(ValueError, match="not a KITE dataset"):
        build_dataset(episodes, precious, n_points=64, workers=1, progress=False)
    assert (precious / "thesis.tex").exists()


def test_nothing_built_leaves_output_untouched(tmp_path):
    eps = tmp_path / "eps"
    eps.mkdir()
    (eps / "bad.mcap").write_bytes(b"junk")
    report = build_dataset(eps, tmp_path / "ds", n_points=64, workers=1, progress=False)
    assert not report.written and not (tmp_path / "ds").exists()
    assert [s.file for s in report.skipped] == ["bad.mcap"]


def _insert_item(con, **kw):
    cols = ", ".join(kw)
    cur = con.execute(f"INSERT INTO items ({cols}) VALUES ({', '.join('?' * len(kw))})", tuple(kw.values()))
    return cur.lastrowid


def _insert_label(con, item_id, u, v, source, instruction="pick up the red block", skill="pick", t=1):
    return con.execute("INSERT INTO labels (item_id, instruction, skill, u, v, source, labeler, created_ns, "
                       "updated_ns) VALUES (?, ?, ?, ?, ?, ?, 'ann', ?, ?)",
                       (item_id, instruction, skill, u, v, source, t, t)).lastrowid


def test_labels_add_human_rows_and_corrections_replace_projections(episodes, tmp_path):
    import cv2
    images = tmp_path / "images"
    images.mkdir()
    img = np.full((90, 120, 3), 50, np.uint8)
    img[30:60, 40:80] = (0, 200, 0)
    cv2.imwrite(str(images / "mug.png"), img[..., ::-1])
    cv2.imwrite(str(images / "changed.png"), img[..., ::-1])
    sha = hashlib.sha256((images / "mug.png").read_bytes()).hexdigest()
    store = tmp_path / "labels.sqlite"
    con = label_store.connect(store)
    e1 = _insert_item(con, kind="episode", episode_file=f"{GOOD[1]}.mcap", episode_id=GOOD[1], step=0,
                      frame_time_ns=T0, camera="front")
    _insert_label(con, e1, 30.0, 40.0, "corrected", t=1)
    _insert_label(con, e1, 33.0, 44.0, "corrected", instruction="lift the red cube", t=2)  # newer wins
    _insert_label(con, e1, 90.5, 70.25, "human", instruction="grab the block from the right", t=3)
    e3 = _insert_item(con, kind="episode", episode_file=f"{GOOD[2]}.mcap", episode_id=GOOD[2], step=0,
                      frame_time_ns=T0 + 60 * 10**9, camera="front")  # no frame a minute later
    _insert_label(con, e3, 50.0, 50.0, "human")
    e2 = _insert_item(con, kind="episode", episode_file="gone.mcap", episode_id="ep-gone", step=0,
                      frame_time_ns=T0, camera="front")
    _insert_label(con, e2, 10.0, 10.0, "human")
    i1 = _insert_item(con, kind="image", image_path="mug.png", image_sha256=sha)
    _insert_label(con, i1, 60.0, 45.0, "human", instruction="the green thing")
    i2 = _insert_item(con, kind="image", image_path="changed.png", image_sha256="0" * 64)
    _insert_label(con, i2, 60.0, 45.0, "human")
    i3 = _insert_item(con, kind="image", image_path="missing.png", image_sha256=sha)
    _insert_label(con, i3, 60.0, 45.0, "human")
    (tmp_path / "secret.png").write_bytes((images / "mug.png").read_bytes())
    i4 = _insert_item(con, kind="image", image_path="../secret.png", image_sha256=sha)
    _insert_label(con, i4, 60.0, 45.0, "human")
    con.close()

    report = build_dataset(episodes, tmp_path / "ds", labels=store, images_dir=images, n_points=256, workers=1,
                           progress=False)
    assert report.projection.n_corrected == 1
    assert report.grounding_counts["by_source"]["corrected"] == 1
    assert report.grounding_counts["by_source"]["human"] == 2
    skips = {(s.where, s.reason.split(":")[0]) for s in report.label_skips}
    assert ("gone.mcap", "episode file not found in the episodes directory") in skips
    assert any(w == "changed.png" and r.startswith("image changed") for w, r in skips)
    assert any(w == "missing.png" and r.startswith("image file not found") for w, r in skips)
    assert any(w == "../secret.png" and r.startswith("image path resolves outside") for w, r in skips)
    assert any(w == f"{GOOD[1]}.mcap" and r.startswith("superseded") for w, r in skips)
    assert any(w == f"{GOOD[2]}.mcap" and r.startswith("no 'front' frame near the labeled time") for w, r in skips)

    rows = dio.load_grounding(tmp_path / "ds")
    ep1 = [r for r in rows if r.episode_id == GOOD[1]]
    assert sorted(r.source for r in ep1) == ["corrected", "human"]  # the projected row was replaced
    corr = next(r for r in ep1 if r.source == "corrected")
    assert (corr.u, corr.v, corr.labeler, corr.visible) == (33.0, 44.0, "ann", True)
    assert corr.instruction == "lift the red cube"  # a reworded instruction replaces the episode's
    hum = next(r for r in ep1 if r.source == "human")
    assert (hum.u, hum.v, hum.instruction) == (90.5, 70.25, "grab the block from the right")
    assert hum.split == corr.split == episode_split(GOOD[1]) and hum.depth_m is not None
    skill = next(s for s in dio.load_skill(tmp_path / "ds", "pick") if s.episode_id == GOOD[1])
    assert (skill.u, skill.v, skill.instruction) == (33.0, 44.0, "lift the red cube")
    image_row = next(r for r in rows if r.episode_id == "")
    assert image_row.split == image_split("mug.png") and np.array_equal(image_row.rgb, img)
    assert image_row.depth_m is None and image_row.T_world_camera is None
    assert image_row.intrinsics.width == 120 and image_row.intrinsics.height == 90
    manifest = dio.read_manifest(tmp_path / "ds")
    assert manifest.parameters["labels"]["sha256"] == hashlib.sha256(store.read_bytes()).hexdigest()
    assert len(manifest.raw["skipped_labels"]) == len(report.label_skips)


def test_dataset_io_round_trip_and_version_check(tmp_path):
    frame = render(FRONT)
    g = dio.GroundingSample("x:0", "x", "val", frame.rgb, frame.depth_m, "front", FRONT.intrinsics,
                            FRONT.T_world_camera, "pick it", "pick", "pick", 12.25, 33.5, True, False,
                            "projected", "", 0, 7)
    dio.write_grounding(tmp_path / "grounding" / "val.parquet", [g])
    back = dio.load_grounding(tmp_path, "val")[0]
    assert np.array_equal(back.rgb, g.rgb) and back.visible is False and back.frame_time_ns == 7
    assert np.allclose(back.depth_m, np.round(g.depth_m * 1000) / 1000, atol=1e-6)
    assert dio.load_grounding(tmp_path, "train") == []
    (tmp_path / "grounding" / "train.parquet").write_bytes(b"PAR1 truncated")
    with pytest.raises(ValueError, match="train.parquet: unreadable Parquet file"):
        dio.load_grounding(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"schema_version": "9.0.0"}))
    with pytest.raises(ValueError, match="schema_version='9.0.0' is incompatible"):
        dio.read_manifest(tmp_path)


def test_hugging_face_datasets_decodes_image_and_depth(built):
    """Optional: only where `datasets` is installed (not a toolkit dependency)."""
    datasets = pytest.importorskip("datasets")
    out, _ = built
    ds = datasets.load_dataset("parquet", data_files={"train": str(out / "grounding" / "train.parquet")},
                               cache_dir=str(out.parent / "hf_cache"))["train"]
    assert isinstance(ds.features["image"], datasets.Image) and isinstance(ds.features["depth"], datasets.Image)
    row = ds[0]
    assert row["image"].mode == "RGB" and row["depth"].mode.startswith("I")
    assert row["image"].size == (FRONT.intrinsics.width, FRONT.intrinsics.height)


def test_polars_reads_struct_and_list_columns(built):
    """Optional: only where `polars` is installed (not a toolkit dependency)."""
    pl = pytest.importorskip("polars")
    out, _ = built
    g = pl.scan_parquet(str(out / "grounding" / "*.parquet")).select(
        pl.col("image").struct.field("bytes").bin.size().alias("n"), pl.col("intrinsics").list.len().alias("k")
    ).collect()
    assert g["n"].min() > 0 and g["k"].unique().to_list() == [9]
    s = pl.read_parquet(str(out / "skills" / "pick" / "*.parquet"), columns=["points_xyz"])
    assert s["points_xyz"].list.len().unique().to_list() == [3 * N_POINTS]
