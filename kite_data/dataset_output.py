"""Writing a dataset directory safely: build next to the target, swap it in atomically, and
pack per-episode tables into fixed-size Parquet row groups. Shared by the builder and the
KITE importer."""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from kite_data import schema


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class RowGroupWriter:
    """Appends tables to one Parquet file in row groups of exactly ``rows`` (last one shorter)."""

    def __init__(self, path: Path, arrow_schema, rows: int) -> None:
        self.path, self.rows, self.n = path, rows, 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._w = pq.ParquetWriter(path, arrow_schema, compression="zstd")
        self._buf = []

    def add(self, table) -> None:
        self._buf.append(table)
        if sum(t.num_rows for t in self._buf) >= self.rows:
            t = pa.concat_tables(self._buf)
            full = (t.num_rows // self.rows) * self.rows
            self._w.write_table(t.slice(0, full), row_group_size=self.rows)
            self._buf = [t.slice(full)] if full < t.num_rows else []
            self.n += full

    def close(self) -> int:
        if self._buf:
            t = pa.concat_tables(self._buf)
            self._w.write_table(t, row_group_size=self.rows)
            self.n += t.num_rows
        self._w.close()
        return self.n


def prepare_out_dir(out_dir: Path) -> None:
    """Refuse (ValueError) an existing ``out_dir`` that is not a KITE dataset: we only ever
    replace our own output."""
    if out_dir.exists() and (not out_dir.is_dir() or (any(out_dir.iterdir())
                                                     and not (out_dir / schema.DATASET_MANIFEST).exists())):
        raise ValueError(f"output {out_dir} exists and is not a KITE dataset (no {schema.DATASET_MANIFEST}); "
                         "refusing to replace it")


def temp_dir_for(out_dir: Path) -> Path:
    """A fresh build directory next to ``out_dir`` (same filesystem, so renames are atomic)."""
    return out_dir.with_name(f".{out_dir.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def swap_in(tmp: Path, out_dir: Path) -> None:
    """Replace ``out_dir`` by ``tmp``: rename the old one away, the new one in, delete the old."""
    old = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
    if out_dir.exists():
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old.exists():
        shutil.rmtree(old)
