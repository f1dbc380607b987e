"""`gs.param`: MAVSDK-Python's param plugin, over `/api/vehicle/params` (docs/interfaces.md).

`get_param_float/int(name)` read the ground station's cache (filled from every PARAM_VALUE;
read from the autopilot when not cached), `set_param_float/int(name, value)` return once the
autopilot echoed the new value, `get_all_params()` waits for the whole list. An unknown name is
`NotFound`, a value of the wrong type or out of range `InvalidRequest` (nothing sent), another
echoed value `Refused`, no echo `Timeout`, no vehicle `Unavailable`.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from groundstation.client.errors import InvalidRequest, Timeout

if TYPE_CHECKING:
    from groundstation.client.core import Client

__all__ = ["Param", "IntParam", "FloatParam", "AllParams"]

INT_TYPES = ("UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "UINT64", "INT64")


@dataclass(frozen=True, slots=True)
class IntParam:
    name: str
    value: int


@dataclass(frozen=True, slots=True)
class FloatParam:
    name: str
    value: float


@dataclass(frozen=True, slots=True)
class AllParams:
    """MAVSDK `AllParams` (no custom parameters on ArduPilot)."""

    int_params: list[IntParam]
    float_params: list[FloatParam]


def _path(name: str) -> str:
    n = str(name).strip()
    if not n or len(n) > 16:
        raise InvalidRequest(f"param: {name!r} is not a parameter name (1 to 16 characters)")
    return "/api/vehicle/params/" + quote(n, safe="")


class Param:
    """MAVSDK's param plugin; see the module docstring."""

    def __init__(self, client: Client) -> None:
        self._c = client

    async def _get(self, name: str) -> dict[str, Any]:
        return await self._c._get(_path(name))

    async def get_param_float(self, name: str) -> float:
        return float((await self._get(name))["value"])

    async def get_param_int(self, name: str) -> int:
        return int(round(float((await self._get(name))["value"])))

    async def _set(self, name: str, value: float) -> dict[str, Any]:
        if not math.isfinite(value):
            raise InvalidRequest(f"param {name}: {value!r} is not a finite number")
        return await self._c.request("PUT", _path(name), {"value": value}, own=True)

    async def set_param_float(self, name: str, value: float) -> None:
        await self._set(name, float(value))

    async def set_param_int(self, name: str, value: int) -> None:
        if isinstance(value, bool) or int(value) != value:
            raise InvalidRequest(f"param {name}: {value!r} is not an integer")
        await self._set(name, float(int(value)))

    async def get_all_params(self, timeout: float = 120.0) -> AllParams:  # noqa: ASYNC109
        """The whole list, once the autopilot sent all of it (downloaded on first use)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            body = await self._c._get(f"/api/vehicle/params?wait={max(0.0, min(left, 20.0)):.1f}",
                                      timeout_s=min(left, 20.0) + 10.0)
            if body.get("complete"):
                break
            if left <= 0:
                raise Timeout(f"get_all_params: {body.get('received')} of {body.get('total')} "
                              f"parameters after {timeout:g} s", detail=body)
            await asyncio.sleep(0.2)
        ints, floats = [], []
        for p in body.get("params") or ():
            if str(p.get("type")) in INT_TYPES:
                ints.append(IntParam(str(p["name"]), int(round(float(p["value"])))))
            else:
                floats.append(FloatParam(str(p["name"]), float(p["value"])))
        return AllParams(ints, floats)
