"""The report renders in headless Chromium (Debian's package) without page errors."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from exohil.report.browser import find_chromium, screenshot  # noqa: E402
from exohil.report.html import Figure, Section, write_report  # noqa: E402


@pytest.mark.slow
def test_report_renders_headless(tmp_path):
    if find_chromium() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium; .ci/run does)")
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [1, 0], lw=8, color="k")
    fig.savefig(tmp_path / "f.png")
    plt.close(fig)
    rep = write_report(tmp_path / "r.html", "T", ["intro"],
                       [Section("S", ["p"], [Figure(tmp_path / "f.png", "cap")])])
    out = screenshot(rep, tmp_path / "shot.png", width=800, height=900)
    assert out["console_errors"] == []
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "shot.png").convert("L"), dtype=float)
    assert img.shape == (900, 800)
    assert img.std() > 5.0  # not a blank page: text and the embedded figure are drawn
