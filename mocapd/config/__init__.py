"""The daemon's YAML configuration, read once and validated at start.

:func:`load_config` and :func:`parse_config` give a :class:`Config` or raise
:class:`ConfigError` (``FILE: key.path: problem``). The package holds the schema
(:mod:`~mocapd.config.schema`), its value types (:mod:`~mocapd.config.types`), the reading and
the checks across sections (:mod:`~mocapd.config.load`), the words of its errors
(:mod:`~mocapd.config.errors`) and the bounded YAML reader (:mod:`~mocapd.config.yamlfile`).
"""

from mocapd.config.errors import ConfigError
from mocapd.config.load import Config, load_config, parse_config
from mocapd.config.schema import (
    CM_PER_UNIT,
    MAX_HELD_FRAMES,
    AlignmentConfig,
    ControlsConfig,
    Document,
    FillConfig,
    JsonlConfig,
    LslConfig,
    MqttConfig,
    TlsConfig,
    TrackerConfig,
)

__all__ = [
    "CM_PER_UNIT",
    "MAX_HELD_FRAMES",
    "AlignmentConfig",
    "Config",
    "ConfigError",
    "ControlsConfig",
    "Document",
    "FillConfig",
    "JsonlConfig",
    "LslConfig",
    "MqttConfig",
    "TlsConfig",
    "TrackerConfig",
    "load_config",
    "parse_config",
]
