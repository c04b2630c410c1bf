"""The value types of the configuration schema (:mod:`mocapd.config`): constrained strings
with the words their errors use, seconds, stations, and how a key's meaning is attached.

They are checked by :mod:`msgspec` as the document is converted; :mod:`mocapd.config.errors`
puts a pattern's finding in the words of :data:`PATTERNS`.
"""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
from msgspec import Meta

_CONTROL = r"\x00-\x1f\x7f-\x9f\u2028\u2029"
NAME_PATTERN = rf"^[^{_CONTROL}+#/]+$"
TOPIC_PATTERN = rf"^[^{_CONTROL}+#/]([^{_CONTROL}+#]*[^{_CONTROL}+#/])?$"
TEXT_PATTERN = rf"^[^{_CONTROL}]+$"  # paths, hosts, user names
PATTERNS = {  # what each asks for, in the words of an error
    NAME_PATTERN: "must be printable characters without '+', '#' or '/' (it becomes an MQTT"
    " topic level, a client id and log text)",
    TEXT_PATTERN: "must be printable characters (it is shown in log lines)",
    TOPIC_PATTERN: "must be an MQTT topic of printable characters, without wildcards ('+', '#')"
    " or a leading or trailing '/'",
}


def doc(text: str, unit: str | None = None, derived: str | None = None, **limits: Any) -> Meta:
    """A key's meaning, unit, range and (``derived``) how a default that depends on other keys
    is found; the table generator and the JSON Schema read them from here."""
    extra = {k: v for k, v in (("unit", unit), ("derived", derived)) if v is not None}
    return Meta(description=text, extra=extra, **limits)


Seconds = Annotated[float, Meta(gt=0, le=86400)]
Backoff = tuple[Seconds, Seconds]
Name = Annotated[str, Meta(min_length=1, max_length=128, pattern=NAME_PATTERN)]
Baud = Annotated[int, Meta(ge=1, le=4_000_000)]
Text = Annotated[str, Meta(min_length=1, max_length=4096, pattern=TEXT_PATTERN)]
Station = Annotated[int, Meta(ge=1, le=64)]
Vec3 = tuple[float, float, float]


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every section: immutable, keyword-only, unknown keys rejected."""


def ordered(key: str, pair: tuple[float, float]) -> None:
    """A (min, max) pair in order, or ``ValueError("key: problem")``."""
    if pair[1] < pair[0]:
        raise ValueError(f"{key}: max ({pair[1]:g}) is below min ({pair[0]:g})")
