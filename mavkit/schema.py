"""Declarative checks for config dataclasses: a field's kind, range and choices in its metadata, one checker.

    from mavkit.schema import check_fields, choice, integer, number

    @dataclass
    class Cfg:
        lr: float = number(2.5e-4, 0.0, 1.0, lo_open=True)   # must be > 0 (in (0, 1]), must be <= 1 (...)
        n_step: int = integer(3, 1)                          # must be >= 1
        target_update: str = choice("hard", ("hard", "soft"))
        double: bool = True                                  # by its annotation: must be true or false

        def __post_init__(self):
            check_fields(self, lambda key, value, why: ValueError(f"{key} = {value!r}: {why}"))

`check_fields` walks the fields in order: a field with a rule is checked (and a number coerced to float, an
integer to int); a field without one is checked by its annotation (`bool`, `int`, `float`, `str`). Then the
class's rules between keys, declared as data: `CONFLICTS` ((key, other, why), ...: both set is refused) and
`NEEDS` ((key, other, why), ...: key set needs other set), where "set" means "not its default", and `BELOW`
((key, other), ...: key's value below other's). Anything else is
the class's own business (after the call). The first bad field raises the error the
class builds from (key, value, why), so each file keeps its own error type and message form, and every message
names the key and its allowed range: the bound it broke, then the range ("<= 1 (in (0, 1])", ">= 0").
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["Rule", "number", "integer", "choice", "word", "text", "span", "vector", "options", "schedule", "table", "tables",
           "mapping", "rule_of", "check_fields", "from_table", "dotted_error", "MISSING"]

SCHEMA_KEY = "mavkit.schema"


class _Missing:
    def __repr__(self) -> str:
        return "nothing"


MISSING = _Missing()  # the value an error is given for a required key or table a file lacks (its repr: "nothing")


@dataclass(frozen=True)
class Rule:
    kind: str  # "number" | "integer" | "choice" | "word" | "text" | "span" | "vector" | "options" | "schedule" | "table" | "tables" | "mapping" | "any"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    note: str = ""  # said after the range, e.g. "(0 = off)"
    optional: bool = False  # None is allowed too
    item: Rule | None = None  # "span" / "options": the rule of each element
    ordered: bool = True  # "span": low <= high
    lengths: tuple = ()  # "vector": the numbers of elements allowed
    none_as: str | None = None  # a string that stands for None ("random", "view-cone")
    cls: type | None = None  # "table" / "tables": the dataclass a sub-table is read into (by `from_table`)
    extra: bool = False  # "table": keys the dataclass does not name are let be (a document's descriptive keys)
    distinct: bool = False  # "options": no value twice
    key: str = ""  # "tables": a key no two tables share (their name)

    def phrase(self) -> str:
        """The allowed values, as the messages say them."""
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        fmt = (lambda x: str(int(x))) if self.kind == "integer" else (lambda x: f"{x:g}")
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            if self.kind == "integer":
                return f"in {fmt(lo)}..{fmt(hi)}"
            return f"in {'(' if self.lo_open else '['}{fmt(lo)}, {fmt(hi)}{')' if self.hi_open else ']'}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {fmt(lo)}"
        return "" if hi is None else f"{'<' if self.hi_open else '<='} {fmt(hi)}"

    def check(self, v: Any) -> tuple[Any, str | None]:
        """(the value coerced, None) or (the value, why it is refused)."""
        if v is None and self.optional or self.none_as is not None and v == self.none_as:
            return None, None
        if self.kind == "any":  # a list's items of any kind (a sweep's grid values)
            return v, None
        if self.kind in ("span", "options", "vector"):
            return self._check_list(v)
        if self.kind == "schedule":
            return self._check_schedule(v)
        if self.kind == "choice":
            return (v, None) if v in self.choices else (v, f"must be {self.phrase()}")
        if self.kind == "word":  # a name: letters, digits and the characters in `choices`
            ok = isinstance(v, str) and v and all(ch.isalnum() or ch in self.choices for ch in v)
            return (v, None) if ok else (v, f"must be a non-empty word (letters, digits, {' '.join(self.choices)})")
        if self.kind == "text":
            ok = isinstance(v, str) and bool(v.strip())
            return (v, None) if ok else (v, "must be a non-empty string" + (f" {self.note}" if self.note else ""))
        if self.kind == "integer":
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                return v, "must be an integer"
            v = int(v)
        else:
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                return v, "must be a finite number"
            v = float(v)
        lo, hi = self.lo, self.hi
        low_bad = lo is not None and (v <= lo if self.lo_open else v < lo)
        high_bad = hi is not None and (v >= hi if self.hi_open else v > hi)
        if low_bad or high_bad:
            full = self.phrase()
            if lo is not None and hi is not None:  # the bound it broke, then the whole range: "<= 5 (in [0, 5])"
                side = Rule(self.kind, lo, None, self.lo_open) if low_bad else Rule(self.kind, None, hi, hi_open=self.hi_open)
                full = f"{side.phrase()} ({full})"
            return v, f"must be {full}" + (f" {self.note}" if self.note else "")
        return v, None


    def _check_schedule(self, v: Any) -> tuple[Any, str | None]:
        """[[step, value], ...]: integer steps >= 0, rising; each value by `item`; as a list of [int, float]."""
        why = f"must be [[env step, value], ...] with rising steps >= 0 and values {self.item.phrase()}"  # type: ignore[union-attr]
        if not isinstance(v, (list, tuple)):
            return v, why
        out: list[list] = []
        for p in v:
            ok = isinstance(p, (list, tuple)) and len(p) == 2 and Rule("integer", 0).check(p[0])[1] is None
            if not ok or self.item.check(p[1])[1] is not None or (out and p[0] <= out[-1][0]):  # type: ignore[union-attr]
                return v, why
            out.append([int(p[0]), float(p[1])])
        return out, None

    def _vector_phrase(self) -> str:
        """"3 numbers (x, y, z) m", "4, 5 or 8 coefficients (...) or none"."""
        counts = [str(n) for n in self.lengths if n]
        said = counts[0] if len(counts) == 1 else ", ".join(counts[:-1]) + " or " + counts[-1]
        return f"{said} {self.choices[0] if self.choices else 'numbers'}" + (f" {self.note}" if self.note else "") \
            + (" or none" if 0 in self.lengths else "")

    def _check_list(self, v: Any) -> tuple[Any, str | None]:
        """A span ([low, high], each end by `item`) or a non-empty list of options (each by `item`), as a tuple."""
        shape = self.note or ("[low, high]" if self.ordered else "a pair [a, b]")
        n_ok = {"span": lambda n: n == 2, "options": lambda n: n > 0, "vector": lambda n: n in self.lengths}[self.kind]
        want = self._vector_phrase() if self.kind == "vector" else shape if self.kind == "span" else "a non-empty list of choices"
        if self.none_as is not None:
            want = f'"{self.none_as}" or {want}'
        if not isinstance(v, (list, tuple)) or not n_ok(len(v)):
            return v, f"must be {want}"
        out = []
        for x in v:
            x, why = self.item.check(x)  # type: ignore[union-attr]
            if why is not None:
                return v, f"{x!r} {why}"
            out.append(x)
        if self.kind == "span" and self.ordered and out[0] > out[1]:
            return v, "need low <= high"
        if self.distinct and len(set(out)) != len(out):
            return v, "must be distinct"
        return tuple(out), None


def _field(default: Any, rule: Rule, **field_kw: Any) -> Any:
    return dataclasses.field(default=default, metadata={SCHEMA_KEY: rule}, **field_kw)


def number(default: float | None, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False, note: str = "", optional: bool = False, **field_kw: Any) -> Any:
    """A finite number field (coerced to float) in the range [lo, hi] (each end open or closed, or absent);
    `optional`: None is allowed too."""
    return _field(default, Rule("number", lo, hi, lo_open, hi_open, note=note, optional=optional), **field_kw)


def integer(default: int | None, lo: int | None = None, hi: int | None = None, *, note: str = "", optional: bool = False,
            **field_kw: Any) -> Any:
    """An integer field (not a bool) in lo..hi; `optional`: None is allowed too."""
    return _field(default, Rule("integer", lo, hi, note=note, optional=optional), **field_kw)


def choice(default: Any, choices: tuple, *, optional: bool = False, **field_kw: Any) -> Any:
    """A field that must be one of `choices` (`optional`: or None)."""
    return _field(default, Rule("choice", choices=tuple(choices), optional=optional), **field_kw)


def word(default: str, chars: str = "-_", **field_kw: Any) -> Any:
    """A name: a non-empty string of letters, digits and `chars`."""
    return _field(default, Rule("word", choices=tuple(chars)), **field_kw)


def text(default: str, note: str = "", **field_kw: Any) -> Any:
    """A non-empty string (`note` says what it is for)."""
    return _field(default, Rule("text", note=note), **field_kw)


def span(default: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, integral: bool = False,
         ordered: bool = True, none_as: str | None = None, optional: bool = False, shape: str = "", **field_kw: Any) -> Any:
    """A pair of numbers (a tuple), each in [lo, hi] (integers with `integral`), low <= high unless not `ordered`;
    `none_as`: a string that stands for None (e.g. "random"), `optional`: None allowed; `shape`: how the messages
    name the pair."""
    item = Rule("integer" if integral else "number", lo, hi, lo_open)
    return _field(default, Rule("span", item=item, ordered=ordered, none_as=none_as, optional=optional, note=shape),
                  **field_kw)


def vector(default: tuple | None, n: int | tuple[int, ...], lo: float | None = None, hi: float | None = None, *,
           note: str = "", of: str = "numbers", optional: bool = False, **field_kw: Any) -> Any:
    """A fixed-length list of finite numbers (a tuple of floats), each in [lo, hi] (a bad one named `key[i]`); `n`: its
    length, or the lengths allowed (0: none); `note` says what they are ("(x, y, z) m"), `of` what to call them;
    `optional`: None is allowed too."""
    lengths = (n,) if isinstance(n, int) else tuple(n)
    return _field(default, Rule("vector", item=Rule("number", lo, hi), lengths=lengths, note=note, choices=(of,),
                                optional=optional), **field_kw)


def options(default: tuple, item: Rule, *, distinct: bool = False, **field_kw: Any) -> Any:
    """A non-empty list of choices (a tuple), each checked by `item` (e.g. `Rule("choice", choices=...)`);
    `distinct`: none twice."""
    return _field(default, Rule("options", item=item, distinct=distinct), **field_kw)


def mapping(item: Rule, keys: tuple = (), default: dict | None = None, **field_kw: Any) -> Any:
    """A table of name = value (a dict, default `default` or empty), each value checked by `item`, each name one of
    `keys` (any name when empty); errors name the dotted key."""
    return dataclasses.field(default_factory=lambda: dict(default or {}),
                             metadata={SCHEMA_KEY: Rule("mapping", item=item, choices=tuple(keys))}, **field_kw)


def tables(cls: type, *, key: str = "", at_least: int = 0, **field_kw: Any) -> Any:
    """An array of tables (`[[name]]`, default none), each read into the dataclass `cls` (a tuple; errors naming
    `name[i].key`); `key`: a key no two tables share; `at_least`: how many tables it needs."""
    return dataclasses.field(default_factory=tuple, metadata={SCHEMA_KEY: Rule("tables", at_least, cls=cls, key=key)},
                             **field_kw)


def schedule(lo: float, hi: float, *, lo_open: bool = False, **field_kw: Any) -> Any:
    """A piecewise schedule [[step, value], ...] (rising integer steps >= 0, each value in [lo, hi], `lo_open`: > lo);
    default empty (the key off)."""
    return dataclasses.field(default_factory=list, metadata={SCHEMA_KEY: Rule("schedule", item=Rule("number", lo, hi, lo_open))},
                             **field_kw)


def table(cls: type, *, optional: bool = False, extra: bool = False, **field_kw: Any) -> Any:
    """A sub-table read into the dataclass `cls` (its keys checked as `from_table` checks them, errors naming the
    dotted key); `optional`: it may be absent (None); `extra`: keys `cls` does not name are let be."""
    return _field(None, Rule("table", optional=optional, cls=cls, extra=extra), **field_kw)


def dotted_error(prefix: str, error: type = ValueError) -> Callable[[str, Any, str], Exception]:
    """The world's and the SITL's message form: `prefix.key = value: why` (`error`, e.g. mavkit.errors.ConfigError)."""
    return lambda key, value, why: error(f"{prefix}.{key} = {value!r}: {why}")


def rule_of(f: dataclasses.Field) -> Rule | None:
    return f.metadata.get(SCHEMA_KEY)


def _is_bool(v: Any) -> bool:
    return isinstance(v, bool) or (type(v).__module__ == "numpy" and type(v).__name__ in ("bool", "bool_"))


_BY_ANNOTATION = {"bool": (_is_bool, "must be true or false"),
                  "str": (lambda v: isinstance(v, str), "must be a string")}
_PLAIN = {"int": Rule("integer"), "float": Rule("number")}


def check_fields(obj: Any, error: Callable[[str, Any, str], Exception]) -> None:
    """Check every field of the dataclass instance `obj` in order (module doc); raise `error(key, value, why)`
    for the first bad one; coerced values are written back (frozen classes too)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        rule = rule_of(f) or _PLAIN.get(str(f.type))
        if rule is None:
            ok_why = _BY_ANNOTATION.get(str(f.type))
            if ok_why is not None and not ok_why[0](v):
                raise error(f.name, v, ok_why[1])
            continue
        if rule.kind == "table":
            if v is None and not rule.optional:
                raise error(f.name, v, "must be a table")
            if isinstance(v, dict):
                sub = lambda k, val, why, name=f.name: error(f"{name}.{k}" if k else name, val, why)  # noqa: E731
                object.__setattr__(obj, f.name, from_table(rule.cls, v, sub, extra=rule.extra))
            elif v is not None and not isinstance(v, rule.cls):  # type: ignore[arg-type]
                raise error(f.name, v, "must be a table")
            continue
        if rule.kind == "tables":
            object.__setattr__(obj, f.name, _read_tables(f.name, v, rule, error))
            continue
        if rule.kind == "mapping":
            if not isinstance(v, dict):
                raise error(f.name, v, "must be a table of name = value")
            for k, x in v.items():
                why = None if not rule.choices or k in rule.choices else f"not one of {', '.join(rule.choices)}"
                x, why = (x, why) if why else rule.item.check(x)  # type: ignore[union-attr]
                if why is not None:
                    raise error(f"{f.name}.{k}", x, why)
                v[k] = x
            continue
        if rule.kind == "vector" and isinstance(v, (list, tuple)):  # a bad element by its index
            for i, x in enumerate(v):
                why = rule.item.check(x)[1]  # type: ignore[union-attr]
                if why is not None:
                    raise error(f"{f.name}[{i}]", x, why)
        val, why = rule.check(v)
        if why is not None:
            raise error(f.name, v, why)
        if val is not v:
            object.__setattr__(obj, f.name, val)
    _check_between(obj, error)


