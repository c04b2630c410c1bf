"""Configuration files an operator (or a broken disk) might hand the daemon, for the fuzz test
and the long run in ``bench/config_fuzz.py``.

A document starts as a mapping over the schema's own keys (so the fuzz reaches deep into the
validation, not only the YAML parser), with values of the right type, the wrong type or none,
dumped as YAML; then some of: YAML's risky features (anchors and aliases, merge keys, tags such
as ``!!python/object`` and ``!!timestamp``, deep nesting), a key given twice, control
characters, bytes that are not UTF-8, flipped bytes, a cut. :func:`check_one` holds the loader
to its promise: a :class:`~mocapd.config.Config`, or a :class:`~mocapd.config.ConfigError`
whose text begins with the file's name; never anything else.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import msgspec
import yaml

from mocapd.config import Config, ConfigError, Document, load_config


def _paths() -> tuple[dict[str, list[str]], dict[str, Any]]:
    """Each mapping of the schema (``""``, ``tracker``, ``mqtt.tls`` ...) and its keys, and
    each key's default (a value of the right type)."""
    schema = msgspec.json.schema(Document)
    defs = schema["$defs"]
    out: dict[str, list[str]] = {}
    defaults: dict[str, Any] = {}

    def walk(node: dict[str, Any], prefix: str) -> None:
        for branch in node.get("anyOf", [node]):
            if "$ref" in branch:
                target = defs[branch["$ref"].rsplit("/", 1)[1]]
                out[prefix] = list(target.get("properties", {}))
                for key, sub in target.get("properties", {}).items():
                    if "default" in sub:
                        defaults[f"{prefix}.{key}".lstrip(".")] = sub["default"]
                    walk(sub, f"{prefix}.{key}".lstrip("."))

    walk(schema, "")
    out["fill"] = [k for k in out["fill"] if k != "interp"] + [
        "context_frames",
        "curve",
        "a",
        "weights",
        "aim_frames",
        "noise_gate",
    ]
    out["skeleton"] = ["1", "2", "3"]
    return out, defaults


PATHS, DEFAULTS = _paths()
FRAGMENTS = [
    "x: &a [1, 2, 3]\ny: *a\n",
    "base: &b {driver: liberty}\ntracker: {<<: *b, rate_hz: 240}\n",
    "tracker: !!python/object:os.system {driver: liberty}\n",
    "tracker: {driver: !!binary 'not base64!'}\n",
    "tracker: {driver: liberty, name: 2023-13-45}\n",
    "tracker: {driver: liberty, rate_hz: !!float 'fast'}\n",
    "tracker: {driver: liberty}\ntracker: {driver: flock}\n",
    "a: &r [*r]\n",
    "[" * 3000 + "]" * 3000 + "\n",
    "{" * 500 + "\n",
    'tracker: {driver: liberty, name: "lab\\x00\\x1b[31m\\u2028x"}\n',
    "\t- tab\n",
    "? [1, 2]\n: 3\n",
    "%YAML 1.1\n---\na: 1\n---\nb: 2\n",
    "skeleton: {2: 1, 2: 3}\n",
    "mqtt: {password: hunter2}\n",
    "fill: {glitch: true}\n",
]


def _value(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(12 if depth < 2 else 9)
    if kind == 0:
        return None
    if kind == 1:
        return rng.choice([True, False])
    if kind == 2:
        return rng.choice([0, 1, -1, 2, 3, 240, 65536, 10**12, -(10**30)])
    if kind == 3:
        return rng.choice([0.0, -0.5, 1e-9, 1e308, float("inf"), float("nan"), 0.25])
    if kind in (4, 5):
        return rng.choice(["", "cm", "hold", "liberty", "auto", "a/b", "#", "x" * 300, "\x07"])
    if kind == 6:
        return "".join(chr(rng.randrange(0x20, 0x3000)) for _ in range(rng.randrange(8)))
    if kind in (7, 8):
        return [rng.choice([1, 2, 0.5, "x"]) for _ in range(rng.randrange(5))]
    if kind in (9, 10):
        return {rng.choice(["a", 1, "driver"]): _value(rng, depth + 1) for _ in range(3)}
    return [_value(rng, depth + 1) for _ in range(rng.randrange(4))]


def _mapping(rng: random.Random, prefix: str) -> dict[Any, Any]:
    keys = PATHS.get(prefix, [])
    out: dict[Any, Any] = {}
    for key in rng.sample(keys, rng.randrange(len(keys) + 1)) if keys else []:
        sub = f"{prefix}.{key}".lstrip(".")
        if sub in PATHS and rng.random() < 0.8:
            value = _mapping(rng, sub)
        elif sub in DEFAULTS and rng.random() < 0.6:
            value = DEFAULTS[sub]
        else:
            value = _value(rng)
        out[int(key) if prefix == "skeleton" else key] = value
    if rng.random() < 0.05:
        out[rng.choice(["extra", "max_gap_frame", 7])] = _value(rng)
    if prefix == "" and rng.random() < 0.95:
        out["tracker"] = _mapping(rng, "tracker")
    if prefix == "tracker" and rng.random() < 0.9:
        out["driver"] = rng.choice(["liberty", "patriot", "fastrak", "flock", "nope"])
    return out


def document(rng: random.Random) -> bytes:
    """One configuration file's bytes."""
    try:
        text = yaml.safe_dump(_mapping(rng, ""), sort_keys=False, allow_unicode=True)
    except (yaml.YAMLError, ValueError):
        text = "tracker: {driver: liberty}\n"
    if rng.random() < 0.3:
        text += rng.choice(FRAGMENTS)
    data = bytearray(text.encode("utf-8"))
    for _ in range(rng.choice([0, 0, 0, 1, 3])):
        if data:
            i = rng.randrange(len(data))
            data[i] = rng.choice([0x00, 0x0A, 0x3A, 0x26, 0x2A, 0xFF, 0xC3, rng.randrange(256)])
    if data and rng.random() < 0.1:
        del data[rng.randrange(len(data)) :]
    if rng.random() < 0.05:
        data = bytearray(b"\xef\xbb\xbf") + data
    return bytes(data)


def check_one(path: Path) -> Config | ConfigError:
    """Load ``path``: a Config, or the ConfigError naming it; anything else propagates."""
    try:
        return load_config(path)
    except ConfigError as e:
        assert str(e).startswith(f"{path}: "), str(e)
        assert "\n" not in str(e), str(e)
        return e
