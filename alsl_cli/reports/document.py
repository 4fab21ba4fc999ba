"""The tiny document model the reports are built from, and its renderers.

A report is a list of blocks (:class:`Heading`, :class:`Paragraph`,
:class:`Bullets`, :class:`Note`, :class:`Image`, :class:`Table`, and
:class:`Facts`, a labelled list such as a report's headline whose alarming
items (:attr:`Fact.alert`) read red in html and bold with a marker in markdown).
:func:`render_markdown` writes them as markdown that links its figures,
:func:`render_html` as one self-contained page that embeds them as base64
PNG and references no other file, and :func:`render_csv` writes a table of
values as CSV. Text reaches markdown through :func:`md_text` (what markdown would read as markup escaped, so a
name with HTML or markdown in it reads as written) and CSV through :func:`csv_text` (a text cell a spreadsheet
would run as a formula prefixed with ``'``). :func:`fmt` turns a metric into table-cell text, ``—`` when
it is missing, and :func:`short` cuts a name (a run, method, obstacle, task,
override value) to :data:`NAME_LIMIT` characters for a figure, table or page.
:func:`report_folder` builds a report's folder beside its target and puts it
in place as a whole. Nothing here knows what a run is.
"""

from __future__ import annotations

import base64
import contextlib
import csv
import html
import io
import math
import os
import re
import secrets
import shutil
import stat
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from alsl_cli.pipeline.artifacts import fsync_path, is_temporary, write_text_atomic
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.fs_errors import reason

__all__ = [
    "MISSING",
    "ALERT_MARK",
    "Heading",
    "Paragraph",
    "Bullets",
    "Note",
    "Image",
    "Table",
    "Fact",
    "Facts",
    "Block",
    "fmt",
    "NAME_LIMIT",
    "TEXT_LIMIT",
    "short",
    "md_text",
    "report_folder",
    "render_markdown",
    "render_html",
    "render_csv",
    "csv_text",
    "write_documents",
]

MISSING = "—"  # a value that is missing (absent or null in the data)
# Names from the data (run, scenario, method, obstacle, task, bank, override values) are cut to NAME_LIMIT
# characters where a figure, table or page shows them (matplotlib lays out a 100,000-character label for minutes);
# any other text of a document (a table cell, a paragraph) to TEXT_LIMIT. Grouping and the CSV use the full names.
NAME_LIMIT = 60
TEXT_LIMIT = 2000
ELLIPSIS = "…"

_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}"
    "th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}"
    "th{background:#f2f2f2}.wide{overflow-x:auto}"
    "blockquote{border-left:4px solid #c33;margin:1em 0;padding:.3em 1em;background:#fdf3f3}"
    "code{background:#f2f2f2;padding:0 .2em}img{max-width:100%}"
    "figure{margin:1em 0}figcaption{color:#555;font-size:.9em}"
    "dl.facts{display:grid;grid-template-columns:max-content auto;gap:.3em 1.2em;margin:1em 0 1.5em;"
    "padding:.8em 1.2em;border:1px solid #ccc;border-radius:6px;background:#fafafa}"
    "dl.facts dt{font-weight:600;color:#555}dl.facts dd{margin:0;overflow-wrap:break-word;min-width:0}"
    ".alert,dl.facts dt.alert{color:#c00;font-weight:700}"
)
ALERT_MARK = "⚠"  # marks an alert item in both renderers, so it reads without colour too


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


@dataclass(frozen=True)
class Fact:
    """One labelled item of :class:`Facts`; ``value`` uses the inline markup of :class:`Paragraph`.

    An ``alert`` item (a collision, a run that did not finish) is drawn red in html (class ``alert``) and
    bold after :data:`ALERT_MARK` in markdown; keep ``**`` out of its value.
    """

    label: str
    value: str
    alert: bool = False


@dataclass(frozen=True)
class Facts:
    """A labelled list, e.g. a report's headline: a definition list in html, bullets in markdown."""

    items: tuple[Fact, ...]


Block = Heading | Paragraph | Bullets | Note | Image | Table | Facts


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


def short(text: Any, limit: int = NAME_LIMIT) -> str:
    """``text`` as a string of at most ``limit`` characters: cut, with an ellipsis as its last character."""
    text = str(text)
    return text if len(text) <= limit else text[: max(limit - 1, 0)] + ELLIPSIS


# Markdown gives meaning to characters of names from the data: inline HTML and autolinks (<a, </, <!, <?),
# entities (&name;), links, images and link definitions ([x](y), [x]: y), emphasis (* and _ at a word's edge),
# code spans (`), strikethrough (~), math ($, GitHub's), headings (# after a space), and at a line's start quotes
# and list markers; a line break starts a new block. So text reaches markdown with each of these
# backslash-escaped (CommonMark reads any escaped ASCII punctuation as itself) and control characters as
# spaces; ``**`` (bold) and `code` spans of the inline markup stay markup.
_MD_SPECIAL = re.compile(
    r"\*\*|[\\`*~$]|<(?=[A-Za-z/!?])|&(?=[#A-Za-z0-9])|\](?=[(\[:])|(?<!\S)#|(?<![^\W_])_|_(?![^\W_])"
)
_MD_LINE_START = re.compile(r"^(\s*)(>|[-+](?=\s|$)|\d{1,9}(?=[.)](\s|$)))")
_MD_CODE = re.compile(r"(`[^`]+`)")   # a code span of the inline markup (as _inline_html reads it)
_CONTROL = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")


