"""The recording format: write → read round trip, and every kind of bad input named."""

import dataclasses
import json

import numpy as np
import pytest

from firmware_py import recording
from firmware_py.nav import fusion
from firmware_py.recording import FaceEnd, RecordingError


def make(n=500, units=4, odometer=True, seed=0):
    rng = np.random.default_rng(seed)
    rots, arms = fusion.paper_layout()
    t = np.arange(n) / 100.0
    return recording.Recording(
        rate_hz=100.0,
        lat_deg=34.5,
        lon_deg=117.25,
        h_m=-412.5,
        heading_deg=271.3,
        heading_sd_deg=0.1,
        rotations=np.asarray(rots[:units], dtype=float),
        lever_arms_m=np.asarray(arms[:units], dtype=float),
        odometer_lever_arm_m=np.array([-0.5, 2.0, -0.8]),
        face_ends=(
            FaceEnd("maingate", 0.0, (0.01, -0.02, 0.0), 0.05),
            FaceEnd("tailgate", 300.0, (0.0, 299.97, 0.3), 0.05),
        ),
        web_enu_m=(0.8, 0.0, 0.0),
        t_s=t,
        gyro_rps=rng.standard_normal((units, n, 3)) * 1e-3,
        accel_mps2=rng.standard_normal((units, n, 3)) + [0.0, 0.0, 9.8],
        odometer_t_s=t if odometer else None,
        odometer_m=np.floor(np.cumsum(rng.random(n)) * 1000.0) / 1000.0 if odometer else None,
        extra={"scenario": "longwall-pass", "seed": 7, "nested": {"a": [1, 2]}},
    )


