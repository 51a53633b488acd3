"""The raw array frame (type 5): layout, size over the extremes, the documented example, bad
payloads, the link budget with it; the session document in config events."""

import math
import random
import re
import struct
from pathlib import Path

import msgpack
import pytest

from protocol import (
    DEFAULT_BAUD,
    Decoder,
    EncodeError,
    Event,
    PoseV2,
    Raw,
    RawArray,
    SessionConfigError,
    Status,
    crc16,
    encode,
    join_session_config,
    pack_payload,
    rebuild_sample,
    session_chunk_index,
    session_config_events,
    unpack_payload,
)
from protocol.messages import PayloadError

DOC = Path(__file__).resolve().parents[2] / "docs" / "PROTOCOL.md"
U32 = 2**32 - 1


def example() -> RawArray:
    """The documented example (docs/PROTOCOL.md §4.5): four ADIS16448s at rest."""
    return RawArray(1, 10, 0b1111, -1234, (3, -2, 1, 12, -7, 1200, -1, 0, 2, -10, 5, -1199,
                                           0, 1, -1, 8, 9, 1201, 2, -3, 0, -11, -6, -1200))


def test_layout_is_one_bin_after_type_and_version():
    p = pack_payload(example())
    obj = msgpack.unpackb(p)
    assert obj[:2] == [5, 1] and len(obj) == 3 and isinstance(obj[2], bytes)
    seq, t_ms, present, odo = struct.unpack_from(">IIBi", obj[2])
    assert (seq, t_ms, present, odo) == (1, 10, 0b1111, -1234)
    assert struct.unpack_from(">24h", obj[2], 13) == example().counts


@pytest.mark.parametrize("units", [1, 2, 3, 4, 8])
def test_frame_length_is_fixed_by_the_unit_count_over_the_extremes(units):
    rng = random.Random(units)
    sizes = set()
    for _ in range(200):
        counts = tuple(rng.choice((-32768, 32767, 0, rng.randint(-32768, 32767)))
                       for _ in range(6 * units))  # fmt: skip
        m = RawArray(rng.choice((0, U32)), rng.choice((0, U32)), rng.randrange(1 << units),
                     rng.choice((-(2**31), 2**31 - 1, 0)), counts)
        f = encode(m)
        sizes.add(len(f))
        (back,) = Decoder().feed(f)
        assert back == m
    assert sizes == {9 + 13 + 12 * units}  # 70 bytes with four units


def test_the_documented_example_is_what_the_encoder_sends():
    text = DOC.read_text()
    block = text[text.index("Example (raw array)") :]

    def hexblock(label: str) -> bytes:
        m = re.search(rf"^{label}\s+((?:[0-9a-f]{{2}}[ \n]+)+)", block, re.MULTILINE)
        assert m, label
        return bytes.fromhex(m.group(1))

    p = pack_payload(example())
    crc = crc16(p)
    assert hexblock("payload") == p
    assert hexblock("CRC") == bytes((crc >> 8, crc & 0xFF))
    assert hexblock("wire") == encode(example())
    assert "**70 bytes**" in text


def test_link_budget_with_raw_array_frames_at_100_hz():
    pose = len(encode(PoseV2(U32, U32, (1.0, 0, 0, 0), (0.0,) * 3, (0.0,) * 3, 0xFFFF,
                             (math.inf,) * 3)))  # fmt: skip
    status = len(encode(Status(U32, U32, 1.0, 1.0, 1.0, 1.0, (0, 0, 0, 0), (1.0,) * 3,
                               (1.0,) * 3, 1.0, 1.0, 1.0, U32, U32, (1.0,) * 3, (1.0,) * 3, 1.0,
                               (U32,) * 4)))  # fmt: skip
    raw = len(encode(example()))
    base = 100 * pose + status
    for rate in (10, 100):
        per_s = base + rate * raw
        assert f"{per_s} B/s" in DOC.read_text() or f"{per_s:,} B/s".replace(",", " ") in \
            DOC.read_text(), per_s  # fmt: skip
    full = base + 100 * raw
    assert full / (DEFAULT_BAUD / 10) <= 0.70  # ≥ 30 % headroom at 230400 with raw at 100 Hz
    assert f"{100 * full / (DEFAULT_BAUD / 10):.1f} %" in DOC.read_text()


@pytest.mark.parametrize("msg, field", [
    (RawArray(0, 0, 0, 0, (0,) * 25), "counts"),
    (RawArray(0, 0, 0, 0, ()), "counts"),
    (RawArray(0, 0, 0b10000, 0, (0,) * 24), "present"),
    (RawArray(0, 0, 0, 2**31, (0,) * 24), "odometer_count"),
    (RawArray(0, 0, 0, 0, (0,) * 23 + (32768,)), "counts[23]"),
    (RawArray(-1, 0, 0, 0, (0,) * 6), "seq"),
])  # fmt: skip
def test_the_encoder_names_the_field_that_does_not_fit(msg, field):
    with pytest.raises(EncodeError, match=rf"^{re.escape(field)}:"):
        pack_payload(msg)


@pytest.mark.parametrize("obj", [
    [5, 1],
    [5, 1, [1, 2, 3]],
    [5, 1, b"\x00" * 13],  # header, no unit
    [5, 1, b"\x00" * 26],  # not 12 bytes per unit
    [5, 1, b"\x00" * 8 + b"\x02" + b"\x00" * 16],  # present names unit 2 of 1
])  # fmt: skip
def test_malformed_raw_array_payloads_are_refused(obj):
    with pytest.raises(PayloadError):
        unpack_payload(msgpack.packb(obj))


def test_the_older_per_unit_raw_frame_still_decodes_beside_the_array():
    old = Raw(7, 10, 2, (0.01, -0.02, 0.03), (0.1, -9.80665, 0.2), 31.25)
    msgs = Decoder().feed(encode(old) + encode(example()))
    assert [type(m) for m in msgs] == [Raw, RawArray]
    assert msgs[0].unit == 2 and msgs[1] == example()


def test_rebuild_is_the_drivers_product():
    g, a = rebuild_sample((1, -2, 3, 4, -5, 6), (0.1, 0.2, 0.3), (1 / 3, 0.5, 0.7))
    assert g == (1 * 0.1, -2 * 0.2, 3 * 0.3) and a == (4 / 3 * 1.0, -5 * 0.5, 6 * 0.7)


def test_session_document_round_trips_exactly_through_config_events():
    doc = {"rate_hz": 100.0, "scale": [math.radians(0.04), 9.80665 / 1200.0, 1 / 3],
           "units": [{"rotation": [[1.0, 0.0, 0.0]] * 3}] * 4, "pad": "x" * 3000}
    events = session_config_events(5, 42, doc)
    assert len(events) > 3 and all(e.kind == "config" and e.t_ms == 42 for e in events)
    assert [e.seq for e in events] == list(range(5, 5 + len(events)))
    assert [session_chunk_index(e.code) for e in events] == [(k, len(events))
                                                             for k in range(1, len(events) + 1)]
    frames = b"".join(encode(e) for e in events)
    got = [m for m in Decoder().feed(frames) if isinstance(m, Event)]
    back = join_session_config([(e.code, e.text) for e in got])
    assert back["scale"] == doc["scale"] and back["format"] == "shearer-ins session 1"
    assert session_chunk_index(None) is None and session_chunk_index("tailgate") is None
    with pytest.raises(SessionConfigError, match="chunk 2 of"):
        join_session_config([(e.code, e.text) for i, e in enumerate(got) if i != 1])
    with pytest.raises(SessionConfigError, match="no configuration document"):
        join_session_config([(None, "shearer-ins 0.1.0")])
