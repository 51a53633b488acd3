"""Pose v2 (the filter's 1σ and aiding bits), status's filter estimates, the face-end and
odometer events, decoding v1 beside v2, and the link budget from real encoded sizes."""

import math
import random
import re
import struct
from pathlib import Path

import msgpack
import numpy as np
import pytest

from protocol import (
    AIDED_FIX,
    AIDED_NHC,
    AIDED_ODOMETER,
    AIDED_ZUPT,
    DEFAULT_BAUD,
    FILTER_EPOCH,
    POSE_FRAME_LEN,
    POSE_V2_FRAME_LEN,
    ZUPT,
    Decoder,
    EncodeError,
    Event,
    Pose,
    PoseV2,
    Status,
    aiding_acted,
    crc16,
    encode,
    face_end_fix_event,
    make_flags,
    odometer_event,
    pack_payload,
)

U32 = 2**32 - 1
F32_MAX = float(np.finfo(np.float32).max)
DOC = Path(__file__).resolve().parents[2] / "docs" / "PROTOCOL.md"


def decode_all(data: bytes):
    d = Decoder()
    msgs = d.feed(data)
    assert d.stats.errors == 0, d.stats
    return msgs


def f16(x):
    return float(np.float16(x))


def f32s(v):
    return tuple(float(np.float32(x)) for x in v)


def example_pose_v2() -> PoseV2:
    """The documented example (docs/PROTOCOL.md §4.1)."""
    return PoseV2(1, 10, (1.0, 0.0, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 1.5, -0.5),
                  0x00F1 | AIDED_NHC | AIDED_ODOMETER | FILTER_EPOCH, (0.05, 0.02, 0.5))  # fmt: skip


def full_status(rng: random.Random, seq: int) -> Status:
    return Status(
        seq, rng.randrange(2**32), rng.uniform(-90, 90), rng.uniform(-180, 180),
        rng.uniform(-500, 3000), 1.7e9 + rng.random(), (0, 1, 2, 3),
        (1e-5, -2e-5, 3e-5), (0.01, 0.02, -0.03), 10.0, 0.2, 0.9, rng.randrange(2**32),
        rng.randrange(2**32), (1e-5, 2e-5, -3e-5), (0.001, -0.002, 0.003), -0.004,
        (rng.randrange(2**32), 0, 5, 1),
    )  # fmt: skip


# --- pose v2 ---------------------------------------------------------------------------------


def test_pose_v2_payload_is_the_documented_layout_and_a_plain_msgpack_array():
    p = PoseV2(0x01020304, 0x0A0B0C0D, (1.0, 0.0, -0.5, 2.0), (0.25, 0, 0), (0, 0, -1), 0x1BF1,
               (0.125, 2.0, 0.5))  # fmt: skip
    payload = pack_payload(p)
    expected = bytes([0xDC, 0x00, 0x10, 0x01, 0x02, 0xCE, 1, 2, 3, 4, 0xCE, 10, 11, 12, 13])
    for x in (1.0, 0.0, -0.5, 2.0, 0.25, 0, 0, 0, 0, -1):
        expected += b"\xca" + struct.pack(">f", x)
    # binary16: 0.125 = 0x3000, 2.0 = 0x4000, 0.5 = 0x3800 (IEEE 754-2008 §3.6)
    expected += b"\xcd\x1b\xf1" + b"\xc4\x06" + bytes.fromhex("3000 4000 3800")
    assert payload == expected and len(payload) == 76
    assert msgpack.unpackb(payload) == [1, 2, 0x01020304, 0x0A0B0C0D, 1.0, 0.0, -0.5, 2.0,
                                        0.25, 0.0, 0.0, 0.0, 0.0, -1.0, 0x1BF1,
                                        bytes.fromhex("300040003800")]  # fmt: skip


def test_pose_v2_round_trip_quantises_sd_to_binary16_and_keeps_the_v1_fields_exact():
    rng = random.Random(1)
    sent = []
    for k in range(300):
        sd = (10 ** rng.uniform(-3, 4), 10 ** rng.uniform(-3, 3), 10 ** rng.uniform(-3, 2))
        sent.append(PoseV2(k, 10 * k, tuple(rng.uniform(-1, 1) for _ in range(4)),
                           tuple(rng.gauss(0, 0.3) for _ in range(3)),
                           tuple(rng.uniform(-900, 900) for _ in range(3)),
                           rng.randrange(0x2000), sd))  # fmt: skip
    got = decode_all(b"".join(encode(p) for p in sent))
    assert len(got) == len(sent)
    for p, g in zip(sent, got, strict=True):
        assert type(g) is PoseV2 and isinstance(g, Pose)
        assert (g.seq, g.t_ms, g.flags) == (p.seq, p.t_ms, p.flags)
        assert g.q == f32s(p.q) and g.v_enu == f32s(p.v_enu) and g.d_enu == f32s(p.d_enu)
        assert g.sd == tuple(f16(x) for x in p.sd)
        # binary16's 11-bit significand: half a step is 2^-11 of the value at most.
        for a, b in zip(p.sd, g.sd, strict=True):
            assert abs(b - a) <= a * 2.0**-11


