"""The bus interfaces drivers use: the spidev and smbus2 subsets, and a TCA9548A channel.

Drivers take already opened objects with these methods; ``hal.linux`` opens real ones and
``hal.fakes`` provides register-level emulators with the same methods.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class SpiBus(Protocol):
    """The ``spidev.SpiDev`` subset: one ``xfer2`` is one transfer with CS held low.

    spidev writes the answer into a list it is given and returns that list; a tuple it leaves
    alone and answers with a new tuple (``hal.fakes.spi``)."""

    max_speed_hz: int
    mode: int

    def xfer2(self, data: Sequence[int]) -> Sequence[int]: ...


@runtime_checkable
class I2cBus(Protocol):
    """The ``smbus2.SMBus`` subset (7-bit addresses; failures raise ``OSError``)."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...

    def write_byte(self, i2c_addr: int, value: int) -> None: ...

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]: ...

    def i2c_rdwr(self, *i2c_msgs: Any) -> None: ...


class MuxChannel:
    """One TCA9548A channel as an ``I2cBus``: selects the channel before every access.

    The selection is one raw byte to the mux, bit n enabling channel n [TCA]. It is written
    before each access (no caching): another channel object on the same bus, a mux power glitch
    or another process may have changed it, and one extra byte is cheap at 400 kHz.
    """

    __slots__ = ("_select", "bus", "channel", "mux_address")

    def __init__(self, bus: I2cBus, mux_address: int, channel: int) -> None:
        if not 0 <= channel <= 7:
            raise ValueError(f"TCA9548A channel {channel} out of range 0..7")
        self.bus = bus
        self.mux_address = mux_address
        self.channel = channel
        self._select = 1 << channel

    def select(self) -> None:
        self.bus.write_byte(self.mux_address, self._select)

    def read_byte_data(self, i2c_addr: int, register: int) -> int:
        self.bus.write_byte(self.mux_address, self._select)
        return self.bus.read_byte_data(i2c_addr, register)

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None:
        self.bus.write_byte(self.mux_address, self._select)
        self.bus.write_byte_data(i2c_addr, register, value)

    def write_byte(self, i2c_addr: int, value: int) -> None:
        self.bus.write_byte(self.mux_address, self._select)
        self.bus.write_byte(i2c_addr, value)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]:
        self.bus.write_byte(self.mux_address, self._select)
        return self.bus.read_i2c_block_data(i2c_addr, register, length)

    def i2c_rdwr(self, *i2c_msgs: Any) -> None:
        self.bus.write_byte(self.mux_address, self._select)
        self.bus.i2c_rdwr(*i2c_msgs)
