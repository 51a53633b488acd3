"""Applying a calibration file to each unit's samples before fusion (pure Python: hot path)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from firmware_py.calib import CalibError
from firmware_py.calib.calfile import CalibrationFile, UnitCorrection
from hal.sample import ImuSample


def correct_sample(s: ImuSample, c: UnitCorrection) -> ImuSample:
    """The sample with its unit's correction applied, in the configured unit axes."""
    g, a = correct(s.gyro_rps, s.accel_mps2, c)
    return ImuSample(s.t_ns, g, a, s.temp_c, s.flags, s.diag_stat, s.mag_gauss, s.pressure_mbar,
                     s.counts)


def correct(gyro: Sequence[Any], accel: Sequence[Any], c: UnitCorrection) -> tuple[Any, Any]:
    """(gyro, accel) components (x, y, z) corrected: ``G·(ω − β)``, ``C·(f − b)``. Plain
    floats for a sample; equally numpy arrays of samples (the simulator), element by element
    the same arithmetic."""
    gx, gy, gz = gyro
    ax, ay, az = accel
    bx, by, bz = c.gyro_bias
    gx, gy, gz = gx - bx, gy - by, gz - bz
    bx, by, bz = c.accel_bias
    ax, ay, az = ax - bx, ay - by, az - bz
    (g0, g1, g2), (g3, g4, g5), (g6, g7, g8) = c.gyro_matrix
    (a0, a1, a2), (a3, a4, a5), (a6, a7, a8) = c.accel_matrix
    return (
        (g0 * gx + g1 * gy + g2 * gz, g3 * gx + g4 * gy + g5 * gz, g6 * gx + g7 * gy + g8 * gz),
        (a0 * ax + a1 * ay + a2 * az, a3 * ax + a4 * ay + a5 * az, a6 * ax + a7 * ay + a8 * az),
    )


class CalibratedArray:
    """An ``ImuArray`` whose ``read()`` returns corrected samples; everything else is the
    array's own. ``start()`` checks each started unit's serial number against the file's."""

    def __init__(self, array: Any, cal: CalibrationFile) -> None:
        self._array = array
        self.calibration = cal
        by = cal.by_name()
        missing = [n for n in array.names if n not in by]
        if missing:
            raise CalibError(f"{cal.path}: no correction for unit(s) {', '.join(missing)}")
        self._corr: list[UnitCorrection] = [by[n] for n in array.names]

    def __getattr__(self, name: str) -> Any:
        return getattr(self._array, name)

    def start(self) -> Any:
        starts = self._array.start()
        for s, c in zip(starts, self._corr):
            info = getattr(s, "info", None)
            serial = getattr(info, "serial", None)
            if c.serial is not None and serial is not None and serial != c.serial:
                raise CalibError(f"unit {c.name}: serial 0x{serial:04X}, but "
                                 f"{self.calibration.path} was made for 0x{c.serial:04X} "
                                 f"(a unit swapped? calibrate again)")
        return starts

    def read(self) -> list[ImuSample | None]:
        return [None if s is None else correct_sample(s, c)
                for s, c in zip(self._array.read(), self._corr)]


def wrap(array: Any, cal: CalibrationFile | None) -> Any:
    """``array`` itself without a calibration, else a ``CalibratedArray`` over it."""
    return array if cal is None else CalibratedArray(array, cal)


def correct_all(samples: Sequence[ImuSample | None], corr: Sequence[UnitCorrection]
                ) -> list[ImuSample | None]:
    return [None if s is None else correct_sample(s, c) for s, c in zip(samples, corr)]
