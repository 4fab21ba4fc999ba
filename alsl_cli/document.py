"""The tiny document model the reports are built from, and its renderers.

A report is a list of blocks (:class:`Heading`, :class:`Paragraph`,
:class:`Bullets`, :class:`Note`, :class:`Image`, :class:`Table`).
:func:`render_markdown` writes them as markdown that links its figures,
:func:`render_html` as one self-contained page that embeds them as base64
PNG and references no other file, and :func:`render_csv` writes a table of
values as CSV. :func:`fmt` turns a metric into table-cell text, ``—`` when
it is missing. Nothing here knows what a run is.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from alsl_cli.artifacts import write_text_atomic

__all__ = [
    "MISSING",
    "Heading",
    "Paragraph",
    "Bullets",
    "Note",
    "Image",
    "Table",
    "Block",
    "fmt",
    "render_markdown",
    "render_html",
    "render_csv",
    "write_documents",
]

MISSING = "—"  # a value that is missing (absent or null in the data)

_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}"
    "th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}"
    "th{background:#f2f2f2}.wide{overflow-x:auto}"
    "blockquote{border-left:4px solid #c33;margin:1em 0;padding:.3em 1em;background:#fdf3f3}"
    "code{background:#f2f2f2;padding:0 .2em}img{max-width:100%}"
    "figure{margin:1em 0}figcaption{color:#555;font-size:.9em}"
)


@dataclass(frozen=True)
class Heading:
    """A section heading; level 1 is the title."""

    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    """Text with inline ``code`` spans and ``**bold**``."""

    text: str


@dataclass(frozen=True)
class Bullets:
    """An unordered list; items use the inline markup of :class:`Paragraph`."""

    items: tuple[str, ...]


@dataclass(frozen=True)
class Note:
    """A highlighted note (a markdown block quote), e.g. the status banner of a partial run."""

    text: str


@dataclass(frozen=True)
class Image:
    """A PNG beside the document: linked from markdown, embedded in html."""

    file: str
    caption: str


@dataclass(frozen=True)
class Table:
    """A table of plain-text cells."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


Block = Heading | Paragraph | Bullets | Note | Image | Table


def fmt(value: Any, digits: int = 4) -> str:
    """Format a metric for a table cell; a missing value (None) reads ``—``."""
    if value is None:
        return MISSING
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    try:
        return f"{float(value):.{digits}g}"
    except (TypeError, ValueError):
        return str(value)


def _md_cell(text: str) -> str:
    # A bare pipe would split the markdown table cell.
    return text.replace("|", r"\|")


def _md_block(block: Block) -> list[str]:
    match block:
        case Heading(text, level):
            return [f"{'#' * level} {text}"]
        case Paragraph(text):
            return [text]
        case Bullets(items):
            return [f"- {item}" for item in items]
        case Note(text):
            return [f"> {text}"]
        case Image(file, caption):
            return [f"![{caption}]({file})"]
        case Table(header, rows):
            return [
                "| " + " | ".join(_md_cell(h) for h in header) + " |",
                "|" + "---|" * len(header),
                *("| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows),
            ]
    raise TypeError(f"not a document block: {block!r}")


def render_markdown(blocks: Iterable[Block]) -> str:
    """Render document blocks as markdown, one blank line after each.

    Parameters
    ----------
    blocks : iterable of Block
        Headings, paragraphs, bullet lists, notes, images and tables.

    Returns
    -------
    str
        The markdown text; images are relative links to their files.
    """
    lines: list[str] = []
    for block in blocks:
        lines += [*_md_block(block), ""]
    return "\n".join(lines)


def _inline_html(text: str) -> str:
    """Escape ``text`` and turn the two inline marks the reports use into tags."""
    out = html.escape(text, quote=False)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", out)


def _html_block(block: Block, image_dir: Path) -> str:
    match block:
        case Heading(text, level):
            return f"<h{level}>{_inline_html(text)}</h{level}>"
        case Paragraph(text):
            return f"<p>{_inline_html(text)}</p>"
        case Bullets(items):
            return "<ul>" + "".join(f"<li>{_inline_html(item)}</li>" for item in items) + "</ul>"
        case Note(text):
            return f"<blockquote><p>{_inline_html(text)}</p></blockquote>"
        case Image(file, caption):
            data = base64.b64encode((image_dir / file).read_bytes()).decode("ascii")
            alt = html.escape(caption)
            return (
                f'<figure><img src="data:image/png;base64,{data}" alt="{alt}">'
                f"<figcaption>{html.escape(caption, quote=False)}</figcaption></figure>"
            )
        case Table(header, rows):
            head = "".join(f"<th>{html.escape(h, quote=False)}</th>" for h in header)
            body = "".join(
                "<tr>" + "".join(f"<td>{html.escape(c, quote=False)}</td>" for c in row) + "</tr>"
                for row in rows
            )
            return (
                f'<div class="wide"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'
            )
    raise TypeError(f"not a document block: {block!r}")


def render_html(blocks: Iterable[Block], title: str, image_dir: Path) -> str:
    """Render document blocks as one self-contained html page.

    Images are read from ``image_dir`` and embedded as base64 data URIs and the
    style sheet is inline, so the page references no other file.

    Parameters
    ----------
    blocks : iterable of Block
        As for :func:`render_markdown`.
    title : str
        Page title.
    image_dir : Path
        Folder holding the PNG files the :class:`Image` blocks name.

    Returns
    -------
    str
        The html text.
    """
    body = "\n".join(_html_block(block, Path(image_dir)) for block in blocks)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title, quote=False)}</title>\n<style>{_CSS}</style>\n</head>\n"
        f"<body>\n{body}\n</body>\n</html>\n"
    )


def _csv_field(value: Any) -> Any:
    # NaN is "no value": an empty field, not the text "nan".
    return "" if isinstance(value, float) and math.isnan(value) else value


def render_csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """Render a header and rows of values as CSV text; floats at full precision, NaN as an empty field.

    Parameters
    ----------
    header : sequence of str
        Column names.
    rows : iterable of sequence
        One sequence of values per line, in the order of ``header``.

    Returns
    -------
    str
        CSV text with a header line, one line per row.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_csv_field(value) for value in row])
    return buffer.getvalue()


def write_documents(blocks: Sequence[Block], title: str, out_dir: Path, stem: str) -> Path:
    """Write ``<stem>.md`` and the self-contained ``report.html`` from the same blocks; return the markdown path."""
    write_text_atomic(out_dir / "report.html", render_html(blocks, title, out_dir))
    return write_text_atomic(out_dir / f"{stem}.md", render_markdown(blocks))
