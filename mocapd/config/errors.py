"""Configuration errors as ``FILE: key.path: problem``: the schema's findings in the words of the
file, not of the library that checks it.

:func:`convert` checks a document against a :mod:`msgspec` type and turns the first finding
(``Expected `int` >= 1 - at `$.fill.max_gap_frames```) into ``fill.max_gap_frames: must be at
least 1, not 0``, looking up the value in the document and the allowed choices in the type. A
section's own cross-key checks (``__post_init__``) raise ``ValueError("key: problem")`` and come
out the same way.
"""

from __future__ import annotations

import functools
import re
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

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
_NONE = object()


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
    key, found, value, t = _walk(data, type_, parts)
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
    shown = f", not {_show(value)}" if found else ""
    if choices := [c for x in _members(t) if typing.get_origin(x) is Literal for c in x.__args__]:
        choices.sort(key=lambda c: (isinstance(c, str), c))  # as the JSON Schema lists them
        return ConfigError(file, key, f"must be one of {', '.join(map(str, choices))}{shown}")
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


def _walk(data: object, t: Any, parts: list[str]) -> tuple[str, bool, object, Any]:
    """Down msgspec's path ``parts``: the key in the file's words, whether ``data`` has a value
    there, the value and its type in the schema ``t`` (None off the schema). msgspec writes a
    mapping's value as ``[...]``; its key is the first whose entry does not fit the mapping."""
    key, found = "", True
    for p in parts:
        members = _members(t)
        if p == "...":  # a mapping's value
            d = next((x for x in members if typing.get_origin(x) is dict), None)
            entries = data.items() if found and d and isinstance(data, dict) else {}.items()
            bad = next((k for k, v in entries if not _fits({k: v}, d)), _NONE)
            found, data, t = bad is not _NONE, dict(entries).get(bad), d and typing.get_args(d)[1]
            key += f".{bad}" * found
            continue
        key += f"[{p}]" if p.isdigit() else f".{p}" if key else p
        if found and isinstance(data, dict) and p in data:
            data = data[p]
        elif found and isinstance(data, list | tuple) and p.isdigit() and int(p) < len(data):
            data = data[int(p)]
        else:
            found, data = False, None
        t = next((c for x in members if (c := _child(x, p)) is not None), None)
    return key, found, data, t


def _child(t: Any, p: str) -> Any:
    """The type of part ``p`` (a field, an index) of ``t``, or None."""
    if isinstance(t, type) and issubclass(t, msgspec.Struct):
        return _field_types(t).get(p)
    if typing.get_origin(t) is not tuple or not p.isdigit():
        return None
    args = typing.get_args(t)
    return args[0] if args[-1:] == (...,) else args[int(p)] if int(p) < len(args) else None


@functools.cache
def _field_types(cls: type[msgspec.Struct]) -> dict[str, Any]:
    return {f.name: f.type for f in msgspec.structs.fields(cls)}  # (resolving them takes a while)


def _members(t: Any) -> list[Any]:
    """The members of a union, each without its ``Annotated`` constraints."""
    while typing.get_origin(t) is typing.Annotated:
        t = t.__origin__
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(t) for m in _members(a)]
    return [t]


def _fits(value: object, type_: Any) -> bool:
    try:
        msgspec.convert(value, type_, strict=True)
    except msgspec.ValidationError:
        return False
    return True


def _join(key: str, sub: str) -> str:
    return f"{key}.{sub}" if key else sub


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
