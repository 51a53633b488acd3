"""What ``spidev.SpiDev.xfer2`` hands back, for the fake SPI devices.

py-spidev writes the received bytes into the list it was given and returns that same list; a
tuple (or a tuple subclass) it leaves alone and answers with a new tuple; any other sequence,
a list subclass too, gets a new list
(``SpiDev_xfer2`` in spidev_module.c: ``PySequence_Fast``, ``PySequence_SetItem``, and
``PySequence_Tuple`` for a tuple). A driver that kept one transmit list would send the last
answer as its next command: the fakes answer the same way so that the tests catch it.
"""

from __future__ import annotations

from collections.abc import Sequence


def xfer2_result(data: Sequence[int], rx: list[int]) -> list[int] | tuple[int, ...]:
    """``rx`` (as many bytes as ``data``) returned the way spidev returns it for ``data``."""
    if type(data) is list:  # exactly a list: PySequence_Fast hands back the object itself
        data[:] = rx
        return data
    if isinstance(data, tuple):  # PyTuple_Check, subclasses included
        return tuple(rx)
    return rx
