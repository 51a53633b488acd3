"""Framing: ``COBS(payload ‖ CRC-16/CCITT-FALSE big-endian) ‖ 0x00`` (docs/PROTOCOL.md §2).

COBS (Cheshire & Baker 1999) removes every zero byte from the frame body, so a 0x00 on the line
always means "end of frame" and a receiver resynchronises at the next one after any garbage.
"""

from __future__ import annotations

from binascii import crc_hqx

from protocol.errors import EncodeError, FrameError
from protocol.messages import (
    MAX_PAYLOAD,
    POSE_PAYLOAD_LEN,
    POSE_V2_PAYLOAD_LEN,
    Message,
    pack_payload,
)

CRC_INIT = 0xFFFF
# The link's default rate on both ends, 8N1 (docs/PROTOCOL.md §5: 36 % of the line for pose v2
# + status at 100 Hz, a pose frame in 3.5 ms).
DEFAULT_BAUD = 230400
# Longest frame on the wire, delimiter included: payload + 2 CRC bytes + COBS overhead
# (1 byte per started 254-byte block) + the delimiter. Anything longer is discarded by receivers.
MAX_FRAME = 1024
MAX_ENCODED = MAX_FRAME - 1  # COBS bytes between two delimiters
# Every pose frame: 66-byte payload + 2 CRC + 1 COBS code (68 < 254) + 1 delimiter.
POSE_FRAME_LEN = POSE_PAYLOAD_LEN + 4
POSE_V2_FRAME_LEN = POSE_V2_PAYLOAD_LEN + 4  # 76 + 4 = 80, the budget
assert MAX_PAYLOAD + 2 + (MAX_PAYLOAD + 2) // 254 + 1 + 1 <= MAX_FRAME


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    return crc_hqx(data, CRC_INIT)


def cobs_encode(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data``; the result contains no zero byte and is at most
    1 + len(data) // 254 bytes longer."""
    out = bytearray()
    chunks = bytes(data).split(b"\0")
    if len(data) < 254:  # no 254-byte run possible: one code byte per chunk (every pose frame)
        put = out.append
        for chunk in chunks:
            put(len(chunk) + 1)
            out += chunk
        return bytes(out)
    last = len(chunks) - 1
    for k, chunk in enumerate(chunks):
        while len(chunk) >= 254:
            out.append(0xFF)  # a full block: 254 data bytes, no zero implied
            out += chunk[:254]
            chunk = chunk[254:]
            if not chunk and k == last:
                return bytes(out)  # data ends on a full block: no final code byte
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def _cobs_decode_general(enc: bytes | bytearray) -> bytearray:
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        c = enc[i]
        j = i + c
        if c == 0:
            raise FrameError(f"zero byte at offset {i} inside a COBS frame")
        if j > n:
            raise FrameError(f"COBS code {c} at byte {i} overruns the {n}-byte frame")
        out += enc[i + 1 : j]
        i = j
        if c != 0xFF and i < n:
            out.append(0)
    return out


def cobs_decode_nz(enc: bytes | bytearray) -> bytearray:
    """Decode a COBS body known to hold no zero byte (as after ``split(b"\\0")``).

    Fast path: with no 0xFF code every code byte after the first stands for one zero, so the
    output is the input with those bytes zeroed and the first dropped — no copying per block.
    """
    buf = bytearray(enc)
    n = len(buf)
    i = 0
    while i < n:
        c = buf[i]
        if c == 0xFF or c == 0:
            return _cobs_decode_general(enc)
        buf[i] = 0
        i += c
    if i != n:
        raise FrameError(f"COBS code chain overruns the {n}-byte frame by {i - n} bytes")
    del buf[0]
    return buf


def cobs_decode(enc: bytes | bytearray) -> bytes:
    """Decode one COBS body (without its 0x00 delimiter). Raises FrameError."""
    if not enc:
        raise FrameError("empty COBS frame")
    z = bytes(enc).find(0)
    if z >= 0:
        raise FrameError(f"zero byte at offset {z} inside a COBS frame")
    return bytes(cobs_decode_nz(enc))


def frame_payload(payload: bytes) -> bytes:
    """Wire bytes for one payload: COBS(payload ‖ CRC16 BE) ‖ 0x00."""
    crc = crc_hqx(payload, CRC_INIT)
    return cobs_encode(payload + bytes((crc >> 8, crc & 0xFF))) + b"\0"


def encode(msg: Message) -> bytes:
    """Wire bytes for one message. Raises EncodeError if a field does not fit its wire type."""
    frame = frame_payload(pack_payload(msg))
    if len(frame) > MAX_FRAME:  # pragma: no cover - MAX_PAYLOAD guarantees it
        raise EncodeError(f"frame of {len(frame)} bytes exceeds MAX_FRAME {MAX_FRAME}")
    return frame
