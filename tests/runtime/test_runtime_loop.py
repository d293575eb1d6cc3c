"""The real-time loop and the CAN hardware backend (over python-can's virtual bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.errors import SafetyFault
from exohil.interfaces import Backend, Controller, SensorFrame
from exohil.runtime.loop import RealTimeLoop


class SpringPD(Controller):
    """Drive the spring torque to zero (a crude transparent mode) and count bad frames."""

    def __init__(self, kp=2.0, n=1):
        self.kp, self.invalid = kp, 0
        self.n = n

    def reset(self, frame):
        self.invalid = 0

    def step(self, frame, dt, out):
        if not frame.valid:
            self.invalid += 1
            out[:] = 0.0
            return out
        out[:] = -self.kp * frame.tau_spring
        return out


class NaNController(Controller):
    def reset(self, frame):
        pass

    def step(self, frame, dt, out):
        out[:] = np.nan
        return out


class Dummy(Backend):
    joints = ("knee_l",)

    def __init__(self, advance=True):
        self.frame = SensorFrame.zeros(1)
        self.written = []
        self.advance = advance

    def read(self):
        if self.advance:
            self.frame.t_s += 1e-3
        return self.frame

    def write(self, u):
        assert np.all(np.isfinite(u))
        self.written.append(float(u[0]))


def test_nonfinite_command_never_reaches_backend():
    b = Dummy()
    stats = RealTimeLoop(b, NaNController(), realtime=False).run(max_ticks=100)
    assert stats.nonfinite_commands == 100 and b.written[-1] == 0.0
    assert all(w == 0.0 for w in b.written)


def test_stale_frames_marked_invalid():
    b = Dummy(advance=False)
    c = SpringPD()
    stats = RealTimeLoop(b, c, realtime=False, stale_after_s=0.02).run(max_ticks=100)
    assert stats.stale_frames == c.invalid == 100 - 21


def test_overruns_counted_with_fake_clock():
    now = [0.0]

    class Slow(SpringPD):
        def step(self, frame, dt, out):
            now[0] += 0.003 if self.n_calls % 10 == 0 else 0.0002
            self.n_calls += 1
            out[:] = 0.0
            return out

    c = Slow()
    c.n_calls = 0
    loop = RealTimeLoop(Dummy(), c, realtime=True, clock=lambda: now[0],
                        sleep=lambda s: now.__setitem__(0, now[0] + s),
                        max_consecutive_overruns=0)
    stats = loop.run(max_ticks=100)
    # a 3 ms tick overruns; the next two ticks are still behind the schedule
    assert stats.overruns >= 10 and stats.ticks == 100
    assert stats.overruns < 100  # the loop catches up after a late tick


# --- CAN ---------------------------------------------------------------------------------
can = pytest.importorskip("can", reason="the 'hardware' extra (python-can) is not installed")

from exohil.runtime.can_backend import (  # noqa: E402
    CMD_BASE,
    ENC_BASE,
    STATUS_BASE,
    CanSeaBackend,
    SeaCanCodec,
)


class EmulatedDriver:
    """A 1-DoF SEA joint driver on the other end of the bus: link inertia J, rotor B, K."""

    def __init__(self, bus, node=3, K=635.0, J=0.34, B=0.1, dt=1e-3):
        self.bus, self.node, self.K, self.J, self.B, self.dt = bus, node, K, J, B, dt
        self.q, self.qd, self.th, self.thd = 0.1, 0.0, 0.12, 0.0
        self.codec = SeaCanCodec()
        self.t = 0.0
        self.last_cmd = None

    def service(self, tau_ext=0.0):
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == CMD_BASE + self.node:
                self.last_cmd = self.codec.decode_command(msg.data)
        u = self.last_cmd[0] if self.last_cmd and self.last_cmd[2] else 0.0
        for _ in range(10):  # 0.1 ms sub-steps, semi-implicit Euler
            h = self.dt / 10
            spring = self.K * (self.th - self.q)
            self.thd += h * (u - spring - 2.0 * self.thd) / self.B
            self.qd += h * (spring + tau_ext - 0.5 * self.qd) / self.J
            self.th += h * self.thd
            self.q += h * self.qd
        self.t += self.dt
        jc = int(round(self.q / (2 * math.pi / 8192)))
        mc = int(round(self.th / (2 * math.pi / (8192 * 100))))
        self.bus.send(can.Message(arbitration_id=ENC_BASE + self.node, is_extended_id=False,
                                  data=self.codec.encode_encoders(jc, mc), timestamp=self.t))
        self.bus.send(can.Message(arbitration_id=STATUS_BASE + self.node, is_extended_id=False,
                                  data=self.codec.encode_status(0.8, 0, 0), timestamp=self.t))


@pytest.fixture
def buses():
    host = can.Bus(interface="virtual", channel="exohil-test", receive_own_messages=False)
    drv = can.Bus(interface="virtual", channel="exohil-test", receive_own_messages=False)
    yield host, drv
    host.shutdown()
    drv.shutdown()


def test_codec_round_trip():
    c = SeaCanCodec()
    tau, seq, en = c.decode_command(c.encode_command(-12.3456, 300, True))
    assert abs(tau + 12.3456) <= 0.5e-3 and seq == 300 % 256 and en
    assert c.decode_encoders(c.encode_encoders(-123456, 7)) == (-123456, 7)
    s, _, f = c.decode_status(c.encode_status(0.5, 1, 4))
    assert abs(s - 0.5) < 1e-4 and f == 4


def test_closed_loop_over_virtual_can(buses):
    host, drv_bus = buses
    driver = EmulatedDriver(drv_bus)
    backend = CanSeaBackend(host, ("knee_l",), (3,), stance_nodes=(3, 3))
    driver.service()  # first feedback
    ctrl = SpringPD(kp=0.5)
    loop = RealTimeLoop(backend, ctrl, realtime=False,
                        on_tick=lambda frame, u: driver.service())
    stats = loop.run(max_ticks=2000)
    assert stats.ticks == 2000 and stats.nonfinite_commands == 0
    f = backend.read()
    assert f.valid and abs(f.stance[0] - 0.8) < 1e-4
    # q is quantised to the joint encoder's resolution
    assert abs(f.q[0] / (2 * math.pi / 8192) - round(f.q[0] / (2 * math.pi / 8192))) < 1e-9
    # spring torque reported from the two encoders matches the emulator's true spring
    assert abs(f.tau_spring[0] - 635.0 * (driver.th - driver.q)) < 0.6
    # the last command written on exit is zero torque
    driver.service()
    assert driver.last_cmd[0] == 0.0


def test_nan_write_disables_drivers(buses):
    host, drv_bus = buses
    driver = EmulatedDriver(drv_bus)
    backend = CanSeaBackend(host, ("knee_l",), (3,))
    with pytest.raises(SafetyFault):
        backend.write(np.array([np.nan]))
    driver.service()
    assert driver.last_cmd is not None and driver.last_cmd[2] is False


def test_command_clipped_to_limit(buses):
    host, drv_bus = buses
    driver = EmulatedDriver(drv_bus)
    backend = CanSeaBackend(host, ("knee_l",), (3,), torque_limit_nm=20.0)
    backend.write(np.array([500.0]))
    driver.service()
    assert driver.last_cmd[0] == pytest.approx(20.0)
