"""The results pages (docs/results/*.md) from the studies' JSON (docs/results/data/*.json).

Placeholder with the interface ``exohil report results`` calls; the generator replaces it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_result_pages"]


def write_result_pages(data_dir, out_dir) -> list[Path]:
    """Write one Markdown page per study in ``data_dir`` to ``out_dir``; the paths written."""
    raise NotImplementedError("exohil.report.results.write_result_pages is not written yet")
