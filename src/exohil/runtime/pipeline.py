"""Staged pipelines with a cache keyed by inputs and code version (used by ``exohil demo``).

Each stage is a function ``fn(ctx) -> dict`` (JSON-serialisable results; files it writes go
under ``ctx.out``). A stage's cache key hashes its name, its parameters, the keys of the stages
it depends on and the *code version* (a hash of every source file of the installed package), so
an interrupted run re-uses the stages that finished and anything downstream of a change reruns.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import exohil
from exohil.jsonutil import to_json
from exohil.storage import atomic_write_text


def code_version() -> str:
    """SHA-256 (first 16 hex) over the package's Python sources and resources."""
    root = Path(exohil.__file__).resolve().parent
    h = hashlib.sha256(exohil.__version__.encode())
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".py", ".npz", ".json", ".urdf") \
                and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


@dataclass
class StageResult:
    name: str
    result: dict
    seconds: float
    cached: bool
    key: str


@dataclass
class Pipeline:
    """Run stages in order, caching each result in ``out/cache/<stage>.json``."""

    out: Path
    params: dict
    on_stage: Callable[[str, str], None] | None = None  # (stage, "start"|"cached"|"done")
    config: object | None = None  # the run's configuration object, for stage functions
    draw: Callable | None = None  # figure drawer for stage functions (exohil.studies.figures)
    results: dict[str, StageResult] = field(default_factory=dict)

    def __post_init__(self):
        self.out = Path(self.out)
        self.cache_dir = self.out / "cache"
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self._code = code_version()

    def key(self, name: str, stage_params: dict, deps: tuple[str, ...]) -> str:
        blob = json.dumps({"name": name, "params": stage_params, "code": self._code,
                           "deps": [self.results[d].key for d in deps]}, sort_keys=True,
                          default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def run(self, name: str, fn: Callable[[Pipeline], dict], *, deps: tuple[str, ...] = (),
            stage_params: dict | None = None) -> dict:
        stage_params = dict(self.params, **(stage_params or {}))
        key = self.key(name, stage_params, deps)
        cache = self.cache_dir / f"{name}.json"
        if cache.exists():
            try:
                saved = json.loads(cache.read_text())
                if saved.get("key") == key:
                    r = StageResult(name, saved["result"], saved["seconds"], True, key)
                    self.results[name] = r
                    if self.on_stage:
                        self.on_stage(name, "cached")
                    return r.result
            except (json.JSONDecodeError, KeyError):
                pass  # a corrupt cache entry is simply recomputed
        if self.on_stage:
            self.on_stage(name, "start")
        t0 = time.perf_counter()
        result = fn(self)
        dt = time.perf_counter() - t0
        atomic_write_text(cache, to_json({"key": key, "seconds": dt, "result": result}))
        self.results[name] = StageResult(name, json.loads(to_json(result)), dt, False, key)
        if self.on_stage:
            self.on_stage(name, "done")
        return self.results[name].result

    def timings(self) -> dict[str, float]:
        """Wall seconds per stage (of the run that computed it) and whether it was cached."""
        return {n: r.seconds for n, r in self.results.items()}
