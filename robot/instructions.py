"""Natural-language instructions for demos and evaluation, from templates chosen by seed.

Tasks: ``pick``, ``place``, ``open``, ``close``, ``pick_place``, ``semantic_grasp`` (user
files may add more, e.g. coffee skills). Tiers follow the paper's tabletop suite:

* tier 1 — plain phrasing ("Open the top drawer", "Pick up the lemon");
* tier 2 — tier-1 phrasing (clutter is the scene's job), object names possibly
  colour-qualified ("the yellow lemon") when ``color`` is given;
* tier 3 — free-form, indirect phrasing: requests, ordinals ("the 2nd drawer"), casual
  verbs ("shut the drawer that's at the bottom").

Slot values are bare noun phrases without an article: ``object="lemon"``,
``part="left handle"``, ``drawer="top"``, ``place="bowl"`` or ``place="top drawer"``.

A :class:`Template`'s ``tier`` is ``None`` (usable at every tier) or 1, 2, 3 (tier-1
templates are also used at tier 2). Slots: ``{object}``, ``{part}``, ``{drawer}``,
``{place}``, plus two filled from ``drawer``: ``{drawer_ordinal}`` ("second", "2nd";
counted from the top) and ``{drawer_at}`` ("in the middle"). A template is eligible only
if the slots it uses are exactly the ones the caller provides, so no given information
is dropped and no slot is left empty.

Template files are JSON Lines, one object per line::

    {"skill": "open", "template": "Give the {drawer} drawer a tug", "tier": 3}

Usage::

    templates = load_templates("my_phrasings.jsonl")   # defaults + yours
    text = make_instruction("open", tier=3, rng=np.random.default_rng(7),
                            templates=templates, drawer="top")
"""

from __future__ import annotations

import json
import logging
import string
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

TASKS = ("pick", "place", "open", "close", "pick_place", "semantic_grasp")
BASE_SLOTS = ("object", "part", "drawer", "place")
DERIVED_SLOTS = {"drawer_ordinal": "drawer", "drawer_at": "drawer"}  # slot -> base slot it comes from
TIERS = (1, 2, 3)
DEFAULT_FILE = "instruction_templates.jsonl"

_ORDINALS = {"top": ("first", "1st"), "middle": ("second", "2nd"), "bottom": ("third", "3rd")}
_AT = {"top": "at the top", "middle": "in the middle", "bottom": "at the bottom"}


def template_slots(text: str) -> frozenset[str]:
    """Slot names used by ``text``; ValueError for unknown, positional or formatted slots."""
    names = set()
    try:
        parsed = list(string.Formatter().parse(text))
    except ValueError as e:
        raise ValueError(f"malformed braces in template {text!r}: {e}") from e
    for _, field_name, spec, conv in parsed:
        if field_name is None:
            continue
        if field_name not in BASE_SLOTS and field_name not in DERIVED_SLOTS:
            known = ", ".join("{" + s + "}" for s in (*BASE_SLOTS, *DERIVED_SLOTS))
            raise ValueError(f"unknown slot {{{field_name}}} in template {text!r} (known: {known})")
        if spec or conv:
            raise ValueError(f"slot {{{field_name}}} in template {text!r} must not have a format spec or conversion")
        names.add(field_name)
    return frozenset(names)


@dataclass(frozen=True)
class Template:
    skill_or_task: str
    template: str
    tier: int | None = None  # None: any tier

    def __post_init__(self) -> None:
        if not self.skill_or_task or not self.template.strip():
            raise ValueError(f"template needs a skill and a non-empty text: {self!r}")
        if self.tier is not None and self.tier not in TIERS:
            raise ValueError(f"tier must be one of {TIERS} or null, got {self.tier!r}")
        template_slots(self.template)

    @property
    def slots(self) -> frozenset[str]:
        return template_slots(self.template)

    @property
    def required(self) -> frozenset[str]:
        """The caller-provided (base) slots this template needs."""
        return frozenset(DERIVED_SLOTS.get(s, s) for s in self.slots)

    def usable_at(self, tier: int) -> bool:
        return self.tier is None or self.tier == tier or (self.tier == 1 and tier == 2)


