"""MCAP recording of time series, one channel per signal group, JSON messages with a schema.

MCAP (https://mcap.dev) is rosbag2's default format and opens in Foxglove. exohil writes
``json`` messages, each channel with a ``jsonschema`` schema, one message per sample (so
Foxglove can plot every field), ``log_time`` = sample time in ns. Arrays are JSON arrays of
numbers in the joint order stored in the ``/exohil/meta`` message.

Channels of a simulation log (:func:`write_simulation_log`); every message has ``t`` (s):

==================  ======================================================================
topic               fields
==================  ======================================================================
/exohil/state       q, qd, theta, theta_d: (n,) true joint / rotor angles (rad), rates (rad/s)
/exohil/command     u: (n,) motor torque applied after the limits (N*m)
/exohil/torque      tau_spring (SEA output K(theta - q)), tau_e (true interaction torque),
                    tau_wearer (wearer's active joint torque): (n,) N*m
/exohil/intent      q_h: (n,) the wearer's intended angles (rad); phase: gait phase or
                    repetition progress in [0, 1)
/exohil/gait        stance: (2,) true left/right loading in [0, 1]; heel_strike: (2,) 0/1
/exohil/sensors     q, theta, tau_spring: (n,) what the controller saw (quantised, noisy,
                    delayed); stance: (2,) strain gauges; heel_strike: (2,) 0/1 detected
/exohil/conflict    code (0 = none, else :data:`exohil.sim.conflicts.CODES`), kind (string,
                    "" for none), severity (number in the kind's unit, 0 for none)
/exohil/meta        one message at t = 0: wearer, task, mode, seed, dt_s, joints, actuated,
                    conflicts [{kind, severity, value, unit, onset_s, end_s, leg, group}],
                    metrics {...}
==================  ======================================================================

:func:`read_mcap` loads any such file back into arrays (for tests and the anomaly detector).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from exohil.errors import FormatError

__all__ = ["write_channels", "read_mcap", "SCHEMA_PREFIX"]

SCHEMA_PREFIX = "exohil."


def _schema(name: str, fields: Sequence[tuple[str, int | None, str]]) -> bytes:
    props: dict = {"t": {"type": "number", "description": "time (s)"}}
    for field_name, width, kind in fields:
        if width is None:
            props[field_name] = {"type": kind}
        else:
            props[field_name] = {"type": "array", "items": {"type": kind},
                                 "minItems": width, "maxItems": width}
    return json.dumps({"title": SCHEMA_PREFIX + name, "type": "object",
                       "properties": props, "required": list(props)}).encode()


def write_channels(path, t: np.ndarray, channels: Mapping[str, Mapping[str, np.ndarray]],
                   meta: Mapping | None = None, *, progress=None) -> Path:
    """Write time series to an MCAP file atomically.

    Parameters
    ----------
    path : path-like
        Output file (written to a temporary name, then renamed).
    t : array (N,)
        Sample times (s).
    channels : mapping topic -> mapping field -> array (N,) or (N, k)
        One channel per topic; float arrays become numbers, integer/bool arrays integers,
        arrays of str strings.
    meta : mapping or None
        Written once at t = 0 on ``/exohil/meta`` (any JSON-serialisable content).
    progress : callable(int) or None
        Called with the number of samples written, now and then.
    """
    from mcap.writer import CompressionType, Writer

    from exohil.storage import atomic_path

    t = np.asarray(t, dtype=float).reshape(-1)
    n = t.size
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="exohil")
        plans = []
        for topic, fields in channels.items():
            spec, parts, cols = [], ['{"t":%.6f'], [t[:, None]]
            for name, arr in fields.items():
                a = np.asarray(arr)
                if a.shape[0] != n:
                    raise FormatError(f"channel {topic} field {name}: {a.shape[0]} samples, "
                                      f"time has {n}")
                if a.dtype.kind in "US":
                    spec.append((name, None, "string"))
                    plans_str = a.astype(str)
                    cols.append(plans_str[:, None].astype(object))
                    parts.append(f',"{name}":"%s"')
                    continue
                width = None if a.ndim == 1 else a.shape[1]
                integer = a.dtype.kind in "biu"
                kind = "integer" if integer else "number"
                spec.append((name, width, kind))
                fmt = "%d" if integer else "%.9g"
                a2 = a.reshape(n, -1).astype(np.int64 if integer else float)
                cols.append(a2.astype(object))
                if width is None:
                    parts.append(f',"{name}":{fmt}')
                else:
                    parts.append(f',"{name}":[' + ",".join([fmt] * width) + "]")
            parts.append("}")
            sid = w.register_schema(name=SCHEMA_PREFIX + topic.strip("/").replace("/", "."),
                                    encoding="jsonschema", data=_schema(topic, spec))
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            rows = np.concatenate([c if c.dtype == object else c.astype(object) for c in cols],
                                  axis=1).tolist()
            plans.append((cid, "".join(parts), rows))
        if meta is not None:
            sid = w.register_schema(name=SCHEMA_PREFIX + "meta", encoding="jsonschema",
                                    data=json.dumps({"title": SCHEMA_PREFIX + "meta",
                                                     "type": "object"}).encode())
            cid = w.register_channel(topic="/exohil/meta", message_encoding="json",
                                     schema_id=sid)
            w.add_message(cid, log_time=0, data=json.dumps(meta).encode(), publish_time=0)
        t_ns = np.round(t * 1e9).astype(np.int64).tolist()
        for k in range(n):
            tk = t_ns[k]
            for cid, fmt, rows in plans:
                w.add_message(cid, log_time=tk, data=(fmt % tuple(rows[k])).encode(),
                              publish_time=tk, sequence=k)
            if progress is not None and k % 1000 == 999:
                progress(1000)
        w.finish()
    return path


def read_mcap(path) -> dict:
    """Read an exohil MCAP file.

    Returns
    -------
    dict
        ``{"meta": dict or None, topic: {field: array (N,) or (N, k), "t": (N,)}}``.
    """
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no MCAP file {path}")
    out: dict = {"meta": None}
    acc: dict[str, list] = {}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for _schema_obj, channel, message in reader.iter_messages(log_time_order=False):
                d = json.loads(message.data)
                if channel.topic == "/exohil/meta":
                    out["meta"] = d
                    continue
                acc.setdefault(channel.topic, []).append(d)
    except (json.JSONDecodeError, ValueError, KeyError, OSError) as exc:
        raise FormatError(f"{path}: not a readable exohil MCAP file ({exc})") from None
    except Exception as exc:  # the mcap library raises its own types on corrupt files
        if type(exc).__module__.startswith("mcap"):
            raise FormatError(f"{path}: corrupt MCAP file ({exc})") from None
        raise
    for topic, msgs in acc.items():
        msgs.sort(key=lambda d: d["t"])
        fields = {}
        for name in msgs[0]:
            vals = [m[name] for m in msgs]
            fields[name] = np.array(vals)
        out[topic] = fields
    return out
