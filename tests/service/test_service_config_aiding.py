"""``[odometer]`` and ``[aiding]``: validation in one line per mistake, and the mapping onto the
filter's ``AidingConfig`` and the HAL's encoder odometer."""

from __future__ import annotations

import pytest
from gpiozero.pins.mock import MockFactory

from firmware_py.nav import aided, aiding
from firmware_py.service import config as c
from firmware_py.service.config import ConfigError, load_config_text

BASE = """
[position]
lat_deg = 34.0
lon_deg = 117.0
h_m = -500.0

[[units]]
name = "u1"
chip = "adis16448"
bus = "spi0.0"

[[units]]
name = "m1"
chip = "mpu6050"
bus = "i2c-1"
"""

ENCODER = """
[odometer]
source = "encoder"
pin_a = 17
pin_b = 27
m_per_count = 0.001
"""

ENDS = """
[[aiding.face_ends]]
name = "maingate"
chainage_m = 0.0
enu_m = [0.0, 0.0, 0.0]

[[aiding.face_ends]]
name = "tailgate"
chainage_m = 250.0
enu_m = [249.9, 3.1, 1.2]
sd_m = 0.1
"""


def _err(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_config_text(text, "c.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("c.toml: ")
    return msg[len("c.toml: "):]


def test_defaults_are_off_and_the_filters_own():
    cfg = load_config_text(BASE)
    assert cfg.odometer == c.OdometerConfig() and cfg.odometer.source == "none"
    assert cfg.aiding.kinds == ()
    got = cfg.to_aiding_config()
    # Every figure the configuration leaves alone is the filter's default.
    assert got == aided.AidingConfig()
    assert cfg.open_odometer() is None
    assert "odometer none; aiding none" in cfg.summary()


def test_kind_choices_are_the_filters():
    msg = _err(BASE + ENCODER + '[aiding]\nkinds = ["zupt", "ZUPT"]\n')
    assert msg == f"aiding.kinds[1]: 'ZUPT' is not one of {', '.join(aiding.AIDING_KINDS)}"
    cfg = load_config_text(BASE + ENCODER + f"[aiding]\nkinds = {list(aiding.AIDING_KINDS)!r}\n"
                           .replace("'", '"') + ENDS)
    assert set(cfg.to_aiding_config().kinds) == set(aiding.AIDING_KINDS)


def test_every_aiding_key_reaches_the_filter():
    text = BASE + """
[odometer]
source = "encoder"
pin_a = 17
pin_b = 27
m_per_count = 0.0025
lever_arm_m = [-0.5, 2.0, -0.8]

[aiding]
kinds = ["nhc", "odometer", "fixes", "zupt"]
filter_rate_hz = 5.0
nhc_wobble_m = 0.004
odometer_sd_mps = 0.015
odometer_noise_m = 0.003
slip_sd = 0.01
slip_tau_s = 30.0
still_window_s = 1.5
heading_sd_deg = 0.25
fix_window_m = 20.0
web_enu_m = [0.0, 0.8, 0.0]
""" + ENDS
    cfg = load_config_text(text)
    assert cfg.aiding.heading_sd_deg == 0.25  # for align_start, not in AidingConfig
    assert (cfg.aiding.slip_sd, cfg.aiding.slip_tau_s) == (0.01, 30.0)  # the filter's
    assert cfg.to_aiding_config() == aided.AidingConfig(
        kinds=frozenset({"zupt", "nhc", "odometer", "fixes"}),
        filter_rate_hz=5.0, nhc_wobble_m=0.004, odometer_sd_mps=0.015, odometer_noise_m=0.003,
        lever_arm_m=(-0.5, 2.0, -0.8), still_window_s=1.5, fix_window_m=20.0,
        web_enu_m=(0.0, 0.8, 0.0), odometer_count_m=0.0025,
        face_ends=(aided.FaceEnd("maingate", 0.0, (0.0, 0.0, 0.0), 0.05),
                   aided.FaceEnd("tailgate", 250.0, (249.9, 3.1, 1.2), 0.1)),
    )


@pytest.mark.parametrize("extra,expected", [
    ('[aiding]\nkinds = ["zupt"]\n',
     ("aiding.kinds: 'zupt' needs an odometer ([odometer] source = \"encoder\"): stand-still "
     "comes from its counts")),
    ('[aiding]\nkinds = ["fixes"]\n' + ENDS, "aiding.kinds: 'fixes' needs an odometer"),
    ('[aiding]\nkinds = "zupt"\n', "aiding.kinds: expected an array of strings"),
    ('[aiding]\nkinds = [1]\n', "aiding.kinds[0]: expected a string, got integer 1"),
    ('[aiding]\nkinds = ["nhc", "nhc"]\n', "aiding.kinds[1]: 'nhc' listed twice"),
    ('[aiding]\nnhc_wobble_m = 0\n', "aiding.nhc_wobble_m: 0 out of range (must be > 0)"),
    ('[aiding]\nnhc_wobble_m = 2\n', "aiding.nhc_wobble_m: 2 out of range (must be ≤ 1)"),
    ('[aiding]\nnhc_sd_mps = 0.02\n',
     "aiding.nhc_sd_mps: replaced by nhc_wobble_m (m): the NHC is a position residual"),
    ('[aiding]\nodometer_sd_mps = -1\n', "aiding.odometer_sd_mps: -1 out of range"),
    ('[aiding]\nodometer_noise_m = 0\n', "aiding.odometer_noise_m: 0 out of range (must be > 0)"),
    ('[aiding]\nslip_sd = -0.1\n', "aiding.slip_sd: -0.1 out of range (must be ≥ 0)"),
    ('[aiding]\nslip_tau_s = 0\n', "aiding.slip_tau_s: 0 out of range (must be > 0)"),
    ('[aiding]\nstill_window_s = "1"\n', "aiding.still_window_s: expected a number"),
    ('[aiding]\nheading_sd_deg = 200\n', "aiding.heading_sd_deg: 200 out of range (must be ≤ 180)"),
    ('[aiding]\nfix_window_m = 0\n', "aiding.fix_window_m: 0 out of range"),
    ('[aiding]\nweb_enu_m = [0, 20, 0]\n', "aiding.web_enu_m: [0.0, 20.0, 0.0] out of range"),
    ('[aiding]\nkinds = ["nhc"]\nfilter_rate_hz = 3\n',
     "aiding.filter_rate_hz: 3 Hz does not divide loop.rate_hz (100 Hz)"),
    ('[aiding]\nfilter_rate_hz = 200\n', "aiding.filter_rate_hz: 200 out of range (must be ≤ 100)"),
    ('[aiding]\nnhc_sd = 0.1\n', "aiding.nhc_sd: unknown key"),
    ('[aiding]\nface_ends = 3\n', "aiding.face_ends: expected [[aiding.face_ends]] tables"),
])
def test_aiding_mistakes_without_odometer(extra, expected):
    assert _err(BASE + extra).startswith(expected)


@pytest.mark.parametrize("extra,expected", [
    ('[aiding]\nkinds = ["fixes"]\n',
     "aiding.face_ends: 'fixes' needs at least one [[aiding.face_ends]]"),
    ('[aiding]\n[[aiding.face_ends]]\nchainage_m = 0\nenu_m = [0, 0, 0]\n',
     "aiding.face_ends[0].name: missing (required)"),
    ('[aiding]\n[[aiding.face_ends]]\nname = "a"\nenu_m = [0, 0, 0]\n',
     "aiding.face_ends[0].chainage_m: missing (required)"),
    ('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\n',
     "aiding.face_ends[0].enu_m: missing (required)"),
    ('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\nenu_m = [0, "x", 0]\n',
     "aiding.face_ends[0].enu_m[1]: expected a finite number, got 'x'"),
    (('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\nenu_m = [0, 0, 0]\n'
     'sd_m = 0\n'), "aiding.face_ends[0].sd_m: 0 out of range (must be > 0)"),
    (('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\nenu_m = [0, 0, 0]\n'
     'survey = 1\n'), "aiding.face_ends[0].survey: unknown key"),
    (('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\nenu_m = [0, 0, 0]\n'
     '[[aiding.face_ends]]\nname = "a"\nchainage_m = 200\nenu_m = [0, 0, 0]\n'),
     "aiding.face_ends[1].name: 'a' already used by face_ends[0]"),
    (('[aiding]\n[[aiding.face_ends]]\nname = "a"\nchainage_m = 0\nenu_m = [0, 0, 0]\n'
     '[[aiding.face_ends]]\nname = "b"\nchainage_m = 15\nenu_m = [0, 0, 0]\n'),
     ("aiding.face_ends[1].chainage_m: 15 m from face_ends[0] (a): the fix windows (±20 m, "
     "aiding.fix_window_m) overlap")),
])
def test_face_end_mistakes(extra, expected):
    assert _err(BASE + ENCODER + extra) == expected


@pytest.mark.parametrize("extra,expected", [
    ('[odometer]\nsource = "can"\n', "odometer.source: 'can' is not one of encoder, none"),
    ('[odometer]\npin_a = 17\n', 'odometer.pin_a: only with source = "encoder"'),
    ('[odometer]\nsorce = "encoder"\n', "odometer.sorce: unknown key"),
    ('[odometer]\nsource = "encoder"\npin_b = 27\nm_per_count = 0.001\n',
     "odometer.pin_a: missing (required)"),
    ('[odometer]\nsource = "encoder"\npin_a = 17\npin_b = 27\n',
     "odometer.m_per_count: missing (required)"),
    (ENCODER.replace("0.001", "0"), "odometer.m_per_count: 0 out of range (must be > 0)"),
    (ENCODER.replace("0.001", "2"), "odometer.m_per_count: 2 out of range (must be ≤ 1)"),
    (ENCODER.replace("= 17", "= 28"), "odometer.pin_a: 28 out of range (must be ≤ 27)"),
    (ENCODER.replace("= 17", '= "GPIO17"'), "odometer.pin_a: expected an integer"),
    (ENCODER.replace("= 27", "= 17"), "odometer.pin_b: GPIO17 is already odometer.pin_a"),
    (ENCODER + "running_pin = 27\n", "odometer.running_pin: GPIO27 is already odometer.pin_b"),
    (ENCODER.replace("= 17", "= 10"), ("odometer.pin_a: GPIO10 is SPI0 MOSI, used by unit u1 "
                                      "(spi0.0)")),
    (ENCODER.replace("= 17", "= 7"), ("odometer.pin_a: GPIO7 is SPI0 CE1, used by unit u1 "
                                     "(spi0.0)")),
    (ENCODER.replace("= 27", "= 3"), ("odometer.pin_b: GPIO3 is I2C1 SCL, used by unit m1 "
                                     "(i2c-1)")),
    (ENCODER.replace("= 27", "= 14"), "odometer.pin_b: GPIO14 is UART TXD (telemetry)"),
    (ENCODER + "direction = 0\n", "odometer.direction: must be 1 or -1"),
    (ENCODER + "direction = 2\n", "odometer.direction: 2 out of range (must be ≤ 1)"),
    (ENCODER + 'running_active = "low"\n', "odometer.running_active: only with running_pin"),
    (ENCODER + 'running_pin = 22\nrunning_active = "up"\n',
     "odometer.running_active: 'up' is not one of high, low"),
    (ENCODER + "lever_arm_m = [0, 11, 0]\n", ("odometer.lever_arm_m: [0.0, 11.0, 0.0] out of "
                                             "range (|component| ≤ 10 m)")),
])
def test_odometer_mistakes(extra, expected):
    assert _err(BASE + extra).startswith(expected)


def test_pins_of_unused_buses_are_free():
    # No unit on SPI0 chip select 2/3 or on i2c-3: GPIO5/6/23/24 are free for the encoder.
    text = BASE + ENCODER.replace("= 17", "= 5").replace("= 27", "= 24")
    assert (load_config_text(text).odometer.pin_a, load_config_text(text).odometer.pin_b) == (5, 24)


def test_the_configured_encoder_opens_on_a_given_pin_factory():
    factory = MockFactory()
    cfg = load_config_text(BASE + ENCODER.replace("0.001", "0.002")
                           + 'direction = -1\nrunning_pin = 22\nrunning_active = "low"\n')
    assert "odometer encoder GPIO17/27 0.002 m/count, running GPIO22" in cfg.summary()
    odo = cfg.open_odometer(pin_factory=factory)
    a, b = factory.pin(17), factory.pin(27)
    for _ in range(5):  # five full cycles forward (A falls first)
        a.drive_low()
        b.drive_low()
        a.drive_high()
        b.drive_high()
    factory.pin(22).drive_low()  # active low
    r = odo.read()
    assert (r.count, r.running) == (-5, True)
    assert r.distance_m == pytest.approx(-0.010, abs=1e-12)
    odo.close()
    factory.close()


def test_aiding_with_the_plain_zupt_or_without_an_alignment_is_refused():
    on = '\n[aiding]\nkinds = ["nhc"]\n'
    assert _err(BASE + ENCODER + on + "[zupt]\nenabled = true\n") == (
        "zupt.enabled: the aided filter ([aiding] kinds) decides stand-still itself and "
        "replaces this ZUPT: set it false")
    assert _err(BASE + ENCODER + on + "[alignment]\nstatic_s = 0\n") == (
        "aiding.kinds: aiding needs a static alignment (alignment.static_s > 0): the filter "
        "starts from its samples")
    assert _err(BASE + ENCODER + '[aiding]\nkinds = ["nhc"]\nerrors = "adis"\n').startswith(
        "aiding.errors: 'adis' is not one of ")
