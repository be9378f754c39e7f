"""Smoke test of the `kite-annotate` console script: serves the page on 127.0.0.1, creates the
label store with the queued items, reports the corrupt episode; bad arguments exit 2."""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

SCRIPT = Path(sys.executable).with_name("kite-annotate")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_kite_annotate_serves_and_creates_the_store(workspace):
    port = _free_port()
    proc = subprocess.Popen([str(SCRIPT), str(workspace.episodes_dir), "--labels", str(workspace.labels),
                             "--images", str(workspace.images_dir), "--port", str(port), "--serve-seconds", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("kite-annotate:"):
                break
        assert f"at http://127.0.0.1:{port}" in lines[-1], lines
        assert "6 items (6 left, 1 unreadable files)" in lines[-1]
        assert any("zz_corrupt.mcap" in ln for ln in lines)  # logged with the reason
        html = ""
        for _ in range(50):
            try:
                html = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read().decode()
                break
            except OSError:
                time.sleep(0.1)
        assert "<html" in html.lower()
        con = sqlite3.connect(workspace.labels)
        kinds = [k for (k,) in con.execute("SELECT kind FROM items ORDER BY item_id")]
        assert kinds == ["episode"] * 4 + ["image"] * 2
        # Bound to loopback only: another local address of this host is refused.
        with socket.socket() as s:
            s.settimeout(1)
            ip = socket.gethostbyname(socket.gethostname())
            if not ip.startswith("127."):
                assert s.connect_ex((ip, port)) != 0
    finally:
        proc.terminate()
        proc.wait(20)
    assert proc.returncode == 0


def test_kite_annotate_bad_directory_exits_2(tmp_path):
    r = subprocess.run([str(SCRIPT), str(tmp_path / "missing"), "--labels", str(tmp_path / "l.sqlite")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "episodes directory not found" in r.stderr
    assert not (tmp_path / "l.sqlite").exists()
