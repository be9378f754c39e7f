"""End-to-end sim demo: record seeded scripted demos for every tabletop task, then build the
Parquet dataset from them, then train the grounding network and each skill's policy briefly
and print their val metrics. ``make demo`` runs it.

Usage::

    python -m robot.demo --out runs/demo
    python -m robot.demo --out runs/demo --episodes-per-task 10 --resolution 640x480 --tier 2

Writes ``OUT/episodes/*.mcap`` (open them in Foxglove, or label them with kite-annotate) and
``OUT/dataset/`` (grounding/, skills/<skill>/, manifest.json), and prints what it did.

The demo is a list of stages (:data:`STAGES`) run in order over one :class:`DemoRun`; each
stage reads what earlier ones left there and returns lines for the closing summary, so
training and evaluation stages slot in after ``build``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from kite_data.build_cli import format_build_report
from kite_data.dataset_builder import build_dataset
from kite_data.mcap_writer import WriterOptions
from kite_data.schema import SKILLS, TASKS
from robot.record_cli import parse_resolution
from robot.sim.episode import record_batch
from robot.sim.scene import SceneConfig


@dataclass
class DemoRun:
    """Settings and the results stages hand on. out: run directory; results: stage name ->
    that stage's return object (e.g. "record" -> BatchSummary, "build" -> BuildReport)."""

    out: Path
    episodes_per_task: int = 5
    # Splits hash the episode id; from seed 8, five seeds per task give every skill a held-out
    # (val/test) demo, so the train stage has something to report on.
    seed: int = 8
    resolution: tuple[int, int] = (320, 240)
    tier: int = 1
    workers: int = 2
    n_points: int = 8192
    stream_rate_hz: float = 1.0
    train_epochs: int = 5
    train_points: int = 2048
    tasks: tuple[str, ...] = TASKS
    results: dict[str, object] = field(default_factory=dict)

    @property
    def episodes_dir(self) -> Path:
        return self.out / "episodes"

    @property
    def dataset_dir(self) -> Path:
        return self.out / "dataset"


def stage_record(run: DemoRun) -> list[str]:
    configs = [SceneConfig(seed=s, task=t, tier=run.tier, resolution=run.resolution)
               for t in run.tasks for s in range(run.seed, run.seed + run.episodes_per_task)]
    summary = record_batch(configs, run.episodes_dir, writer_options=WriterOptions(),
                           stream_rate_hz=run.stream_rate_hz, workers=run.workers)
    run.results["record"] = summary
    return summary.lines()


def stage_build(run: DemoRun) -> list[str]:
    report = build_dataset(run.episodes_dir, run.dataset_dir, n_points=run.n_points,
                           workers=run.workers)
    run.results["build"] = report
    return format_build_report(report).splitlines()


def _fmt(metrics: dict, keys: tuple[str, ...]) -> str:
    return ", ".join(f"{k} {metrics[k]:.3g}" for k in keys if isinstance(metrics.get(k), (int, float)))


