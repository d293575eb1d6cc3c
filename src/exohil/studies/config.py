"""Study configs: a benchmark's research switches as a TOML file or a named preset.

A study declares a :class:`StudyConfig`: the frozen dataclasses whose fields are its keys and
one line of help per key. A config is a TOML table of those keys; a *preset* is such a file
shipped in ``exohil/resources/studies/<study>/<name>.toml`` (its leading ``#`` lines describe
it). :func:`load_config` reads presets, files and ``KEY=VALUE`` assignments (later ones win),
checks every key and value against the dataclasses' fields, and :meth:`ConfigTable.apply`
returns the dataclasses with those values set. Errors name the key, where it was set (file
and line) and the fix.

A field that may be None takes the string ``"none"``; a tuple field takes a TOML array; a
dict field takes a table (merged into the default).

>>> from exohil.studies.anomaly.benchmark import CONFIG, FULL, ValidationConfig
>>> bench, run = load_config(CONFIG, ["validate"]).apply(FULL, ValidationConfig())
>>> run.validate
True
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import re
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from exohil.errors import ConfigError

__all__ = ["ConfigTable", "StudyConfig", "STUDIES", "load_config", "parse_assignment",
           "preset_description", "preset_names", "preset_text", "read_config", "study_config"]

#: The studies with a config, and the module holding each one's ``CONFIG``.
STUDIES: dict[str, str] = {
    "anomaly": "exohil.studies.anomaly.benchmark",
    "translator": "exohil.studies.translator.benchmark",
    "hil": "exohil.studies.hil.benchmark",
    "diagnose": "exohil.studies.control.diagnose",
}

_NONE = "none"
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


@dataclass(frozen=True)
class StudyConfig:
    """The keys of one study's config: the fields of ``schemas`` (no name twice).

    ``help`` holds one line per key; ``command`` is the command that reads the config.
    """

    name: str
    command: str
    schemas: tuple[type, ...]
    help: Mapping[str, str]

    def __post_init__(self):
        names = [f.name for s in self.schemas for f in dataclasses.fields(s)]
        if len(set(names)) != len(names):
            raise ValueError(f"StudyConfig {self.name!r}: a key in two schemas")
        if set(names) != set(self.help):
            raise ValueError(f"StudyConfig {self.name!r}: help must describe exactly the keys "
                             f"{sorted(names)}")

    def hints(self) -> dict[str, Any]:
        """Key -> its type (resolved annotations of the schemas' fields), in field order."""
        out = {}
        for s in self.schemas:
            th = typing.get_type_hints(s)
            out.update({f.name: th[f.name] for f in dataclasses.fields(s)})
        return out

    def describe(self) -> list[dict]:
        """One row per key: ``key``, ``type`` and ``default`` (TOML spelling), ``help``."""
        rows = []
        for s in self.schemas:
            base = s()
            th = typing.get_type_hints(s)
            for f in dataclasses.fields(s):
                rows.append({"key": f.name, "type": _type_name(th[f.name]),
                             "default": toml_value(getattr(base, f.name)),
                             "help": self.help[f.name]})
        return rows


@dataclass(frozen=True)
class ConfigTable:
    """Checked values of a config (top-level key -> value) and where each was set."""

    study: StudyConfig
    values: Mapping[str, Any] = field(default_factory=dict)
    origins: Mapping[str, str] = field(default_factory=dict)

    def __contains__(self, key: str) -> bool:
        return key in self.values

    def apply(self, *targets):
        """``targets`` (instances of the study's schemas, in any order) with the table's
        values set: a tuple in the same order (a single instance for one target)."""
        out = []
        for t in targets:
            own = {f.name for f in dataclasses.fields(t)}
            kw = {}
            for k, v in self.values.items():
                if k in own:
                    old = getattr(t, k)
                    kw[k] = _deep_merge(old, v) if isinstance(old, dict) else v
            out.append(dataclasses.replace(t, **kw) if kw else t)
        return out[0] if len(out) == 1 else tuple(out)


def study_config(name: str) -> StudyConfig:
    """The :class:`StudyConfig` of study ``name`` (one of :data:`STUDIES`)."""
    if name not in STUDIES:
        raise ConfigError(f"unknown study {name!r}", fix=f"one of {', '.join(STUDIES)}")
    return importlib.import_module(STUDIES[name]).CONFIG


def _preset_dir(study: str):
    return resources.files("exohil").joinpath("resources", "studies", study)


def preset_names(study: str) -> tuple[str, ...]:
    """Names of the presets shipped for ``study`` (sorted)."""
    d = _preset_dir(study)
    if not d.is_dir():
        return ()
    return tuple(sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml")))


def preset_text(study: str, name: str) -> str:
    """The TOML text of a shipped preset."""
    if name not in preset_names(study):
        raise ConfigError(f"unknown preset {name!r} of {study}",
                          fix=f"a path to a .toml file, or one of the presets "
                              f"{', '.join(preset_names(study)) or '(none)'}")
    return _preset_dir(study).joinpath(f"{name}.toml").read_text(encoding="utf-8")


def preset_description(study: str, name: str) -> str:
    """The leading ``#`` lines of a preset, joined (its one-sentence description)."""
    lines = []
    for line in preset_text(study, name).splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    return " ".join(x for x in lines if x)


def _key_line(text: str, key: str) -> int | None:
    pat = re.compile(rf"^\s*(\[+\s*)?\"?{re.escape(key)}\"?\s*[=.\]]")
    for i, line in enumerate(text.splitlines(), start=1):
        if pat.match(line):
            return i
    return None


def read_config(study: StudyConfig, source: str | Path) -> ConfigTable:
    """One config: a preset name, or a path (ending in ``.toml`` or holding a ``/``)."""
    text_src = str(source)
    if text_src.endswith(".toml") or "/" in text_src or "\\" in text_src:
        path = Path(text_src)
        if not path.is_file():
            raise ConfigError(f"no such config file: {path}",
                              fix=f"a path to a TOML file, or a preset of {study.command}: "
                                  f"{', '.join(preset_names(study.name)) or '(none)'}")
        text, where = path.read_text(encoding="utf-8"), str(path)
    elif text_src in preset_names(study.name):
        text, where = preset_text(study.name, text_src), f"preset {text_src}"
    else:
        raise ConfigError(f"unknown preset {text_src!r} for {study.command} --config",
                          fix=f"a path to a .toml file, or one of the presets "
                              f"{', '.join(preset_names(study.name)) or '(none)'}")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", path=where,
                          fix="write KEY = VALUE lines (strings in quotes)") from None
    origins = {k: (f"{where} line {n}" if (n := _key_line(text, k)) else where)
               for k in raw}
    return _checked(study, raw, origins)


def parse_assignment(study: StudyConfig, text: str) -> ConfigTable:
    """``KEY=VALUE`` (``--set``): VALUE is a TOML value; a bare word is a string; for an
    array key, comma-separated values are its items (``models=ridge,nn``). A dotted KEY sets
    a key of a table (``extra.vae.seed=1``)."""
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not _KEY.fullmatch(key):
        raise ConfigError(f"--set expects KEY=VALUE, got {text!r}",
                          fix="e.g. --set mode=transparent or --set n_test=12")
    v = _bare_value(value)
    parts = key.split(".")
    hint = study.hints().get(parts[0])
    if len(parts) == 1 and _is_tuple(hint) and not isinstance(v, list):
        v = ([_bare_value(x.strip()) for x in value.split(",") if x.strip()]
             if isinstance(v, str) else [v])
    for p in reversed(parts[1:]):
        v = {p: v}
    return _checked(study, {parts[0]: v}, {parts[0]: f"--set {text}"})


def _bare_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _is_tuple(hint) -> bool:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is_tuple(a) for a in typing.get_args(hint))
    return typing.get_origin(hint) is tuple


