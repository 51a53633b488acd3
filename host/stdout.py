"""The end of a command whose output went into a pipe whose reader has gone (``| head``)."""

from __future__ import annotations

import os
import select
import sys


def reader_gone() -> bool:
    """After a ``BrokenPipeError``: whether stdout is a pipe whose reader has gone (poll
    reports an error on its write end). If so, stdout now goes to /dev/null, so that the
    interpreter's final flush ends quietly, as other Unix tools do."""
    try:
        p = select.poll()
        p.register(sys.stdout.fileno(), 0)
        gone = any(ev & select.POLLERR for _fd, ev in p.poll(0))
    except (OSError, ValueError):
        return False
    if gone:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return gone