def _md_escape(text: str, bold: bool) -> str:
    """``text`` with every character markdown would read as markup backslash-escaped; ``**`` kept when ``bold``."""
    def one(match: re.Match) -> str:
        mark = match.group(0)
        return mark if mark == "**" and bold else "".join("\\" + c for c in mark)

    return _MD_SPECIAL.sub(one, text)


def _md_line_start(match: re.Match) -> str:
    # the escape goes before a quote or bullet marker, after an ordered list's number (before its . or ))
    lead, mark = match.group(1), match.group(2)
    return lead + (mark + "\\" if mark[0].isdigit() else "\\" + mark)


def md_text(text: Any, markup: bool = False) -> str:
    """``text`` (cut to :data:`TEXT_LIMIT`) as markdown that reads exactly as written: the one escape of every
    markdown renderer here.

    Parameters
    ----------
    text : Any
        Text of a document, names from the data included.
    markup : bool
        Whether ``text`` holds the inline markup of :class:`Paragraph` (`code` spans and ``**bold**``, kept as
        markdown: markdown reads a code span's contents literally) and starts a line (a block's text); otherwise
        every character reads as itself (a table cell, a caption).

    Returns
    -------
    str
        One line of markdown.
    """
    text = _CONTROL.sub(" ", short(text, TEXT_LIMIT))
    if not markup:   # a table cell's (or a caption's) text: a bare | would end the cell
        return _md_escape(text, False).replace("|", r"\|")
    parts = _MD_CODE.split(text)   # the code spans at the odd places
    out = "".join(part if i % 2 else _md_escape(part, True) for i, part in enumerate(parts))
    return _MD_LINE_START.sub(_md_line_start, out, count=1)


def _md_block(block: Block) -> list[str]:
    match block:
        case Heading(text, level):
            return [f"{'#' * level} {md_text(text, True)}"]
        case Paragraph(text):
            return [md_text(text, True)]
        case Bullets(items):
            return [f"- {md_text(item, True)}" for item in items]
        case Note(text):
            return [f"> {md_text(text, True)}"]
        case Image(file, caption):
            return [f"![{md_text(caption)}]({file})"]
        case Facts(items):
            return [
                f"- **{md_text(f.label, True)}:** "
                + (f"**{ALERT_MARK} {md_text(f.value, True)}**" if f.alert else md_text(f.value, True))
                for f in items
            ]
        case Table(header, rows):
            return [
                "| " + " | ".join(md_text(h) for h in header) + " |",
                "|" + "---|" * len(header),
                *("| " + " | ".join(md_text(c) for c in row) + " |" for row in rows),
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
    """Escape ``text`` (cut to TEXT_LIMIT) and turn the two inline marks the reports use into tags."""
    out = html.escape(short(text, TEXT_LIMIT), quote=False)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", out)


def _html_cell(text: str) -> str:
    return html.escape(short(text, TEXT_LIMIT), quote=False)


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
            caption = short(caption, TEXT_LIMIT)
            alt = html.escape(caption)
            return (
                f'<figure><img src="data:image/png;base64,{data}" alt="{alt}">'
                f"<figcaption>{html.escape(caption, quote=False)}</figcaption></figure>"
            )
        case Facts(items):
            rows = []
            for f in items:
                cls, mark = (' class="alert"', f"{ALERT_MARK} ") if f.alert else ("", "")
                rows.append(f"<dt{cls}>{_inline_html(f.label)}</dt><dd{cls}>{mark}{_inline_html(f.value)}</dd>")
            return '<dl class="facts">' + "".join(rows) + "</dl>"
        case Table(header, rows):
            head = "".join(f"<th>{_html_cell(h)}</th>" for h in header)
            body = "".join(
                "<tr>" + "".join(f"<td>{_html_cell(c)}</td>" for c in row) + "</tr>"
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
        f"<title>{html.escape(short(title, TEXT_LIMIT), quote=False)}</title>\n<style>{_CSS}</style>\n</head>\n"
        f"<body>\n{body}\n</body>\n</html>\n"
    )


# A spreadsheet reads a cell starting with one of these as a formula (CSV injection; OWASP's list): a text cell
# that starts so, and is not a number as text (e.g. an override value -0.3), gets a leading ' (which spreadsheets
# read as "text", and show without it).
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_NUMBER_TEXT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)


