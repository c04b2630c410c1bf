"""Configuration errors as ``FILE: key.path: problem``: the schema's findings in the words of the
file, not of the library that checks it.

:func:`convert` checks a document against a :mod:`msgspec` type and turns the first finding
(``Expected `int` >= 1 - at `$.fill.max_gap_frames```) into ``fill.max_gap_frames: must be at
least 1, not 0``, looking up the value in the document and the allowed choices in the type's
JSON Schema. A section's own cross-key checks (``__post_init__``) raise ``ValueError("key:
problem")`` and come out the same way.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from typing import Any, TypeVar

import msgspec

T = TypeVar("T")

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?P<of_key>key` in `)?\$(?P<path>.*)`)?$", re.S)
_PART = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_BOUND = re.compile(r"^Expected `\w+` (?:of length )?(?P<op>>=|<=|>|<) (?P<n>\S+)$")
_TYPES = {
    "int": "an integer", "float": "a number", "str": "a string", "bool": "true or false",
    "array": "a list", "object": "a mapping", "null": "empty",
}  # fmt: skip
_WORDS = {">=": "at least", "<=": "at most", ">": "above", "<": "below"}


class ConfigError(ValueError):
    """A configuration problem, formatted ``<file>: <key>: <problem>``."""

    def __init__(self, file: str, key: str, problem: str) -> None:
        self.file = file
        self.key = key
        self.problem = problem
        super().__init__(f"{file}: {key}: {problem}" if key else f"{file}: {problem}")


def convert(file: str, data: object, type_: type[T], patterns: Mapping[str, str]) -> T:
    """``data`` as a ``type_``; a :class:`ConfigError` naming the first key that does not fit.
    ``patterns``: what each string pattern of the schema asks for, in words."""
    try:
        return msgspec.convert(data, type_, strict=True)
    except msgspec.ValidationError as e:
        raise translate(file, str(e), data, type_, patterns) from None


def translate(
    file: str, text: str, data: object, type_: type, patterns: Mapping[str, str]
) -> ConfigError:
    """The :class:`ConfigError` for msgspec's message ``text`` about ``data``."""
    m = _AT.match(text)
    assert m is not None  # the pattern matches any text
    msg, parts = m["msg"], [a or b for a, b in _PART.findall(m["path"] or "")]
    parts = _dict_keys(data, parts, type_)
    key = _dotted(parts)
    if f := re.match(r"Object (contains unknown|missing required) field `(.*)`$", msg):
        problem = "unknown key" if f[1] == "contains unknown" else "is required"
        return ConfigError(file, _join(key, f[2]), problem)
    if not msg.startswith(("Expected `", "Invalid enum value")):  # a section's own check
        sub, sep, rest = msg.partition(": ")
        if sep and re.fullmatch(r"\w+(\.\w+)*", sub):
            return ConfigError(file, _join(key, sub), rest)
        return ConfigError(file, key, msg)
    if m["of_key"]:
        want = _TYPES.get(msg.removeprefix("Expected `").split("`")[0], "another type")
        return ConfigError(file, key, f"has a key that is not {want}")
    found, value = _lookup(data, parts)
    shown = f", not {_show(value)}" if found else ""
    node = _node(_schema(type_), parts)
    if "enum" in node:
        return ConfigError(file, key, f"must be one of {', '.join(map(str, node['enum']))}{shown}")
    if p := re.match(r"Expected `str` matching regex '(.*)'$", msg, re.S):
        words = {repr(k)[1:-1]: v for k, v in patterns.items()}.get(p[1], f"must match {p[1]}")
        return ConfigError(file, key, words + shown)
    if b := _BOUND.match(msg):
        if " of length " in msg and b["op"] == ">=" and b["n"] == "1":
            return ConfigError(file, key, f"must not be empty{shown}")
        if " of length " in msg:
            what = "characters" if "`str`" in msg else "items"
            return ConfigError(file, key, f"must have {_WORDS[b['op']]} {b['n']} {what}{shown}")
        if b["op"] == ">" and float(b["n"]) == 0:
            return ConfigError(file, key, f"must be positive{shown}")
        return ConfigError(file, key, f"must be {_WORDS[b['op']]} {b['n']}{shown}")
    if t := re.match(r"Expected `(.*?)`(?: of length (\d+))?, got .*$", msg):
        want = " or ".join(_TYPES.get(x, x) for x in t[1].split(" | "))
        size = f" of {t[2]} items" if t[2] else ""
        return ConfigError(file, key, f"must be {want}{size}{shown}")
    return ConfigError(file, key, msg + shown)