def _read_tables(name: str, v: Any, rule: Rule, error: Callable[[str, Any, str], Exception]) -> tuple:
    if not isinstance(v, (list, tuple)) or not all(isinstance(t, (dict, rule.cls)) for t in v):  # type: ignore[arg-type]
        raise error(name, v, f"must be an array of tables ([[{name}]])")
    if len(v) < (rule.lo or 0):
        raise error(name, MISSING, f"need at least {'one' if rule.lo == 1 else int(rule.lo or 0)} [[{name}]] table")
    out: list = []
    for j, t in enumerate(v):
        sub = lambda k, val, why, w=f"{name}[{j}]": error(f"{w}.{k}" if k else w, val, why)  # noqa: E731
        t = from_table(rule.cls, t, sub) if isinstance(t, dict) else t  # type: ignore[arg-type]
        if rule.key and any(getattr(o, rule.key) == getattr(t, rule.key) for o in out):
            raise sub(rule.key, getattr(t, rule.key), f"names two [[{name}]] tables (each needs its own)")
        out.append(t)
    return tuple(out)


def _check_between(obj: Any, error: Callable[[str, Any, str], Exception]) -> None:
    """The class's CONFLICTS, NEEDS and BELOW (module doc): a key is set when it is not its field's default."""
    fields = {f.name: f for f in dataclasses.fields(obj)}

    def is_set(k: str) -> bool:
        f = fields[k]
        return getattr(obj, k) != (f.default if f.default_factory is dataclasses.MISSING else f.default_factory())

    for key, other, why in getattr(obj, "CONFLICTS", ()):
        if is_set(key) and is_set(other):
            raise error(key, getattr(obj, key), f"cannot be combined with {other} = {getattr(obj, other)!r} ({why})")
    for key, other, why in getattr(obj, "NEEDS", ()):
        if is_set(key) and not is_set(other):
            raise error(key, getattr(obj, key), f"needs a {other} ({why})")
    for key, other in getattr(obj, "BELOW", ()):
        if not getattr(obj, key) < getattr(obj, other):
            raise error(key, getattr(obj, key), f"must be below {other} {getattr(obj, other)}")


