"""The real-time loop: the only code in exohil that reads a clock.

``RealTimeLoop`` runs ``read -> controller.step -> write`` at a fixed rate against any
:class:`~exohil.interfaces.Backend` (the simulator or a robot). It owns the last line of
defence that does not depend on the controller being correct:

- a command that is not finite is never written: the loop writes zero torque instead
  (transparent for an SEA: the motor does not push) and counts a fault;
- a sensor frame whose timestamp does not advance for ``stale_after_s`` is marked invalid
  before the controller sees it (the controller's own watchdog then falls back to transparent);
- overruns (a tick that took longer than the period) are counted, and after
  ``max_consecutive_overruns`` the loop stops with the motors at zero torque;
- on exit (normal, exception or Ctrl-C) the last command written is zero and the backend is
  closed.

``realtime=False`` runs the same loop as fast as possible with a simulated clock, which is how
the simulator is driven in tests, benchmarks and the demo.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError
from exohil.interfaces import Backend, Controller


@dataclass
class LoopStats:
    """What a run of the loop measured (latencies in microseconds)."""

    ticks: int
    nonfinite_commands: int
    stale_frames: int
    overruns: int
    latency_median_us: float
    latency_p99_us: float
    latency_max_us: float
    stopped_by: str


class RealTimeLoop:
    """Fixed-rate control loop.

    Parameters
    ----------
    backend, controller
        The robot and the control law.
    rate_hz : float
        Control rate (1 kHz in the paper's robot).
    realtime : bool
        Sleep to hold the rate against ``clock`` (hardware), or run as fast as possible with a
        simulated clock (simulation).
    stale_after_s : float
        A frame whose ``t_s`` has not advanced for this long is marked invalid.
    max_consecutive_overruns : int
        Stop (motors at zero) after this many late ticks in a row; 0 disables.
    on_tick : callable(frame, u) or None
        Called after every write (logging); keep it cheap.
    """

    def __init__(self, backend: Backend, controller: Controller, *, rate_hz: float = 1000.0,
                 realtime: bool = True, stale_after_s: float = 0.02,
                 max_consecutive_overruns: int = 50,
                 on_tick: Callable | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep):
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise ParameterError(f"rate_hz must be positive, got {rate_hz}")
        self.backend, self.controller = backend, controller
        self.dt = 1.0 / rate_hz
        self.realtime = realtime
        self.stale_after_s = stale_after_s
        self.max_overruns = max_consecutive_overruns
        self.on_tick = on_tick
        self._clock, self._sleep = clock, sleep
        n = len(backend.joints)
        self._u = np.zeros(n)
        self._zero = np.zeros(n)

    def run(self, *, duration_s: float | None = None, max_ticks: int | None = None,
            should_stop: Callable[[], bool] | None = None) -> LoopStats:
        """Run until ``duration_s`` (loop time), ``max_ticks`` or ``should_stop()``."""
        if duration_s is None and max_ticks is None and should_stop is None:
            raise ParameterError("give duration_s, max_ticks or should_stop")
        limit = max_ticks if max_ticks is not None else (
            int(round(duration_s / self.dt)) if duration_s is not None else None)
        lat = np.zeros(limit if limit is not None else 1_000_000)
        frame = self.backend.read()
        self.controller.reset(frame)
        last_t, last_change = frame.t_s, 0.0
        ticks = nonfinite = stale = overruns = consecutive = 0
        stopped_by = "duration"
        start = self._clock()
        try:
            while limit is None or ticks < limit:
                if should_stop is not None and should_stop():
                    stopped_by = "should_stop"
                    break
                t_loop = ticks * self.dt
                t0 = self._clock()
                frame = self.backend.read()
                if frame.t_s != last_t:
                    last_t, last_change = frame.t_s, t_loop
                elif t_loop - last_change > self.stale_after_s:
                    frame.valid = False
                    stale += 1
                u = self.controller.step(frame, self.dt, self._u)
                if not np.all(np.isfinite(u)):
                    nonfinite += 1
                    u = self._zero
                self.backend.write(u)
                if self.on_tick is not None:
                    self.on_tick(frame, u)
                elapsed = self._clock() - t0
                if ticks < lat.size:
                    lat[ticks] = elapsed
                ticks += 1
                if self.realtime:
                    target = start + ticks * self.dt
                    now = self._clock()
                    if now > target:
                        overruns += 1
                        consecutive += 1
                        if self.max_overruns and consecutive >= self.max_overruns:
                            stopped_by = "overruns"
                            break
                    else:
                        consecutive = 0
                        self._sleep(target - now)
        except KeyboardInterrupt:
            stopped_by = "interrupt"
        finally:
            self.backend.write(self._zero)
        lat_us = lat[:min(ticks, lat.size)] * 1e6
        if lat_us.size == 0:
            lat_us = np.zeros(1)
        return LoopStats(ticks, nonfinite, stale, overruns, float(np.median(lat_us)),
                         float(np.percentile(lat_us, 99)), float(lat_us.max()), stopped_by)