def csv_text(value: Any) -> Any:
    """A CSV field: NaN as an empty field (no value, not the text "nan"), text a spreadsheet would run as a
    formula with a leading ``'``, anything else as it is."""
    if isinstance(value, float) and math.isnan(value):
        return ""
    if isinstance(value, str) and value.startswith(_FORMULA_START) and not _NUMBER_TEXT.fullmatch(value):
        return "'" + value
    return value


def render_csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """Render a header and rows of values as CSV text; floats at full precision, NaN as an empty field, text that
    would read as a formula prefixed with ``'`` (:func:`csv_text`).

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
    writer.writerow([csv_text(name) for name in header])
    for row in rows:
        writer.writerow([csv_text(value) for value in row])
    return buffer.getvalue()


def write_documents(blocks: Sequence[Block], title: str, out_dir: Path, stem: str) -> Path:
    """Write ``<stem>.md`` and the self-contained ``report.html`` from the same blocks; return the markdown path."""
    write_text_atomic(out_dir / "report.html", render_html(blocks, title, out_dir))
    return write_text_atomic(out_dir / f"{stem}.md", render_markdown(blocks))


# --------------------------------------------------------------------------- a report's folder, replaced as a whole

# What a report folder holds (every writer adds report.html); a folder holding anything else is not replaced.
_REPORT_FILE = re.compile(r"(report\.(md|html)|comparison\.(md|csv)|sweep\.(md|csv)|[^/]+\.png)")
_TEMP_PREFIX = 80  # bytes of the target's name in a temporary name (the name itself may use all 255 bytes)


def _unlike_a_report(folder: Path) -> list[str]:
    """The entries of an existing folder that no report writes (empty when it is a report folder or empty)."""
    names = sorted(os.listdir(folder))
    odd = []
    for name in names:
        mode = os.lstat(folder / name).st_mode
        if not stat.S_ISREG(mode) or not (_REPORT_FILE.fullmatch(name) or is_temporary(name)):
            odd.append(name + ("/" if stat.S_ISDIR(mode) else ""))
    if not odd and "report.html" not in names and not all(is_temporary(n) for n in names):
        odd = ["no report.html"]
    return odd


def _fsync_tree(folder: Path) -> None:
    """Flush the files of a freshly written folder and the folder itself."""
    for entry in os.scandir(folder):
        fsync_path(entry.path)
    fsync_path(folder)


@contextlib.contextmanager
def report_folder(target: str | Path) -> Iterator[Path]:
    """Build a report in a temporary folder beside ``target``, then put it in place of ``target`` as a whole.

    Yields the temporary folder (``.<name>.<random>.tmp`` in ``target``'s parent) to write every file of the
    report into. When the block ends without error, an earlier ``target`` is renamed aside, the new folder
    renamed to ``target`` and the old one deleted; so ``target`` holds one report, all of it, and nothing of
    an earlier report (of another run or kind) is left. When the block fails (a full disk, a signal), the
    temporary folder is removed and an earlier ``target`` is left as it was.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        Naming ``target``: when it exists and is not a report folder (it holds files no report writes, so
        it is never replaced), or when the file system refuses (read-only, full, a name too long, ...).
    """
    target = Path(target)
    try:
        if target.is_symlink():
            target = Path(os.path.realpath(target))
        if target.exists() and not target.is_dir():
            raise ArtifactError(f"{target} is a file, not a folder: a report is written into a folder (out=)")
        odd = _unlike_a_report(target) if target.is_dir() else []
    except OSError as err:   # e.g. a name over 255 bytes, a folder that cannot be listed
        raise ArtifactError(f"{target}: cannot write the report: {reason(err, target)} (nothing was written)") from err
    if odd:
        shown = ", ".join(odd[:3]) + (f" and {len(odd) - 3} more" if len(odd) > 3 else "")
        raise ArtifactError(
            f"{target} is not a report folder (it holds {shown}): a report replaces its folder as a whole, so "
            "give out= a new or empty folder, or an earlier report's"
        )
    existed = target.is_dir()
    kept = "the earlier report there is unchanged" if existed else "nothing was written"
    prefix = os.fsencode(target.name)[:_TEMP_PREFIX].decode("utf-8", "ignore")   # bytes count against 255
    stem = f".{prefix}.{secrets.token_hex(4)}"
    build, old = target.parent / f"{stem}.tmp", target.parent / f"{stem}.old.tmp"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        build.mkdir(mode=0o777)
    except OSError as err:
        raise ArtifactError(f"{target}: cannot write the report: {reason(err, target)} ({kept})") from err
    try:
        yield build
        _fsync_tree(build)
        if existed:
            os.rename(target, old)
        try:
            os.rename(build, target)
        except BaseException:
            if existed:
                os.rename(old, target)
            raise
    except OSError as err:
        shutil.rmtree(build, ignore_errors=True)
        raise ArtifactError(f"{target}: cannot write the report: {reason(err, target)} ({kept})") from err
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    if existed:
        shutil.rmtree(old, ignore_errors=True)
    fsync_path(target.parent)
