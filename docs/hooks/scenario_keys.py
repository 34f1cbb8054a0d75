"""mkdocs hook: pages generated from the code, so they cannot drift from it.

``<!-- scenario-keys -->`` in a page becomes the key table of
:func:`wmr_ftc.scenario_reference.scenario_keys_markdown` (walked from the validation models).
"""

from __future__ import annotations

MARKER = "<!-- scenario-keys -->"


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 - mkdocs hook signature
    if MARKER not in markdown:
        return markdown
    from wmr_ftc.scenario_reference import scenario_keys_markdown

    return markdown.replace(MARKER, scenario_keys_markdown())
