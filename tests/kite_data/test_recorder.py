"""EpisodeRecorder: rate limiting on a fake clock, observations and waypoint marks, drops.

The camera here is a synthetic stand-in for hardware (deterministic textured frames); the
files are real MCAP episodes read back with EpisodeReader.
"""

from __future__ import annotations

import numpy as np
import pytest

from kite_data.mcap_reader import EpisodeReader
from kite_data.mcap_writer import WriterOptions, part_path
from kite_data.recorder import CameraSource, EpisodeRecorder, StateSource
from kite_data.records import Instruction, Pose
from tests.kite_data.mcap_fixtures import CAMERAS, T0, calibrations, make_frame, make_meta, make_state

MS = 1_000_000


class FakeClock:
    def __init__(self, t: int = T0) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


class SyntheticCamera:
    """Stand-in for an RGB-D camera: frames from mcap_fixtures, stamped with the clock."""

    def __init__(self, calib, clock: FakeClock, fail_at: set[int] = frozenset()) -> None:
        self.name = calib.name
        self._calib = calib
        self._clock = clock
        self.captures = 0
        self.fail_at = set(fail_at)

    def calibration(self):
        return self._calib

    def capture(self):
        k = self.captures
        self.captures += 1
        if k in self.fail_at:
            raise TimeoutError(f"{self.name}: no frame within 100 ms")
        return make_frame(self.name, k, self._clock())


class FakeRobotClock:
    def __init__(self, clock: FakeClock) -> None:
        self._clock = clock

    def now_ns(self) -> int:
        return self._clock()

    def state(self):
        return make_state(0, self._clock())


def _recorder(tmp_path, clock, cams=None, **kw):
    cams = cams or [SyntheticCamera(c, clock) for c in calibrations()]
    return EpisodeRecorder(tmp_path / "rec.mcap", make_meta(), cams, clock,
                           options=WriterOptions(color_format="raw"), **kw), cams


def test_sources_satisfy_the_protocols():
    clock = FakeClock()
    assert isinstance(SyntheticCamera(calibrations()[0], clock), CameraSource)
    assert isinstance(FakeRobotClock(clock), StateSource)


def test_rate_limits_state_and_streams(tmp_path):
    clock = FakeClock()
    rec, cams = _recorder(tmp_path, clock, stream_rate_hz=2.0, state_rate_hz=30.0)
    with rec:
        for i in range(2000):  # 2 s of a 1 kHz control loop
            clock.t = T0 + i * MS
            rec.on_tick(make_state(i % 10, clock.t))
        stats = rec.stats
        path = rec.finish(success=True)
    assert stats.frames == {"front": 4, "wrist": 4} and stats.dropped == 0
    assert [c.captures for c in cams] == [4, 4]
    with EpisodeReader(path) as r:
        want = [T0 + k * 500 * MS for k in range(4)]
        assert r.frame_times("front") == want and r.frame_times("wrist") == want
        times = np.array([s.stamp_ns for s in r.robot_states()])
    assert len(times) == stats.states
    gaps = np.diff(times)
    period = 1e9 / 30
    # each logged state is the first tick at least one period after the previous one
    assert times[0] == T0 and np.all(gaps >= period - 1) and np.all(gaps < period + MS)
    assert 58 <= len(times) <= 61


