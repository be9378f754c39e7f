"""Instruction templates: determinism per seed, tiers, slot checking, JSONL extension and errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from robot.instructions import TASKS, Template, load_templates, make_instruction, parse_template_lines

SLOTS = {
    "pick": dict(object="lemon"),
    "place": dict(object="lemon", place="bowl"),
    "open": dict(drawer="top"),
    "close": dict(drawer="bottom"),
    "pick_place": dict(object="screwdriver", place="middle drawer"),
    "semantic_grasp": dict(object="hammer", part="head"),
}
DERIVED = {"top": ("first", "1st", "at the top"), "middle": ("second", "2nd", "in the middle"),
           "bottom": ("third", "3rd", "at the bottom")}


@pytest.fixture(scope="module")
def templates():
    return load_templates()


def _gen(task, tier, seed, templates, **kw):
    return make_instruction(task, tier=tier, rng=np.random.default_rng(seed), templates=templates, **kw)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("tier", [1, 2, 3])
def test_every_task_and_tier_fills_its_slots(templates, task, tier):
    kw = SLOTS[task]
    texts = {_gen(task, tier, s, templates, **kw) for s in range(40)}
    assert len(texts) >= 2  # paraphrases, not one fixed string
    for text in texts:
        assert text and text[0].isupper() and "{" not in text and "}" not in text
        for slot, value in kw.items():
            if slot == "drawer":
                assert value in text or any(w in text for w in DERIVED[value]), text
            else:
                assert value in text, text


def test_same_seed_same_instruction_and_seeds_vary(templates):
    for task, kw in SLOTS.items():
        for tier in (1, 2, 3):
            a = [_gen(task, tier, s, templates, **kw) for s in range(20)]
            assert a == [_gen(task, tier, s, templates, **kw) for s in range(20)]
    # one rng drives a sequence deterministically too
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    seq1 = [make_instruction("pick", tier=3, rng=r1, templates=templates, object="lime") for _ in range(10)]
    seq2 = [make_instruction("pick", tier=3, rng=r2, templates=templates, object="lime") for _ in range(10)]
    assert seq1 == seq2 and len(set(seq1)) > 1


def test_tiers_use_their_phrasing(templates):
    plain = {t.template.format(drawer="top") for t in templates
             if t.skill_or_task == "open" and t.tier == 1}
    t1 = {_gen("open", 1, s, templates, drawer="top") for s in range(60)}
    t3 = {_gen("open", 3, s, templates, drawer="top") for s in range(60)}
    assert t1 <= plain
    assert t3.isdisjoint(plain)
    assert any(re.search(r"\b(first|1st)\b", t) for t in t3)  # ordinals at tier 3
    # colour qualification only from tier 2 on
    assert all("yellow" not in _gen("pick", 1, s, templates, object="lemon", color="yellow") for s in range(30))
    assert any("yellow lemon" in _gen("pick", 2, s, templates, object="lemon", color="yellow") for s in range(30))


def test_slot_sets_must_match_exactly(templates):
    # "Close any open drawer" style templates need no drawer; with a drawer they are not used
    assert all("drawer" in _gen("close", 3, s, templates) for s in range(10))
    assert all("middle" in _gen("close", 3, s, templates, drawer="middle")
               or "second" in _gen("close", 3, s, templates, drawer="middle")
               or "2nd" in _gen("close", 3, s, templates, drawer="middle") for s in range(10))
    with pytest.raises(ValueError, match="no instruction template for task 'pick'.*drawer"):
        _gen("pick", 1, 0, templates, object="lemon", drawer="top")
    with pytest.raises(ValueError, match="tier"):
        _gen("pick", 4, 0, templates, object="lemon")
    # a drawer without an ordinal still gets the plain templates
    text = _gen("open", 3, 0, templates + [Template("open", "Open the {drawer} drawer", 3)], drawer="left")
    assert "left" in text


def test_jsonl_extension_adds_templates(tmp_path, templates):
    f = tmp_path / "mine.jsonl"
    lines = [{"skill": "open", "template": "Give the {drawer} drawer a tug, robot", "tier": 3},
             {"skill": "reorient_mug", "template": "Stand the {object} upright"}]
    f.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    extended = load_templates(f)
    assert len(extended) == len(templates) + 2
    assert Template("open", "Give the {drawer} drawer a tug, robot", 3) in extended
    outs = {_gen("open", 3, s, extended, drawer="top") for s in range(200)}
    assert "Give the top drawer a tug, robot" in outs
    assert _gen("reorient_mug", 1, 0, extended, object="mug") == "Stand the mug upright"


@pytest.mark.parametrize("line,reason", [
    ('{"skill": "open", "template": "Open the {drawer}"', "not valid JSON"),
    ('["open", "Open it"]', "expected a JSON object"),
    ('{"template": "Open the {drawer} drawer"}', "'skill'"),
    ('{"skill": "open", "template": ""}', "'template'"),
    ('{"skill": "open", "template": "Open the {handle}"}', r"unknown slot \{handle\}"),
    ('{"skill": "open", "template": "Open the {drawer!r}"}', "format spec or conversion"),
    ('{"skill": "open", "template": "Open {}"}', "unknown slot"),
    ('{"skill": "open", "template": "Open the {drawer", "tier": 1}', "malformed braces"),
    ('{"skill": "open", "template": "Open the {drawer} drawer", "tier": 5}', "'tier' must be"),
    ('{"skill": "open", "template": "Open the {drawer} drawer", "tier": true}', "'tier' must be"),
    ('{"skill": "open", "template": "Open the {drawer} drawer", "lang": "en"}', "unknown field"),
])
def test_bad_jsonl_lines_name_file_line_and_reason(tmp_path, line, reason):
    f = tmp_path / "bad.jsonl"
    f.write_text('{"skill": "pick", "template": "Pick up the {object}"}\n\n' + line + "\n")
    with pytest.raises(ValueError) as exc:
        load_templates(f)
    msg = str(exc.value)
    assert f"{f}:3:" in msg
    assert re.search(reason, msg), msg


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(ValueError, match="missing.jsonl: cannot read"):
        load_templates(tmp_path / "missing.jsonl")


def test_default_templates_parse_and_cover_all_tasks(templates):
    assert {t.skill_or_task for t in templates} >= set(TASKS)
    again = parse_template_lines([json.dumps({"skill": t.skill_or_task, "template": t.template, "tier": t.tier})
                                  for t in templates], "roundtrip")
    assert again == templates
