"""Configuration: the example loads; every kind of mistake is one line naming file and key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from firmware_py.service.config import ConfigError, load_config, load_config_text

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "systemd" / "config.example.toml"

MINIMAL = """
[position]
lat_deg = 34.0
lon_deg = 117.0
h_m = -500.0

[[units]]
name = "u1"
chip = "mpu6050"
bus = "i2c-1"
"""


def _err(text: str, name: str = "config.toml") -> str:
    with pytest.raises(ConfigError) as info:
        load_config_text(text, name)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{name}: ")
    return msg


def test_example_config_loads_with_the_papers_layout():
    cfg = load_config(EXAMPLE)
    assert cfg.loop.rate_hz == 100.0
    assert [u.name for u in cfg.units] == ["u1", "u2", "u3", "u4"]
    # SPEC §3: the four mounting rotations sum to zero, so common-mode drift cancels.
    for i in range(3):
        for j in range(3):
            assert sum(u.rotation[i][j] for u in cfg.units) == 0.0
    assert cfg.array.min_units == 3
    assert cfg.uart.port == "/dev/serial0" and cfg.uart.baud == 230400


def test_defaults_fill_a_minimal_file():
    cfg = load_config_text(MINIMAL, "min.toml")
    u = cfg.units[0]
    # The MPU self-test is not implemented: off by default for MPU units (on for an ADIS16448).
    assert (u.address, u.mux_channel, u.mux_address, u.self_test) == (0x68, None, 0x70, False)
    assert cfg.alignment.static_s == 10.0 and not cfg.alignment.gyro_bias_calibration
    assert cfg.array.min_units == 1  # never more than configured
    assert cfg.integrity.enabled and cfg.integrity.overrides() == {}
    assert cfg.source == "min.toml"


@pytest.mark.parametrize("chip", ["mpu6050", "mpu6500", "mpu9250"])
def test_self_test_true_is_refused_for_mpu_units(chip):
    # An MPU unit with self_test = true used to start without any self-test, silently.
    text = MINIMAL.replace('chip = "mpu6050"', f'chip = "{chip}"') + "self_test = true\n"
    msg = _err(text)
    assert msg.startswith("config.toml: units[0].self_test: ") and chip in msg
    assert "not implemented" in msg
    u = load_config_text(MINIMAL + "self_test = false\n", "ok.toml").units[0]
    assert u.self_test is False
    adis = load_config_text(MINIMAL.replace('chip = "mpu6050"', 'chip = "adis16448"')
                            .replace('bus = "i2c-1"', 'bus = "spi0.0"'), "adis.toml").units[0]
    assert adis.self_test is True


def test_wrong_chip_names_the_unit_index_and_the_choices():
    bad = MINIMAL + '\n[[units]]\nname="u2"\nchip="mpu6050"\nbus="i2c-1"\naddress=0x69\n' \
        '\n[[units]]\nname="u3"\nchip="adis1644"\nbus="spi0.0"\n'
    assert _err(bad) == ("config.toml: units[2].chip: 'adis1644' is not one of "
                         "adis16448, mpu6050, mpu6500, mpu9250")


def test_unknown_key_is_rejected_by_name():
    assert _err(MINIMAL.replace("h_m = -500.0", "h_m = -500.0\nheigth = 3")) == \
        "config.toml: position.heigth: unknown key"
    assert _err(MINIMAL + "\n[lop]\nrate_hz = 50\n") == "config.toml: lop: unknown key"
    assert _err(MINIMAL + "self_tets = false\n") == "config.toml: units[0].self_tets: unknown key"


def test_wrong_type_names_key_and_type():
    msg = _err(MINIMAL + '\n[loop]\nrate_hz = "fast"\n')
    assert msg == "config.toml: loop.rate_hz: expected a number, got string 'fast'"
    msg = _err(MINIMAL + "\n[uart]\nbaud = 230400.5\n")
    assert msg.startswith("config.toml: uart.baud: expected an integer")
    msg = _err(MINIMAL + "\n[alignment]\ngyro_bias_calibration = 1\n")
    assert msg.startswith("config.toml: alignment.gyro_bias_calibration: expected true or false")


def test_out_of_range_names_key_and_bound():
    assert _err(MINIMAL + "\n[loop]\nrate_hz = 0\n") == \
        "config.toml: loop.rate_hz: 0 out of range (must be ≥ 1)"
    assert _err(MINIMAL.replace("lat_deg = 34.0", "lat_deg = 95.0")) == \
        "config.toml: position.lat_deg: 95 out of range (must be ≤ 89)"
    assert "array.min_units: 3 out of range (only 1 units configured)" in \
        _err(MINIMAL + "\n[array]\nmin_units = 3\n")
    assert "units[0].mux_channel: 8 out of range" in _err(MINIMAL + "mux_channel = 8\n")


def test_missing_required_keys():
    assert _err(MINIMAL.replace("lon_deg = 117.0\n", "")) == \
        "config.toml: position.lon_deg: missing (required)"
    assert _err("[[units]]\nname='a'\nchip='mpu6050'\nbus='i2c-1'\n").startswith(
        "config.toml: position: missing")
    assert _err(MINIMAL.split("[[units]]")[0]).startswith("config.toml: units: missing")


def test_rotation_must_be_proper():
    mirror = MINIMAL + "rotation = [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
    assert "units[0].rotation: determinant -1" in _err(mirror)
    skew = MINIMAL + "rotation = [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]\n"
    assert "units[0].rotation: not orthonormal" in _err(skew)
    shape = MINIMAL + "rotation = [[1, 0, 0], [0, 1, 0]]\n"
    assert "units[0].rotation: expected 3 rows" in _err(shape)
    # A calibrated matrix written to 4 decimals passes (tolerance 1e-3): 1.5 degrees about z.
    c, s = round(math.cos(math.radians(1.5)), 4), round(math.sin(math.radians(1.5)), 4)
    ok = MINIMAL + f"rotation = [[{c}, {-s}, 0], [{s}, {c}, 0], [0, 0, 1]]\n"
    r = load_config_text(ok).units[0].rotation
    assert abs(r[0][1] + s) < 1e-4
    # ... and is stored as an exact rotation (what fusion and the HAL require).
    for i in range(3):
        for j in range(3):
            dot = sum(r[i][k] * r[j][k] for k in range(3))
            assert abs(dot - (i == j)) < 1e-12


def test_bus_rules_from_the_hardware():
    assert "an adis16448 talks SPI only" in _err(MINIMAL.replace('"mpu6050"', '"adis16448"'))
    assert "is not a bus" in _err(MINIMAL.replace('"i2c-1"', '"usb0"'))
    spi = MINIMAL.replace('"mpu6050"', '"adis16448"').replace('"i2c-1"', '"spi1.0"')
    assert "only SPI0 has it" in _err(spi)
    spi_addr = MINIMAL.replace('"mpu6050"', '"adis16448"').replace('"i2c-1"', '"spi0.0"') + \
        "address = 0x68\n"
    assert "units[0].address: only for I2C units" in _err(spi_addr)


def test_duplicate_names_and_addresses():
    dup = MINIMAL + '\n[[units]]\nname="u1"\nchip="mpu6050"\nbus="i2c-1"\naddress=0x69\n'
    assert _err(dup) == "config.toml: units[1].name: 'u1' already used by units[0]"
    clash = MINIMAL + '\n[[units]]\nname="u2"\nchip="mpu6500"\nbus="i2c-1"\n'
    assert "units[1].bus: same bus/mux/address as units[0] (u1)" in _err(clash)
    muxed = MINIMAL + "mux_channel = 0\n" + \
        '\n[[units]]\nname="u2"\nchip="mpu6050"\nbus="i2c-1"\nmux_channel = 1\n'
    assert len(load_config_text(muxed).units) == 2


def test_file_errors_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: no such configuration file$"):
        load_config(tmp_path / "nope.toml")
    p = tmp_path / "broken.toml"
    p.write_text("[loop\nrate_hz = 1\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(info.value).startswith(f"{p}: not valid TOML") and "\n" not in str(info.value)


def test_integrity_overrides_are_passed_by_name():
    cfg = load_config_text(MINIMAL + "\n[integrity]\npersistence_cycles = 5\nprobation_s = 2\n")
    assert cfg.integrity.overrides() == {"persistence_cycles": 5, "probation_s": 2.0}
    assert "integrity.persistence_cycles: 0 out of range" in \
        _err(MINIMAL + "\n[integrity]\npersistence_cycles = 0\n")


def test_config_is_frozen():
    cfg = load_config_text(MINIMAL)
    with pytest.raises(AttributeError):
        cfg.loop.rate_hz = 5  # type: ignore[misc]


def test_every_key_is_documented_in_the_example():
    import dataclasses
    import re

    from firmware_py.service import config as c

    text = EXAMPLE.read_text()
    sections = {"loop": c.LoopConfig, "position": c.PositionConfig,
                "alignment": c.AlignmentConfig, "uart": c.UartConfig, "array": c.ArrayConfig,
                "integrity": c.IntegrityConfig, "logging": c.LoggingConfig, "zupt": c.ZuptConfig,
                "realtime": c.RealtimeConfig, "units": c.UnitConfig,
                "odometer": c.OdometerConfig, "aiding": c.AidingSettings,
                "aiding.face_ends": c.FaceEndConfig}
    for section, cls in sections.items():
        assert re.search(rf"^#?\s*\[\[?{section}\]\]?$", text, re.MULTILINE), section
        for f in dataclasses.fields(cls):
            # Written as `key = value` (possibly commented out) or named in the units legend.
            assert re.search(rf"^#?\s*{f.name}\s*(=|\s)", text, re.MULTILINE), f"{section}.{f.name}"


@pytest.mark.parametrize("rate", ["100", "50", "25", "20", "12.5", "1", "0"])
def test_raw_rate_divides_the_loop_rate(rate: str):
    cfg = load_config_text(MINIMAL + f"\n[logging]\nraw_rate_hz = {rate}\n", "raw.toml")
    assert cfg.logging.raw_rate_hz == float(rate)


@pytest.mark.parametrize("rate", ["30", "99", "0.3"])
def test_a_raw_rate_that_is_no_integer_decimation_is_refused(rate: str):
    msg = _err(MINIMAL + f"\n[logging]\nraw_rate_hz = {rate}\n")
    assert msg.startswith("config.toml: logging.raw_rate_hz: ")
    assert "does not divide the loop rate 100 Hz by an integer (100, 50, 33.3333, 25, 20" in msg


def test_a_raw_rate_above_the_loop_rate_is_refused():
    assert "logging.raw_rate_hz" in _err(MINIMAL + "\n[logging]\nraw_rate_hz = 200\n")
