"""One PyBullet physics world: its own DIRECT client, a deterministic sim clock, tick callbacks.

Every call goes through ``self.p`` (a :class:`pybullet_utils.bullet_client.BulletClient`), never
the module-level ``pybullet`` functions, so several worlds (and the IK shadow clients) can live
in one process without talking to each other's physics (notes/sim_pybullet.md pitfall 1).

Determinism: the same construction calls, in the same order, give bit-identical states and
images (``deterministicOverlappingPairs=1``, fixed timestep, no wall-clock anywhere).

Frames: the PyBullet world frame is our world frame (z up, metres); the table top is at
z = 0.625 and the Panda base stands on it (see :mod:`robot.sim.panda`).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Iterator, Sequence

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from kite_data.records import Pose

log = logging.getLogger(__name__)

#: Sim time 0 maps to this log time (ns), so stamps are positive and identical across runs.
EPOCH_NS = 1_000_000_000

# The EGL plugin keeps process-wide state: with two EGL clients alive, removing bodies in one
# corrupts the other's renders, and unloading it in one (disconnect) segfaults the other's next
# render (measured). So at most one EGL world lives per process; others use TinyRenderer.
_live_egl_worlds: set[int] = set()


@dataclass(frozen=True)
class SimConfig:
    """Physics and clock settings.

    timestep: physics step in seconds; solver_iterations: constraint solver iterations per step;
    use_egl: try the EGL renderer plugin (works on Mesa llvmpipe without a GPU), else fall back
    to TinyRenderer; control_rate_hz: rate (in sim time) at which tick callbacks fire;
    gravity: z acceleration m/s^2; load_plane: add the floor plane at z = 0.
    """

    timestep: float = 1.0 / 240.0
    solver_iterations: int = 50
    use_egl: bool = True
    control_rate_hz: float = 30.0
    gravity: float = -9.81
    load_plane: bool = True

    def __post_init__(self) -> None:
        if not (0 < self.timestep <= 0.05):
            raise ValueError(f"SimConfig.timestep must be in (0, 0.05] s, got {self.timestep}")
        if self.control_rate_hz <= 0 or self.control_rate_hz > 1.0 / self.timestep:
            raise ValueError(f"SimConfig.control_rate_hz must be in (0, 1/timestep], got "
                             f"{self.control_rate_hz}")
        if self.solver_iterations < 1:
            raise ValueError(f"SimConfig.solver_iterations must be >= 1, got {self.solver_iterations}")


@contextlib.contextmanager
def quiet_c_output(fds: tuple[int, ...] = (1, 2)) -> Iterator[None]:
    """Silence C-level writes to stdout/stderr (the EGL plugin chatters on load and first
    render); library code must not print. Python-level streams are flushed first."""
    saved: list[tuple[int, int]] = []
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(devnull.fileno(), fd)
                except OSError:
                    pass
            yield
    finally:
        for fd, dup in saved:
            os.dup2(dup, fd)
            os.close(dup)


def _egl_plugin_path() -> str | None:
    import importlib.util

    spec = importlib.util.find_spec("eglRenderer")
    return spec.origin if spec is not None and spec.origin else None


class SimWorld:
    """A PyBullet world in DIRECT mode with a sim clock; use as a context manager.

    Attributes: ``p`` / ``client`` (the BulletClient), ``renderer`` ("egl" or "tiny"),
    ``config``, ``plane_id`` (floor body id or -1).
    """

    def __init__(self, config: SimConfig = SimConfig()) -> None:
        self.config = config
        with quiet_c_output((1,)):  # connect prints "argv[0]="
            self.p: BulletClient = BulletClient(connection_mode=pybullet.DIRECT)
        cid = self.p._client
        if cid < 0:
            raise RuntimeError("pybullet.connect(DIRECT) failed: no physics client")
        self.client = self.p
        self._closed = False
        self._tmpdir = tempfile.mkdtemp(prefix="kite_sim_")
        self._n_urdf = 0
        self._steps = 0
        self._tick_index = 0
        self._callbacks: list[Callable[[], None]] = []
        self._close_callbacks: list[Callable[[], None]] = []
        # Exact rationals so the clock never drifts (1/240 s is not a whole number of ns).
        self._dt = Fraction(config.timestep).limit_denominator(1_000_000)
        self._tick_period = 1 / Fraction(config.control_rate_hz).limit_denominator(1_000_000)
        self._egl_plugin = -1
        self.renderer = "tiny"
        if config.use_egl and _live_egl_worlds:
            log.warning("another SimWorld in this process already uses EGL; this one renders "
                        "with TinyRenderer (EGL clients corrupt each other)")
        elif config.use_egl:
            # Must happen before any body exists: earlier bodies are invisible to EGL.
            path = _egl_plugin_path()
            if path is not None:
                with quiet_c_output():
                    self._egl_plugin = self.p.loadPlugin(path, "_eglRendererPlugin")
            if self._egl_plugin >= 0:
                self.renderer = "egl"
                _live_egl_worlds.add(id(self))
            else:
                log.warning("EGL renderer plugin unavailable (path=%s); using TinyRenderer", path)
        self.p.setPhysicsEngineParameter(fixedTimeStep=config.timestep,
                                         numSolverIterations=config.solver_iterations,
                                         deterministicOverlappingPairs=1)
        self.p.setGravity(0, 0, config.gravity)
        self.p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.plane_id = self.p.loadURDF("plane.urdf") if config.load_plane else -1
        log.debug("SimWorld client %d renderer %s", cid, self.renderer)

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect and delete the temp dir; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._callbacks.clear()
        for cb in reversed(self._close_callbacks):
            try:
                cb()
            except Exception:  # closing must finish whatever one owner's cleanup does
                log.exception("SimWorld close callback %r failed", cb)
        self._close_callbacks.clear()
        try:
            with quiet_c_output():
                self.p.disconnect()
        finally:
            _live_egl_worlds.discard(id(self))
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __del__(self) -> None:  # a forgotten world must not leak a client
        try:
            self.close()
        except Exception:
            pass

    def add_close_callback(self, cb: Callable[[], None]) -> None:
        """Run ``cb()`` when the world closes (e.g. to disconnect a helper client)."""
        self._close_callbacks.append(cb)

    @property
    def closed(self) -> bool:
        return self._closed

    # -- clock -------------------------------------------------------------------------------
    @property
    def timestep(self) -> float:
        return self.config.timestep

    @property
    def steps(self) -> int:
        """Physics steps taken since construction."""
        return self._steps

    def sim_time(self) -> float:
        """Seconds of sim time since construction."""
        return float(self._steps * self._dt)

    def now_ns(self) -> int:
        """Sim time as integer ns, offset by :data:`EPOCH_NS`; deterministic."""
        return EPOCH_NS + int(self._steps * self._dt * 1_000_000_000)

    def add_tick_callback(self, cb: Callable[[], None]) -> None:
        """Call ``cb()`` each time sim time crosses a multiple of 1/control_rate_hz."""
        if cb not in self._callbacks:
            self._callbacks.append(cb)

    def remove_tick_callback(self, cb: Callable[[], None]) -> None:
        if cb in self._callbacks:
            self._callbacks.remove(cb)

    def step(self, n: int = 1) -> None:
        """Advance physics by ``n`` steps, firing tick callbacks at the control rate."""
        if self._closed:
            raise RuntimeError("SimWorld.step on a closed world")
        for _ in range(int(n)):
            self.p.stepSimulation()
            self._steps += 1
            tick = int(self._steps * self._dt / self._tick_period)
            if tick > self._tick_index:
                self._tick_index = tick
                for cb in list(self._callbacks):
                    cb()

    # -- bodies ------------------------------------------------------------------------------
    def load_urdf_text(self, urdf: str, base_position: Sequence[float] = (0.0, 0.0, 0.0),
                       base_quat_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0), *,
                       fixed: bool = False, scale: float = 1.0, flags: int = 0,
                       name: str = "body") -> int:
        """Write URDF text into the world's temp dir and load it; returns the body id."""
        self._n_urdf += 1
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:40]
        path = os.path.join(self._tmpdir, f"{self._n_urdf:04d}_{safe}.urdf")
        with open(path, "w", encoding="utf-8") as f:
            f.write(urdf)
        try:
            body = self.p.loadURDF(path, list(map(float, base_position)),
                                   list(map(float, base_quat_xyzw)), useFixedBase=bool(fixed),
                                   globalScaling=float(scale), flags=int(flags))
        except pybullet.error as e:
            raise ValueError(f"pybullet could not load URDF {path} (name={name!r}): {e}") from e
        if body < 0:
            raise ValueError(f"pybullet could not load URDF {path} (name={name!r})")
        return body

    def base_pose(self, body: int) -> Pose:
        """World pose of the body's base *link frame* (URDF origin), not its centre of mass."""
        pos, orn = self.p.getBasePositionAndOrientation(body)
        info = self.p.getDynamicsInfo(body, -1)
        inv_pos, inv_orn = self.p.invertTransform(info[3], info[4])
        pos, orn = self.p.multiplyTransforms(pos, orn, inv_pos, inv_orn)
        return Pose(np.array(pos), np.array(orn))

    def set_base_pose(self, body: int, pose: Pose) -> None:
        """Teleport a body so its base link frame is at ``pose`` (inverse of :meth:`base_pose`)."""
        info = self.p.getDynamicsInfo(body, -1)
        pos, orn = self.p.multiplyTransforms(pose.position.tolist(), pose.quat_xyzw.tolist(),
                                             info[3], info[4])
        self.p.resetBasePositionAndOrientation(body, pos, orn)

    def link_pose(self, body: int, link: int) -> Pose:
        """World pose of a link frame (``link = -1`` is the base link frame)."""
        if link == -1:
            return self.base_pose(body)
        st = self.p.getLinkState(body, link, computeForwardKinematics=1)
        return Pose(np.array(st[4]), np.array(st[5]))

    def aabb(self, body: int, link: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """(min (3,), max (3,)) world AABB of a link's collision shapes."""
        lo, hi = self.p.getAABB(body, link)
        return np.array(lo), np.array(hi)

    def body_ids(self) -> list[int]:
        return [self.p.getBodyUniqueId(i) for i in range(self.p.getNumBodies())]

    def state_digest(self) -> str:
        """SHA-256 over every body's base pose/velocity and joint states (for determinism checks)."""
        h = hashlib.sha256()
        for b in self.body_ids():
            pos, orn = self.p.getBasePositionAndOrientation(b)
            lin, ang = self.p.getBaseVelocity(b)
            h.update(np.array(pos + orn + lin + ang, dtype=np.float64).tobytes())
            n = self.p.getNumJoints(b)
            if n:
                js = self.p.getJointStates(b, list(range(n)))
                h.update(np.array([s[0] for s in js] + [s[1] for s in js], dtype=np.float64).tobytes())
        return h.hexdigest()
