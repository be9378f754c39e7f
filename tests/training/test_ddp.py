"""torchrun DDP on CPU (gloo): two processes, parameters identical on both ranks after the
steps, each rank on its own shard of the data; then the real CLI under torchrun."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _torchrun(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    # --standalone: a local rendezvous on a free port (parallel test runs do not collide)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)


def test_ddp_two_cpu_processes_keep_parameters_identical(synthetic_dataset, tmp_path):
    out = tmp_path / "ddp.json"
    res = _torchrun([str(ROOT / "tests" / "training" / "ddp_worker.py"), str(synthetic_dataset), str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rep = json.loads(out.read_text())
    assert rep["world_size"] == 2 and rep["backend"] == "gloo"
    assert rep["max_param_diff"] == 0.0  # rank 0's init broadcast + all-reduced gradients
    assert rep["moved"] > 0
    a, b = rep["shards"]
    assert a and b and not set(a) & set(b)  # DistributedSampler: disjoint shards


def test_skill_cli_under_torchrun(synthetic_dataset, tmp_path):
    run = tmp_path / "run"
    res = _torchrun(["-m", "training.cli", "skill", "--skill", "pick", "--data", str(synthetic_dataset), "--out",
                     str(run), "--epochs", "1", "--points", "256", "--width", "0.125", "--npoints", "64,16,8,4",
                     "--batch-size", "2", "--no-progress"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (run / "model.pt").is_file() and (run / "final_metrics.json").is_file()
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["split"] for r in recs].count("val") == 1  # only rank 0 writes
