"""The quick demo end to end: metrics.json schema, every figure exists, the cache re-uses stages.

Select it alone with ``pytest -m demo``; it runs in CI with the rest of the suite.
"""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner

from exohil.cli import app

REQUIRED = ("cohort", "anomaly", "translator", "hil", "modes", "timing_s")


@pytest.mark.demo
@pytest.mark.slow
def test_quick_demo_end_to_end(tmp_path):
    out = tmp_path / "d"
    res = CliRunner().invoke(app, ["demo", "--quick", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    for key in REQUIRED:
        assert key in m, f"metrics.json lacks {key!r}"
        assert m[key] is not None
    for stage in REQUIRED[:-1]:
        assert m[stage].get("status") != "unavailable", m[stage]
        assert stage in m["timing_s"] and m["timing_s"][stage] >= 0
    assert m["timing_s"]["total"] > 0
    assert "virtual cohort" in m["data"]
    # every figure the metrics name exists, and the report embeds one image per figure
    figs = []

    def walk(o):
        if isinstance(o, dict):
            for k, v in o.items():
                if k == "figures":
                    figs.extend(v.values() if isinstance(v, dict) else v)
                else:
                    walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(m)
    assert figs, "the demo produced no figure"
    for f in figs:
        assert (out / f).is_file(), f"missing figure {f}"
    html = (out / "report.html").read_text()
    n_img = len(re.findall(r"<img ", html))
    assert n_img == len(set(figs)), (n_img, sorted(set(figs)))
    assert "src='http" not in html and 'src="http' not in html
    # the online session's log opens as MCAP
    from exohil.sim import read_mcap

    log = read_mcap(out / m["hil"]["mcap"])
    assert log.q.shape[0] > 1000 and log.q.shape[1] == 4
    # the JSON on stdout is the same object as metrics.json
    assert json.loads(res.stdout)["timing_s"].keys() == m["timing_s"].keys()
    # a re-run re-uses every stage from the cache
    res2 = CliRunner().invoke(app, ["demo", "--quick", "--out", str(out), "--json"])
    assert res2.exit_code == 0, res2.output
    m2 = json.loads((out / "metrics.json").read_text())
    assert set(REQUIRED[:-1]) <= set(m2["cached_stages"])
