"""Deterministic train/val/test assignment by hashing a stable key (never by row).

An episode's split depends only on its ``episode_id`` (and the fractions), so it is the same
on every rebuild and does not move when other episodes are added or removed; a plain image
(no episode behind it) is split by its path the same way. All rows of an episode share its
split, so no demo leaks between train and test.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

from kite_data import schema


def _unit_hash(key: str) -> float:
    """sha256 of the key mapped to [0, 1)."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") / 2.0 ** 64


def check_fractions(fractions: Sequence[float]) -> tuple[float, float, float]:
    if len(fractions) != len(schema.SPLITS) or any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-6:
        raise ValueError(f"split fractions {tuple(fractions)} must be {len(schema.SPLITS)} "
                         f"non-negative numbers summing to 1 (for {schema.SPLITS})")
    return tuple(float(f) for f in fractions)  # type: ignore[return-value]


def split_for_key(key: str, fractions: Sequence[float] = schema.DEFAULT_SPLIT_FRACTIONS) -> str:
    """The split (one of schema.SPLITS) of a key, by cumulative fractions of its hash."""
    fr = check_fractions(fractions)
    x, acc = _unit_hash(key), 0.0
    for name, f in zip(schema.SPLITS, fr):
        acc += f
        if x < acc:
            return name
    return next(n for n, f in zip(reversed(schema.SPLITS), reversed(fr)) if f > 0)


def episode_split(episode_id: str, fractions: Sequence[float] = schema.DEFAULT_SPLIT_FRACTIONS) -> str:
    return split_for_key(f"episode:{episode_id}", fractions)


def image_split(image_path: str, fractions: Sequence[float] = schema.DEFAULT_SPLIT_FRACTIONS) -> str:
    """Split of a plain image by its path relative to the images directory (posix form)."""
    return split_for_key(f"image:{image_path}", fractions)


def sample_seed(*parts: object) -> int:
    """A 64-bit seed from a stable key (e.g. episode id and step), for per-sample RNGs."""
    key = ":".join(str(p) for p in parts)
    return int.from_bytes(hashlib.sha256(f"seed:{key}".encode()).digest()[:8], "big")
