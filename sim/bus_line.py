"""The wire between the host and the emulated servos: the line speed the host set on the pty, and
what a receiver makes of two servos talking at once.

A pseudo-terminal does not pace bytes, so speed is a setting, not a behaviour: the host's serial
library (pyserial, under dynamixel-sdk's ``PortHandler.setBaudRate``) writes it to the pty's
termios, and on Linux the master side reads back the same settings as the slave. ``tcgetattr``
gives B-codes (``termios.B57600`` = 4097, ...); a rate without one (4.5 Mbit/s, which pyserial can
set though dynamixel-sdk refuses it) reads as BOTHER, and its value in bit/s comes from the
``TCGETS2`` ioctl's ``struct termios2`` (c_ispeed / c_ospeed at byte offsets 36 / 40).

Two servos with the same id answer the same instruction at the same moment. Their UARTs are not
in step (each runs on its own oscillator), so one starts a little after the other, and both drive
the one half-duplex line. :func:`collide` models the result as a wired AND (the line reads 0
wherever either talker sends a 0; idle is 1) sampled by the host's UART in the framing of the
first talker. It is a model, not a measurement, but it has the property that matters: even two
identical replies come out garbled, so the host sees a corrupt packet, as on a real bus.
"""
from __future__ import annotations

import fcntl
import re
import struct
import termios

__all__ = ["line_speed_bps", "collide", "BOTHER", "TCGETS2"]

BOTHER = 0o010000                # c_cflag speed field: "other", the rate is in c_ispeed/c_ospeed
TCGETS2 = 0x802C542A             # _IOR('T', 0x2A, struct termios2): asm-generic (x86-64, arm64)
_TERMIOS2 = struct.Struct("=4I B 19B 2I")     # 44 bytes; c_ispeed, c_ospeed last
_B_CODES = {getattr(termios, name): int(name[1:]) for name in dir(termios) if re.fullmatch(r"B\d+", name)}
SKEW_BITS = 1                    # how much later the second talker starts [bit times]


def line_speed_bps(fd: int) -> int | None:
    """The output line speed [bit/s] set on the terminal ``fd`` (either end of a pty), or None
    when it cannot be read (not a terminal, closed, or an unknown B-code)."""
    try:
        code = termios.tcgetattr(fd)[5]
    except (termios.error, OSError, ValueError):
        return None
    if code != BOTHER:
        return _B_CODES.get(code)
    try:
        raw = fcntl.ioctl(fd, TCGETS2, bytes(_TERMIOS2.size))
    except OSError:
        return None
    return int(_TERMIOS2.unpack(raw)[-1]) or None


def _frames(data: bytes) -> list[int]:
    """8N1 line levels of ``data``: per byte a start bit 0, eight data bits LSB first, a stop 1."""
    bits: list[int] = []
    for byte in data:
        bits.append(0)
        bits.extend((byte >> k) & 1 for k in range(8))
        bits.append(1)
    return bits


def collide(first: bytes, second: bytes, skew_bits: int = SKEW_BITS) -> bytes:
    """The bytes a host receives when ``second`` starts ``skew_bits`` bit times after ``first`` on
    the same line: the line level is the AND of both (idle 1), read back in 10-bit frames aligned
    on ``first``'s start bits; a last partial frame is lost."""
    a = _frames(first)
    b = [1] * int(skew_bits) + _frames(second)
    n = max(len(a), len(b))
    a += [1] * (n - len(a))
    b += [1] * (n - len(b))
    line = [x & y for x, y in zip(a, b)]
    out = bytearray()
    for i in range(0, n - 9, 10):
        out.append(sum(line[i + 1 + k] << k for k in range(8)))
    return bytes(out)
