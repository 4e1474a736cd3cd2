"""mavkit.schema: the one declarative reader every data file uses; each rule's refusal names the key and its
range, and a good table reads through coerced."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import pytest

from mavkit.schema import Rule, from_table, integer, mapping, number, options, schedule, span, table, tables, word


class Bad(ValueError):
    pass


def _err(key: str, value: Any, why: str) -> Bad:
    return Bad(f"{key} = {value!r}: {why}")


@dataclass
class Inner:
    gain: float = number(1.0, 0.0, 10.0)


@dataclass
class Doc:
    REQUIRED: ClassVar[tuple[str, ...]] = ("name",)
    name: str = word("x")
    lr: float = number(1e-3, 0.0, 1.0, lo_open=True)
    steps: int = integer(10, 1, 100)
    seeds: tuple[int, ...] = options((1,), Rule("integer", 0), distinct=True)
    box: tuple[float, float] = span((0.0, 1.0), 0.0, 5.0)
    lr_schedule: list = schedule(0.0, 1.0, lo_open=True)
    presets: dict = mapping(Rule("integer", 0, 50), ("paper", "randomized"), {"paper": 5})
    inner: Inner = table(Inner, optional=True)


def test_a_good_table_reads_through_coerced():
    d = from_table(Doc, {"name": "a", "lr": 1, "seeds": [3, 4], "box": [1, 2], "lr_schedule": [[0, 0.5], [10, 0.1]],
                         "presets": {"randomized": 7}, "inner": {"gain": 2}}, _err)
    assert (d.lr, d.seeds, d.box, d.presets, d.inner.gain) == (1.0, (3, 4), (1.0, 2.0), {"randomized": 7}, 2.0)
    assert isinstance(d.lr, float) and d.lr_schedule == [[0, 0.5], [10, 0.1]]
    assert from_table(Doc, {"name": "a"}, _err).presets == {"paper": 5}  # a mapping's default, a fresh copy each time
    assert from_table(Doc, {"name": "a"}, _err).presets is not from_table(Doc, {"name": "a"}, _err).presets


@pytest.mark.parametrize("table_, message", [
    ({}, "name = nothing: a required key"),
    ({"name": "a", "colour": 1}, "colour = 1: unknown key(s) ['colour']; known: name, lr,"),
    ({"name": "a b"}, "name = 'a b': must be a non-empty word"),
    ({"name": "a", "lr": 0}, "lr = 0: must be > 0 (in (0, 1])"),
    ({"name": "a", "lr": float("nan")}, "lr = nan: must be a finite number"),
    ({"name": "a", "steps": 101}, "steps = 101: must be <= 100 (in 1..100)"),
    ({"name": "a", "steps": True}, "steps = True: must be an integer"),
    ({"name": "a", "seeds": [1, 1]}, "seeds = [1, 1]: must be distinct"),
    ({"name": "a", "seeds": []}, "seeds = []: must be a non-empty list of choices"),
    ({"name": "a", "box": [3, 1]}, "box = [3, 1]: need low <= high"),
    ({"name": "a", "lr_schedule": [[5, 0.1], [2, 0.1]]}, "lr_schedule = [[5, 0.1], [2, 0.1]]: must be [[env step, value]"),
    ({"name": "a", "presets": {"nowhere": 1}}, "presets.nowhere = 1: not one of paper, randomized"),
    ({"name": "a", "presets": {"paper": 51}}, "presets.paper = 51: must be <= 50 (in 0..50)"),
    ({"name": "a", "presets": [1]}, "presets = [1]: must be a table of name = value"),
    ({"name": "a", "inner": {"gain": -1}}, "inner.gain = -1: must be >= 0 (in [0, 10])"),
    ({"name": "a", "inner": 3}, "inner = 3: must be a table"),
])
def test_each_rule_refuses_with_the_key_and_its_range(table_, message):
    with pytest.raises(Bad) as exc:
        from_table(Doc, table_, _err)
    assert str(exc.value).startswith(message), str(exc.value)


def test_an_override_stands_in_for_a_required_key():
    assert from_table(Doc, {}, _err, name="cli").name == "cli"


@dataclass
class Step:
    REQUIRED: ClassVar[tuple[str, ...]] = ("name",)
    name: str = word("x")
    gain: float = number(1.0, 0.0, 10.0)


@dataclass
class Plan:
    """An array of tables and the rules between keys, declared as data."""

    CONFLICTS: ClassVar = (("fast", "careful", "one pace"),)
    NEEDS: ClassVar = (("retries", "fallback", "what a retry falls back to"),)
    BELOW: ClassVar = (("low_m", "high_m"),)
    step: tuple = tables(Step, key="name", at_least=1)
    fast: bool = False
    careful: bool = False
    retries: int = integer(0, 0, 5)
    fallback: str = ""
    low_m: float = number(0.5, 0.0)
    high_m: float = number(2.0, 0.0)


def test_an_array_of_tables_reads_each_into_its_class():
    p = from_table(Plan, {"step": [{"name": "a"}, {"name": "b", "gain": 2}], "retries": 1, "fallback": "land"}, _err)
    assert [(s.name, s.gain) for s in p.step] == [("a", 1.0), ("b", 2.0)] and isinstance(p.step, tuple)


@pytest.mark.parametrize("table_, message", [
    ({}, "step = nothing: need at least one [[step]] table"),
    ({"step": {"name": "a"}}, "step = {'name': 'a'}: must be an array of tables ([[step]])"),
    ({"step": [{"name": "a"}, {"name": "a"}]}, "step[1].name = 'a': names two [[step]] tables"),
    ({"step": [{"name": "a"}, {"gain": 1}]}, "step[1].name = nothing: a required key"),
    ({"step": [{"name": "a", "gain": 11}]}, "step[0].gain = 11: must be <= 10 (in [0, 10])"),
    ({"step": [{"name": "a"}], "fast": True, "careful": True}, "fast = True: cannot be combined with careful = True (one pace)"),
    ({"step": [{"name": "a"}], "retries": 2}, "retries = 2: needs a fallback (what a retry falls back to)"),
    ({"step": [{"name": "a"}], "low_m": 3.0}, "low_m = 3.0: must be below high_m 2.0"),
])
def test_tables_and_the_rules_between_keys_refuse_naming_the_key(table_, message):
    with pytest.raises(Bad) as exc:
        from_table(Plan, table_, _err)
    assert str(exc.value).startswith(message), str(exc.value)
