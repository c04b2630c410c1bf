"""Reading a configuration file: YAML in, a validated :class:`Config` out, or the first problem
as ``FILE: key.path: problem`` (:mod:`mocapd.config.errors`).

The document is checked against :class:`~mocapd.config.schema.Document` (unknown keys are
errors: a typo stops the daemon instead of leaving a default in force); then come the checks
and defaults that span sections.
"""

from __future__ import annotations

import math
import os
import socket
from typing import Any

from msgspec.structs import asdict, replace

from mocapd.config.errors import ConfigError, convert
from mocapd.config.schema import (
    DEFAULT_MAX_DELAY_SLACK_S,
    MAX_HELD_FRAMES,
    Document,
    FillConfig,
)
from mocapd.config.types import PATTERNS
from mocapd.config.yamlfile import load_yaml


class Config(Document, frozen=True):
    """The whole configuration, validated, every derived default filled in: the document's
    sections (a new section is a field of :class:`Document` only) and where it was read from."""

    source: str = "<config>"
    """The file it was read from (for messages); not a key of the file."""


def load_config(path: str | os.PathLike[str]) -> Config:
    """Read and validate ``path``; raise :class:`ConfigError` on the first problem found."""
    file = os.fspath(path)
    return _resolve(file, load_yaml(file))


def parse_config(text: str, file: str = "<config>") -> Config:
    """Validate YAML ``text`` (``file`` names it in messages)."""
    return _resolve(file, load_yaml(file, text.encode("utf-8", "surrogatepass")))


def _resolve(file: str, data: object) -> Config:
    """The document checked against the schema (with each section's own checks and defaults),
    then what spans sections: the skeleton's stations, the hold bound at the tracker's rate and
    the frame store's bound, the names that default to the tracker's."""
    from mocapd.interp import Skeleton

    if data is None:
        raise ConfigError(file, "tracker.driver", "is required (the file is empty)")
    doc = convert(file, _prepared(file, data), Document, PATTERNS)
    t, f, mqtt, lsl = doc.tracker, doc.fill, doc.mqtt, doc.lsl
    for child, parent in doc.skeleton.items():
        for s, what in ((child, "station"), (parent, "parent")):
            if s not in t.stations:
                raise ConfigError(file, f"skeleton.{child}", f"{what} {s} is not in"
                                  f" tracker.stations {list(t.stations)}")  # fmt: skip
    try:
        Skeleton.from_parents(t.stations, doc.skeleton)
    except ValueError as e:
        raise ConfigError(file, "skeleton", str(e)) from None
    rate, gap, ahead = t.rate_hz, f.max_gap_frames, f.lookahead_frames
    delay = f.max_delay_s or (gap + ahead + 1) / rate + DEFAULT_MAX_DELAY_SLACK_S
    held = math.ceil(delay * rate) + gap + 2 * (f.settings().context_frames + ahead) + 64
    if held > MAX_HELD_FRAMES:
        raise ConfigError(file, "fill", f"a fill would need {held} frames kept (max_delay_s at"
                          f" rate_hz, max_gap_frames, context and look-ahead), more than the"
                          f" {MAX_HELD_FRAMES} the frame store holds")  # fmt: skip
    mqtt = mqtt and replace(mqtt, client_id=mqtt.client_id or f"mocapd-{t.name}")
    lsl = lsl and replace(lsl, name=lsl.name or t.name, source_id=lsl.source_id
                          or f"mocapd-{t.name}@{socket.gethostname()}")  # fmt: skip
    return Config(**{**asdict(doc), "fill": replace(f, max_delay_s=delay), "mqtt": mqtt,
                     "lsl": lsl}, source=file)  # fmt: skip


def _prepared(file: str, data: object) -> object:
    """The document with empty keys of the sections dropped (an empty key means its default)
    and the interpolator's keys of ``fill`` moved to ``fill.interp``, where a null means
    "never", not a default."""
    from mocapd.interp import FillSettings

    if not isinstance(data, dict):
        return data
    doc: dict[Any, Any] = {"tracker": {}} | {k: {} if v is None else v for k, v in data.items()}
    for name in {"tracker", "mqtt", "jsonl", "lsl"} & set(doc):
        doc[name] = _drop_nulls(doc[name])
    if isinstance(mqtt := doc.get("mqtt"), dict) and "password" in mqtt:
        raise ConfigError(file, "mqtt.password", "a password never goes in the YAML file: put it"
                          " in a file readable only by the daemon (mqtt.password_file) or in an"
                          " environment variable (mqtt.password_env)")  # fmt: skip
    if isinstance(fill := doc.get("fill"), dict):
        if "interp" in fill:
            raise ConfigError(file, "fill.interp", "unknown key")
        if "glitch" in fill:
            raise ConfigError(file, "fill.glitch", "is fill.gate_speed_m_s and"
                              " fill.gate_turn_deg_s (on by default)")  # fmt: skip
        keys = {"preset", *FillSettings.__dataclass_fields__} - set(FillConfig.__struct_fields__)
        own = {k: v for k, v in fill.items() if k not in keys}
        doc["fill"] = {**_drop_nulls(own), "interp": {k: v for k, v in fill.items() if k in keys}}
    return doc


def _drop_nulls(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _drop_nulls(x) for k, x in v.items() if x is not None}
    return v
