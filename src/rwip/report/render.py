"""Render a report (Markdown + a self-contained HTML page) from sections.

The HTML embeds figures as data URIs, so it opens offline and travels as one file.
"""

from __future__ import annotations

import base64
import html
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import pandas as pd


@dataclass
class Table:
    """A captioned table; ``frame``'s index is not printed."""

    caption: str
    frame: pd.DataFrame
    note: str = ""


@dataclass
class Figure:
    """A captioned figure file (PNG), referenced relative to the report."""

    caption: str
    path: Path


@dataclass
class Section:
    title: str
    text: str = ""
    items: list[Table | Figure] = field(default_factory=list)


def fmt(value: object, digits: int = 4) -> str:
    """Compact cell text: numbers to ``digits`` significant figures, blanks for NaN/None."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.{digits}g}"
    return str(value)


def markdown_table(frame: pd.DataFrame) -> str:
    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(fmt(v).replace("|", "\\|") for v in row) + " |")
    return "\n".join(lines)


def to_markdown(title: str, intro: str, sections: Sequence[Section], base: Path) -> str:
    out = [f"# {title}", "", intro.strip(), ""]
    for s in sections:
        out += [f"## {s.title}", ""]
        if s.text:
            out += [s.text.strip(), ""]
        for item in s.items:
            if isinstance(item, Table):
                out += [f"**{item.caption}**", "", markdown_table(item.frame), ""]
                if item.note:
                    out += [f"_{item.note}_", ""]
            else:
                # relpath, not relative_to: figures live in the upstream stages' folders,
                # outside the report's own, and must not be copied into it.
                rel = Path(os.path.relpath(Path(item.path).resolve(), base.resolve())).as_posix()
                out += [f"![{item.caption}]({rel})", "", f"_{item.caption}_", ""]
    return "\n".join(out).rstrip() + "\n"


def _inline_md(text: str) -> str:
    """Minimal Markdown for prose: paragraphs, bullet lists, `code`, **bold**."""
    import re

    def emphasis(t: str) -> str:
        t = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", html.escape(t))
        # Only whole-word underscores mark italics: `wall_time_s` and file names keep theirs.
        return re.sub(r"(?<![\w])_([^_]+)_(?![\w])", r"<i>\1</i>", t)

    def span(t: str) -> str:
        # Code spans first, verbatim: no emphasis inside them.
        parts = re.split(r"`([^`]+)`", t)
        return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else emphasis(p) for i, p in enumerate(parts))

    blocks, out = text.strip().split("\n\n"), []
    for b in blocks:
        lines = b.splitlines()
        if all(line.lstrip().startswith(("- ", "* ", "1.", "2.", "3.", "4.", "5.", "6.", "7.", "8.", "9.")) for line in lines if line.strip()):
            out.append("<ul>" + "".join(f"<li>{span(line.lstrip()[2:].lstrip('. '))}</li>" for line in lines if line.strip()) + "</ul>")
        else:
            out.append(f"<p>{span(' '.join(lines))}</p>")
    return "\n".join(out)


def to_html(title: str, intro: str, sections: Sequence[Section]) -> str:
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
        ".wide{overflow-x:auto}table{border-collapse:collapse;margin:.5em 0 1.5em}"
        "td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}td{white-space:nowrap}"
        "th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
        "caption{font-weight:bold;text-align:left;padding:.3em 0}figure{margin:1em 0}code{background:#f5f5f5}</style>",
        "</head><body>", f"<h1>{html.escape(title)}</h1>", _inline_md(intro),
    ]
    for s in sections:
        parts.append(f"<h2>{html.escape(s.title)}</h2>")
        if s.text:
            parts.append(_inline_md(s.text))
        for item in s.items:
            if isinstance(item, Table):
                head = "".join(f"<th>{html.escape(str(c))}</th>" for c in item.frame.columns)
                rows = "".join(
                    "<tr>" + "".join(f"<td>{html.escape(fmt(v))}</td>" for v in row) + "</tr>"
                    for row in item.frame.itertuples(index=False)
                )
                # Wide tables scroll inside their box instead of widening the page.
                parts.append(f"<div class='wide'><table><caption>{html.escape(item.caption)}</caption>"
                             f"<tr>{head}</tr>{rows}</table></div>")
                if item.note:
                    parts.append(f"<p><i>{html.escape(item.note)}</i></p>")
            elif Path(item.path).exists():
                data = base64.b64encode(Path(item.path).read_bytes()).decode()
                parts.append(
                    f"<figure><img src='data:image/png;base64,{data}' alt='{html.escape(item.caption)}'>"
                    f"<figcaption>{html.escape(item.caption)}</figcaption></figure>"
                )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(out_dir: Path, title: str, intro: str, sections: Sequence[Section]) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``out_dir``; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, page = out_dir / "report.md", out_dir / "report.html"
    # Each file whole or not at all: a stage killed while writing leaves no half report.
    for path, text in ((md, to_markdown(title, intro, sections, out_dir)), (page, to_html(title, intro, sections))):
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return md, page
