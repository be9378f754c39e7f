"""Record one scripted demonstration as an MCAP episode.

Two layers:

* :func:`run_recorded_demo` is the recording flow over protocol objects only
  (:class:`robot.protocols.Robot`, :class:`robot.protocols.Camera`, a :class:`Teacher` and
  kite_data's :class:`~kite_data.recorder.EpisodeRecorder`), so a real-robot backend reuses it
  with a human or scripted teacher of its own:

  1. log the instruction;
  2. before each skill step, capture the observation (all cameras, one stamp) — step 0's is
     the episode start;
  3. the teacher plans the step's waypoint and executes it; when the end effector reaches the
     waypoint it calls back and the flow logs a :class:`~kite_data.records.WaypointMark`
     (pose = the waypoint, ``observation_ns`` = that step's observation stamp, target name);
  4. robot states stream through the robot's tick callback into ``recorder.on_tick``;
  5. ``finish(success)``.

* :func:`record_episode` builds a seeded :class:`~robot.sim.scene.Workcell`, picks the
  instruction (seeded, through :mod:`robot.instructions`), and runs the flow with the
  privileged :class:`~robot.sim.demonstrators.ScriptedDemonstrator`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np

from kite_data.mcap_writer import WriterOptions
from kite_data.recorder import EpisodeRecorder
from kite_data.records import EpisodeMeta, Instruction, Pose
from kite_data.schema import SCHEMA_VERSION, TASK_SKILLS
from robot.protocols import Camera, Robot
from robot.sim.predicates import Verdict

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannedStep:
    """One skill step of a demo: the waypoint κ (``T_world_ee``) and what it acts on."""

    step: int
    skill: str
    waypoint: Pose
    target: str


class Teacher(Protocol):
    """Whoever demonstrates: plans each step's waypoint and moves the robot through it."""

    skills: tuple[str, ...]

    def plan(self, step: int) -> PlannedStep:
        ...

    def execute(self, robot: Robot, planned: PlannedStep, on_reach: Callable[[], None]) -> Verdict:
        """Run the step's skill; call ``on_reach()`` once, when the EE is at the waypoint."""
        ...


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one recorded episode. ``verdicts``: per executed step, the predicate text;
    ``sim_s``: simulated seconds; ``wall_s``: wall-clock seconds (build + run + write)."""

    episode_id: str
    path: Path
    task: str
    tier: int
    seed: int
    success: bool
    instruction: str
    verdicts: tuple[str, ...]
    sim_s: float
    wall_s: float
    bytes: int
    frames: int


def episode_id_for(task: str, tier: int, seed: int, unseen: bool = False) -> str:
    """Deterministic id, also the file stem: ``pick-t1-s000042`` (``...-unseen`` for scenes
    with held-out semantic instances, so they never collide with the seen ones)."""
    return f"{task}-t{tier}-s{seed:06d}" + ("-unseen" if unseen else "")


def run_recorded_demo(robot: Robot, recorder: EpisodeRecorder, teacher: Teacher,
                      instruction: Instruction) -> tuple[bool, list[Verdict]]:
    """The recording flow (see module doc). Returns (success, per-step verdicts); stops at the
    first failed step (the rest of the task cannot be meaningful)."""
    recorder.log_instruction(instruction)
    robot.set_tick_callback(recorder.on_tick)
    verdicts: list[Verdict] = []
    try:
        for step in range(len(teacher.skills)):
            obs_ns = recorder.capture_observation()
            planned = teacher.plan(step)
            marked: list[bool] = []

            def on_reach(planned: PlannedStep = planned, obs_ns: int = obs_ns,
                         marked: list[bool] = marked) -> None:
                if marked:
                    return
                marked.append(True)
                st = robot.state()
                recorder.log_state(st)
                recorder.mark_waypoint(index=0, step=planned.step, skill=planned.skill,
                                       pose=planned.waypoint, gripper_width=st.gripper_width,
                                       gripper_closed=st.gripper_closed, observation_ns=obs_ns,
                                       target=planned.target)

            verdict = teacher.execute(robot, planned, on_reach)
            if not marked:  # the controller gave up before reaching: still record the intent
                on_reach()
            verdicts.append(verdict)
            log.debug("step %d %s -> %s", step, planned.skill, verdict.detail)
            if not verdict.success:
                break
    finally:
        robot.set_tick_callback(None)
    success = len(verdicts) == len(teacher.skills) and all(v.success for v in verdicts)
    return success, verdicts


def record_episode(config, out_dir: Path, *, templates=None,
                   writer_options: WriterOptions = WriterOptions(),
                   stream_rate_hz: float = 2.0, waypoint_offset: Sequence[float] | None = None
                   ) -> EpisodeResult:
    """Build the seeded workcell for ``config`` (:class:`~robot.sim.scene.SceneConfig`), record
    its scripted demo to ``out_dir/<episode_id>.mcap`` and return the typed result.

    ``templates``: instruction templates (from :func:`robot.instructions.load_templates`), None
    = the defaults; ``waypoint_offset``: (3,) metres added to every waypoint (tests sabotage
    demos with it; failed demos are still logged, with success=false).
    """
    from robot.instructions import make_instruction
    from robot.sim.demonstrators import ScriptedDemonstrator
    from robot.sim.scene import Workcell

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    eid = episode_id_for(config.task, config.tier, config.seed, config.unseen)
    with Workcell(config) as cell:
        teacher = ScriptedDemonstrator(cell, waypoint_offset=waypoint_offset)
        text = instruction_text(cell, make_instruction, templates)
        skills = tuple(TASK_SKILLS[config.task])
        cameras: list[Camera] = list(cell.cameras.values())
        meta = EpisodeMeta(episode_id=eid, schema_version=SCHEMA_VERSION, robot=cell.robot.name,
                           cameras=tuple(c.name for c in cameras),
                           grounding_camera=cell.grounding_camera, task=config.task, skills=skills,
                           instruction=text, seed=int(config.seed), tier=int(config.tier),
                           scene=json.dumps(cell.scene_description(), sort_keys=True),
                           extra={"renderer": cell.world.renderer,
                                  "resolution": f"{config.resolution[0]}x{config.resolution[1]}"})
        instr = Instruction(stamp_ns=cell.robot.now_ns(), text=text, skills=skills, task=config.task)
        start_steps = cell.world.steps
        rec = EpisodeRecorder(out_dir / f"{eid}.mcap", meta, cameras, cell.robot.now_ns,
                              stream_rate_hz=stream_rate_hz, options=writer_options)
        with rec:
            success, verdicts = run_recorded_demo(cell.robot, rec, teacher, instr)
            path = rec.finish(success)
        stats = rec.stats
        sim_s = (cell.world.steps - start_steps) * cell.world.timestep
    res = EpisodeResult(episode_id=eid, path=path, task=config.task, tier=config.tier,
                        seed=config.seed, success=success, instruction=text,
                        verdicts=tuple(v.detail for v in verdicts), sim_s=float(sim_s),
                        wall_s=time.perf_counter() - t0, bytes=int(stats.bytes),
                        frames=int(sum(stats.frames.values())))
    log.info("%s: success=%s (%s) %r", eid, success, "; ".join(res.verdicts), text)
    return res


def instruction_text(cell, make_instruction, templates) -> str:
    """The episode's instruction, drawn with its own seeded rng (independent of the scene's)."""
    from robot.instructions import load_templates

    t = cell.target
    rng = np.random.default_rng([cell.config.seed, 1])
    spec = cell.objects[t.object].spec if t.object else None
    place = None
    if t.place is not None:
        place = "bowl" if t.place == "bowl" else f"{t.place.split(':', 1)[1]} drawer"
    return make_instruction(cell.config.task, tier=cell.config.tier, rng=rng,
                            templates=templates if templates is not None else load_templates(None),
                            object=spec.name if spec is not None else None, part=t.part,
                            drawer=t.drawer, place=place,
                            color=spec.color if spec is not None else None)


@dataclass(frozen=True)
class BatchSummary:
    """What :func:`record_batch` did. results: recorded episodes (success or not), in seed
    order; errors: (episode_id, reason) for episodes that could not be recorded at all."""

    results: tuple[EpisodeResult, ...]
    errors: tuple[tuple[str, str], ...]
    wall_s: float

    @property
    def total_bytes(self) -> int:
        return sum(r.bytes for r in self.results)

    @property
    def sim_s(self) -> float:
        return sum(r.sim_s for r in self.results)

    def successes(self) -> dict[str, tuple[int, int]]:
        """task -> (successes, episodes)."""
        out: dict[str, tuple[int, int]] = {}
        for r in self.results:
            s, n = out.get(r.task, (0, 0))
            out[r.task] = (s + int(r.success), n + 1)
        return out

    def lines(self) -> list[str]:
        """A human-readable closing summary (the CLI prints it)."""
        rtf = self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")
        out = [f"episodes: {len(self.results)} recorded, {len(self.errors)} failed to record"]
        for task, (s, n) in sorted(self.successes().items()):
            out.append(f"  {task}: {s}/{n} demos successful")
        dirs = sorted({str(r.path.parent) for r in self.results})
        out.append(f"files: {len(self.results)} in {', '.join(dirs) or '-'} "
                   f"({self.total_bytes / 1e6:.1f} MB)")
        out.append(f"time: {self.wall_s:.1f} s wall, {self.sim_s:.1f} s simulated "
                   f"(real-time factor {rtf:.2f})")
        out.extend(f"  error {eid}: {why}" for eid, why in self.errors)
        return out


def _record_one(args) -> tuple[EpisodeResult | None, str, str]:
    config, out_dir, templates_file, writer_options, stream_rate_hz = args
    from robot.instructions import load_templates

    eid = episode_id_for(config.task, config.tier, config.seed, config.unseen)
    try:
        templates = load_templates(templates_file)
        return record_episode(config, out_dir, templates=templates, writer_options=writer_options,
                              stream_rate_hz=stream_rate_hz), eid, ""
    except Exception as e:  # one bad episode must not end the batch; it is reported
        log.error("episode %s could not be recorded: %s: %s", eid, type(e).__name__, e,
                  exc_info=log.isEnabledFor(logging.DEBUG))
        return None, eid, f"{type(e).__name__}: {e}"


def record_batch(configs: Sequence, out_dir: Path, *, templates_file: str | Path | None = None,
                 writer_options: WriterOptions = WriterOptions(), stream_rate_hz: float = 2.0,
                 workers: int = 1, progress: bool = True) -> BatchSummary:
    """Record one episode per :class:`~robot.sim.scene.SceneConfig` into ``out_dir``.

    ``workers > 1`` uses a process pool (spawned processes, each with its own SimWorld, since
    PyBullet DIRECT is single-threaded). Results keep the order of ``configs``.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    jobs = [(c, Path(out_dir), templates_file, writer_options, stream_rate_hz) for c in configs]
    bar = tqdm(total=len(jobs), desc="kite-record", unit="ep", disable=not progress)
    outs: list[tuple[EpisodeResult | None, str, str]] = []
    if workers <= 1:
        for job in jobs:
            outs.append(_record_one(job))
            bar.update()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for out in pool.map(_record_one, jobs):
                outs.append(out)
                bar.update()
    bar.close()
    return BatchSummary(results=tuple(r for r, _, _ in outs if r is not None),
                        errors=tuple((eid, why) for r, eid, why in outs if r is None),
                        wall_s=time.perf_counter() - t0)
