"""A hardware backend for SEA joint drivers on a CAN bus (python-can; extra ``hardware``).

Exoskeleton joint drivers speak vendor protocols; this backend implements one small, fully
documented protocol ("exohil SEA-CAN v1") and keeps the encoding in a :class:`SeaCanCodec` you
can subclass for your drivers. Everything else (scaling, watchdog, stance signal, the
:class:`~exohil.interfaces.Backend` contract) stays the same.

SEA-CAN v1 (classic CAN, 8-byte payloads, little endian), per joint driver with node id ``n``:

========  =========================  ===================================================
id        direction                  payload
========  =========================  ===================================================
0x100+n   host -> driver (command)   int32 torque [1e-3 N*m at the joint], uint8 seq,
                                     uint8 flags (bit0 enable), 2 bytes reserved
0x180+n   driver -> host (encoders)  int32 joint-side encoder count, int32 motor-side
                                     encoder count reflected to the joint
0x200+n   driver -> host (status)    uint16 strain gauge [0..65535 -> 0..1 stance],
                                     uint8 seq echo, uint8 fault flags, 4 bytes reserved
========  =========================  ===================================================

Encoder counts are absolute since power-up, zeroed by the driver at the calibration pose;
``counts_per_rev`` gives the joint-side resolution (2048 lines x 4 = 8192 on the paper's
robot) and ``motor_counts_per_rev`` the motor side *reflected to the joint* (lines x 4 x gear
ratio). The spring torque is ``K (theta - q)`` from the two encoders, as on the paper's robot.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError, SafetyFault
from exohil.interfaces import Backend, SensorFrame

CMD_BASE, ENC_BASE, STATUS_BASE = 0x100, 0x180, 0x200


@dataclass(frozen=True)
class SeaCanCodec:
    """Encode commands and decode feedback of SEA-CAN v1 (override for other drivers)."""

    torque_lsb_nm: float = 1e-3

    def encode_command(self, torque_nm: float, seq: int, enable: bool) -> bytes:
        raw = int(round(torque_nm / self.torque_lsb_nm))
        raw = max(-(2**31), min(2**31 - 1, raw))
        return struct.pack("<iBBxx", raw, seq & 0xFF, 1 if enable else 0)

    def decode_command(self, data: bytes) -> tuple[float, int, bool]:
        raw, seq, flags = struct.unpack("<iBBxx", bytes(data))
        return raw * self.torque_lsb_nm, seq, bool(flags & 1)

    def encode_encoders(self, joint_count: int, motor_count: int) -> bytes:
        return struct.pack("<ii", joint_count, motor_count)

    def decode_encoders(self, data: bytes) -> tuple[int, int]:
        return struct.unpack("<ii", bytes(data))

    def encode_status(self, stance: float, seq: int, faults: int) -> bytes:
        g = int(round(min(max(stance, 0.0), 1.0) * 65535))
        return struct.pack("<HBBxxxx", g, seq & 0xFF, faults & 0xFF)

    def decode_status(self, data: bytes) -> tuple[float, int, int]:
        g, seq, faults = struct.unpack("<HBBxxxx", bytes(data))
        return g / 65535.0, seq, faults


class CanSeaBackend(Backend):
    """SEA joints behind a CAN bus.

    Parameters
    ----------
    bus : can.BusABC
        An open python-can bus (``can.Bus(interface="socketcan", channel="can0")`` on a robot,
        ``interface="virtual"`` in tests).
    joints : tuple of str
        Joint names in command order, e.g. ``("knee_l", "knee_r")``.
    node_ids : tuple of int
        CAN node id of each joint's driver.
    stiffness_nm_per_rad : float
        Spring stiffness K (635 N*m/rad on the paper's robot).
    torque_limit_nm : float
        Commands are clipped to +/- this before they are sent.
    stance_nodes : (int, int) or None
        Node ids whose strain gauge gives the left / right stance signal.
    """

    def __init__(self, bus, joints, node_ids, *, stiffness_nm_per_rad: float = 635.0,
                 counts_per_rev: int = 8192, motor_counts_per_rev: int = 8192 * 100,
                 torque_limit_nm: float = 60.0, stance_nodes=None,
                 codec: SeaCanCodec | None = None):
        if len(joints) != len(node_ids) or len(set(node_ids)) != len(node_ids):
            raise ParameterError("give one distinct node id per joint")
        if stiffness_nm_per_rad <= 0 or counts_per_rev <= 0 or motor_counts_per_rev <= 0:
            raise ParameterError("stiffness and encoder resolutions must be positive")
        self.bus = bus
        self.joints = tuple(joints)
        self.node_ids = tuple(int(n) for n in node_ids)
        self.K = float(stiffness_nm_per_rad)
        self._q_per_count = 2 * math.pi / counts_per_rev
        self._th_per_count = 2 * math.pi / motor_counts_per_rev
        self.torque_limit_nm = float(torque_limit_nm)
        self.codec = codec or SeaCanCodec()
        self._index = {n: k for k, n in enumerate(self.node_ids)}
        self._stance_nodes = tuple(stance_nodes) if stance_nodes else ()
        n = len(self.joints)
        self.frame = SensorFrame.zeros(n)
        self.frame.valid = False  # until every joint has reported once
        self._seen = np.zeros(n, dtype=bool)
        self._seq = 0
        self.faults = np.zeros(n, dtype=np.int64)

    def read(self) -> SensorFrame:
        import can  # noqa: F401  (the extra must be installed to have a bus at all)

        f = self.frame
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            aid = msg.arbitration_id
            if ENC_BASE <= aid < ENC_BASE + 0x80 and (aid - ENC_BASE) in self._index:
                k = self._index[aid - ENC_BASE]
                jc, mc = self.codec.decode_encoders(msg.data)
                f.q[k] = jc * self._q_per_count
                f.theta[k] = mc * self._th_per_count
                f.tau_spring[k] = self.K * (f.theta[k] - f.q[k])
                self._seen[k] = True
                f.t_s = float(msg.timestamp)
            elif STATUS_BASE <= aid < STATUS_BASE + 0x80 and (aid - STATUS_BASE) in self._index:
                node = aid - STATUS_BASE
                stance, _, faults = self.codec.decode_status(msg.data)
                self.faults[self._index[node]] = faults
                if node in self._stance_nodes:
                    side = self._stance_nodes.index(node)
                    was = f.stance[side] > 0.5
                    f.stance[side] = stance
                    f.heel_strike[side] = (not was) and stance > 0.5
        f.valid = bool(self._seen.all()) and not bool(self.faults.any())
        return f

    def write(self, u: np.ndarray) -> None:
        import can

        u = np.asarray(u, dtype=np.float64)
        if u.shape != (len(self.joints),):
            raise ParameterError(f"command shape {u.shape}, expected ({len(self.joints)},)")
        if not np.all(np.isfinite(u)):
            self._send_all(0.0, enable=False)
            raise SafetyFault("non-finite torque command refused; drivers disabled")
        self._seq = (self._seq + 1) & 0xFF
        for k, node in enumerate(self.node_ids):
            tau = min(max(float(u[k]), -self.torque_limit_nm), self.torque_limit_nm)
            self.bus.send(can.Message(arbitration_id=CMD_BASE + node, is_extended_id=False,
                                      data=self.codec.encode_command(tau, self._seq, True)))

    def _send_all(self, tau: float, enable: bool) -> None:
        import can

        for node in self.node_ids:
            self.bus.send(can.Message(arbitration_id=CMD_BASE + node, is_extended_id=False,
                                      data=self.codec.encode_command(tau, self._seq, enable)))

    def close(self) -> None:
        """Zero torque, drivers disabled."""
        self._send_all(0.0, enable=False)
