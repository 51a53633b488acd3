"""The sample every driver returns, in SI units and in the unit's own sensor axes."""

from __future__ import annotations

import enum
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

# Standard gravity: datasheet "g" for accelerometer scale factors (LSB per g).
G0_MPS2 = 9.80665


class SampleFlag(enum.IntFlag):
    NONE = 0
    SATURATED = 1  # some axis at the end of its range
    DIAG_ERROR = 2  # the chip reported a fault (ADIS DIAG_STAT)
    CRC_RETRIED = 4  # first burst failed its CRC, the retry passed


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One reading of one unit.

    ``t_ns``: the injected clock's monotonic time of the read.
    ``counts``: the chip's raw register counts the rates and forces were scaled from (gx, gy,
    gz, ax, ay, az; int16), None from a source without registers. A sample's ``gyro_rps[i]``
    is ``counts[i] * gyro_scale[i]`` and ``accel_mps2[i]`` is ``counts[3 + i] *
    accel_scale[i]`` with the driver's ``scale_factors()``: the host rebuilds them from the
    raw array frames with that one product (docs/PROTOCOL.md §4.5). A calibration's correction
    leaves them as the chip gave them.
    ``gyro_rps``: angular rate, rad/s; ``accel_mps2``: specific force, m/s² (a level unit at rest
    reads about +9.8 on its up axis). Both in the unit's own axes: fusion applies ``R_kᵀ``.
    """

    t_ns: int
    gyro_rps: Vec3
    accel_mps2: Vec3
    temp_c: float
    flags: int = 0
    diag_stat: int | None = None
    mag_gauss: Vec3 | None = None
    pressure_mbar: float | None = None
    counts: tuple[int, int, int, int, int, int] | None = None
