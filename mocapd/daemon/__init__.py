"""Asyncio wiring around the drivers and the interpolator: serial, MQTT, files, systemd, CLI."""