def assert_same(a, b):
    for f in ("rate_hz", "lat_deg", "lon_deg", "h_m", "heading_deg", "heading_sd_deg"):
        assert getattr(a, f) == getattr(b, f), f
    for f in ("rotations", "lever_arms_m", "odometer_lever_arm_m", "t_s", "gyro_rps", "accel_mps2"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.face_ends == b.face_ends and a.web_enu_m == b.web_enu_m
    for f in ("odometer_t_s", "odometer_m"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
    assert a.extra == b.extra


def test_round_trip_is_exact(tmp_path):
    rec = make()
    recording.write(rec, tmp_path / "r")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [
        "meta.json",
        "odometer.csv",
        "unit1.csv",
        "unit2.csv",
        "unit3.csv",
        "unit4.csv",
    ]
    back = recording.read(tmp_path / "r")
    assert_same(rec, back)
    assert back.n_units == 4
    head = (tmp_path / "r" / "unit3.csv").read_text().splitlines()[0]
    assert head == "t_s,gx,gy,gz,ax,ay,az"
    assert (tmp_path / "r" / "odometer.csv").read_text().startswith("t_s,distance_m\n")


def test_one_unit_without_odometer_and_a_hand_written_meta(tmp_path):
    rec = make(units=1, odometer=False)
    d = recording.write(rec, tmp_path / "r")
    meta = json.loads((d / "meta.json").read_text())
    for k in (
        "format",
        "face_ends",
        "web_enu_m",
        "odometer_lever_arm_m",
        "scenario",
        "seed",
        "nested",
    ):
        del meta[k]
    (d / "meta.json").write_text(json.dumps(meta))
    back = recording.read(d)
    assert back.odometer_m is None and back.face_ends == () and back.web_enu_m == (0, 0, 0)
    np.testing.assert_array_equal(back.odometer_lever_arm_m, 0.0)
    np.testing.assert_array_equal(back.gyro_rps, rec.gyro_rps)


@pytest.fixture
def good(tmp_path):
    return recording.write(make(), tmp_path / "r")


def edit_line(path, line_no, new):
    lines = path.read_text().split("\n")
    lines[line_no - 1] = new
    path.write_text("\n".join(lines))


def edit_meta(d, fn):
    meta = json.loads((d / "meta.json").read_text())
    fn(meta)
    (d / "meta.json").write_text(json.dumps(meta))


def raises(d, match):
    with pytest.raises(RecordingError, match=match) as exc:
        recording.read(d)
    assert "\n" not in str(exc.value)
    return str(exc.value)


def test_a_non_finite_value_names_file_line_and_column(good):
    p = good / "unit3.csv"
    row = p.read_text().split("\n")[101].split(",")
    row[3] = "nan"
    edit_line(p, 102, ",".join(row))
    assert raises(good, "unit3.csv line 102") == "unit3.csv line 102: gz 'nan' is not finite"


@pytest.mark.parametrize(
    "line, match",
    [
        ("0.5,1,2,3,4,5", "unit2.csv line 52: 6 columns, expected 7"),
        ("0.5,1,2,x3,4,5,6", "unit2.csv line 52: gz 'x3' is not a number"),
        ("", "unit2.csv line 52: empty"),
        ("0.5,1,2,3,4,5,inf", "unit2.csv line 52: az 'inf' is not finite"),
    ],
)
def test_bad_rows(good, line, match):
    edit_line(good / "unit2.csv", 52, line)
    raises(good, match)


def test_times_must_increase_and_agree(good):
    p = good / "unit1.csv"
    row = p.read_text().split("\n")[10].split(",")
    row[0] = "0.05"
    edit_line(p, 11, ",".join(row))
    raises(good, r"unit1.csv line 11: t_s 0.05 does not increase \(line 10: 0.08")


def test_unit_times_must_match_unit1(good):
    p = good / "unit4.csv"
    row = p.read_text().split("\n")[200].split(",")
    row[0] = "1.995"
    edit_line(p, 201, ",".join(row))
    raises(good, "unit4.csv line 201: t_s 1.995, unit1.csv has 1.99")


def test_headers_files_and_counts(good):
    (good / "odometer.csv").write_text("t,d\n0,0\n")
    raises(good, "odometer.csv line 1: header 't,d'")
    edit_meta(good, lambda m: m["units"].pop())
    raises(good, "unit4.csv: present, but meta.json units lists 3 units")
    (good / "unit3.csv").unlink()
    raises(good, "unit3.csv: missing")


@pytest.mark.parametrize(
    "fn, match",
    [
        (lambda m: m.pop("rate_hz"), "meta.json: missing key 'rate_hz'"),
        (lambda m: m.update(rate_hz=50.0), "meta.json: rate_hz 50 but unit1.csv's median"),
        (lambda m: m.update(heading_deg="north"), "meta.json: heading_deg 'north' is not"),
        (lambda m: m.update(heading_sd_deg=-0.1), "heading_sd_deg -0.1 must be ≥ 0"),
        (lambda m: m.update(lat_deg=91.0), "lat_deg 91.0 outside"),
        (lambda m: m.update(units=[]), "units must be a non-empty list"),
        (
            lambda m: m["units"][2].update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
            r"units\[2\].rotation is not a rotation",
        ),
        (lambda m: m["units"][1].update(lever_arm_m=[0, 1]), r"units\[1\].lever_arm_m must be 3"),
        (lambda m: m["face_ends"][1].pop("sd_m"), r"face_ends\[1\] has no 'sd_m'"),
        (lambda m: m["face_ends"][0].update(chainage_m=None), r"face_ends\[0\].chainage_m None"),
        (lambda m: m.pop("odometer_lever_arm_m"), "'odometer_lever_arm_m' \\(odometer.csv"),
        (lambda m: m.update(format="other 2"), "format 'other 2'"),
        (lambda m: m.update(web_enu_m=[0.8, "a", 0]), "web_enu_m must be 3 numbers"),
    ],
)
def test_bad_meta(good, fn, match):
    edit_meta(good, fn)
    raises(good, match)


def test_bad_json_and_no_directory(good, tmp_path):
    (good / "meta.json").write_text('{"rate_hz": 100,\n "x": }')
    raises(good, "meta.json: line 2 column")
    with pytest.raises(RecordingError, match="not a directory"):
        recording.read(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="no meta.json"):
        recording.read(tmp_path / "empty")


# --- missing samples and exclusions ------------------------------------------------------------


def make_dropout(n=500):
    """Unit 3 missing for rows 100..149 (a dead unit), then present but excluded by the
    service's monitor up to row 300; unit 1 missing in one row; units 2 and 4 rejected in one
    row each."""
    rec = make(n)
    present = np.ones((4, n), dtype=bool)
    present[2, 100:150] = False
    present[0, 400] = False
    g, a = rec.gyro_rps.copy(), rec.accel_mps2.copy()
    g[~present] = np.nan
    a[~present] = np.nan
    ex = (recording.Exclusion(float(rec.t_s[30]), 1, "rejected"),
          recording.Exclusion(float(rec.t_s[104]), 2, "excluded"),
          recording.Exclusion(float(rec.t_s[300]), 2, "readmitted"),
          recording.Exclusion(float(rec.t_s[300]), 3, "rejected"))
    return dataclasses.replace(rec, gyro_rps=g, accel_mps2=a, present=present, exclusions=ex)


def test_missing_samples_and_exclusions_round_trip(tmp_path):
    rec = make_dropout()
    d = recording.write(rec, tmp_path / "r")
    lines = (d / "unit3.csv").read_text().splitlines()
    # The row stays, with its time: the format's marker is the time and six empty fields.
    assert lines[1 + 100] == "1,,,,,," and lines[1 + 150].startswith("1.5,")
    assert (d / "unit1.csv").read_text().splitlines()[1 + 400] == "4,,,,,,"
    assert (d / "exclusions.csv").read_text() == (
        "t_s,unit,event\n0.3,2,rejected\n1.04,3,excluded\n3.0,3,readmitted\n3.0,4,rejected\n")
    back = recording.read(d)
    assert_same(rec, back)  # NaN where missing, on both sides
    np.testing.assert_array_equal(back.present, rec.present)
    assert back.exclusions == rec.exclusions
    fused = back.fused_mask()
    want = rec.present.copy()
    want[2, 104:300] = False  # excluded from its time up to the readmission's sample
    want[1, 30] = want[3, 300] = False  # one sample each
    np.testing.assert_array_equal(fused, want)
    # Rewritten, byte for byte the same files.
    d2 = recording.write(back, tmp_path / "r2")
    for name in ("unit1.csv", "unit3.csv", "exclusions.csv"):
        assert (d / name).read_bytes() == (d2 / name).read_bytes(), name


def test_an_old_recording_has_every_sample_and_no_exclusions(good):
    back = recording.read(good)
    assert back.present is None and back.exclusions == ()
    assert back.fused_mask().all() and back.fused_mask().shape == (4, 500)


def test_an_exclusion_without_readmission_lasts_to_the_end(tmp_path):
    rec = make_dropout()
    rec = dataclasses.replace(rec, exclusions=rec.exclusions[1:2])
    m = recording.read(recording.write(rec, tmp_path / "r")).fused_mask()
    assert not m[2, 104:].any() and m[2, :100].all()


@pytest.mark.parametrize(
    "line, match",
    [
        ("0.5,,,3,,,", "unit2.csv line 52: gx '' is not a number"),
        (",,,,,,", "unit2.csv line 52: t_s '' is not a number"),
        ("0.5,,,,,", "unit2.csv line 52: 6 columns, expected 7"),
    ],
)
def test_a_partly_empty_row_is_an_error(good, line, match):
    edit_line(good / "unit2.csv", 52, line)
    raises(good, match)


@pytest.mark.parametrize(
    "text, match",
    [
        ("t_s,unit\n", "exclusions.csv line 1: header 't_s,unit'"),
        ("t_s,unit,event\n1.0,5,excluded\n", "exclusions.csv line 2: unit '5' is not one of 1..4"),
        ("t_s,unit,event\n1.0,2,gone\n", "exclusions.csv line 2: event 'gone', expected one of"),
        ("t_s,unit,event\n1.0,2,excluded\nx,2,readmitted\n",
         "exclusions.csv line 3: t_s 'x' is not a number"),
        ("t_s,unit,event\n2.0,2,excluded\n1.0,2,readmitted\n",
         "exclusions.csv line 3: t_s 1.0 before the previous row's 2.0"),
        ("t_s,unit,event\n1.0,2\n", "exclusions.csv line 2: 2 columns, expected 3"),
        ("t_s,unit,event\n1.005,2,rejected\n",
         "exclusions.csv line 2: t_s 1.005 of a rejected sample is not a time of unit1.csv"),
    ],
)
def test_bad_exclusions(good, text, match):
    (good / "exclusions.csv").write_text(text)
    raises(good, match)
