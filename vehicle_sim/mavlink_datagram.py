"""pymavlink's parser fed one UDP datagram at a time.

A UDP datagram carries whole MAVLink frames: a frame never continues in the next
datagram. pymavlink's `MAVLink.parse_char` keeps its buffer across calls, as a byte
stream needs, so a datagram ending inside a frame (a two-byte `\\xfd\\xff`, a truncated
or length-corrupted frame) would wait for up to 280 more bytes and swallow the next
datagrams whole: a sender of tiny fragments makes the receiver deaf. `DatagramParser`
runs pymavlink's own parser (framing, CRC, signing) over each datagram, then drops what
is left unfinished, so every datagram is read on its own.

Both the station's link and the simulator's vehicle use it; it lives with the simulator
because the simulator never imports the station.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# At most this many frames are taken from one datagram (a 64 KiB datagram of minimal
# frames is ~5,000; a real one holds a few): what is past it is dropped as truncated.
MAX_FRAMES_PER_DATAGRAM = 512


@dataclass
class DatagramResult:
    """What one datagram held."""

    messages: list[Any] = field(default_factory=list)  # BAD_DATA items included
    truncated: bool = False  # it ended inside a frame (or held too many): the rest dropped
    parse_errors: int = 0  # exceptions raised by the parser (counted as bad data)


class DatagramParser:
    """Parse datagrams with `mav` (a pymavlink `MAVLink`), resynchronised after each one."""

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self._idle_expected_length = mav.expected_length

    def parse(self, data: bytes) -> DatagramResult:
        mav = self.mav
        result = DatagramResult()
        messages = result.messages
        try:
            msg = mav.parse_char(data)
            while msg is not None:
                messages.append(msg)
                if len(messages) >= MAX_FRAMES_PER_DATAGRAM:
                    break
                msg = mav.parse_char(b"")
        except Exception:  # robust parsing turns bad frames into BAD_DATA; this is the rest
            result.parse_errors += 1
        if mav.buf_len() > 0:
            result.truncated = True
        self.reset()
        return result

    def reset(self) -> None:
        """Forget any partial frame: the next bytes start a new frame search."""
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = self._idle_expected_length
        mav.have_prefix_error = False
