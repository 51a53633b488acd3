"""Straight-line hot-path functions generated at construction from layout numbers.

Parity (``integrity.parity``) and fusion (``nav.fusion``) write Python source with their
constants folded in; this turns that source into the function, with the source as its
docstring so that ``help()`` and a debugger show what runs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def compile_function(src: str, name: str, filename: str) -> Callable[..., Any]:
    """The function ``name`` that ``src`` defines; ``filename`` names it in tracebacks."""
    ns: dict[str, Any] = {}
    exec(compile(src, filename, "exec"), ns)  # noqa: S102 (source built from floats)
    fn: Callable[..., Any] = ns[name]
    fn.__doc__ = src
    return fn
