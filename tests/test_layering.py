"""The package layering rule, checked on the source: kite_data imports nothing of ours;
annotator and training import only kite_data; robot may import kite_data and training.
Only CLI modules (``*cli.py``, ``demo.py``) may compose across more layers."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = {"kite_data", "annotator", "training", "robot"}
ALLOWED = {
    "kite_data": set(),
    "annotator": {"kite_data"},
    "training": {"kite_data"},
    "robot": {"kite_data", "training"},
}
CLI_NAMES = {"cli.py", "build_cli.py", "record_cli.py", "demo.py"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out & OURS


def test_layers_import_one_way():
    violations = []
    for pkg, allowed in ALLOWED.items():
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path.name in CLI_NAMES:
                continue
            bad = _imports(path) - allowed - {pkg}
            if bad:
                violations.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not violations, "layering violations:\n" + "\n".join(violations)


def test_no_utils_modules():
    offenders = [str(p.relative_to(ROOT)) for pkg in OURS for p in (ROOT / pkg).rglob("*.py")
                 if p.stem in {"utils", "helpers", "misc"}]
    assert not offenders, offenders


def test_schema_is_the_only_place_naming_topics():
    """Topic strings appear literally only in kite_data/schema.py."""
    offenders = []
    for pkg in OURS:
        for path in (ROOT / pkg).rglob("*.py"):
            if path.name == "schema.py":
                continue
            text = path.read_text()
            for lit in ('"/robot/ee_pose"', '"/kite/waypoints"', '"/kite/instruction"', '"/tf"'):
                if lit in text:
                    offenders.append(f"{path.relative_to(ROOT)}: {lit}")
    assert not offenders, offenders