def test_pose_v2_frame_is_80_bytes_for_any_legal_values():
    extremes = [0.0, -0.0, -F32_MAX, F32_MAX, -1e-45, math.inf, -math.inf, math.nan]
    sds = [0.0, 6e-8, 1e-3, 65504.0, 1e9, math.inf, math.nan]
    rng = random.Random(2)
    sizes = set()
    for _ in range(300):
        p = PoseV2(rng.choice([0, 127, 2**16, U32]), rng.choice([0, 2**31, U32]),
                   tuple(rng.choice(extremes) for _ in range(4)),
                   tuple(rng.choice(extremes) for _ in range(3)),
                   tuple(rng.choice(extremes) for _ in range(3)),
                   rng.choice([0, 0xFF, 0x1FFF, 0xFFFF]), tuple(rng.choice(sds) for _ in range(3)))  # fmt: skip
        sizes.add(len(encode(p)))
    assert sizes == {POSE_V2_FRAME_LEN} == {80}
    assert POSE_FRAME_LEN == 70


def test_sd_beyond_binary16_is_sent_as_infinity_and_a_negative_sd_is_refused():
    p = PoseV2(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, (1e6, 65504.0, math.nan))
    (g,) = decode_all(encode(p))
    assert g.sd[0] == math.inf and g.sd[1] == 65504.0 and math.isnan(g.sd[2])
    with pytest.raises(EncodeError, match=r"sd\[1\].*negative"):
        encode(PoseV2(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, (1.0, -0.1, 1.0)))
    with pytest.raises(EncodeError, match=r"sd\[2\]"):
        encode(PoseV2(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, (1.0, 1.0, "x")))
    with pytest.raises(EncodeError, match="sd: expected 3"):
        encode(PoseV2(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, (1.0, 1.0)))


def test_v1_and_v2_frames_in_one_stream_decode_each_to_its_version():
    v1 = Pose(0, 0, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3, (0.0, 1.0, 0.0), 0xF1)
    v2 = example_pose_v2()
    msgs = decode_all(encode(v1) + encode(v2) + encode(v1))
    assert [type(m) for m in msgs] == [Pose, PoseV2, Pose]
    assert msgs[0] == v1 and msgs[1] == PoseV2(*(getattr(v2, f) for f in
                                                  ("seq", "t_ms", "q", "v_enu", "d_enu", "flags")),
                                               tuple(f16(x) for x in v2.sd))  # fmt: skip


def test_pose_v2_in_any_msgpack_encoding_decodes_by_the_general_path():
    v2 = example_pose_v2()
    # Positive fixints for the integers and float64 for the floats: a different, valid encoding.
    payload = msgpack.packb([1, 2, v2.seq, v2.t_ms, *v2.q, *v2.v_enu, *v2.d_enu, v2.flags,
                             struct.pack(">3e", *v2.sd)], use_single_float=False)  # fmt: skip
    assert len(payload) != 76
    crc = crc16(payload)
    from protocol import cobs_encode

    (g,) = decode_all(cobs_encode(payload + bytes((crc >> 8, crc & 0xFF))) + b"\0")
    assert type(g) is PoseV2 and g.sd == tuple(f16(x) for x in v2.sd) and g.flags == v2.flags


