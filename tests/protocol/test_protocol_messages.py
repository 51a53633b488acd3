"""Round trips of every message type, the documented byte layout, the size budget, errors."""

import math
import random
import struct

import msgpack
import numpy as np
import pytest

from protocol import (
    ALIGNED,
    DEGRADED,
    MAX_FRAME,
    OVERRUN,
    POSE_FRAME_LEN,
    UNIT_MASK_SHIFT,
    ZUPT,
    Decoder,
    EncodeError,
    Event,
    Pose,
    Raw,
    Status,
    cobs_decode,
    crc16,
    encode,
    make_flags,
    pack_payload,
    unit_is_healthy,
    units_healthy,
)

U32 = 2**32 - 1
F32_MAX = float(np.finfo(np.float32).max)


def f32(x):
    return float(np.float32(x))


def f32s(v):
    return tuple(f32(x) for x in v)


def decode_one(frame: bytes):
    d = Decoder()
    msgs = d.feed(frame)
    assert len(msgs) == 1, d.stats
    return msgs[0]


def sample_pose(rng: random.Random, seq: int) -> Pose:
    return Pose(
        seq=seq,
        t_ms=rng.randrange(2**32),
        q=tuple(rng.uniform(-1, 1) for _ in range(4)),
        v_enu=tuple(rng.gauss(0, 0.2) for _ in range(3)),
        d_enu=tuple(rng.uniform(-500, 500) for _ in range(3)),
        flags=rng.randrange(256),
    )


def sample_status(rng: random.Random, seq: int) -> Status:
    return Status(
        seq=seq,
        t_ms=rng.randrange(2**32),
        lat_deg=rng.uniform(-90, 90),
        lon_deg=rng.uniform(-180, 180),
        h_m=rng.uniform(-1500, 500),
        wall_time_s=1.7e9 + rng.random() * 1e8,
        unit_health=tuple(rng.randrange(4) for _ in range(4)),
        common_mode_gyro_rps=tuple(rng.gauss(0, 1e-3) for _ in range(3)),
        common_mode_accel_mps2=tuple(rng.gauss(0, 0.05) for _ in range(3)),
        period_ms_p50=10.0 + rng.gauss(0, 0.01),
        jitter_ms_p99=abs(rng.gauss(0, 0.3)),
        jitter_ms_max=abs(rng.gauss(0, 1)),
        overruns=rng.randrange(2**32),
        frames_dropped=rng.randrange(2**32),
    )


def test_pose_round_trip_quantises_floats_to_float32_only():
    rng = random.Random(1)
    for i in range(200):
        p = sample_pose(rng, rng.randrange(2**32))
        got = decode_one(encode(p))
        assert got == Pose(p.seq, p.t_ms, f32s(p.q), f32s(p.v_enu), f32s(p.d_enu), p.flags)


def test_status_round_trip_keeps_float64_fields_exact():
    rng = random.Random(2)
    for i in range(100):
        s = sample_status(rng, i)
        got = decode_one(encode(s))
        assert got.lat_deg == s.lat_deg and got.lon_deg == s.lon_deg  # float64, bit-exact
        assert got.h_m == s.h_m and got.wall_time_s == s.wall_time_s
        assert got.common_mode_gyro_rps == f32s(s.common_mode_gyro_rps)
        assert got.common_mode_accel_mps2 == f32s(s.common_mode_accel_mps2)
        assert (got.period_ms_p50, got.jitter_ms_p99, got.jitter_ms_max) == f32s(
            (s.period_ms_p50, s.jitter_ms_p99, s.jitter_ms_max)
        )
        assert got.unit_health == s.unit_health
        assert (got.seq, got.t_ms, got.overruns, got.frames_dropped) == (
            s.seq, s.t_ms, s.overruns, s.frames_dropped,
        )  # fmt: skip


@pytest.mark.parametrize(
    "ev",
    [
        Event(0, 0, "start", None, ""),
        Event(U32, U32, "unit-fault", 3, "unit 3 (spi0.1): PROD_ID 0x0000"),
        Event(5, 60_000, "config", None, "chips=adis16448×4 baud=230400 ünïcödé " * 20),
        Event(6, 1, "aligned", 255, "x"),
    ],
)
def test_event_round_trip(ev):
    assert decode_one(encode(ev)) == ev


def test_raw_round_trip():
    r = Raw(7, 123456, 2, (0.01, -0.02, 0.03), (0.1, -9.80665, 0.2), 31.25)
    assert decode_one(encode(r)) == Raw(7, 123456, 2, f32s(r.gyro_rps), f32s(r.accel_mps2), 31.25)


