"""mkdocs hook: the pages' TeX rendered to MathML when the site is built.

``pymdownx.arithmatex`` (generic mode) leaves ``\\(…\\)`` in ``<span class="arithmatex">`` and
``\\[…\\]`` in ``<div class="arithmatex">``; this hook converts each with ``latex2mathml`` (a
pip package of the ``docs`` extra), so the browser draws the math itself: no script, no
font and no request to another host, and a page reads the same offline.

``\\tag{n}`` is taken out of the TeX and set as the equation's number at the right of the
line (``docs/css/math.css``), as MathJax would place it.
"""

from __future__ import annotations

import html
import re

from latex2mathml.converter import convert

BLOCK = re.compile(r'<div class="arithmatex">\s*\\\[(?P<tex>.*?)\\\]\s*</div>', re.S)
INLINE = re.compile(r'<span class="arithmatex">\s*\\\((?P<tex>.*?)\\\)\s*</span>', re.S)
TAG = re.compile(r"\\tag\{(?P<tag>[^{}]*)\}")


class MathError(ValueError):
    """TeX that latex2mathml cannot convert: the page and the TeX are named."""


def mathml(tex: str, display: str, where: str) -> str:
    """One formula as MathML; ``display`` is ``"inline"`` or ``"block"``."""
    if "$$" in tex:   # two $$ blocks with no blank line between: arithmatex made them one
        raise MathError(f"{where}: a display formula holds '$$' (leave a blank line between two "
                        f"$$ blocks): {tex.strip()[:80]!r}")
    try:
        return convert(tex, display=display)
    except Exception as exc:  # latex2mathml raises several types; name the formula, not the type
        raise MathError(f"{where}: cannot render the TeX {tex.strip()[:80]!r} ({exc})") from exc


def render_block(match: re.Match, where: str) -> str:
    tex = html.unescape(match["tex"])
    tags = TAG.findall(tex)
    body = mathml(TAG.sub("", tex), "block", where)
    tag = f'<span class="math-tag">({html.escape(tags[0])})</span>' if tags else ""
    return f'<div class="math-display">{body}{tag}</div>'


def render(page_html: str, where: str) -> str:
    """``page_html`` with every arithmatex span and div replaced by MathML."""
    page_html = BLOCK.sub(lambda m: render_block(m, where), page_html)
    return INLINE.sub(lambda m: mathml(html.unescape(m["tex"]), "inline", where), page_html)


def on_page_content(html_text, page, config, files):  # noqa: ARG001 - mkdocs hook signature
    if "arithmatex" not in html_text:
        return html_text
    return render(html_text, page.file.src_uri)