def parse_template_lines(lines: list[str], source: str) -> list[Template]:
    """Templates from JSONL ``lines``; blank lines are skipped. ValueError names
    ``source``, the 1-based line number and the reason."""
    out = []
    for no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{source}:{no}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}: not valid JSON ({e.msg})") from e
        if not isinstance(obj, dict):
            raise ValueError(f"{where}: expected a JSON object, got {type(obj).__name__}")
        extra = set(obj) - {"skill", "template", "tier"}
        if extra:
            raise ValueError(f"{where}: unknown field(s) {sorted(extra)}; allowed: skill, template, tier")
        for key in ("skill", "template"):
            if not isinstance(obj.get(key), str) or not obj[key].strip():
                raise ValueError(f"{where}: field {key!r} must be a non-empty string, got {obj.get(key)!r}")
        tier = obj.get("tier")
        if tier is not None and (isinstance(tier, bool) or tier not in TIERS):
            raise ValueError(f"{where}: field 'tier' must be 1, 2, 3 or null, got {tier!r}")
        try:
            out.append(Template(obj["skill"].strip(), obj["template"].strip(), tier))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from e
    return out


def load_templates(extra_file: str | Path | None = None) -> list[Template]:
    """The default templates (package data) followed by those in ``extra_file``."""
    default = resources.files("robot").joinpath(DEFAULT_FILE)
    templates = parse_template_lines(default.read_text(encoding="utf-8").splitlines(), f"robot/{DEFAULT_FILE}")
    if extra_file is not None:
        path = Path(extra_file)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ValueError(f"{path}: cannot read instruction templates ({e.strerror})") from e
        extra = parse_template_lines(text.splitlines(), str(path))
        log.info("loaded %d instruction templates from %s", len(extra), path)
        templates += extra
    return templates


def make_instruction(
    task: str,
    *,
    tier: int,
    rng: np.random.Generator,
    templates: list[Template],
    object: str | None = None,  # noqa: A002 - the slot's name
    part: str | None = None,
    drawer: str | None = None,
    place: str | None = None,
    color: str | None = None,
) -> str:
    """One instruction for ``task`` at ``tier``; deterministic for the state of ``rng``.

    ``color`` (e.g. "yellow") may qualify the object at tiers 2 and 3 ("the yellow
    lemon"), with probability 1/2.
    """
    if tier not in TIERS:
        raise ValueError(f"tier must be one of {TIERS}, got {tier!r}")
    values = {"object": object, "part": part, "drawer": drawer, "place": place}
    given = frozenset(k for k, v in values.items() if v is not None)
    candidates = [
        t for t in templates
        if t.skill_or_task == task and t.usable_at(tier) and t.required == given
        and (drawer in _ORDINALS or not (t.slots & DERIVED_SLOTS.keys()))
    ]
    if not candidates:
        raise ValueError(
            f"no instruction template for task {task!r} at tier {tier} with exactly the slots "
            f"{sorted(given) or 'none'}; add one to a templates file"
        )
    choice = candidates[int(rng.integers(len(candidates)))]
    qualify = rng.random() < 0.5  # always drawn, so the stream does not depend on ``color``
    fill = {k: v for k, v in values.items() if v is not None}
    if object is not None and color and tier >= 2 and qualify and not object.startswith(color):
        fill["object"] = f"{color} {object}"
    if drawer in _ORDINALS:
        fill["drawer_ordinal"] = _ORDINALS[drawer][int(rng.integers(2))]
        fill["drawer_at"] = _AT[drawer]
    text = " ".join(choice.template.format(**fill).split())
    return text[:1].upper() + text[1:]