def from_table(cls: type, table: Any, error: Callable[[str, Any, str], Exception], *, extra: bool = False,
               base: Any = None, **overrides: Any) -> Any:
    """A dataclass `cls` from a parsed TOML or JSON table: unknown keys refused (naming the known ones; with `extra`
    let be), a list given for a tuple default made a tuple, then every field checked (`check_fields`); `overrides`
    (None ones ignored) replace the table's values, e.g. a command-line option. `base`: the instance the table's
    keys replace (default `cls()`); a sub-table given for a field that holds a dataclass is read onto that one."""
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise error("", table, "must be a table")
    names = [f.name for f in dataclasses.fields(cls)]
    if extra:
        table = {k: v for k, v in table.items() if k in names}
    unknown = sorted(k for k in table if k not in names)
    if unknown:
        raise error(unknown[0], table[unknown[0]], f"unknown key(s) {unknown}; known: {', '.join(names)}")
    for k in getattr(cls, "REQUIRED", ()):  # a class's ClassVar REQUIRED: keys a file must give
        if k not in table and overrides.get(k) is None:
            raise error(k, MISSING, "a required key")
    defaults = cls() if base is None else base
    ruled = {f.name for f in dataclasses.fields(cls) if rule_of(f)}  # a rule coerces its own value (a message shows the user's)
    kw = {}
    for k, v in table.items():
        cur = getattr(defaults, k)
        if dataclasses.is_dataclass(cur) and k not in ruled and isinstance(v, dict):  # a nested table, onto the current
            v = from_table(type(cur), v, lambda kk, vv, why, k=k: error(f"{k}.{kk}" if kk else k, vv, why), base=cur)
        kw[k] = tuple(v) if isinstance(v, list) and k not in ruled and isinstance(cur, tuple) else v
    kw.update({k: v for k, v in overrides.items() if v is not None})
    obj = dataclasses.replace(defaults, **kw)
    check_fields(obj, error)
    return obj
