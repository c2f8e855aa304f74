"""A :class:`~gppo.analysis.tables.Table` written out: its raw values as CSV, its formatted
cells as Markdown, LaTeX (booktabs) and HTML."""

from __future__ import annotations

import html
import io
from collections.abc import Sequence

from gppo.analysis.formatting import EMPTY
from gppo.analysis.tables import Table


def to_csv(table: Table) -> str:
    """The raw values; floats in their shortest exact form."""
    out = io.StringIO()
    table.data.to_csv(out, index=False, lineterminator="\n")
    return out.getvalue()


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(table: Table) -> str:
    """A GitHub-flavoured Markdown table, with its notes below."""
    columns = [str(c) for c in table.display.columns]
    lines = [
        "| " + " | ".join(_md_cell(c) for c in columns) + " |",
        "|" + "|".join(" --- " for _ in columns) + "|",
    ]
    lines += ["| " + " | ".join(_md_cell(v) for v in row) + " |" for row in _rows(table)]
    if table.display.empty:
        lines.append("| " + " | ".join(EMPTY for _ in columns) + " |")
    return "\n".join(lines + [""] + [f"{n}  " for n in table.notes]).rstrip() + "\n"


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "±": r"$\pm$",
    "—": "--",
    ">": r"$>$",
}


def latex_escape(text: str) -> str:
    """Text with LaTeX's special characters escaped (and ± and — as LaTeX writes them)."""
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in str(text))


def to_latex(table: Table) -> str:
    """A booktabs ``table`` environment (needs ``\\usepackage{booktabs}``)."""
    columns = list(table.display.columns)
    spec = "l" * min(2, len(columns)) + "r" * max(len(columns) - 2, 0)
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{latex_escape(table.title)}}}",
        rf"\label{{tab:{table.name}}}",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(latex_escape(str(c)) for c in columns) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(latex_escape(v) for v in row) + r" \\" for row in _rows(table)]
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [rf"\par\smallskip{{\footnotesize {latex_escape(n)}}}" for n in table.notes]
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def to_html(table: Table) -> str:
    """An HTML ``<table>`` with a caption and its notes."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in table.display.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>\n"
        for row in _rows(table)
    )
    notes = "".join(f'<p class="note">{html.escape(n)}</p>\n' for n in table.notes)
    return (
        f"<table>\n<caption>{html.escape(table.title)}</caption>\n"
        f"<thead><tr>{head}</tr></thead>\n<tbody>\n{body}</tbody>\n</table>\n{notes}"
    )


def _rows(table: Table) -> Sequence[list[str]]:
    return [[str(v) for v in row] for row in table.display.itertuples(index=False)]
