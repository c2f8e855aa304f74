"""``report.md`` and the self-contained ``report.html`` from the same sections.

A section is a title, paragraphs that say what was computed, its tables and its figures. The
Markdown links the files under ``tables/`` and ``figures/``; the HTML carries everything in one
file (tables inline, PNGs as data URIs), so it can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from gppo.analysis.figures import FigureFile
from gppo.analysis.table_formats import to_html, to_markdown
from gppo.analysis.tables import Table


@dataclass(frozen=True)
class Section:
    """One part of the report."""

    title: str
    paragraphs: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[FigureFile, ...] = ()
    items: tuple[str, ...] = field(default=())  # a bullet list after the paragraphs


def markdown(title: str, sections: Sequence[Section]) -> str:
    """The report as Markdown; tables inline, figures as links to ``figures/``."""
    parts = [f"# {title}\n"]
    for section in sections:
        parts.append(f"## {section.title}\n")
        parts += [f"{p}\n" for p in section.paragraphs]
        if section.items:
            parts.append("".join(f"- {item}\n" for item in section.items))
        for table in section.tables:
            parts.append(
                f"**{table.title}** ([CSV](tables/{table.name}.csv), "
                f"[LaTeX](tables/{table.name}.tex))\n"
            )
            parts.append(to_markdown(table))
        for figure in section.figures:
            parts.append(
                f"![{figure.title}](figures/{figure.name}.png)\n\n"
                f"*{figure.caption}* ([PDF](figures/{figure.name}.pdf))\n"
            )
    return "\n".join(parts)


_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 75em; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
caption { text-align: left; font-weight: bold; padding-bottom: 0.3em; }
th, td { border-bottom: 1px solid #ccc; padding: 0.25em 0.7em; text-align: right; }
th:first-child, td:first-child, th:nth-child(2), td:nth-child(2) { text-align: left; }
thead th { border-bottom: 2px solid #555; }
p.note { font-size: 0.85em; color: #555; margin-top: -0.5em; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; }
figcaption { font-size: 0.9em; color: #444; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _inline(text: str) -> str:
    """Paragraph text as HTML: escaped, with Markdown's `code` spans kept as code."""
    pieces = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(pieces))


def html_document(title: str, sections: Sequence[Section], figures_dir: Path) -> str:
    """The report as one HTML file; PNGs from ``figures_dir`` embedded as data URIs."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        f'<head><meta charset="utf-8"><title>{html.escape(title)}</title>',
        f"<style>{_STYLE}</style></head>",
        "<body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>")
        parts += [f"<p>{_inline(p)}</p>" for p in section.paragraphs]
        if section.items:
            parts.append(
                "<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in section.items) + "</ul>"
            )
        parts += [to_html(t) for t in section.tables]
        for figure in section.figures:
            data = base64.b64encode((figures_dir / f"{figure.name}.png").read_bytes()).decode()
            parts.append(
                f'<figure><img alt="{html.escape(figure.title)}" '
                f'src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>"
            )
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)
