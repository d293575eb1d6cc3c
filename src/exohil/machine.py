"""What machine a benchmark ran on (the ``machine`` object of every benchmark's JSON)."""

from __future__ import annotations

import os
import platform

import numpy as np


def machine_info(**extra) -> dict:
    """Platform, Python, numpy, processor and CPU count, plus any ``extra`` fields."""
    return {"platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), **extra}
