"""Fixtures for the training tests: tiny synthetic datasets, a tiny random CLIP checkpoint
directory (transformers ``save_pretrained`` layout with a real BPE tokenizer), and a small
dataset built from recorded PyBullet episodes (see ``sim_dataset``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tests.training.synthetic_scenes import write_synthetic_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    """8 train + 3 val synthetic top-down scenes at 80x64, 1024 points per cloud."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("syn") / "ds", 8, 3)


def _bytes_to_unicode() -> dict[int, str]:
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, (chr(c) for c in cs)))


def write_tiny_clip(path: Path) -> Path:
    """A random-weight CLIPModel (ViT, patch 8) + byte-level BPE tokenizer files + preprocessor."""
    from transformers import CLIPConfig, CLIPModel

    chars = list(_bytes_to_unicode().values())
    vocab = {t: i for i, t in enumerate(chars + [c + "</w>" for c in chars] + ["<|startoftext|>", "<|endoftext|>"])}
    cfg = CLIPConfig(
        text_config=dict(hidden_size=32, intermediate_size=64, num_attention_heads=2, num_hidden_layers=2,
                         vocab_size=len(vocab), max_position_embeddings=32,
                         bos_token_id=vocab["<|startoftext|>"], eos_token_id=vocab["<|endoftext|>"],
                         pad_token_id=vocab["<|endoftext|>"]),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_attention_heads=2, num_hidden_layers=2,
                           image_size=32, patch_size=8),
        projection_dim=24)
    torch.manual_seed(0)
    CLIPModel(cfg).save_pretrained(path)
    (path / "vocab.json").write_text(json.dumps(vocab))
    (path / "merges.txt").write_text("#version: 0.2\n")
    (path / "preprocessor_config.json").write_text(json.dumps(
        {"image_mean": [0.5, 0.5, 0.5], "image_std": [0.25, 0.25, 0.25]}))
    return path


@pytest.fixture(scope="session")
def tiny_clip_dir(tmp_path_factory) -> Path:
    return write_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny-clip")


@pytest.fixture(scope="session")
def minilm_encoder():
    """The real default text encoder (offline MiniLM), cached; loaded once per test session."""
    from training.text_encoders import build_text_encoder

    return build_text_encoder("minilm")


SIM_SEEDS = (3, 5)  # first seed, count: pick-t1 seeds 3,4,6 hash to train and 5,7 to val


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory) -> Path:
    """A real dataset from recorded PyBullet demos: ``kite-record sim --skill pick`` (5 episodes
    at 160x120) then ``kite-build-dataset --points 2048``; 3 train and 2 val episodes."""
    import subprocess
    import sys

    root = tmp_path_factory.mktemp("sim")
    bin_dir = Path(sys.executable).parent
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    rec = subprocess.run([str(bin_dir / "kite-record"), "sim", "--skill", "pick", "--episodes", str(SIM_SEEDS[1]),
                          "--seed", str(SIM_SEEDS[0]), "--out", str(root / "episodes"), "--resolution", "160x120",
                          "--stream-rate", "0", "--workers", "2"], capture_output=True, text=True, env=env, timeout=300)
    assert rec.returncode == 0, f"kite-record failed:\n{rec.stdout}\n{rec.stderr}"
    build = subprocess.run([str(bin_dir / "kite-build-dataset"), str(root / "episodes"), "--out", str(root / "ds"),
                            "--points", "2048", "--workers", "2", "--no-progress"], capture_output=True, text=True,
                           env=env, timeout=300)
    assert build.returncode == 0, f"kite-build-dataset failed:\n{build.stdout}\n{build.stderr}"
    return root / "ds"