def load_config(study: StudyConfig, sources: Iterable[str | Path] = (),
                assignments: Iterable[str] = ()) -> ConfigTable:
    """Presets or files (:func:`read_config`), then ``KEY=VALUE`` assignments
    (:func:`parse_assignment`), merged in that order: a later value wins, tables merge."""
    tables = [read_config(study, s) for s in sources]
    tables += [parse_assignment(study, a) for a in assignments]
    values: dict[str, Any] = {}
    origins: dict[str, str] = {}
    for t in tables:
        for k, v in t.values.items():
            values[k] = _deep_merge(values[k], v) if isinstance(values.get(k), dict) else v
            origins[k] = t.origins[k]
    return ConfigTable(study, values, origins)


def _checked(study: StudyConfig, raw: Mapping, origins: Mapping[str, str]) -> ConfigTable:
    hints = study.hints()
    values = {}
    for k, v in raw.items():
        if k not in hints:
            near = difflib.get_close_matches(k, list(hints), n=1)
            raise ConfigError(f"unknown key {k!r} for {study.command}"
                              + (f" (did you mean {near[0]!r}?)" if near else ""),
                              path=origins[k],
                              fix=f"use one of its keys: {', '.join(hints)}")
        values[k] = _coerce(v, hints[k], k, origins[k])
    return ConfigTable(study, values, dict(origins))


def _coerce(v, hint, key: str, where: str):
    """``v`` as a value of type ``hint``, or a ConfigError naming the key."""
    ok, out = _try(v, hint)
    if not ok:
        raise ConfigError(f"key {key!r} must be {_type_name(hint)}, got {toml_value(v)}",
                          path=where, fix=f"{key} = {_example(hint)}")
    return out


def _try(v, hint) -> tuple[bool, Any]:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and isinstance(v, str) and v.lower() == _NONE:
            return True, None
        for a in args:
            if a is not type(None):
                ok, out = _try(v, a)
                if ok:
                    return True, out
        return False, None
    if origin is tuple:
        if not isinstance(v, list):
            return False, None
        item = args[0] if args else Any
        outs = [_try(x, item) for x in v]
        return all(ok for ok, _ in outs), tuple(x for _, x in outs)
    if hint is bool:
        return isinstance(v, bool), v
    if hint is int:
        return isinstance(v, int) and not isinstance(v, bool), v
    if hint is float:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        return ok, float(v) if ok else None
    if hint is str:
        return isinstance(v, str), v
    if hint is Path:
        return isinstance(v, str), Path(v) if isinstance(v, str) else None
    if hint is dict or origin is dict:
        return isinstance(v, dict), v
    if hint is Any:
        return True, v
    return False, None


def _type_name(hint) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(inner) + (' or "none"' if type(None) in args else "")
    if origin is tuple:
        return "an array of " + {int: "integers", float: "numbers", str: "strings"}.get(
            args[0] if args else None, "values")
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            Path: "a path (string)", dict: "a table"}.get(hint, "a table"
                                                           if origin is dict else str(hint))


def _example(hint) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return _example(next(a for a in args if a is not type(None)))
    if origin is tuple:
        return f"[{_example(args[0])}]" if args else "[]"
    return {bool: "true", int: "4", float: "0.5", str: '"text"', Path: '"file.npz"',
            dict: "{ }"}.get(hint, "{ }")


def toml_value(v) -> str:
    """``v`` spelled as in a config file (None as ``"none"``)."""
    if v is None:
        return f'"{_NONE}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (str, Path)):
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _deep_merge(a: Mapping, b: Mapping) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(out.get(k), dict) and isinstance(
            v, dict) else v
    return out
