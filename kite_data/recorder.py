"""The recording loop over any pose/RGB-D source, sim or real.

:class:`EpisodeRecorder` wraps an :class:`~kite_data.mcap_writer.EpisodeWriter`. The robot's
control loop calls :meth:`EpisodeRecorder.on_tick` with each state; the recorder logs the
state at most ``state_rate_hz`` and captures every camera whenever ``1 / stream_rate_hz`` has
passed on ``clock``. Observations the datasets need (the episode start, each waypoint mark)
are captured explicitly with :meth:`capture_observation` / :meth:`mark_waypoint`.

All cameras of one capture are logged at one log time, the observation stamp taken from
``clock`` before the first capture, so ``WaypointMark.observation_ns`` finds every camera's
frame exactly; each image's header timestamp keeps the camera's own ``stamp_ns``.

kite_data must not import ``robot``, so the sources are structural protocols here; the sim
and real backends of ``robot.protocols.Camera`` / ``Robot`` satisfy them as they are.

Usage::

    rec = EpisodeRecorder(path, meta, cameras, robot.now_ns)
    with rec:
        rec.log_instruction(instr)
        obs = rec.capture_observation()
        robot.set_tick_callback(rec.on_tick)
        ...  # the demonstrator moves
        rec.mark_waypoint(index=0, step=0, skill="pick", pose=..., gripper_width=...,
                          gripper_closed=True, observation_ns=obs)
        path = rec.finish(success=True)
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Protocol, Sequence, runtime_checkable

from kite_data.mcap_writer import EpisodeWriter, WriterOptions
from kite_data.records import (
    CameraCalibration,
    EpisodeMeta,
    Instruction,
    Pose,
    RGBDFrame,
    RobotState,
    WaypointMark,
)

log = logging.getLogger(__name__)


@runtime_checkable
class CameraSource(Protocol):
    """A calibrated RGB-D camera (``robot.protocols.Camera`` satisfies it)."""

    name: str

    def calibration(self) -> CameraCalibration: ...

    def capture(self) -> RGBDFrame: ...


@runtime_checkable
class StateSource(Protocol):
    """A clock plus proprioception (``robot.protocols.Robot`` satisfies it); pass
    ``source.now_ns`` as the recorder's clock and feed ``source.state()`` to ``on_tick``."""

    def now_ns(self) -> int: ...

    def state(self) -> RobotState: ...


@dataclass
class RecordStats:
    """What a recorder wrote so far.

    frames: frames written per camera; states: robot states written; dropped: camera captures
    that failed or stream frames skipped because ticks came later than the stream period;
    write_s / capture_s: wall time spent in the writer / in camera capture; bytes: file size.
    """

    frames: dict[str, int] = field(default_factory=dict)
    states: int = 0
    waypoints: int = 0
    dropped: int = 0
    write_s: float = 0.0
    capture_s: float = 0.0
    bytes: int = 0


