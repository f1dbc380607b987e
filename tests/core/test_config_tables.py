"""A misspelt config table or key is a start-up error that says what was meant (issue 22), and
the list of tables (core/config.py `TABLES`) is the one the code reads and the docs name."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

from groundstation.cli import main
from groundstation.core.config import TABLES, ConfigError, load, table_keys
from tests import ROOT


def _toml(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "gs.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize(("text", "words"), [
    ("[telop]\nhold_timeout_s = 0.1\n", r"unknown table \[telop\]; did you mean \[teleop\]\?"),
    ("[mavlnk]\nsysid = 200\n", r"unknown table \[mavlnk\]; did you mean \[mavlink\]\?"),
    ("[recod]\nmax_s = 60\n", r"did you mean \[record\]\?"),
    ("[teleop]\nhold_timout_s = 0.1\n", r"\[teleop\]: unknown key\(s\) hold_timout_s; did you mean hold_timeout_s\?"),
    ("[mavlink]\nsysid = 200\nstream_rate = {}\n", r"\[mavlink\]: .*did you mean stream_rates\?"),
    ("[sim]\nsitl_speedup = 2\nsedd = 3\n", r"\[sim\]: unknown key\(s\) sedd; did you mean seed\?"),
    ("[teleop]\nhold_timout_s = 1\nalign_timout_s = 2\n",
     r"did you mean align_timeout_s for align_timout_s, hold_timeout_s for hold_timout_s\?"),
    ("vehicel = \"uav2\"\n", r"unknown key\(s\) vehicel.*did you mean vehicle\?"),
])
def test_a_misspelt_table_or_key_is_an_error_naming_the_fix(tmp_path: Path, text: str, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        load(_toml(tmp_path, text), env={})


def test_nothing_close_lists_what_there_is(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as e:
        load(_toml(tmp_path, "[zzqq]\na = 1\n"), env={})
    assert "did you mean" not in str(e.value)
    assert all(f"[{t}]" in str(e.value) for t in TABLES)


def test_every_command_stops_at_start_up_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _toml(tmp_path, "[telop]\nhold_timeout_s = 0.1\n")
    for argv in (["run"], ["demo"], ["sim"]):
        assert main([*argv, "--config", str(f)]) == 2, argv
        assert "did you mean [teleop]?" in capsys.readouterr().err, argv


def test_every_table_with_real_keys_loads(tmp_path: Path) -> None:
    # the positive control: one real key of each table (the endpoint one where a table has it)
    text = ""
    for name in TABLES:
        key = {"mavlink": "url", "mqtt": "url", "record": "path"}.get(name) or sorted(table_keys(name))[0]
        value = {"url": '"udpin:0.0.0.0:14550"' if name == "mavlink" else '"embedded"', "path": '"x.mcap"'}
        text += f"[{name}]\n{key} = {value.get(key, '1')}\n"
    cfg = load(_toml(tmp_path, text), env={})
    assert set(cfg.sections) == set(TABLES)


def _tables_read_in_the_source() -> set[str]:
    """Every `config.section("x", ...)` and `sections.get("x")` in the product's code."""
    found: set[str] = set()
    for tree in ("groundstation", "devices", "sim"):
        for path in (ROOT / tree).rglob("*.py"):
            if tree == "groundstation" and path.relative_to(ROOT / tree).parts[0] in ("devices", "sim"):
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.args and isinstance(node.args[0], ast.Constant)
                        and isinstance(node.args[0].value, str)):
                    f = node.func
                    if f.attr == "section" or (f.attr == "get" and isinstance(f.value, ast.Attribute)
                                               and f.value.attr == "sections"):
                        found.add(node.args[0].value)
    return found


def test_the_tables_are_those_the_code_reads_and_the_docs_name() -> None:
    read = _tables_read_in_the_source()
    assert read, "no config.section() call found"
    assert read - set(TABLES) == set(), f"tables read but not declared in core/config.py TABLES: {read - set(TABLES)}"
    # the generated reference documents each declared table
    generated = set(re.findall(r"^## `\[([a-z_0-9]+)\]`", (ROOT / "docs" / "configuration.md").read_text(), re.M))
    assert set(TABLES) - {"fleet"} == generated
    # and docs/interfaces.md's list names them all
    text = (ROOT / "docs" / "interfaces.md").read_text()
    para = text[text.index("`--config FILE` tables:"):]
    para = para[:para.index("A table or a key")]  # the list, not the misspelt example after it
    assert set(re.findall(r"`\[([a-z_0-9]+)\]`", para)) == set(TABLES)


def test_gen_config_doc_lists_the_same_tables() -> None:
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import gen_config_doc
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    assert {name for name, _, _ in gen_config_doc.SECTIONS} | {"mocap_bridge", "fleet"} == set(TABLES)
