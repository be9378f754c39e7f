"""Episode log round trips, interop with the plain mcap reader, killed writers, bad files."""

from __future__ import annotations

import logging
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from kite_data import mcap_messages as mm
from kite_data import schema
from kite_data.mcap_reader import EpisodeReader, EpisodeReadError
from kite_data.mcap_writer import EpisodeWriter, WriterOptions, part_path
from kite_data.records import Instruction
from tests.kite_data.mcap_fixtures import (
    CAMERAS,
    DT,
    T0,
    ForeignWriter,
    calibrations,
    make_frame,
    make_meta,
    make_state,
    make_waypoint,
    write_episode,
)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0 ** 2 / mse)


# ---------------------------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------------------------


def test_round_trip_raw_every_record(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", n=6)
    assert path == tmp_path / "ep.mcap" and path.exists() and not part_path(path).exists()
    with EpisodeReader(path) as r:
        assert r.complete and r.warnings == []
        assert r.meta == make_meta(success=True, finished=True)
        for c in calibrations():
            got = r.calibrations[c.name]
            assert got.intrinsics == c.intrinsics
            np.testing.assert_allclose(got.T_world_camera.matrix(), c.T_world_camera.matrix(), atol=1e-12)
        frames = list(r.frames())
        assert [(f.camera, f.stamp_ns) for f in frames] == [
            (cam, T0 + k * DT) for k in range(6) for cam in CAMERAS]
        for f in frames:
            want = make_frame(f.camera, (f.stamp_ns - T0) // DT, f.stamp_ns)
            np.testing.assert_array_equal(f.rgb, want.rgb)  # raw rgb8 is lossless
            assert f.depth_m.dtype == np.float32
            np.testing.assert_array_equal(f.depth_m, mm.quantize_depth_mm(want.depth_m) * np.float32(1e-3))
            assert np.max(np.abs(f.depth_m - want.depth_m)) <= 0.0005 + 1e-6  # mm quantisation
            assert np.array_equal(f.depth_m == 0, want.depth_m == 0)
        states = list(r.robot_states())
        assert len(states) == 6
        for k, s in enumerate(states):
            want = make_state(k, T0 + k * DT)
            assert s.stamp_ns == want.stamp_ns and s.joint_names == want.joint_names
            np.testing.assert_array_equal(s.joint_positions, want.joint_positions)
            np.testing.assert_allclose(s.ee_pose.position, want.ee_pose.position)
            np.testing.assert_allclose(s.ee_pose.quat_xyzw, want.ee_pose.quat_xyzw)
            assert (s.gripper_width, s.gripper_closed) == (want.gripper_width, want.gripper_closed)
        [wp] = r.waypoints()
        want_wp = make_waypoint(0, T0 + 5 * DT)
        assert (wp.index, wp.step, wp.skill, wp.stamp_ns, wp.observation_ns, wp.target) == (
            0, 0, "pick", want_wp.stamp_ns, T0, "lemon")
        np.testing.assert_allclose(wp.pose.matrix(), want_wp.pose.matrix())
        assert r.instruction() == Instruction(T0, "pick up the lemon", ("pick",), "pick")


def test_jpeg_color_within_psnr_and_depth_still_lossless(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", n=3, options=WriterOptions(color_format="jpeg", jpeg_quality=90))
    raw_size = write_episode(tmp_path / "raw.mcap", n=3).stat().st_size
    assert path.stat().st_size < raw_size
    with EpisodeReader(path) as r:
        for f in r.frames():
            want = make_frame(f.camera, (f.stamp_ns - T0) // DT, f.stamp_ns)
            assert f.rgb.shape == want.rgb.shape and f.rgb.dtype == np.uint8
            assert psnr(f.rgb, want.rgb) > 32.0
            np.testing.assert_array_equal(f.depth_m, mm.quantize_depth_mm(want.depth_m) * np.float32(1e-3))


@given(arrays(np.float32, (4, 5), elements=st.floats(-1.0, 80.0, width=32) | st.sampled_from(
    [np.nan, np.inf, -np.inf, 0.0])))
def test_depth_quantisation_property(d):
    q = mm.quantize_depth_mm(d)
    assert q.dtype == np.uint16 and q.shape == d.shape
    ok = np.isfinite(d) & (d > 0) & (d < 65.5)
    assert np.all(np.abs(q[ok] * 1e-3 - d[ok].astype(np.float64)) <= 0.0005 + 1e-5)
    assert np.all(q[~np.isfinite(d) | (d <= 0)] == 0) and np.all(q[np.isfinite(d) & (d >= 65.6)] == 65535)


def test_depth_quantisation_rules():
    d = np.array([[0.0, -1.0, np.nan, np.inf], [0.0004, 0.0005, 1.2344, 70.0]], dtype=np.float32)
    np.testing.assert_array_equal(mm.quantize_depth_mm(d), [[0, 0, 0, 0], [0, 0, 1234, 65535]])


def test_topic_and_time_filters(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", n=6)
    with EpisodeReader(path) as r:
        assert {f.camera for f in r.frames("wrist")} == {"wrist"}
        assert r.frame_times("front") == [T0 + k * DT for k in range(6)]
        got = [f.stamp_ns for f in r.frames("front", start_ns=T0 + DT, end_ns=T0 + 3 * DT)]
        assert got == [T0 + DT, T0 + 2 * DT]  # [start, end)
        assert [s.stamp_ns for s in r.robot_states(start_ns=T0 + 4 * DT)] == [T0 + 4 * DT, T0 + 5 * DT]
        assert r.frame_at("wrist", T0 + 2 * DT).stamp_ns == T0 + 2 * DT
        assert r.frame_at("wrist", T0 + 2 * DT + DT // 3).stamp_ns == T0 + 2 * DT  # nearest
        assert r.frame_at("wrist", T0 + 10 * DT).stamp_ns == T0 + 5 * DT
        with pytest.raises(EpisodeReadError, match="unknown camera 'top'"):
            r.frame_times("top")


def test_plain_mcap_reader_sees_foxglove_schemas(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", n=2, options=WriterOptions(color_format="jpeg"))
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        by_topic = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding,
                               ch.message_encoding) for ch in summary.channels.values()}
        pb = lambda n: (n, "protobuf", "protobuf")  # noqa: E731
        js = lambda n: (n, "jsonschema", "json")  # noqa: E731
        want = {schema.TOPIC_TF: pb("foxglove.FrameTransforms"), schema.TOPIC_EE_POSE: pb("foxglove.PoseInFrame"),
                schema.TOPIC_JOINTS: js(schema.SCHEMA_JOINTS), schema.TOPIC_GRIPPER: js(schema.SCHEMA_GRIPPER),
                schema.TOPIC_WAYPOINTS: js(schema.SCHEMA_WAYPOINT),
                schema.TOPIC_INSTRUCTION: js(schema.SCHEMA_INSTRUCTION)}
        for cam in CAMERAS:
            want[schema.topic_color(cam)] = pb("foxglove.CompressedImage")
            want[schema.topic_depth(cam)] = pb("foxglove.RawImage")
            want[schema.topic_calibration(cam)] = pb("foxglove.CameraCalibration")
        assert by_topic == want
        seen = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=[schema.topic_depth("front"), schema.topic_color("front"),
                        schema.topic_calibration("front"), schema.TOPIC_TF]):
            seen.setdefault(channel.topic, (message, decoded))
        _, depth = seen[schema.topic_depth("front")]
        assert (depth.encoding, depth.width, depth.height, depth.step) == ("16UC1", 80, 60, 160)
        assert depth.frame_id == "camera/front" and len(depth.data) == 160 * 60
        assert seen[schema.topic_color("front")][1].format == "jpeg"
        msg, calib = seen[schema.topic_calibration("front")]
        intr = calibrations()[0].intrinsics
        assert msg.log_time == T0 and calib.distortion_model == "plumb_bob"
        assert (calib.width, calib.height) == (80, 60) and list(calib.D) == list(intr.distortion)
        np.testing.assert_array_equal(np.reshape(calib.K, (3, 3)), intr.K)
        np.testing.assert_array_equal(np.reshape(calib.R, (3, 3)), np.eye(3))
        np.testing.assert_array_equal(np.reshape(calib.P, (3, 4))[:, :3], intr.K)
        tf = seen[schema.TOPIC_TF][1]
        assert [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms] == [
            ("world", "camera/front"), ("world", "camera/wrist")]
        metas = [m for m in reader.iter_metadata() if m.name == schema.METADATA_EPISODE]
        assert [(m.metadata["finished"], m.metadata["success"]) for m in metas] == [("false", ""), ("true", "true")]
        assert set(schema.METADATA_KEYS) <= set(metas[-1].metadata)


def test_exception_inside_with_keeps_an_unfinished_part(tmp_path, caplog):
    path = tmp_path / "ep.mcap"
    with pytest.raises(RuntimeError, match="operator stop"):
        with EpisodeWriter(path, make_meta(), calibrations(), start_ns=T0) as w:
            w.write_frame(make_frame("front", 0, T0))
            raise RuntimeError("operator stop")
    assert not path.exists() and part_path(path).exists()
    with caplog.at_level(logging.WARNING), EpisodeReader(part_path(path)) as r:
        assert r.complete  # finalised with a summary, just not a finished demo
        assert not r.meta.finished and r.meta.success is None
        assert r.meta.extra["aborted"] == "RuntimeError: operator stop"
        assert [f.stamp_ns for f in r.frames("front")] == [T0]
    assert "finished=false" in caplog.text


def test_writer_rejects_inconsistent_inputs(tmp_path):
    with pytest.raises(ValueError, match="meta.cameras"):
        EpisodeWriter(tmp_path / "a.mcap", make_meta(), calibrations()[:1], start_ns=T0)
    with pytest.raises(ValueError, match="shadow"):
        EpisodeWriter(tmp_path / "b.mcap", make_meta(extra={"seed": "1"}), calibrations(), start_ns=T0)
    assert not list(tmp_path.iterdir())  # nothing created for a rejected episode
    with EpisodeWriter(tmp_path / "c.mcap", make_meta(), calibrations(), start_ns=T0) as w:
        bad = make_state(0, T0)
        with pytest.raises(ValueError, match="/robot/joints at 1000000000: non-finite"):
            w.write_robot_state(type(bad)(T0, np.full(9, np.nan), bad.ee_pose, 0.04, False))
        assert w.messages_written == len(CAMERAS) + 1  # calibrations + /tf only: nothing of the bad state
        with pytest.raises(ValueError, match="frame is 40x30"):
            w.write_frame(make_frame("front", 0, T0, w=40, h=30))
        with pytest.raises(ValueError, match="unknown camera 'top'"):
            w.write_frame(make_frame("top", 0, T0))
        w.close(success=False)
    with EpisodeReader(tmp_path / "c.mcap") as r:
        assert r.meta.success is False and r.meta.finished
    with pytest.raises(FileExistsError, match=r"c\.mcap exists"):
        EpisodeWriter(tmp_path / "c.mcap", make_meta(), calibrations(), start_ns=T0, overwrite=False)


# ---------------------------------------------------------------------------------------------
# Killed writer
# ---------------------------------------------------------------------------------------------

_CHILD = textwrap.dedent("""
    import sys, time
    from kite_data.mcap_writer import EpisodeWriter, WriterOptions
    from tests.kite_data.mcap_fixtures import CAMERAS, DT, T0, calibrations, make_frame, make_meta, make_state
    w = EpisodeWriter(sys.argv[1], make_meta(), calibrations(), WriterOptions(flush_interval_s=0.05), start_ns=T0)
    k = 0
    while True:
        t = T0 + k * DT
        for cam in CAMERAS:
            w.write_frame(make_frame(cam, k, t))
        w.write_robot_state(make_state(k, t))
        if k == 4:
            w.flush()
            print("flushed", flush=True)
        k += 1
        time.sleep(0.02)
""")


def test_killed_writer_leaves_a_readable_part(tmp_path, caplog):
    path = tmp_path / "killed.mcap"
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], cwd=root, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(root)}, text=True)
    try:
        assert proc.stdout.readline().strip() == "flushed"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert not path.exists() and part_path(path).exists()
    with caplog.at_level(logging.WARNING), EpisodeReader(part_path(path)) as r:
        assert not r.complete and r.warnings
        assert r.meta.finished is False and r.meta.success is None and r.meta.episode_id == "ep-0001"
        assert set(r.calibrations) == set(CAMERAS)
        assert r.calibrations["wrist"].intrinsics == calibrations()[1].intrinsics
        frames = list(r.frames("front"))
        assert len(frames) >= 5  # everything up to the explicit flush survived
        assert [f.stamp_ns for f in frames] == [T0 + k * DT for k in range(len(frames))]
        for f in frames:
            np.testing.assert_array_equal(f.depth_m, mm.quantize_depth_mm(
                make_frame("front", (f.stamp_ns - T0) // DT, 0).depth_m) * np.float32(1e-3))
        assert len(list(r.robot_states())) >= 5
        assert r.frame_at("front", T0 + 4 * DT).stamp_ns == T0 + 4 * DT
    assert "no footer/summary" in caplog.text


# ---------------------------------------------------------------------------------------------
# Bad inputs
# ---------------------------------------------------------------------------------------------


def test_not_an_mcap(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello, I am not a log")
    with pytest.raises(EpisodeReadError, match=r"notes\.mcap.*not an MCAP"):
        EpisodeReader(p)
    with pytest.raises(EpisodeReadError, match="no such file"):
        EpisodeReader(tmp_path / "missing.mcap")


def test_truncated_file(tmp_path):
    small_chunks = WriterOptions(color_format="raw", chunk_size=16_000)  # ~1 frame pair per chunk
    src = write_episode(tmp_path / "ep.mcap", n=6, options=small_chunks).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src[: len(src) // 2])  # lost its tail: salvaged, with a warning
    with EpisodeReader(cut) as r:
        assert not r.complete and any("truncated record" in w for w in r.warnings)
        n = len(r.frame_times("front"))
        assert 0 < n < 6 and len(list(r.frames("front"))) == n
    cut.write_bytes(src[:5])
    with pytest.raises(EpisodeReadError, match=r"cut\.mcap: not an MCAP file \(5 bytes: empty or cut"):
        EpisodeReader(cut)
    cut.write_bytes(src[:40])  # only the header: nothing to salvage
    with pytest.raises(EpisodeReadError, match=r"cut\.mcap.*no 'kite.episode' metadata"):
        EpisodeReader(cut)


def test_corrupt_chunk_is_reported(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", n=6, options=WriterOptions(color_format="raw", chunk_size=16_000))
    src = path.read_bytes()
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes

    def corrupt(ci) -> None:
        data = bytearray(src)
        mid = ci.chunk_start_offset + ci.chunk_length // 2
        data[mid:mid + 64] = bytes(64)
        path.write_bytes(bytes(data))

    mid = chunks[len(chunks) // 2]
    corrupt(mid)  # a chunk of mid-episode frames: opening works, reading them fails
    with EpisodeReader(path) as r:
        with pytest.raises(EpisodeReadError, match=rf"ep\.mcap: corrupt chunk at byte {mid.chunk_start_offset}"):
            list(r.frames())
    corrupt(chunks[-1])  # the chunk holding the waypoint mark: opening fails
    with pytest.raises(EpisodeReadError, match=rf"corrupt chunk at byte {chunks[-1].chunk_start_offset}"):
        EpisodeReader(path)


def _foreign(path: Path, **kw) -> ForeignWriter:
    fw = ForeignWriter(path)
    fw.meta(make_meta(**kw))
    return fw


def test_missing_calibration(tmp_path):
    p = tmp_path / "nocal.mcap"
    fw = _foreign(p)
    fw.static(skip_calibration=("wrist",))
    fw.frames()
    fw.close()
    with pytest.raises(EpisodeReadError, match=r"nocal\.mcap: camera 'wrist'.*/cameras/wrist/calibration"):
        EpisodeReader(p)


def test_no_metadata_and_bad_metadata_value(tmp_path):
    p = tmp_path / "nometa.mcap"
    fw = ForeignWriter(p)
    fw.static()
    fw.close()
    with pytest.raises(EpisodeReadError, match="no 'kite.episode' metadata"):
        EpisodeReader(p)
    p = tmp_path / "badseed.mcap"
    fw = ForeignWriter(p)
    fw.meta({**mm.meta_to_dict(make_meta()), "seed": "seven"})
    fw.close()
    with pytest.raises(EpisodeReadError, match=r"badseed\.mcap: metadata kite.episode.seed='seven'"):
        EpisodeReader(p)
    p = tmp_path / "future.mcap"
    fw = _foreign(p, schema_version="2.0.0")
    fw.static()
    fw.close()
    with pytest.raises(EpisodeReadError, match=r"future\.mcap: kite.episode.schema_version='2.0.0'"):
        EpisodeReader(p)


def test_nan_poses(tmp_path):
    nan_pose = mm.PbPoseInFrame(frame_id="world", pose={"position": {"x": float("nan")}, "orientation": {"w": 1.0}})
    p = tmp_path / "nan_ee.mcap"
    fw = _foreign(p)
    fw.static()
    fw.pb(schema.TOPIC_EE_POSE, nan_pose, T0 + 3)
    fw.json(schema.TOPIC_JOINTS, schema.SCHEMA_JOINTS, mm.joints_to_json(T0 + 3, np.zeros(9), ()), T0 + 3)
    fw.close()
    with EpisodeReader(p) as r:  # states are decoded lazily; the error names topic and time
        with pytest.raises(EpisodeReadError, match=rf"nan_ee\.mcap: /robot/ee_pose at log time {T0 + 3}: non-finite"):
            list(r.robot_states())

    p = tmp_path / "nan_wp.mcap"
    fw = _foreign(p)
    fw.static()
    bad = mm.waypoint_to_json(make_waypoint(0, T0 + 9)).replace(b'"position":[0.5,', b'"position":[NaN,')
    fw.json(schema.TOPIC_WAYPOINTS, schema.SCHEMA_WAYPOINT, bad, T0 + 9)
    fw.close()
    with pytest.raises(EpisodeReadError, match=rf"/kite/waypoints at log time {T0 + 9}: non-finite"):
        EpisodeReader(p)

    p = tmp_path / "nan_tf.mcap"
    fw = _foreign(p)
    for c in calibrations():
        fw.pb(schema.topic_calibration(c.name), mm.calibration_to_pb(c.intrinsics, T0, ""), T0)
    tf = mm.pose_to_frame_transform(calibrations()[0].T_world_camera, T0, "world", "camera/front")
    tf.rotation.w = float("inf")
    fw.pb(schema.TOPIC_TF, mm.PbFrameTransforms(transforms=[tf]), T0)
    fw.close()
    with pytest.raises(EpisodeReadError, match=rf"/tf at log time {T0} \(camera/front\): non-finite"):
        EpisodeReader(p)


def test_wrong_depth_encoding(tmp_path):
    p = tmp_path / "float_depth.mcap"
    fw = _foreign(p, cameras=("front",), grounding_camera="front")
    fw.static(cams=("front",))
    f = make_frame("front", 0, T0)
    fw.pb(schema.topic_color("front"), mm.encode_color(f.rgb, T0, "", "jpeg"), T0)
    fw.pb(schema.topic_depth("front"), mm.PbRawImage(width=80, height=60, encoding="32FC1", step=320,
                                                     data=f.depth_m.tobytes()), T0)
    fw.close()
    with pytest.raises(EpisodeReadError, match=rf"/cameras/front/depth at log time {T0}: depth encoding '32FC1'"):
        EpisodeReader(p)

    p = tmp_path / "png_depth.mcap"
    fw = _foreign(p, cameras=("front",), grounding_camera="front")
    fw.static(cams=("front",))
    fw.pb(schema.topic_depth("front"), mm.PbCompressedImage(format="png", data=b"x"), T0)
    fw.close()
    with pytest.raises(EpisodeReadError, match=r"/cameras/front/depth has schema 'foxglove.CompressedImage'"):
        EpisodeReader(p)


def test_meta_dict_round_trip():
    for success in (True, False, None):
        m = make_meta(success=success, finished=success is not None)
        assert mm.meta_from_dict(mm.meta_to_dict(m)) == m
    with pytest.raises(mm.MessageFormatError, match="success='maybe'"):
        mm.meta_from_dict({**mm.meta_to_dict(make_meta()), "success": "maybe"})


def test_bench_record_runs_and_reads_back(tmp_path):
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, str(root / "bench" / "bench_record.py"), "--seconds", "0.2",
                          "--unique-frames", "1", "--configs", "kite-jpeg-zstd,baseline-png", "--out", str(tmp_path)],
                         cwd=root, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(root)})
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines()
            if line.startswith(("kite-", "baseline-"))}
    assert set(rows) == {"kite-jpeg-zstd", "baseline-png"}
    assert rows["kite-jpeg-zstd"][-3] == rows["baseline-png"][-3] == "6"  # triplets read back
    assert float(rows["baseline-png"][-1].rstrip("x")) == 1.0
    with EpisodeReader(tmp_path / "kite-jpeg-zstd.mcap") as r:
        assert r.meta.finished and len(r.frame_times("left")) == 6
