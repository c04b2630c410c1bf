"""``mocapd check-config -c CONFIG``: validate a configuration without touching any device."""

from __future__ import annotations

import argparse
import os
import sys

from mocapd.config import ConfigError, load_config

HELP = "validate a configuration file and print what it sets up"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", required=True, metavar="CONFIG", help="YAML file")


def main(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        m = config.mqtt
        if (
            m is not None
            and m.password_file is not None
            and not os.access(m.password_file, os.R_OK)
        ):
            raise ConfigError(
                config.source, "mqtt.password_file", f"{m.password_file} is not readable"
            )
    except ConfigError as e:
        print(f"mocapd check-config: {e}", file=sys.stderr)
        return 2
    print(f"{config.source}: ok")
    print(config.summary())
    return 0