def test_from_filter_takes_the_loops_values():
    sigma = np.zeros(19)
    sigma[0:3] = (0.3, 0.4, 0.07)  # E, N, U position
    sigma[8] = math.radians(0.25)  # heading
    sigma[6:8] = 9.0  # tilt: not a heading
    flags = make_flags(aligned=True, units_healthy=0b1111)
    p = PoseV2.from_filter(5, 50, np.array([1.0, 0, 0, 0]), (0, 0.2, 0), (1, 2, 3), flags,
                           sigma, acted=np.int64(1 | 2), epoch=True)  # fmt: skip
    assert p.sd == pytest.approx((0.5, 0.07, 0.25))  # √(0.3² + 0.4²) = 0.5
    assert p.flags == flags | AIDED_ZUPT | AIDED_NHC | FILTER_EPOCH | ZUPT
    assert p.aiding == aiding_acted(p.flags) == 3
    # A cycle without a filter interval: no aiding bits, even if the caller's flags had some.
    q = PoseV2.from_filter(6, 60, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), flags | AIDED_FIX | ZUPT,
                           sigma)  # fmt: skip
    assert q.flags == flags and q.aiding == 0
    assert len(encode(p)) == 80
    with pytest.raises(EncodeError, match="at least the filter's 9"):
        PoseV2.from_filter(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, sigma[:8])
    with pytest.raises(EncodeError, match="aiding mask"):
        PoseV2.from_filter(0, 0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), 0, sigma, acted=16)


def test_aiding_bits_are_the_filters_act_bits():
    from firmware_py.nav import aided

    assert aiding_acted(AIDED_ZUPT) == aided.ACT_ZUPT
    assert aiding_acted(AIDED_NHC) == aided.ACT_NHC
    assert aiding_acted(AIDED_ODOMETER) == aided.ACT_ODOMETER
    assert aiding_acted(AIDED_FIX) == aided.ACT_FIX


# --- status and events ------------------------------------------------------------------------


def test_status_with_filter_estimates_round_trips_and_reads_as_a_flat_array():
    s = full_status(random.Random(3), 7)
    (g,) = decode_all(encode(s))
    assert g.gyro_bias_rps == f32s(s.gyro_bias_rps) and g.accel_bias_mps2 == f32s(s.accel_bias_mps2)
    assert g.odometer_scale == float(np.float32(s.odometer_scale)) and g.gated == s.gated
    flat = msgpack.unpackb(pack_payload(s))
    assert len(flat) == 31 and flat[20:] == [*f32s(s.gyro_bias_rps), *f32s(s.accel_bias_mps2),
                                            float(np.float32(-0.004)), *s.gated]  # fmt: skip


def test_status_from_an_older_sender_decodes_with_the_filter_fields_none():
    s = Status(1, 2, 51.5, -1.25, 100.0, 1.7e9, (0, 1, 2, 3), (1, 2, 3), (4, 5, 6), 10, 0.5, 1,
               8, 9)  # fmt: skip
    frame = encode(s)
    assert len(frame) == 119  # exactly the version-1 layout: nothing appended
    (g,) = decode_all(frame)
    assert (g.gyro_bias_rps, g.accel_bias_mps2, g.odometer_scale, g.gated) == (None,) * 4
    # Appended fields go out up to the last one given; a gap before it is refused by name.
    with pytest.raises(EncodeError, match="accel_bias_mps2"):
        encode(Status(*[getattr(s, f) for f in ("seq", "t_ms", "lat_deg", "lon_deg", "h_m",
                        "wall_time_s", "unit_health", "common_mode_gyro_rps",
                        "common_mode_accel_mps2", "period_ms_p50", "jitter_ms_p99",
                        "jitter_ms_max", "overruns", "frames_dropped")],
                      gyro_bias_rps=(0, 0, 0), odometer_scale=0.0))  # fmt: skip


def test_face_end_fix_and_odometer_events_round_trip():
    e = face_end_fix_event(4, 1234, "tailgate", (0.12, -0.034, 0.002), 250.0)
    assert e.kind == "face-end-fix" and e.code == "tailgate"
    assert e.text == "tailgate: innovation E +0.120 N -0.034 U +0.002 m at chainage 250.00 m"
    o = odometer_event(5, 2000, True, "no-counts", "IMUs see 0.3 m/s")
    r = odometer_event(6, 9000, False, "probation", "30 s clean")
    (ge, go, gr) = decode_all(encode(e) + encode(o) + encode(r))
    assert ge == Event(4, 1234, "face-end-fix", None, e.text, "tailgate", f32s(e.values))
    assert (go.kind, go.code, go.values) == ("odometer-fault", "no-counts", ())
    assert go.text == "odometer excluded from aiding: no-counts; IMUs see 0.3 m/s"
    assert (gr.kind, gr.code) == ("odometer-recovered", "probation")
    assert odometer_event(0, 0, True, "slip").code == "slip"
    with pytest.raises(EncodeError, match="reason 'wobble'"):
        odometer_event(0, 0, True, "wobble")
    with pytest.raises(EncodeError, match="values: 16 entries"):
        encode(Event(0, 0, "config", None, "", "x", (0.0,) * 16))


