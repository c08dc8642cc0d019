"""The report as a list of blocks, rendered to Markdown and to one self-contained HTML page.

A block is a heading (:func:`H`), a paragraph (:func:`P`), a table (:func:`T`), a figure
(:func:`F`, a PNG path relative to the report) or a list (:func:`L`). Text may hold
Markdown's inline ``code``, ``**bold**``, ``*italic*`` and ``[links](path)``. The HTML
page carries its style inline and, given the report's directory, its figures as base64
``data:`` URIs, so that the one file shows everything; a table's caption is a paragraph
above it (a ``<caption>`` would wrap to the table's width).
"""
from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence


@dataclass
class Block:
    """One element of the report (a table's caption and a figure's caption are its text)."""

    kind: str                       # "h1", "h2", "h3", "p", "table", "figure", "list", "pre"
    text: str = ""
    headers: Sequence[str] = ()
    rows: Sequence[Sequence[str]] = ()
    path: str = ""                  # figure path relative to the report


def H(level: int, text: str) -> Block:
    return Block(f"h{level}", text)


def P(text: str) -> Block:
    return Block("p", text)


def T(headers, rows, caption: str = "") -> Block:
    return Block("table", caption, list(headers), [list(map(str, r)) for r in rows])


def F(path: str, caption: str) -> Block:
    return Block("figure", caption, path=path)


def L(items) -> Block:
    return Block("list", rows=[[str(i)] for i in items])


def to_markdown(blocks: Sequence[Block]) -> str:
    out = []
    for b in blocks:
        if b.kind.startswith("h"):
            out.append("#" * int(b.kind[1]) + " " + b.text)
        elif b.kind == "p":
            out.append(b.text)
        elif b.kind == "list":
            out.append("\n".join(f"- {r[0]}" for r in b.rows))
        elif b.kind == "pre":
            out.append("```\n" + b.text + "\n```")
        elif b.kind == "table":
            esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
            lines = ["| " + " | ".join(map(esc, b.headers)) + " |",
                     "|" + "|".join("---" for _ in b.headers) + "|"]
            lines += ["| " + " | ".join(map(esc, r)) + " |" for r in b.rows]
            if b.text:
                lines.insert(0, f"*{b.text}*\n")
            out.append("\n".join(lines))
        elif b.kind == "figure":
            out.append(f"![{b.text}]({b.path})\n\n*{b.text}*")
    return "\n\n".join(out) + "\n"


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem;
       line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.6rem 0 1.2rem; font-size: 0.85rem; }
th, td { border: 1px solid #bbb; padding: 0.2rem 0.45rem; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: 0.3rem; }
div.table { overflow-x: auto; margin: 0.6rem 0 1.2rem; }
div.table table { margin: 0.2rem 0 0; }
p.caption { font-style: italic; margin: 0; max-width: 60rem; }
figure { margin: 1rem 0 1.6rem; } img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-style: italic; font-size: 0.9rem; }
pre { background: #f6f6f6; padding: 0.6rem; overflow-x: auto; font-size: 0.8rem; }
code { background: #f3f3f3; }
"""


def _emphasis(s: str) -> str:
    """``**bold**``, ``*italic*`` and ``[text](path)`` of escaped text outside code."""
    bits = s.split("**")
    for i in range(1, len(bits), 2):
        bits[i] = f"<strong>{bits[i]}</strong>"
    s = "".join(bits)
    s = re.sub(r"(?<![\w*])\*(?!\s)([^*]+?)(?<!\s)\*(?![\w*])", r"<em>\1</em>", s)
    return re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", r'<a href="\2">\1</a>', s)


def _inline(s: str) -> str:
    """Markdown's inline `code`, **bold**, *italic* and [links](path) to HTML (the rest
    escaped)."""
    parts = html.escape(s).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else _emphasis(p) for i, p in enumerate(parts))


def _image_src(path: str, base) -> str:
    """The ``src`` of a figure: its PNG as a base64 ``data:`` URI when ``base`` (the
    report's directory) holds it, else the relative path."""
    if base is not None:
        f = Path(base) / path
        if f.is_file():
            return "data:image/png;base64," + base64.b64encode(f.read_bytes()).decode("ascii")
    return html.escape(path)


def to_html(blocks: Sequence[Block], title: str, base=None) -> str:
    """One HTML page of ``blocks``; with ``base`` (the report's directory) the figures are
    embedded."""
    out = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"]
    for b in blocks:
        if b.kind.startswith("h"):
            out.append(f"<{b.kind}>{_inline(b.text)}</{b.kind}>")
        elif b.kind == "p":
            out.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "list":
            out.append("<ul>" + "".join(f"<li>{_inline(r[0])}</li>" for r in b.rows) + "</ul>")
        elif b.kind == "pre":
            out.append(f"<pre>{html.escape(b.text)}</pre>")
        elif b.kind == "table":
            cap = f"<p class=\"caption\">{_inline(b.text)}</p>" if b.text else ""
            head = "".join(f"<th>{_inline(h)}</th>" for h in b.headers)
            body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                           for r in b.rows)
            out.append(f"<div class=\"table\">{cap}<table><thead><tr>{head}</tr></thead>"
                       f"<tbody>{body}</tbody></table></div>")
        elif b.kind == "figure":
            out.append(f"<figure><img src=\"{_image_src(b.path, base)}\" "
                       f"alt=\"{html.escape(b.text)}\">"
                       f"<figcaption>{_inline(b.text)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"