def test_observation_and_waypoint_frames_share_one_stamp(tmp_path):
    clock = FakeClock()
    rec, _ = _recorder(tmp_path, clock, stream_rate_hz=0)  # no periodic stream
    with rec:
        rec.log_instruction(Instruction(clock(), "pick up the lemon", ("pick",), "pick"))
        obs = rec.capture_observation()
        clock.t += 700 * MS
        rec.on_tick(make_state(1, clock()))
        clock.t += 300 * MS
        pose = Pose(np.array([0.5, 0.0, 0.1]), np.array([1.0, 0.0, 0.0, 0.0]))
        mark = rec.mark_waypoint(index=0, step=0, skill="pick", pose=pose, gripper_width=0.01,
                                 gripper_closed=True, observation_ns=obs, target="lemon")
        path = rec.finish(success=True)
    assert obs == T0 and mark.stamp_ns == T0 + 1000 * MS and mark.observation_ns == obs
    with EpisodeReader(path) as r:
        assert r.frame_times("front") == [obs, mark.stamp_ns] == r.frame_times("wrist")
        [wp] = r.waypoints()
        assert wp.observation_ns == obs and wp.stamp_ns == mark.stamp_ns and wp.target == "lemon"
        for cam in CAMERAS:
            f = r.frame_at(cam, wp.observation_ns)
            assert f.stamp_ns == obs
            np.testing.assert_array_equal(f.rgb, make_frame(cam, 0, obs).rgb)
        assert r.instruction().text == "pick up the lemon"
        assert [s.stamp_ns for s in r.robot_states()] == [T0 + 700 * MS]


def test_observation_at_an_unchanged_clock_reuses_the_stream_frames(tmp_path):
    clock = FakeClock()
    rec, cams = _recorder(tmp_path, clock, stream_rate_hz=2.0)
    with rec:
        rec.on_tick(make_state(0, clock()))  # stream capture at T0
        assert rec.capture_observation() == T0  # sim clock has not moved: same frames
        assert [c.captures for c in cams] == [1, 1]
        clock.t += MS
        assert rec.capture_observation() == T0 + MS
        assert [c.captures for c in cams] == [2, 2]
        path = rec.finish(success=True)
    with EpisodeReader(path) as r:
        assert len(list(r.frames("front"))) == 2


def test_stream_failures_and_late_ticks_count_as_drops(tmp_path):
    clock = FakeClock()
    calib = calibrations()
    cams = [SyntheticCamera(calib[0], clock, fail_at={1}), SyntheticCamera(calib[1], clock)]
    rec, _ = _recorder(tmp_path, clock, cams=cams, stream_rate_hz=10.0)
    with rec:
        # 550: ticks stalled; of the frames due at 300/400/500 ms only one is taken (late)
        for t_ms in (0, 100, 200, 550):
            clock.t = T0 + t_ms * MS
            rec.on_tick(make_state(0, clock.t))
        s = rec.stats
        assert s.frames == {"front": 3, "wrist": 4}
        assert s.dropped == 1 + 2
        cams[0].fail_at = {cams[0].captures}
        clock.t += MS
        with pytest.raises(TimeoutError):  # an observation the dataset needs must not be skipped
            rec.capture_observation()
        path = rec.finish(success=False)
    assert rec.stats.bytes == path.stat().st_size > 0 and rec.stats.write_s > 0
    with EpisodeReader(path) as r:
        assert r.frame_times("front") == [T0, T0 + 200 * MS, T0 + 550 * MS]
        assert r.meta.success is False


def test_exception_aborts_and_keeps_part(tmp_path):
    clock = FakeClock()
    rec, _ = _recorder(tmp_path, clock)
    with pytest.raises(KeyboardInterrupt):
        with rec:
            rec.capture_observation()
            raise KeyboardInterrupt
    assert not (tmp_path / "rec.mcap").exists()
    with EpisodeReader(part_path(tmp_path / "rec.mcap")) as r:
        assert not r.meta.finished and r.meta.extra["aborted"].startswith("KeyboardInterrupt")
        assert len(r.frame_times("front")) == 1


def test_camera_set_must_match_meta(tmp_path):
    clock = FakeClock()
    cams = [SyntheticCamera(calibrations()[0], clock)]
    with pytest.raises(ValueError, match="meta.cameras"):
        EpisodeRecorder(tmp_path / "x.mcap", make_meta(), cams, clock)
    with pytest.raises(ValueError, match="rates must be positive"):
        EpisodeRecorder(tmp_path / "x.mcap", make_meta(), cams, clock, state_rate_hz=0)