class EpisodeRecorder:
    """Records one episode from ``cameras`` stamped with ``clock`` (ns). Context manager: an
    exception inside ``with`` aborts the episode (see :class:`EpisodeWriter`)."""

    def __init__(self, path: str | Path, meta: EpisodeMeta, cameras: Sequence[CameraSource],
                 clock: Callable[[], int], *, stream_rate_hz: float = 2.0,
                 state_rate_hz: float = 30.0, options: WriterOptions = WriterOptions()) -> None:
        if stream_rate_hz < 0 or state_rate_hz <= 0:
            raise ValueError(f"rates must be positive: stream_rate_hz={stream_rate_hz}, "
                             f"state_rate_hz={state_rate_hz}")
        names = [c.name for c in cameras]
        if sorted(names) != sorted(meta.cameras):
            raise ValueError(f"{path}: cameras {names} != meta.cameras {list(meta.cameras)}")
        self.cameras = list(cameras)
        self.clock = clock
        # stream_rate_hz = 0 disables the periodic stream (observations only).
        self._stream_period = int(1e9 / stream_rate_hz) if stream_rate_hz > 0 else None
        self._state_period = int(1e9 / state_rate_hz)
        self._last_stream: int | None = None
        self._last_state: int | None = None
        self._last_complete: int | None = None  # stamp of the last capture with every camera
        self._stats = RecordStats(frames={n: 0 for n in names})
        self.writer = EpisodeWriter(path, meta, [c.calibration() for c in self.cameras], options,
                                    start_ns=int(clock()))

    # -- logging ----------------------------------------------------------------------------

    def _timed_write(self, fn, *args, **kw) -> None:
        t0 = time.perf_counter()
        fn(*args, **kw)
        self._stats.write_s += time.perf_counter() - t0

    def _capture_all(self, *, tolerate_failures: bool) -> int:
        stamp = int(self.clock())
        if stamp == self._last_complete:
            # The clock has not moved since a capture that got every camera (a sim paused
            # between a stream tick and an observation): those frames are this observation.
            return stamp
        ok = True
        for cam in self.cameras:
            t0 = time.perf_counter()
            try:
                frame = cam.capture()
            except Exception:
                if not tolerate_failures:
                    raise
                # A stream frame lost to a flaky camera must not end the episode.
                log.warning("camera %r: capture failed at %d; frame dropped", cam.name, stamp, exc_info=True)
                self._stats.dropped += 1
                ok = False
                continue
            finally:
                self._stats.capture_s += time.perf_counter() - t0
            if frame.camera != cam.name:
                frame = replace(frame, camera=cam.name)
            self._timed_write(self.writer.write_frame, frame, log_time_ns=stamp)
            self._stats.frames[cam.name] += 1
        self._last_stream = stamp
        self._last_complete = stamp if ok else None
        return stamp

    def on_tick(self, state: RobotState) -> None:
        """Call from the control loop with every state; rate-limits state and stream logging."""
        t = int(state.stamp_ns)
        if self._last_state is None or t - self._last_state >= self._state_period:
            self._timed_write(self.writer.write_robot_state, state)
            self._stats.states += 1
            self._last_state = t
        if self._stream_period is None:
            return
        now = int(self.clock())
        if self._last_stream is None or now - self._last_stream >= self._stream_period:
            if self._last_stream is not None:
                # Ticks further apart than the stream period: those frames were never taken.
                self._stats.dropped += max(0, (now - self._last_stream) // self._stream_period - 1)
            self._capture_all(tolerate_failures=True)

    def log_state(self, state: RobotState) -> None:
        """Log one state now, bypassing the rate limit (e.g. the state at a waypoint)."""
        self._timed_write(self.writer.write_robot_state, state)
        self._stats.states += 1
        self._last_state = int(state.stamp_ns)

    def capture_observation(self) -> int:
        """Capture every camera now and log the frames; returns their common log time."""
        return self._capture_all(tolerate_failures=False)

    def mark_waypoint(self, *, index: int, step: int, skill: str, pose: Pose, gripper_width: float,
                      gripper_closed: bool, observation_ns: int, target: str = "") -> WaypointMark:
        """Log a waypoint mark, stamped when its frames are captured (every camera, at the mark)."""
        stamp = self._capture_all(tolerate_failures=False)
        mark = WaypointMark(index=index, step=step, skill=skill, stamp_ns=stamp, pose=pose,
                            gripper_width=float(gripper_width), gripper_closed=bool(gripper_closed),
                            observation_ns=int(observation_ns), target=target)
        self._timed_write(self.writer.write_waypoint, mark)
        self._stats.waypoints += 1
        return mark

    def log_instruction(self, instr: Instruction) -> None:
        self._timed_write(self.writer.write_instruction, instr)

    # -- closing ----------------------------------------------------------------------------

    def finish(self, success: bool) -> Path:
        """Close the episode (finished=true, success) and return the final ``.mcap`` path."""
        path = self.writer.close(success=success)
        s = self.stats
        log.info("recorded %s: frames %s, %d states, %d waypoints, %d dropped, %.2f s writing",
                 path, s.frames, s.states, s.waypoints, s.dropped, s.write_s)
        return path

    @property
    def stats(self) -> RecordStats:
        s = replace(self._stats, frames=dict(self._stats.frames))
        p = self.writer.path if self.writer.closed and self.writer.path.exists() else self.writer.part
        s.bytes = p.stat().st_size if p.exists() else 0
        return s

    def __enter__(self) -> "EpisodeRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.writer.__exit__(exc_type, exc, tb)
