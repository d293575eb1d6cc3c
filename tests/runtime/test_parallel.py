"""map_tasks: ordered results, errors and progress with local processes."""

from __future__ import annotations

import pytest

from exohil.errors import ParameterError
from exohil.runtime.parallel import map_tasks


def _slow_square(x):
    # Later items finish first: result order must still follow the items.
    import time
    time.sleep(0.02 * (5 - x) if x < 5 else 0.0)
    return x * x


def _boom(x):
    if x == 3:
        raise ValueError("item 3 failed")
    return x


def _seeded(item):
    import numpy as np
    seed, n = item
    return float(np.random.default_rng(seed).standard_normal(n).sum())


def test_inline_order_and_progress():
    ticks = []
    out = map_tasks(_slow_square, range(6), n_jobs=1, progress=ticks.append)
    assert out == [x * x for x in range(6)]
    assert ticks == [1] * 6


def test_processes_keep_item_order():
    ticks = []
    out = map_tasks(_slow_square, range(6), backend="local", n_jobs=2, progress=ticks.append)
    assert out == [0, 1, 4, 9, 16, 25]
    assert len(ticks) == 6


def test_processes_reraise_worker_error():
    with pytest.raises(ValueError, match="item 3 failed"):
        map_tasks(_boom, range(5), backend="local", n_jobs=2)


def test_bad_arguments():
    with pytest.raises(ParameterError, match="backend"):
        map_tasks(_seeded, [(0, 1)], backend="dask")
    with pytest.raises(ParameterError, match="n_jobs"):
        map_tasks(_seeded, [(0, 1)], n_jobs=0)
    with pytest.raises(ParameterError, match="address"):
        map_tasks(_seeded, [(0, 1)], backend="local", address="auto")
    assert map_tasks(_seeded, [], n_jobs=2) == []


# The Ray path of map_tasks is tested with exohil's own fold function, in one Ray instance,
# by test_ray_gives_the_same_numbers_as_local in tests/studies/translator/
# test_translator_bench.py (Ray start-up is the slow part, so it is paid once).
