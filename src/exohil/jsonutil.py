"""Strict JSON for results: numpy types become Python ones, NaN/inf become null."""

from __future__ import annotations

import json
import math

import numpy as np


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "__fspath__"):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _finite(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def to_json(obj, **kw) -> str:
    """Strict JSON text of ``obj``."""
    return json.dumps(_finite(json.loads(json.dumps(obj, default=_default))), **kw)
