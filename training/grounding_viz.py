"""PNG grid of grounding predictions on evaluation images (matplotlib Agg, no display)."""

from __future__ import annotations

import math
import os
import textwrap
from pathlib import Path

import torch

from training.heatmaps import decode_soft_argmax


@torch.no_grad()
def save_prediction_grid(model, dataset, out_png: str | Path, device: torch.device, n: int = 8) -> Path:
    """First ``n`` items of ``dataset`` (a GroundingTorchDataset without augmentation): image,
    heatmap overlay, predicted keypoint (red x), true keypoint (green o), instruction, error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, min(n, len(dataset)))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.2 * rows), squeeze=False)
    model.eval()
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k >= n:
            continue
        item = dataset[k]
        logits = model(item["rgb"][None].to(device), item["depth"][None].to(device), item["text"][None].to(device)).cpu()
        pred = decode_soft_argmax(logits)[0]
        heat = torch.sigmoid(logits[0]).numpy()
        true = item["uv"]
        scale = item["native_scale"]
        err = float(torch.linalg.vector_norm((pred - true) * scale))
        ax.imshow(dataset.rgb[k])
        ax.imshow(heat, cmap="jet", alpha=0.45, vmin=0.0, vmax=max(1e-6, float(heat.max())))
        ax.plot([float(true[0])], [float(true[1])], "o", mfc="none", mec="lime", ms=9, mew=2)
        ax.plot([float(pred[0])], [float(pred[1])], "x", c="red", ms=9, mew=2)
        title = "\n".join(textwrap.wrap(dataset.instructions[k], 32)[:2])
        ax.set_title(f"{title}\nerr {err:.1f} px", fontsize=7)
    fig.tight_layout()
    out_png = Path(out_png)
    tmp = out_png.with_name(out_png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, out_png)
    return out_png
