"""How a study asks for a figure without drawing it.

Studies compute; :mod:`exohil.report` draws. A study that makes figures takes a ``draw``
callable, ``draw(kind, data, path, **options) -> Path``, and calls it with the data of one
figure (``kind`` names the figure, e.g. ``"translator"``). :func:`exohil.report.figures.draw`
is the implementation; ``None`` makes no figures.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

#: ``draw(kind, data, path, **options) -> Path``
Draw = Callable[..., Path]

__all__ = ["Draw", "maybe_draw"]


def maybe_draw(draw: Draw | None, kind: str, data: Any, path, **options) -> Path | None:
    """``draw(kind, data, path, **options)``, or None when ``draw`` is None."""
    if draw is None:
        return None
    return draw(kind, data, Path(path), **options)