def test_an_event_of_the_earlier_layout_decodes_with_code_and_values_none():
    old = encode(Event(0, 0, "start", None, "shearer-ins 0.1.0"))
    assert len(old) == 44  # PROTOCOL.md §4.3, unchanged: nothing appended when none is given
    (g,) = decode_all(old)
    assert g.code is None and g.values is None


# --- the documentation ------------------------------------------------------------------------


def _doc_hex(label: str) -> bytes:
    """The hex block after ``label`` in the pose v2 example of PROTOCOL.md."""
    text = DOC.read_text()
    block = text[text.index("Example (pose v2)") :]
    m = re.search(rf"^{label}\s+((?:[0-9a-f]{{2}}[ \n]+)+)", block, re.MULTILINE)
    assert m, label
    return bytes.fromhex(m.group(1))


def test_the_documented_pose_v2_example_is_what_the_encoder_sends():
    p = example_pose_v2()
    payload = pack_payload(p)
    crc = crc16(payload)
    assert _doc_hex("payload") == payload
    assert _doc_hex("CRC") == bytes((crc >> 8, crc & 0xFF))
    assert _doc_hex("wire") == encode(p)


def test_link_budget_pose_v2_at_100_hz_and_status_at_1_hz_from_real_sizes():
    pose = max(len(encode(p)) for p in (
        PoseV2(U32, U32, (-F32_MAX,) * 4, (-1.0,) * 3, (-1.0,) * 3, 0xFFFF, (math.inf,) * 3),
        example_pose_v2()))  # fmt: skip
    status = len(encode(full_status(random.Random(5), U32)))
    per_s = 100 * pose + status
    capacity = DEFAULT_BAUD / 10  # 8N1: 10 bit times per byte
    assert DEFAULT_BAUD == 230400
    assert per_s / capacity <= 0.70, "under 30 % headroom at 230400 baud"
    doc = DOC.read_text()
    figures = [f"{pose} bytes", f"{status} bytes", f"{per_s} B/s"]
    for baud in (115200, 230400, 460800, 921600):
        figures.append(f"{100 * per_s / (baud / 10):.1f} %")
    figures.append(f"{100 * (1 - per_s / capacity):.1f} % headroom")
    for text in figures:
        assert text in doc, text


def test_the_documented_event_example_and_status_offsets_are_what_the_encoder_sends():
    text = DOC.read_text()
    block = text[text.index("Example (face-end-fix)") :]
    m = re.search(r"^event\s+((?:[0-9a-f]{2}[ \n]+)+)", block, re.MULTILINE)
    e = face_end_fix_event(4, 1234, "tailgate", (0.12, -0.034, 0.002), 250.0)
    assert m and bytes.fromhex(m.group(1)) == pack_payload(e) and len(encode(e)) == 130
    p = pack_payload(full_status(random.Random(6), 1))
    assert len(p) == 170 and p[:3] == b"\xdc\x00\x1f" and len(encode(full_status(random.Random(6), 1))) == 174
    assert all(p[k] == 0xCA for k in (115, 120, 125, 130, 135, 140, 145))
    assert all(p[k] == 0xCE for k in (150, 155, 160, 165))
    for figure in ("174 bytes", "`DC 00 1F`", "130 bytes on the wire"):
        assert figure in text, figure


def test_the_documented_status_example_is_what_the_encoder_sends():
    text = DOC.read_text()
    block = text[text.index("Example (status)") :]
    m = re.search(r"^status\s+((?:[0-9a-f]{2}[ \n]+)+)", block, re.MULTILINE)
    s = Status(1, 2, 51.5, -1.25, 100.0, 1.7e9, (0, 1, 2, 3), (1, 2, 3), (4, 5, 6), 10, 0.5, 1,
               8, 9, gyro_bias_rps=(1e-5, -2e-5, 0.0), accel_bias_mps2=(0.001, 0.0, -0.002),
               odometer_scale=0.004, gated=(0, 12, 3, 1))  # fmt: skip
    p = pack_payload(s)
    assert m and p[:3] == b"\xdc\x00\x1f" and bytes.fromhex(m.group(1)) == p[115:]
    # The first 115 bytes are the version-1 status's, header aside.
    v1 = pack_payload(Status(*(getattr(s, f) for f in list(s.__dataclass_fields__)[:14])))
    assert v1[:3] == b"\xdc\x00\x14" and p[3:115] == v1[3:]