def test_pose_payload_bytes_are_the_documented_layout():
    p = Pose(0x01020304, 0x0A0B0C0D, (1.0, 0.0, -0.5, 2.0), (0.25, 0, 0), (0, 0, -1), 0x00F1)
    payload = pack_payload(p)
    expected = bytes([0x9F, 0x01, 0x01, 0xCE, 1, 2, 3, 4, 0xCE, 10, 11, 12, 13])
    for x in (1.0, 0.0, -0.5, 2.0, 0.25, 0, 0, 0, 0, -1):
        expected += b"\xca" + struct.pack(">f", x)
    expected += b"\xcd\x00\xf1"
    assert payload == expected
    # Any msgpack library reads it as the documented flat array.
    assert msgpack.unpackb(payload) == [1, 1, 0x01020304, 0x0A0B0C0D, 1.0, 0.0, -0.5, 2.0,
                                        0.25, 0.0, 0.0, 0.0, 0.0, -1.0, 0xF1]  # fmt: skip


def test_status_event_raw_read_as_flat_arrays_by_a_plain_msgpack_library():
    s = Status(
        1, 2, 51.5, -1.25, 100.0, 1.7e9, (0, 1, 2, 3), (1, 2, 3), (4, 5, 6), 10, 0.5, 1, 8, 9
    )
    assert msgpack.unpackb(pack_payload(s)) == [
        2, 1, 1, 2, 51.5, -1.25, 100.0, 1.7e9, [0, 1, 2, 3], 1.0, 2.0, 3.0, 4.0, 5.0, 6.0,
        10.0, 0.5, 1.0, 8, 9,
    ]  # fmt: skip
    assert msgpack.unpackb(pack_payload(Event(3, 4, "aligned", None, "ok"))) == [
        3, 1, 3, 4, "aligned", None, "ok",
    ]  # fmt: skip
    r = Raw(5, 6, 1, (1, 2, 3), (4, 5, 6), 25.0)
    assert msgpack.unpackb(pack_payload(r)) == [4, 1, 5, 6, 1, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 25.0]


def _worst_case_poses():
    extremes = [0.0, -0.0, -F32_MAX, F32_MAX, -1e-45, math.inf, -math.inf, math.nan, -1.0]
    rng = random.Random(3)
    for _ in range(300):
        yield Pose(
            rng.choice([0, 1, 127, 128, 2**16, U32]),
            rng.choice([0, 255, 2**31, U32]),
            tuple(rng.choice(extremes) for _ in range(4)),
            tuple(rng.choice(extremes) for _ in range(3)),
            tuple(rng.choice(extremes) for _ in range(3)),
            rng.choice([0, 0x7F, 0xFF, 0xFFFF]),
        )
    yield Pose(U32, U32, (-F32_MAX,) * 4, (-F32_MAX,) * 3, (-F32_MAX,) * 3, 0xFFFF)
    yield Pose(0, 0, (0.0,) * 4, (0.0,) * 3, (0.0,) * 3, 0)


def test_pose_frame_is_70_bytes_for_any_legal_values_within_the_72_byte_budget():
    # Payload 66 + CRC 2 = 68 bytes < 254, so COBS adds exactly one byte; + delimiter = 70.
    sizes = {len(encode(p)) for p in _worst_case_poses()}
    assert sizes == {POSE_FRAME_LEN} == {70}
    assert max(sizes) <= 72


def test_status_frame_size_with_four_units():
    # Payload 115 (array16 3 + type/version 2 + 4 u32 20 + 4 f64 36 + health 9 + 9 f32 45)
    rng = random.Random(4)
    sizes = {len(encode(sample_status(rng, i))) for i in range(200)}
    assert sizes == {119}


def test_bandwidth_budget_at_100_hz_pose_and_1_hz_status():
    pose = len(encode(Pose(U32, U32, (-F32_MAX,) * 4, (-1.0,) * 3, (-1.0,) * 3, 0xFFFF)))
    status = len(encode(sample_status(random.Random(5), U32)))
    per_s = 100 * pose + 1 * status
    assert per_s == 7119
    for baud, util in ((115200, 61.8), (230400, 30.9), (921600, 7.7)):
        assert round(100 * per_s / (baud / 10), 1) == util
    assert per_s / 11520 < 0.70  # over 30 % headroom at 115200 8N1
    # docs/PROTOCOL.md states the frame sizes (its budget is pose v2's: test_protocol_v2).
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "PROTOCOL.md").read_text()
    for text in ("70 bytes", "119 bytes"):
        assert text in doc, text


