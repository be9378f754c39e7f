"""Training metrics as JSON Lines plus PNG curves (matplotlib, Agg backend: no display).

One JSON object per line (``{"epoch": 3, "split": "val", "px_err_median": 4.1, ...}``), appended
and flushed as it happens, so a killed run keeps every epoch it finished and a resumed run
continues the same file.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections import defaultdict
from pathlib import Path
from typing import Mapping

log = logging.getLogger(__name__)

METRICS_FILE = "metrics.jsonl"
CURVES_FILE = "curves.png"


class MetricsLog:
    """Appends metric records to ``<run_dir>/metrics.jsonl`` and renders ``curves.png``."""

    def __init__(self, run_dir: str | Path, plot_keys: tuple[str, ...] | None = None, plot_every_s: float = 60.0):
        self.path = Path(run_dir) / METRICS_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.plot_keys, self.plot_every_s = plot_keys, plot_every_s
        self._last_plot = time.monotonic()  # first plot after plot_every_s (or at the end)

    def log(self, record: Mapping) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with self.path.open("a") as f:
            f.write(json.dumps(clean, sort_keys=True) + "\n")
            f.flush()

    def truncate_after(self, epoch: int) -> None:
        """Drop records of epochs > ``epoch`` (a resumed run recomputes them)."""
        if not self.path.exists():
            return
        keep = [r for r in read_metrics(self.path) if int(r.get("epoch", -1)) <= epoch]
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in keep))
        os.replace(tmp, self.path)

    def plot(self, out: str | Path | None = None) -> Path:
        self._last_plot = time.monotonic()
        return plot_curves(self.path, out or self.path.with_name(CURVES_FILE), self.plot_keys)

    def maybe_plot(self) -> Path | None:
        """Re-render at most every ``plot_every_s`` seconds (a plot costs ~1 s on a busy CPU)."""
        if time.monotonic() - self._last_plot >= self.plot_every_s:
            return self.plot()
        return None


def read_metrics(path: str | Path) -> list[dict]:
    """All records of a metrics file; a corrupt line (e.g. a run killed mid-write) is logged and skipped."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as e:
            log.warning("%s:%d: skipping unreadable metrics line (%s)", path, n, e)
    return out


def plot_curves(metrics_path: str | Path, out_png: str | Path, keys: tuple[str, ...] | None = None) -> Path:
    """One subplot per numeric metric (only ``keys`` when given), one line per split, x = epoch.
    Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    for r in read_metrics(metrics_path):
        if "epoch" not in r:
            continue
        split = str(r.get("split", ""))
        for k, v in r.items():
            if k in ("epoch", "split", "n", "step") or isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if keys is not None and k not in keys:
                continue
            series[k][split].append((float(r["epoch"]), float(v)))
    names = sorted(series)
    cols = min(3, max(1, len(names)))
    rows = max(1, math.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.2 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for split, pts in sorted(series[name].items()):
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, label=split or "-")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("epoch", fontsize=8)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.subplots_adjust(hspace=0.45, wspace=0.3)
    out_png = Path(out_png)
    tmp = out_png.with_name(out_png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, out_png)
    return out_png
