"""Waypoint -> keypoint projection on real sim recordings: episodes recorded by the scripted
demonstrator (robot.sim.episode), built into a dataset, and every step-0 keypoint checked
against the grounding camera's segmentation of the same seeded scene: it must land on the
target's body and link (object, object part, drawer handle) within 1 px."""

from __future__ import annotations

import numpy as np
import pytest

from kite_data import dataset_io as dio
from kite_data.dataset_builder import build_dataset
from kite_data.mcap_reader import EpisodeReader

pytest.importorskip("pybullet")
from robot.sim.episode import record_episode  # noqa: E402
from robot.sim.scene import SceneConfig, Workcell  # noqa: E402

RES = (160, 120)
CASES = {"pick": 3, "open": 1, "semantic_grasp": 2}  # task -> seed


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    eps = tmp_path_factory.mktemp("sim_episodes")
    results = {task: record_episode(SceneConfig(seed=seed, task=task, resolution=RES), eps)
               for task, seed in CASES.items()}
    out = tmp_path_factory.mktemp("sim_ds") / "ds"
    # include_failed: the scripted waypoint is planned on the target whether or not the
    # controller then succeeds, and this test is about the projection, not the controller.
    report = build_dataset(eps, out, n_points=2048, workers=1, progress=False, include_failed=True)
    return results, report, out


def _expected(cell: Workcell, target: str) -> tuple[int, int | None]:
    """(body id, link index or None for 'any link of the body') of a waypoint target name."""
    if target.startswith("drawer:"):
        return cell.cabinet_id, cell.handle_link_index(target.split(":", 1)[1])
    if ":" in target:
        obj, part = target.split(":", 1)
        return cell.object_ids[obj], cell.part_link_index(obj, part)
    return cell.object_ids[target], None


def test_every_sim_episode_builds(sim_dataset):
    results, report, out = sim_dataset
    assert report.n_episodes_built == len(CASES) and not report.skipped
    assert report.projection.fraction_in_frame == 1.0
    assert dio.read_manifest(out).skill_count("open") == 1
    assert dio.read_manifest(out).skill_count("pick") == 2  # pick + semantic_grasp


@pytest.mark.parametrize("task", list(CASES))
def test_projected_keypoint_lands_on_the_target_link(sim_dataset, task):
    results, _, out = sim_dataset
    res = results[task]
    row = next(r for r in dio.iter_grounding(out) if r.episode_id == res.episode_id and r.step == 0)
    with Workcell(SceneConfig(seed=CASES[task], task=task, resolution=RES)) as cell:
        frame, body, link = cell.cameras[cell.grounding_camera].capture_with_segmentation()
        want_body, want_link = _expected(cell, _step0_target(res.path))
    # The rebuilt scene is the recorded one (same seed): depth agrees to the mm quantisation.
    assert np.abs(frame.depth_m - row.depth_m).max() <= 0.0006
    i, j = int(round(row.v)), int(round(row.u))
    win = (slice(max(i - 1, 0), i + 2), slice(max(j - 1, 0), j + 2))
    hit = body[win] == want_body
    if want_link is not None:
        hit &= link[win] == want_link
    assert hit.any(), (f"{task}: keypoint ({row.u:.1f}, {row.v:.1f}) not within 1 px of body {want_body} "
                       f"link {want_link}; window bodies {body[win].tolist()} links {link[win].tolist()}")


def _step0_target(path) -> str:
    """The step-0 waypoint target recorded in the episode (privileged sim info)."""
    with EpisodeReader(path) as ep:
        return next(m.target for m in ep.waypoints() if m.step == 0)


def test_sim_dataset_reads_back_with_pyarrow_and_duckdb(sim_dataset):
    """The same sim-built rows through the two engines users query with, matching the typed reader."""
    import duckdb
    import pyarrow.parquet as pq

    _, _, out = sim_dataset
    typed = {(r.episode_id, r.step): (r.u, r.v, r.skill) for r in dio.iter_grounding(out)}
    table = pq.read_table(out / "grounding", columns=["episode_id", "step", "u", "v", "skill", "image"])
    assert {(r["episode_id"], r["step"]): (r["u"], r["v"], r["skill"]) for r in table.to_pylist()} == typed
    rows = duckdb.sql(f"SELECT episode_id, step, u, v, skill, image.bytes[1:4] = '\\x89PNG'::BLOB AS png "
                      f"FROM read_parquet('{out}/grounding/*.parquet')").fetchall()
    assert {(e, s): (u, v, k) for e, s, u, v, k, _ in rows} == typed and all(r[-1] for r in rows)
    pts = duckdb.sql(f"SELECT count(*), min(num_points), bool_and(len(points_xyz) = 3 * num_points) "
                     f"FROM read_parquet('{out}/skills/pick/*.parquet')").fetchall()[0]
    assert pts == (2, 2048, True)
