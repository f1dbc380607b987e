"""docs/configuration.md is what scripts/gen_config_doc.py makes of the settings dataclasses."""

from __future__ import annotations

import subprocess
import sys

from tests import ROOT


def test_configuration_doc_is_generated_and_up_to_date(tmp_path):
    out = tmp_path / "configuration.md"
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_config_doc.py"), str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert text == (ROOT / "docs" / "configuration.md").read_text(), (
        "docs/configuration.md is stale: run python3 scripts/gen_config_doc.py")
    for table in ("[vsl_node]", "[mocap_bridge]", "[record]", "[teleop]", "[scheduler]"):
        assert f"## `{table}`" in text, table
    # meanings come from the docstrings and field comments
    assert "| `flush_s` | `0.5` | finish the chunk and flush the file this often" in text
    assert "| `sysid` | `255` | our GCS system id |" in text or "| `sysid` |" in text
    assert "| `host` | `None` | the system's address" in text
    assert "VISION_POSITION_ESTIMATE" in text
