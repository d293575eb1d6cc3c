"""A self-contained HTML report: figures embedded as base64 PNG, no external resources.

The report opens offline in any browser; it is rendered headless by
``chromium --headless --screenshot`` in the documented check (docs/guide/demo.md).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

from exohil.storage import atomic_write_text

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em
auto;padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #444}h2{margin-top:2em;border-bottom:1px solid #bbb}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#444}
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f2f2f2}
td:first-child,th:first-child{text-align:left}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:.5em 1em}
.missing{background:#fdecea;border-left:4px solid #d93025;padding:.5em 1em}
code{background:#f4f4f4;padding:0 .2em}
"""


@dataclass
class Figure:
    path: Path
    caption: str


@dataclass
class Table:
    header: list[str]
    rows: list[list]
    caption: str = ""


@dataclass
class Section:
    title: str
    paragraphs: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    missing: str | None = None  # a stage that did not run: why


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
    return html.escape(str(v))


def render(title: str, intro: list[str], sections: list[Section]) -> str:
    """HTML text of the report (figures read from disk and embedded)."""
    out = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
           f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>",
           f"<h1>{html.escape(title)}</h1>"]
    out += [f"<p class='note'>{p}</p>" for p in intro]
    for s in sections:
        out.append(f"<h2>{html.escape(s.title)}</h2>")
        if s.missing:
            out.append(f"<p class='missing'>{html.escape(s.missing)}</p>")
        out += [f"<p>{p}</p>" for p in s.paragraphs]
        for t in s.tables:
            out.append("<table>")
            if t.caption:
                out.append(f"<caption>{html.escape(t.caption)}</caption>")
            out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in t.header)
                       + "</tr>")
            for r in t.rows:
                out.append("<tr>" + "".join(f"<td>{_fmt(v)}</td>" for v in r) + "</tr>")
            out.append("</table>")
        for f in s.figures:
            data = base64.b64encode(Path(f.path).read_bytes()).decode("ascii")
            out.append(f"<figure><img alt='{html.escape(f.caption[:80])}' "
                       f"src='data:image/png;base64,{data}'>"
                       f"<figcaption>{html.escape(f.caption)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out)


def write_report(path, title: str, intro: list[str], sections: list[Section]) -> Path:
    """Write the report atomically and return its path."""
    path = Path(path)
    atomic_write_text(path, render(title, intro, sections))
    return path


def figure_paths(sections: list[Section]) -> list[Path]:
    return [Path(f.path) for s in sections for f in s.figures]
