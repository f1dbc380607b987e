"""The VSL Arduino's serial line protocol (see docs/vsl-serial-protocol.md) and the sigma map.

Every line is NMEA-like ASCII: `$VSL,<TYPE>[,<field>...]*HH\\r\\n`, where `HH` is the XOR of
every byte between `$` and `*` as two upper-case hex digits. The same codec is used by the
onboard node (`devices.vsl.node`) and the simulated Arduino (`sim.vsl_hardware`).

Also here, because both sides must agree on it: the map between the normalised rope twist
`x` (0 flexible .. 1 the maximum safe twist) and the stiffness sigma (`sigma_from_twist`,
`twist_from_sigma`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PREFIX = "VSL"
MAX_LINE = 96  # bytes, "$" to "\n"; longer input is garbage (a firmware line buffer is small)

# Host -> Arduino
TGT = "TGT"  # $VSL,TGT,<counts>: set the motor-position target
QRY = "QRY"  # $VSL,QRY: ask for the current target -> CUR
INF = "INF"  # $VSL,INF: ask for the firmware info / calibration line -> INF
STOP = "STOP"  # $VSL,STOP: hold where the motor is (target := encoder)
# Arduino -> host
ST = "ST"  # $VSL,ST,<ms>,<enc>,<tgt>,<pwm>,<load_raw>,<flags>: 50 Hz state
ACK = "ACK"  # $VSL,ACK,<TYPE>,<value>: a command was applied
NAK = "NAK"  # $VSL,NAK,<TYPE>,<reason>: a command was refused
CUR = "CUR"  # $VSL,CUR,<tgt>,<enc>: answer to QRY
BOOT = "BOOT"  # $VSL,BOOT,<fw>: the firmware (re)started; its target is what EEPROM held

# ST flags (a bit field, hex)
FLAG_MOVING = 0x01  # |tgt - enc| > the firmware's in-position band
FLAG_SATURATED = 0x02  # the PID output is at the PWM limit
FLAG_LOAD_STALE = 0x04  # the HX711 had no new conversion (value repeated)
FLAG_BAD_LINE = 0x08  # a line was rejected (checksum, syntax) since the previous ST
FLAG_STALL = 0x10  # saturated for > 2 s without moving: motor or rope jammed


class ProtocolError(ValueError):
    """A line that is not a valid VSL line (framing, checksum, syntax)."""


def checksum(body: str) -> int:
    """XOR of the bytes of `body` (the text between `$` and `*`)."""
    c = 0
    for b in body.encode("ascii"):
        c ^= b
    return c


def encode(kind: str, *fields: int | str) -> bytes:
    """One framed line: `encode("TGT", 1200)` -> `b"$VSL,TGT,1200*HH\\r\\n"`.

    Args:
        kind: the line type (TGT, QRY, ST, ...).
        fields: integers or ASCII text without `,` `*` `$`.
    """
    parts = [PREFIX, kind]
    for f in fields:
        s = str(int(f)) if isinstance(f, bool | int) else str(f)
        if any(c in s for c in ",*$\r\n"):
            raise ValueError(f"field {s!r} holds a reserved character")
        parts.append(s)
    body = ",".join(parts)
    return f"${body}*{checksum(body):02X}\r\n".encode("ascii")


def decode(line: bytes | str) -> tuple[str, list[str]]:
    """(type, fields) of one line; ProtocolError saying what is wrong.

    Args:
        line: one line, with or without its trailing CR/LF.
    """
    if isinstance(line, bytes):
        if len(line) > MAX_LINE:
            raise ProtocolError(f"line longer than {MAX_LINE} bytes")
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError("non-ASCII bytes") from None
    else:
        text = line
    text = text.strip("\r\n")
    start = text.rfind("$")  # a line glued to garbage: resynchronise on the last '$'
    if start < 0:
        raise ProtocolError("no '$'")
    text = text[start:]
    star = text.rfind("*")
    if star < 0 or len(text) != star + 3:
        raise ProtocolError("no '*HH' checksum at the end")
    body = text[1:star]
    try:
        want = int(text[star + 1:], 16)
    except ValueError:
        raise ProtocolError("checksum is not hex") from None
    got = checksum(body)
    if got != want:
        raise ProtocolError(f"checksum {want:02X} != computed {got:02X}")
    parts = body.split(",")
    if parts[0] != PREFIX or len(parts) < 2 or not parts[1]:
        raise ProtocolError(f"not a {PREFIX} line")
    return parts[1], parts[2:]


def ints(fields: list[str], n: int, kind: str) -> list[int]:
    """Exactly `n` integer fields (decimal; the flags field may be hex with 0x)."""
    if len(fields) != n:
        raise ProtocolError(f"{kind}: expected {n} fields, got {len(fields)}")
    try:
        return [int(f, 0) if f.startswith("0x") else int(f) for f in fields]
    except ValueError:
        raise ProtocolError(f"{kind}: a field is not an integer") from None


@dataclass(frozen=True, slots=True)
class StateLine:
    """`$VSL,ST,<ms>,<enc>,<tgt>,<pwm>,<load_raw>,<flags>`."""

    ms: int  # Arduino millis(), wraps at 2**32
    enc: int  # encoder counts (quadrature x4)
    tgt: int  # the PID's target, counts
    pwm: int  # -255..255 to the MD31C
    load_raw: int  # HX711 raw counts (signed 24 bit)
    flags: int

    def encode(self) -> bytes:
        return encode(ST, self.ms, self.enc, self.tgt, self.pwm, self.load_raw, f"0x{self.flags:02X}")

    @classmethod
    def parse(cls, fields: list[str]) -> StateLine:
        return cls(*ints(fields, 6, ST))


@dataclass(frozen=True, slots=True)
class InfoLine:
    """`$VSL,INF,<fw>,<counts_per_rev>,<min_counts>,<max_counts>,<rate_hz>,<bad_lines>`."""

    fw: str
    counts_per_rev: int
    min_counts: int  # the firmware's hard limits: a TGT outside is refused (NAK)
    max_counts: int
    rate_hz: int
    bad_lines: int  # lines rejected since boot

    def encode(self) -> bytes:
        return encode(INF, self.fw, self.counts_per_rev, self.min_counts, self.max_counts,
                      self.rate_hz, self.bad_lines)

    @classmethod
    def parse(cls, fields: list[str]) -> InfoLine:
        if len(fields) != 6:
            raise ProtocolError(f"INF: expected 6 fields, got {len(fields)}")
        rest = ints(fields[1:], 5, INF)
        return cls(fields[0], *rest)


# ------------------------------------------------------------------ sigma <-> twist


def sigma_from_twist(x: float) -> float:
    """Stiffness sigma from the normalised twist x (0 flexible .. 1 maximum safe twist).

    A smoothstep, 3x^2 - 2x^3: the first turns take up the ropes' slack (little stiffening),
    the middle turns lock the vertebrae, the last ones approach the material's saturation.
    Monotonic on [0, 1]; x outside is clipped.
    """
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


def twist_from_sigma(sigma: float) -> float:
    """The inverse of `sigma_from_twist` (closed form), sigma clipped to [0, 1]."""
    s = min(1.0, max(0.0, sigma))
    return 0.5 - math.sin(math.asin(1.0 - 2.0 * s) / 3.0)
