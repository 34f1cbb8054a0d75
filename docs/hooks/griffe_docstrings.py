"""Griffe extension: the package's docstrings, as written, made readable by mkdocstrings.

The docstrings are numpydoc with reST markup, in the compact form the code uses
(``name : what it is, unit`` on one line, sometimes two entries to a line). Before griffe
parses a docstring this rewrites, outside code blocks:

- the roles ``:func:`x```, ``:class:`~a.b.C```, ``:meth:``, ``:attr:``, ``:data:``,
  ``:mod:``, ``:exc:``, ``:obj:`` into cross-references (``<autoref … optional>``: a link
  where the target is on the site, inline code where it is not, never a warning);
- reST literals (double backticks) into Markdown code spans;
- ``text::`` followed by an indented block, and ``.. code-block:: lang``, into fenced code;
- reST simple tables (``====  ====`` borders) into a list (two columns, no header) or a
  Markdown table;
- in the Parameters, Other Parameters, Attributes, Returns, Yields and Raises sections:
  an entry whose "type" is a description (``engine : the engine to use …``) into a name and
  an indented description (the type then comes from the signature's annotation); an entry
  ``name : type — description`` into the type and the description; several entries on one
  line (``b : …, m.   d : …, m.`` or ``a : …; b : …``) into one entry each; and prose that
  follows the entries unindented into a Notes section (numpydoc reads it as parameters:
  the phantom parameter "A" of "A run that …").

Loaded by mkdocstrings (``mkdocs.yml``: ``extensions: [docs/hooks/griffe_docstrings.py]``).
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?P<role>func|class|meth|attr|data|mod|exc|obj|const):`(?P<target>[^`]+)`")
LITERAL = re.compile(r"``(?P<text>[^`]+?)``")
NAME = r"\*{0,2}[A-Za-z_][A-Za-z0-9_]*"
NAMES = rf"{NAME}(?:,\s*{NAME})*"
ENTRY = re.compile(rf"^(?P<names>{NAMES}|\([^()]*\))\s+:\s+(?P<rest>.*)$")
BARE = re.compile(rf"^(?P<names>{NAMES})\s*:?\s*$")
# a second entry on the same line: after "; " or a run of spaces (the code's column layout)
NEXT_ENTRY = re.compile(rf"(?:;\s+|\s{{2,}})(?={NAMES}\s+:\s)")
DASH = re.compile(r"\s+[—–]\s+|\s+--\s+")
ITEM_SECTIONS = {"parameters", "other parameters", "attributes", "returns", "yields", "raises",
                 "warns", "receives"}
TYPE_HEAD = re.compile(r"[A-Za-z_][\w.]*(?:\[[^\]]*\])?(?:\s+(?:of|or)\s+[A-Za-z_][\w.]*(?:\[[^\]]*\])?)*")
TYPE_WORDS = {"float", "int", "str", "bool", "ndarray", "array", "array_like", "list", "tuple", "dict",
              "set", "frozenset", "callable", "iterable", "sequence", "mapping", "path", "bytes", "object",
              "none", "any", "number", "complex", "type"}
MAX_QUALIFIER_WORDS = 4   # "shape (n, 5)", "N·m", "optional", "default 0": a type's qualifiers are short


def _top_level_commas(text: str) -> list[str]:
    """``text`` split at the commas outside brackets."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += ch in "([{"
        depth -= ch in ")]}"
        if ch == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    parts.append(text[start:].strip())
    return parts


def is_type(text: str) -> bool:
    """Whether ``text`` reads as a numpydoc type (``ndarray, shape (n,), s``), not a description."""
    text = text.strip()
    if not text or "`" in text or ";" in text or text.endswith((".", ":")):
        return False
    head, *qualifiers = _top_level_commas(text)
    if not TYPE_HEAD.fullmatch(head):
        return False
    first = head.split()[0].split("[")[0]
    if not (first[0].isupper() or "." in first or first.lower() in TYPE_WORDS):
        return False
    return all(len(q.split()) <= MAX_QUALIFIER_WORDS for q in qualifiers)


def split_type(rest: str) -> tuple[str, str]:
    """(type, description) of what follows ``name :`` on an entry's line."""
    parts = DASH.split(rest, maxsplit=1)
    if len(parts) == 2 and is_type(parts[0]):
        return parts[0].strip(), parts[1].strip()
    if is_type(rest):
        return rest.strip(), ""
    return "", rest.strip()


def _indented(lines: list[str], by: int = 4) -> list[str]:
    """``lines`` dedented to their common indentation, then indented by ``by`` spaces."""
    body = [line for line in lines if line.strip()]
    cut = min((len(line) - len(line.lstrip()) for line in body), default=0)
    return [(" " * by + line[cut:]) if line.strip() else "" for line in lines]


def _entry_lines(names: str, rest: str, continuation: list[str], section: str) -> list[str]:
    """One numpydoc entry: ``names : type`` (or ``names``) and its indented description."""
    kind, description = split_type(rest)
    if kind:   # "ndarray, shape (n,), s": griffe would parse the whole as a Python tuple
        kind, *qualifiers = _top_level_commas(kind)
        if qualifiers:
            description = " — ".join(filter(None, [", ".join(qualifiers), description]))
    if names.startswith("("):                       # a returned tuple: "(a, b) : type — what"
        description = f"{names}: {description}".rstrip(": ")
        names = ""
    if section in {"raises", "warns"}:              # numpydoc: the type alone, then what it means
        names, kind = (kind or names), ""
        if not is_type(names):
            names, description = "Exception", f"{names} {description}".strip()
    head = f"{names} : {kind}" if names and kind else (names or kind or "Any")
    # the continuation lines keep their indentation relative to each other, not to the first line
    return [head] + ([" " * 4 + description] if description else []) + _indented(continuation)


def _rewrite_items(lines: list[str], section: str) -> tuple[list[str], list[str]]:
    """The lines of one item section rewritten, and the prose found after its entries."""
    out: list[str] = []
    prose: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if prose or (line.strip() and not line.startswith(" ") and not (ENTRY.match(line) or BARE.match(line))):
            prose.append(line)
            i += 1
            continue
        if not line.strip() or line.startswith(" "):
            out.append(line)
            i += 1
            continue
        j = i + 1
        while j < len(lines) and (not lines[j].strip() or lines[j].startswith(" ")):
            j += 1
        continuation = lines[i + 1:j]
        while continuation and not continuation[-1].strip():
            continuation.pop()
        trailing = j - (i + 1) - len(continuation)
        pieces = NEXT_ENTRY.split(line)
        for k, piece in enumerate(pieces):
            match = ENTRY.match(piece.strip())
            cont = continuation if k == len(pieces) - 1 else []
            if match:
                out.extend(_entry_lines(match["names"], match["rest"], cont, section))
            else:
                out.extend([piece.strip().rstrip(":").strip()] + _indented(cont))
        out.extend([""] * trailing)
        i = j
    return out, prose


def _code_blocks(lines: list[str]) -> list[str]:
    """reST literal blocks (``text::``, ``.. code-block:: lang``) as fenced code."""
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        directive = re.match(r"^(\s*)\.\. code-block::\s*(\w*)\s*$", line)
        literal = line.rstrip().endswith("::") and not line.strip().startswith("..")
        if not (directive or literal):
            out.append(line)
            i += 1
            continue
        indent = len(line) - len(line.lstrip())
        lang = directive.group(2) if directive else ""
        if literal:
            text = line.rstrip()[:-2].rstrip()
            if text.strip():
                out.append(text + ":")
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        k = j
        while k < len(lines) and (not lines[k].strip() or len(lines[k]) - len(lines[k].lstrip()) > indent):
            k += 1
        block = lines[j:k]
        while block and not block[-1].strip():
            block.pop()
        if not block:
            out.append(line)
            i += 1
            continue
        pad = " " * indent
        out.extend(["", f"{pad}```{lang}", *_indented(block, by=indent), f"{pad}```", ""])
        i = k
    return out


TABLE_BORDER = re.compile(r"^(\s*)=+(?:\s+=+)+\s*$")


def _table_rows(lines: list[str], spans: list[tuple[int, int]]) -> list[list[str]]:
    """The rows of a reST simple table's body: a line whose first column is blank continues
    the row above."""
    rows: list[list[str]] = []
    for line in lines:
        if not line.strip():
            continue
        cells = [line[a:b].strip() if i < len(spans) - 1 else line[a:].strip() for i, (a, b) in enumerate(spans)]
        if rows and not cells[0]:
            rows[-1] = [f"{old} {new}".strip() for old, new in zip(rows[-1], cells)]
        else:
            rows.append(cells)
    return rows


def _simple_tables(lines: list[str]) -> list[str]:
    """reST simple tables (``====  ====`` borders) as Markdown: a two-column table without a
    header as a list (``- name: what``), any other as a Markdown table."""
    out: list[str] = []
    i = 0
    while i < len(lines):
        border = TABLE_BORDER.match(lines[i])
        ends = [j for j in range(i + 1, len(lines)) if TABLE_BORDER.match(lines[j])] if border else []
        if not ends:
            out.append(lines[i])
            i += 1
            continue
        pad = border.group(1)
        spans = [(m.start(), m.end()) for m in re.finditer(r"=+", lines[i])]
        # a header: a border after the first row, and another closing the body
        header = None
        if len(ends) >= 2 and ends[0] - i == 2:
            header = _table_rows([lines[i + 1]], spans)[0]
            body_end = ends[1]
            rows = _table_rows(lines[ends[0] + 1:body_end], spans)
        else:
            body_end = ends[0]
            rows = _table_rows(lines[i + 1:body_end], spans)
        out.append("")
        if header is None and len(spans) == 2:
            out.extend(f"{pad}- {name}: {what}" for name, what in rows)
        else:
            head = header or [""] * len(spans)
            out.append(pad + "| " + " | ".join(head) + " |")
            out.append(pad + "|" + "---|" * len(spans))
            out.extend(pad + "| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows)
        out.append("")
        i = body_end + 1
    return out


def _sections(lines: list[str]) -> list[str]:
    """Every item section's entries rewritten; prose after them moved to a Notes section."""
    out: list[str] = []
    notes: list[str] = []
    i = 0
    in_fence = False
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
        header = (not in_fence and i + 1 < len(lines) and line.strip().lower() in ITEM_SECTIONS
                  and re.fullmatch(r"\s*-{3,}\s*", lines[i + 1]) is not None)
        if not header:
            out.append(line)
            i += 1
            continue
        j = i + 2
        while j < len(lines) and not (j + 1 < len(lines) and lines[j].strip()
                                      and re.fullmatch(r"\s*-{3,}\s*", lines[j + 1])):
            j += 1
        body, prose = _rewrite_items(lines[i + 2:j], line.strip().lower())
        out.extend([line, lines[i + 1], *body])
        if any(p.strip() for p in prose):
            notes.extend(["", *prose])
        i = j
    if notes:
        out.extend(["", "Notes", "-----", *notes])
    return out


class _Resolver:
    """A role's target as the identifier of the object it names (griffe's scope rules)."""

    def __init__(self, obj: griffe.Object) -> None:
        self.obj = obj

    def __call__(self, target: str) -> str:
        if target.startswith("."):                  # relative to the object's package
            module = self.obj.module
            package = module if module.is_init_module else module.parent
            return f"{package.path}{target}" if package is not None else target.lstrip(".")
        head, _, tail = target.partition(".")
        scope: Any = self.obj
        try:
            path = scope.resolve(head)
        except Exception:  # griffe.NameResolutionError, or an alias that cannot be followed
            return target
        return f"{path}.{tail}" if tail else path


def _role(match: re.Match, resolve: _Resolver) -> str:
    target = match["target"].strip()
    titled = re.fullmatch(r"(?P<title>.+?)\s*<(?P<target>[^<>]+)>", target)
    if titled:
        title, target = titled["title"], titled["target"]
    else:
        title = target.split(".")[-1] if target.startswith("~") else target
    target = target.lstrip("~")
    identifier = resolve(target) if not target.startswith("wmr_ftc.") else target
    return (f'<autoref identifier="{html.escape(identifier)}" optional>'
            f"<code>{html.escape(title.lstrip('~'))}</code></autoref>")


def _inline(lines: list[str], resolve: _Resolver) -> list[str]:
    """Roles and literals converted outside fenced code."""
    out, in_fence = [], False
    for line in lines:
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
        elif not in_fence:
            line = ROLE.sub(lambda m: _role(m, resolve), line)
            line = LITERAL.sub(lambda m: f"`{m['text']}`", line)
        out.append(line)
    return out


def convert(docstring: str, obj: griffe.Object) -> str:
    """``docstring`` (as griffe holds it: dedented) in the form the numpy parser and Markdown read."""
    lines = _simple_tables(_code_blocks(docstring.splitlines()))
    lines = _sections(lines)
    return "\n".join(_inline(lines, _Resolver(obj)))


class ReSTDocstrings(griffe.Extension):
    """Rewrites every docstring of the loaded package once it is complete (names resolve)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:  # noqa: ARG002 - griffe hook
        seen: set[str] = set()
        stack: list[griffe.Object] = [pkg]
        while stack:
            obj = stack.pop()
            if obj.path in seen:
                continue
            seen.add(obj.path)
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
