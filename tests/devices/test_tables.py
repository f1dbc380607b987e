"""devices/tables.py: settings tables validated by pydantic, with errors naming the key and the fix."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

import pytest
from pydantic import Field

from groundstation.devices.tables import TableError, build, revalidate


@dataclasses.dataclass
class Table:
    rate_hz: Annotated[float, Field(gt=0, le=200)] = 10.0
    retries: Annotated[int, Field(ge=1)] = 3
    mode: Literal["last", "all"] = "last"
    on: bool = False
    hosts: list[str] = dataclasses.field(default_factory=list)
    lo: float = 0.0
    hi: float = 1.0

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"lo must be below hi, got {self.lo} and {self.hi}")


def test_lax_values_become_typed() -> None:
    t = build(Table, {"rate_hz": "20", "on": "yes", "hosts": "10.0.0.1", "retries": 2.0}, "[t]")
    assert t == Table(rate_hz=20.0, on=True, hosts=["10.0.0.1"], retries=2)
    assert build(Table, {}, "[t]") == Table()


@pytest.mark.parametrize("data, words", [
    ({"rate_hz": "fast"}, r"\[t\]\.rate_hz: expected a number, got 'fast'"),
    ({"rate_hz": True}, r"\[t\]\.rate_hz: expected a number, got True"),
    ({"rate_hz": 0}, r"\[t\]\.rate_hz: 0 must be a positive number"),
    ({"rate_hz": 500}, r"\[t\]\.rate_hz: 500 is out of range: must be at most 200"),
    ({"rate_hz": float("nan")}, r"\[t\]\.rate_hz: .*(finite|positive)"),
    ({"retries": 0}, r"\[t\]\.retries: 0 is out of range: must be at least 1"),
    ({"retries": 1.5}, r"\[t\]\.retries: expected a whole number"),
    ({"mode": "every"}, r"\[t\]\.mode: 'every' must be 'last' or 'all'"),
    ({"on": "maybe"}, r"\[t\]\.on: expected true or false"),
    ({"hosts": [1]}, r"\[t\]\.hosts\[0\]: expected text"),
    ({"lo": 2.0}, r"\[t\]\.lo must be below hi, got 2.0 and 1.0"),
    ({"rat_hz": 1}, r"\[t\]: unknown key\(s\) rat_hz; known keys: hi, hosts, lo, mode, on, rate_hz, retries"),
])
def test_errors_name_the_key_and_the_fix(data: dict[str, object], words: str) -> None:
    with pytest.raises(TableError, match=words):
        build(Table, data, "[t]")


def test_not_a_table_and_revalidate() -> None:
    with pytest.raises(TableError, match=r"\[t\]: expected a table"):
        build(Table, [1, 2], "[t]")  # type: ignore[arg-type]
    t = Table()
    assert revalidate(t, "[t]", rate_hz=50) == Table(rate_hz=50.0)
    with pytest.raises(TableError, match="rate_hz"):
        revalidate(t, "[t]", rate_hz=-1)
    assert t == Table()  # unchanged
