"""exohil.studies.config: presets, files and KEY=VALUE checked against a study's dataclasses."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from exohil.errors import ConfigError
from exohil.studies.config import (
    STUDIES,
    StudyConfig,
    load_config,
    parse_assignment,
    preset_description,
    preset_names,
    read_config,
    study_config,
    toml_value,
)


@dataclass(frozen=True)
class _Sizes:
    n: int = 3
    rate_hz: float = 50.0
    names: tuple[str, ...] = ("a", "b")
    pool_s: float | None = 0.02
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _Run:
    check: bool = False


STUDY = StudyConfig("toy", "exohil toy run", (_Sizes, _Run),
                    {"n": "N.", "rate_hz": "Rate.", "names": "Names.", "pool_s": "Pool.",
                     "extra": "Extra.", "check": "Check."})


def test_values_are_coerced_to_the_fields_types(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('n = 5\nrate_hz = 100\nnames = ["x"]\npool_s = "none"\n'
                 "[extra.vae]\nseed = 1\n")
    sizes, run = read_config(STUDY, p).apply(_Sizes(extra={"vae": {"hidden": 8}}), _Run())
    assert sizes == _Sizes(n=5, rate_hz=100.0, names=("x",), pool_s=None,
                           extra={"vae": {"hidden": 8, "seed": 1}})
    assert isinstance(sizes.rate_hz, float) and run == _Run()


def test_later_sources_win_and_tables_merge(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("n = 5\ncheck = true\nextra = {vae = {seed = 1}}\n")
    b.write_text("n = 7\nextra = {vae = {hidden = 4}}\n")
    t = load_config(STUDY, [a, b], ["check=false", "names=p,q", "extra.vae.seed=2"])
    assert t.values == {"n": 7, "check": False, "extra": {"vae": {"seed": 2, "hidden": 4}},
                        "names": ("p", "q")}
    assert t.origins["n"] == f"{b} line 1" and t.origins["check"] == "--set check=false"
    assert "n" in t and "rate_hz" not in t
    sizes = t.apply(_Sizes())
    assert sizes.n == 7 and sizes.names == ("p", "q")


def test_errors_name_the_key_where_it_was_set_and_the_fix(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("# comment\n\nrate = 3\n")
    with pytest.raises(ConfigError, match=r"bad.toml line 3: unknown key 'rate' .*did you "
                                          r"mean 'rate_hz'.* Fix: use one of its keys: n, "):
        read_config(STUDY, p)
    p.write_text('names = "a"\n')
    with pytest.raises(ConfigError, match=r"line 1: key 'names' must be an array of strings, "
                                          r'got "a" Fix: names = \["text"\]'):
        read_config(STUDY, p)
    for text, what in (("n=1.5", "an integer"), ("n=true", "an integer"),
                       ("check=1", "true or false"), ("pool_s=x", 'a number or "none"'),
                       ("extra=3", "a table")):
        with pytest.raises(ConfigError, match=what):
            parse_assignment(STUDY, text)
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_assignment(STUDY, "n 3")
    p.write_text("n = = 3\n")
    with pytest.raises(ConfigError, match=r"not valid TOML: .*line 1"):
        read_config(STUDY, p)
    with pytest.raises(ConfigError, match="unknown preset 'fast' for exohil toy run"):
        read_config(STUDY, "fast")
    with pytest.raises(ConfigError, match="no such config file"):
        read_config(STUDY, tmp_path / "missing.toml")


def test_study_config_describes_exactly_its_keys():
    with pytest.raises(ValueError, match="help must describe"):
        StudyConfig("toy", "exohil toy", (_Sizes,), {"n": "N."})
    rows = STUDY.describe()
    assert [r["key"] for r in rows] == ["n", "rate_hz", "names", "pool_s", "extra", "check"]
    assert rows[3] == {"key": "pool_s", "type": 'a number or "none"', "default": "0.02",
                       "help": "Pool."}
    assert toml_value(None) == '"none"' and toml_value(("a",)) == '["a"]'


@pytest.mark.parametrize("study", list(STUDIES))
def test_every_shipped_preset_loads_and_describes_itself(study):
    spec = study_config(study)
    assert spec.name == study and spec.command.startswith("exohil ")
    names = preset_names(study)
    assert names
    for name in names:
        t = read_config(spec, name)
        assert t.values and preset_description(study, name)
        objs = t.apply(*(s() for s in spec.schemas))
        objs = objs if isinstance(objs, tuple) else (objs,)
        changed = {k for o, s in zip(objs, spec.schemas, strict=True)
                   for k in (f.name for f in dataclasses.fields(s))
                   if getattr(o, k) != getattr(s(), k)}
        assert changed <= set(t.values) and changed, (study, name)