def test_longest_event_fits_max_frame():
    ev = Event(U32, U32, "unit-recovered", 255, "\U0001f600" * 225)  # 900 UTF-8 bytes
    assert len(encode(ev)) <= MAX_FRAME
    with pytest.raises(EncodeError, match="text"):
        encode(Event(1, 1, "config", None, "x" * 901))


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        (Pose(-1, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0), "seq"),
        (Pose(0, 2**32, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0), "t_ms"),
        (Pose(0, 0, (1, 0, 0), (0, 0, 0), (0, 0, 0), 0), "q"),
        (Pose(0, 0, (1, 0, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0), "q"),
        (Pose(0, 0, (1, 0, 0, 0), (0, 0, 1e39), (0, 0, 0), 0), r"v_enu\[2\]"),
        (Pose(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, "x"), 0), r"d_enu\[2\]"),
        (Pose(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0x10000), "flags"),
        (Pose(0.5, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0), "seq"),
        (Raw(0, 0, 256, (0, 0, 0), (0, 0, 0), 0), "unit"),
        (Event(0, 0, 5, None, ""), "kind"),
        (Event(0, 0, "unit_fault", None, ""), "kind"),
        (Event(0, 0, "start", -1, ""), "unit"),
        (
            Status(0, 0, 0, 0, 0, 0, (0, 0, 0, 300), (0, 0, 0), (0, 0, 0), 0, 0, 0, 0, 0),
            r"unit_health\[3\]",
        ),
        (Status(0, 0, "n", 0, 0, 0, (), (0, 0, 0), (0, 0, 0), 0, 0, 0, 0, 0), "lat_deg"),
    ],
)
def test_encode_names_the_field_that_does_not_fit(msg, field):
    with pytest.raises(EncodeError, match=field):
        encode(msg)


def test_encode_error_is_a_value_error():
    with pytest.raises(ValueError):
        encode(Pose(-1, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0))


def test_flag_helpers_match_the_documented_bits():
    assert (ALIGNED, DEGRADED, OVERRUN, ZUPT, UNIT_MASK_SHIFT) == (1, 2, 4, 8, 4)
    f = make_flags(aligned=True, zupt=True, units_healthy=0b1011)
    assert f == 0b1011_1001
    assert units_healthy(f) == 0b1011
    assert [unit_is_healthy(f, k) for k in range(4)] == [True, True, False, True]
    assert make_flags() == 0
    with pytest.raises(EncodeError):
        make_flags(units_healthy=16)


def _raw_frame(obj) -> bytes:
    """A frame with a valid CRC around any msgpack object: what a buggy or newer sender emits."""
    from protocol import frame_payload

    return frame_payload(msgpack.packb(obj))


def test_decoder_accepts_other_msgpack_encodings_and_appended_fields():
    # Minimal int encodings, float64 where float32 is written, two extra trailing fields.
    obj = [1, 1, 5, 10, 1.0, 0.0, 0.0, 0.0, 0.5, 0, 0, 1, 2, 3, 0xF1, "future", [1, 2]]
    got = decode_one(_raw_frame(obj))
    assert got == Pose(5, 10, (1.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 2.0, 3.0), 0xF1)


def test_unknown_event_kinds_from_a_newer_sender_are_accepted():
    got = decode_one(_raw_frame([3, 1, 7, 8, "some-future-kind", None, "x"]))
    assert got == Event(7, 8, "some-future-kind", None, "x")


def test_unknown_types_newer_versions_and_malformed_payloads_are_skipped_and_counted():
    good = encode(Pose(1, 10, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0))
    stream = (
        _raw_frame([99, 1, "whatever"])  # unknown type
        + _raw_frame([1, 3, 1, 2, 3])  # pose schema version 3: newer
        + _raw_frame([1, 2, 1, 10, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])  # v2 without its sd
        + _raw_frame([1, 2, 1, 10, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, b"\0\0"])  # sd too short
        + _raw_frame([1, 1, "seq", 10, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])  # wrong field type
        + _raw_frame([1, 1, 2, 10])  # too few fields
        + _raw_frame({"type": 1})  # not an array
        + _raw_frame([1, 0, 1, 2])  # version 0
        + _raw_frame([3, 1, 1, 2, "start", True, "x"])  # bool where a unit number belongs
        + _raw_frame([2, 1, 1, 2, 0.0, 0.0, 0.0, 0.0, [0, 999], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
        + good
    )
    d = Decoder()
    msgs = d.feed(stream)
    assert msgs == [Pose(1, 10, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, 0)]
    assert (d.stats.unknown_type, d.stats.newer_version, d.stats.malformed) == (1, 1, 8)
    assert d.stats.crc_errors == 0 and d.stats.frames == 1


def test_crc_covers_payload_big_endian():
    frame = encode(Raw(1, 2, 0, (0, 0, 0), (0, 0, 9.8), 20))
    body = cobs_decode(frame[:-1])
    assert int.from_bytes(body[-2:], "big") == crc16(body[:-2])


def test_the_documented_example_frame_is_what_the_encoder_sends():
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "PROTOCOL.md").read_text()
    doc = doc[doc.index("Example (pose v1)") :]
    block = re.search(r"\npayload +(.*?)\nCRC +(.*?)\nwire +(.*?)```", doc, re.DOTALL)
    assert block, "example block missing from docs/PROTOCOL.md"
    payload, crc, wire = (bytes.fromhex(" ".join(g.split())) for g in block.groups())
    p = Pose(1, 10, (1.0, 0.0, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 1.5, -0.5), 0x00F1)
    assert pack_payload(p) == payload
    assert crc16(payload).to_bytes(2, "big") == crc
    assert encode(p) == wire

