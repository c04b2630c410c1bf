"""The live I/O around the pipeline: serial input, MQTT and JSONL sinks, systemd, the event loop."""
