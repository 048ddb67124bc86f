"""MAVLink 2 framing without pymavlink's per-message Python overhead, for the messages of the
simulator link (250 Hz each way) and the telemetry streams.

pymavlink stays the reference: each :class:`Codec` is built from pymavlink's generated message
class (its struct format, field order, array lengths and CRC extra), never from a hand-typed
layout, and ``tests/test_codec.py`` holds the bytes it writes equal to pymavlink's ``pack`` and
the messages it reads equal to pymavlink's ``decode``, field by field. What it saves is the
generic machinery: pymavlink builds a message object and a header object and walks the fields in
Python for every frame it packs, and decodes byte-by-byte state machine style (about 40 us a
frame here); a codec packs and unpacks with one precompiled :class:`struct.Struct` each way.

Scope: unsigned MAVLink 2 frames of messages without ``char[]`` fields (strings are rare and slow
anyway). Everything else (MAVLink 1, signed frames, unknown ids, corrupt bytes) is left to
pymavlink by the caller, :class:`hil.link.Link`, which falls back at the first frame a codec does
not take, so bad input is still counted and handled in one place.
"""

from __future__ import annotations

import os
import struct
from typing import Any

os.environ["MAVLINK20"] = "1"
from fastcrc.crc16 import mcrf4xx  # noqa: E402  (pymavlink's own CRC when fastcrc is present)
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

__all__ = ["Codec", "FrameHeader", "codec_for", "decode_frames"]

MAGIC_V2 = mavlink2.PROTOCOL_MARKER_V2  # 0xFD
HEADER_LEN = 10
CRC_LEN = 2
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FrameHeader(mavlink2.MAVLink_header):
    """pymavlink's header type, filled from the frame (so ``get_srcSystem()`` etc. work)."""


class Codec:
    """Encoder and decoder of one MAVLink message type, generated from pymavlink's class.

    Parameters
    ----------
    cls : type
        A pymavlink ``MAVLink_*_message`` class without ``char[]`` fields.

    Raises
    ------
    ValueError
        If the class has a ``char[]`` field (left to pymavlink).
    """

    def __init__(self, cls: type) -> None:
        if "char" in cls.fieldtypes:
            raise ValueError(f"{cls.msgname}: char fields are left to pymavlink")
        self.cls = cls
        self.msg_id = int(cls.id)
        self.name = cls.msgname
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = struct.Struct(cls.unpacker.format)
        self.size = self.struct.size
        self._id_lo = self.msg_id & 0xFFFF
        self._id_hi = self.msg_id >> 16
        # Field positions: definition order (the constructor's) <-> wire order (flat, arrays
        # spread out). Generated once as two small functions, as namedtuple does.
        flat: dict[str, tuple[int, int]] = {}
        offset = 0
        for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
            flat[name] = (offset, n)
            offset += max(1, n)
        args = []
        for name in cls.fieldnames:
            o, n = flat[name]
            args.append(f"[{', '.join(f't[{o + i}]' for i in range(n))}]" if n else f"t[{o}]")
        wire = []
        for name in cls.ordered_fieldnames:
            k = cls.fieldnames.index(name)
            n = flat[name][1]
            wire.extend(f"a[{k}][{i}]" for i in range(n)) if n else wire.append(f"a[{k}]")
        ns: dict[str, Any] = {"pack": self.struct.pack}
        exec(f"def to_args(t):\n    return ({', '.join(args)},)\n"  # noqa: S102
             f"def pack_args(a):\n    return pack({', '.join(wire)})\n", ns)
        self._to_args = ns["to_args"]
        self._pack_args = ns["pack_args"]
        self._get = _attrgetter(cls.fieldnames)

    # ------------------------------------------------------------------ encoding

    def encode(self, args: tuple | list, seq: int, src_system: int, src_component: int) -> bytes:
        """One MAVLink 2 frame of the message with fields ``args`` (the order of pymavlink's
        constructor, arrays as sequences), unsigned, trailing zero bytes of the payload cut as
        MAVLink 2 does.

        Raises
        ------
        struct.error
            If a field does not fit its type (as pymavlink's ``pack`` would).
        """
        payload = self._pack_args(args).rstrip(b"\0") or b"\0"
        header = _HEADER.pack(MAGIC_V2, len(payload), 0, 0, seq, src_system, src_component,
                              self._id_lo, self._id_hi)
        body = header + payload
        crc = mcrf4xx(self.crc_extra, mcrf4xx(body[1:]))
        return body + _CRC.pack(crc)

    def fields_of(self, msg: Any) -> tuple:
        """The fields of a pymavlink message object, in constructor order."""
        return self._get(msg)

    # ------------------------------------------------------------------ decoding

    def decode(self, frame: bytes | bytearray, seq: int, src_system: int,
               src_component: int) -> Any:
        """The pymavlink message object of a frame whose framing and CRC were checked."""
        payload = frame[HEADER_LEN:-CRC_LEN]
        body = payload if len(payload) >= self.size else (
            bytes(payload) + bytes(self.size - len(payload)))
        msg = self.cls(*self._to_args(self.struct.unpack(body[: self.size])))
        msg._msgbuf = frame
        msg._payload = payload
        msg._crc = frame[-2] | (frame[-1] << 8)
        msg._header = FrameHeader(self.msg_id, 0, frame[3], len(payload), seq, src_system,
                                  src_component)
        return msg


def _attrgetter(names: list[str]) -> Any:
    from operator import attrgetter

    get = attrgetter(*names)
    return get if len(names) > 1 else (lambda m: (get(m),))


_CODECS: dict[int, Codec | None] = {}


def codec_for(msg_id: int) -> Codec | None:
    """The codec of a message id, or None (unknown id, or a message left to pymavlink)."""
    try:
        return _CODECS[msg_id]
    except KeyError:
        pass
    cls = mavlink2.mavlink_map.get(msg_id)
    codec = None
    if cls is not None:
        try:
            codec = Codec(cls)
        except ValueError:
            codec = None
    _CODECS[msg_id] = codec
    return codec


def decode_frames(data: bytes | bytearray | memoryview) -> tuple[list[Any], int]:
    """Decode the whole, valid, unsigned MAVLink 2 frames at the head of ``data``.

    Returns the messages and the offset of the first byte not taken: the end of the data, or
    the start of anything a codec does not take (another protocol version, a signed frame, a
    message left to pymavlink, an unknown id, a CRC error, a frame cut short, garbage), which the
    caller hands to pymavlink's parser so that it is counted and handled there.
    """
    out: list[Any] = []
    n = len(data)
    i = 0
    while i + HEADER_LEN + CRC_LEN <= n and data[i] == MAGIC_V2:
        mlen = data[i + 1]
        end = i + HEADER_LEN + mlen + CRC_LEN
        if end > n or data[i + 2]:  # incompatibility flags (signed): pymavlink's
            break
        codec = codec_for(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if codec is None:
            break
        frame = bytes(data[i:end])
        if mcrf4xx(codec.crc_extra, mcrf4xx(frame[1:-CRC_LEN])) != (frame[-2] | (frame[-1] << 8)):
            break
        out.append(codec.decode(bytearray(frame), frame[4], frame[5], frame[6]))
        i = end
    return out, i