_KEY = "="
"""Marks a part that is a mapping's key (msgspec writes ``[...]`` for it), not a list index."""


def _dict_keys(data: object, parts: list[str], type_: type) -> list[str]:
    """``parts`` with each ``...`` (a value of a mapping, whose key msgspec does not name)
    replaced by the key: the first whose entry alone still fails the schema."""
    if "..." not in parts:
        return parts
    i = parts.index("...")
    found, mapping = _lookup(data, parts[:i])
    if not found or not isinstance(mapping, dict):
        return parts
    for k, v in mapping.items():
        trial = _with(data, parts[:i], {k: v})
        try:
            msgspec.convert(trial, type_, strict=True)
        except msgspec.ValidationError:
            return [*parts[:i], _KEY + str(k), *_dict_keys(trial, parts[i + 1 :], type_)]
    return parts


def _with(data: object, parts: list[str], value: object) -> object:
    """A copy of ``data`` with the item at ``parts`` (found by :func:`_lookup`) replaced."""
    if not parts:
        return value
    head, rest = parts[0], parts[1:]
    if isinstance(data, dict):
        k = _key_in(data, head)
        return {**data, k: _with(data[k], rest, value)}
    assert isinstance(data, list | tuple)
    items = list(data)
    items[int(head)] = _with(items[int(head)], rest, value)
    return items


def _key_in(data: dict[Any, Any], part: str) -> object:
    """The key of ``data`` that ``part`` names (a mapping's keys may be numbers)."""
    name = part.removeprefix(_KEY)
    for k in data:
        if str(k) == name:
            return k
    return name


def _dotted(parts: list[str]) -> str:
    out = ""
    for p in parts:
        if p.startswith(_KEY):
            out += "." + p[1:]
        else:
            out += f"[{p}]" if p.isdigit() else "" if p == "..." else ("." if out else "") + p
    return out


def _join(key: str, sub: str) -> str:
    return f"{key}.{sub}" if key else sub


def _lookup(data: object, parts: list[str]) -> tuple[bool, object]:
    for p in parts:
        if isinstance(data, dict) and (k := _key_in(data, p)) in data:
            data = data[k]
        elif isinstance(data, list | tuple) and p.isdigit() and int(p) < len(data):
            data = data[int(p)]
        else:
            return False, None
    return True, data


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@functools.cache
def _schema(type_: type) -> dict[str, Any]:
    return msgspec.json.schema(type_)


def _node(schema: dict[str, Any], parts: list[str]) -> dict[str, Any]:
    """The JSON Schema node at ``parts`` (``{}`` where the path leaves the schema)."""
    defs = schema.get("$defs", {})

    def deref(n: dict[str, Any]) -> dict[str, Any]:
        while "$ref" in n:
            n = defs[n["$ref"].rsplit("/", 1)[1]]
        return n

    node = deref(schema)
    for p in parts:
        branches = [deref(b) for b in node.get("anyOf", [node])]
        nxt: dict[str, Any] | None = None
        for b in branches:
            if p in b.get("properties", {}):
                nxt = b["properties"][p]
            elif p.isdigit() and "prefixItems" in b and int(p) < len(b["prefixItems"]):
                nxt = b["prefixItems"][int(p)]
            elif (p.isdigit() or p == "...") and isinstance(b.get("items"), dict):
                nxt = b["items"]
            elif p == "..." and isinstance(b.get("additionalProperties"), dict):
                nxt = b["additionalProperties"]
            if nxt is not None:
                break
        if nxt is None:
            return {}
        node = deref(nxt)
    return node