def stage_train(run: DemoRun) -> list[str]:
    """Brief training of the grounding network and of every skill that has demos, with the
    val metrics of each (the demo's few episodes make these a smoke check, not a result)."""
    from training.grounding_model import GroundingModelConfig
    from training.grounding_train import GroundingTrainConfig, train_grounding
    from training.skill_data import SkillDataConfig
    from training.skill_train import SkillTrainConfig, train_skill

    lines: list[str] = []
    train_dir = run.out / "train"
    try:
        g = train_grounding(run.dataset_dir, train_dir / "grounding", GroundingModelConfig(),
                            GroundingTrainConfig(epochs=run.train_epochs))
        lines.append(f"grounding: {g.epochs_run} epochs in {g.train_seconds:.0f} s; {g.eval_split}: "
                     + _fmt(g.metrics, ("px_err_median", "px_err_mean", "pck@5", "pck@10", "pck@20")))
        run.results["train_grounding"] = g
    except ValueError as e:  # e.g. no rows in any split: say so, keep the other models
        lines.append(f"grounding: not trained ({e})")
    build = run.results.get("build")
    skills = [k for k in SKILLS if build is None or sum(build.skill_counts.get(k, {}).values())]
    for skill in skills:
        try:
            r = train_skill(run.dataset_dir, skill, train_dir / skill, None,
                            SkillDataConfig(num_points=run.train_points),
                            SkillTrainConfig(epochs=run.train_epochs))
        except ValueError as e:
            lines.append(f"{skill}: not trained ({e})")
            continue
        lines.append(f"{skill}: {r.epochs_run} epochs in {r.train_seconds:.0f} s; {r.eval_split}: "
                     + _fmt(r.metrics, ("pos_err_cm_mean", "rot_err_deg_mean", "class_acc")))
        run.results[f"train_{skill}"] = r
    lines.append(f"runs: {train_dir} (config.json, model.pt, metrics.jsonl, curves.png)")
    lines.append(f"({run.train_epochs} epochs on {run.episodes_per_task} demos per task is a smoke check of the "
                 "pipeline; the README reports a 50-demos-per-skill run)")
    return lines


Stage = Callable[[DemoRun], list[str]]
STAGES: list[tuple[str, Stage]] = [
    ("record", stage_record),
    ("build", stage_build),
    ("train", stage_train),
]
"""(name, stage) in execution order; an evaluation stage appends here."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m robot.demo", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/demo"), help="run directory")
    ap.add_argument("--episodes-per-task", type=int, default=5, help="seeds SEED..SEED+N-1 per task")
    ap.add_argument("--seed", type=int, default=8, help="first seed (default 8: every skill gets a held-out demo)")
    ap.add_argument("--resolution", type=parse_resolution, default=(320, 240), help="WxH (320x240)")
    ap.add_argument("--tier", type=int, default=1, choices=(1, 2, 3))
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--points", type=int, default=8192, help="points per fused cloud")
    ap.add_argument("--train-epochs", type=int, default=5, help="epochs for each model in the train stage")
    ap.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated subset of {TASKS}")
    ap.add_argument("--stages", default=",".join(n for n, _ in STAGES),
                    help=f"comma-separated subset of {[n for n, _ in STAGES]}")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    wanted = [s.strip() for s in args.stages.split(",") if s.strip()]
    known = dict(STAGES)
    if unknown := [s for s in wanted if s not in known]:
        print(f"robot.demo: unknown stage(s) {unknown}; stages: {list(known)}", file=sys.stderr)
        return 2
    tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip())
    bad = [t for t in tasks if t not in TASKS]
    if bad or not tasks:
        print(f"robot.demo: --tasks {args.tasks!r}: {f'unknown {bad}' if bad else 'empty'}; "
              f"tasks: {TASKS}", file=sys.stderr)
        return 2
    if args.episodes_per_task < 1:
        print(f"robot.demo: --episodes-per-task must be >= 1, got {args.episodes_per_task}",
              file=sys.stderr)
        return 2
    run = DemoRun(out=args.out, episodes_per_task=args.episodes_per_task,
                  resolution=args.resolution, tier=args.tier, workers=max(1, args.workers),
                  n_points=args.points, tasks=tasks, train_epochs=args.train_epochs, seed=args.seed)
    report: list[str] = []
    for name, stage in STAGES:
        if name not in wanted:
            continue
        t0 = time.perf_counter()
        lines = stage(run)
        report += [f"== {name} ({time.perf_counter() - t0:.1f} s)", *lines]
    report += ["== files", f"episodes: {run.episodes_dir}", f"dataset:  {run.dataset_dir}"]
    print("\n".join(report))
    build = run.results.get("build")
    return 0 if build is None or getattr(build, "written", False) else 1


if __name__ == "__main__":
    sys.exit(main())
