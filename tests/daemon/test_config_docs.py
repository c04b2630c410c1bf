"""The README's configuration table and docs/config.schema.json are the schema's, not copies."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "config_docs.py"


def _generated() -> tuple[str, dict[str, object]]:
    """The README's table and the schema, computed from mocapd.config in a fresh interpreter."""
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); import config_docs as c;"
        " print(json.dumps([c.table(), c.json_schema()]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(SCRIPT.parent)], capture_output=True, text=True, check=True
    )
    table, schema = json.loads(out.stdout)
    return table, schema


def test_the_readme_table_is_the_one_generated_from_the_schema() -> None:
    table, _ = _generated()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert f"-->\n{table}\n<!-- config-table:end -->" in readme, (
        "README's configuration table differs from mocapd/config.py: run"
        " python scripts/config_docs.py"
    )
    for key in ("tracker.rate_hz", "mqtt.tls.{ca_file, cert_file, key_file, insecure}"):
        assert f"| `{key}` |" in table


def test_the_full_table_in_docs_is_the_one_generated_from_the_schema() -> None:
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import config_docs as c;"
        " print(c.table(compact=False))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(SCRIPT.parent)], capture_output=True, text=True, check=True
    )
    table = out.stdout.rstrip("\n")
    doc = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert f"-->\n{table}\n<!-- config-table:end -->" in doc, (
        "docs/configuration.md's table differs from mocapd/config.py: run"
        " python scripts/config_docs.py"
    )
    for key in ("mqtt.tls.ca_file", "fill.gate_speed_m_s", "tracker.controls.N.stylus"):
        assert f"| `{key}` |" in table


def test_the_json_schema_in_docs_is_current_and_rejects_unknown_keys() -> None:
    _, schema = _generated()
    on_disk = json.loads((ROOT / "docs" / "config.schema.json").read_text(encoding="utf-8"))
    assert on_disk == schema, "docs/config.schema.json is stale: run python scripts/config_docs.py"
    defs = schema["$defs"]
    assert isinstance(defs, dict)
    assert all(d.get("additionalProperties") is False for d in defs.values() if "properties" in d)
    assert defs["TrackerConfig"]["required"] == ["driver"]
    assert "context_frames" in defs["FillConfig"]["properties"]  # the interpolator's keys too


def test_the_check_mode_passes_on_the_committed_files() -> None:
    ok = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr


def test_an_independent_validator_reads_the_schema_as_the_daemon_does() -> None:
    """jsonschema (not msgspec) on docs/config.schema.json: what editors will use."""
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema is in the dev extra")
    schema = json.loads((ROOT / "docs" / "config.schema.json").read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    good = {
        "tracker": {"driver": "liberty", "name": "lab1", "rate_hz": 240, "stations": [1, 2]},
        "skeleton": {"2": 1},
        "fill": {"mode": "hold", "aim_frames": None, "weights": [1, 1, 1, 1], "gamma": "auto"},
        "mqtt": {"host": "127.0.0.1", "tls": {"ca_file": "/etc/ca.pem"}},
    }
    assert list(validator.iter_errors(good)) == []
    bad = {"tracker": {"driver": "nope", "name": "a/b", "rate_hz": -1}, "fill": {"max_gap": 3}}
    wrong = {tuple(e.path) for e in validator.iter_errors(bad)}
    assert wrong == {("fill",), ("tracker", "driver"), ("tracker", "name"), ("tracker", "rate_hz")}
