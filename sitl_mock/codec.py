"""MAVLink 2 framing with pymavlink's generated ``MAVLink`` class, one datagram at a time.

We import the v2.0 dialect module directly instead of going through ``mavutil``: that
module is MAVLink 2 by construction, so no ``MAVLINK20`` environment variable is read or
set and nothing leaks into other modules of the process. Incoming MAVLink 1 frames are
still parsed (both real autopilots accept them); everything we send is MAVLink 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

Message = mavlink.MAVLink_message
_BAD = mavlink.MAVLINK_MSG_ID_BAD_DATA
_UNKNOWN = mavlink.MAVLINK_MSG_ID_UNKNOWN


class Encoder:
    """Packs messages as one MAVLink 2 sender (own system/component id and sequence)."""

    def __init__(self, sysid: int, compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def encode(self, msg: Message) -> bytes:
        """Frame ``msg`` with the next sequence number."""
        mav = self._mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf


@dataclass(slots=True)
class Decoded:
    """Result of decoding one datagram."""

    messages: list[Message] = field(default_factory=list)
    bad: int = 0
    unknown: int = 0


class Decoder:
    """Parses datagrams; garbage, wrong CRCs and truncated frames are counted, never raised."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def _reset(self) -> None:
        # A UDP datagram is self-contained: drop any partial frame so that it cannot
        # swallow the start of the next datagram.
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def decode(self, data: bytes) -> Decoded:
        """All messages of a datagram plus counts of bad and unknown frames."""
        out = Decoded()
        try:
            parsed = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises a few non-MAVError types on odd input
            parsed = []
            out.bad += 1
        for msg in parsed:
            mid = msg.get_msgId()
            if mid == _BAD:
                out.bad += 1
            elif mid == _UNKNOWN:
                out.unknown += 1
            else:
                out.messages.append(msg)
        if self._mav.buf_len() > 0:
            out.bad += 1  # truncated frame at the end of the datagram
        self._reset()
        return out
