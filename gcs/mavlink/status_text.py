"""STATUSTEXT: the one-line messages an autopilot and the station exchange."""

from __future__ import annotations

from dataclasses import dataclass

# The message's text field holds 50 characters (no terminator when full).
MAX_CHARS = 50


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT: MAV_SEVERITY_* and its text, and when it was heard or said (`t_s`,
    on the holder's clock; None where the sayer keeps no clock)."""

    t_s: float | None
    severity: int
    text: str

    @classmethod
    def said(cls, severity: int, text: str, t_s: float | None = None) -> StatusText:
        """An outgoing text, cut to what the message carries."""
        return cls(t_s, severity, text[:MAX_CHARS])

    @classmethod
    def heard(cls, t_s: float, severity: int, text: str | bytes) -> StatusText:
        """A received text: bytes decoded, the padding stripped."""
        if isinstance(text, bytes | bytearray):
            text = text.decode("utf-8", "replace")
        return cls(t_s, severity, text.rstrip("\x00"))

    def payload(self) -> bytes:
        """The text field as `statustext_send` takes it (ASCII, at most 50 bytes)."""
        return self.text[:MAX_CHARS].encode("ascii", errors="replace")
