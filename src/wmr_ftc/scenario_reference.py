"""The scenario format as one Markdown page, and the unit of a dotted scenario key.

Owns nothing of its own: every section, kind, key, type, unit, default and meaning comes
from :mod:`wmr_ftc.scenario_keys` (the source of ``wmr-ftc scenario keys``, which reads the
validation models themselves), so the documentation's scenario-format page, the command
and the loader cannot disagree. :func:`key_unit` labels plot axes of sampled keys.
"""

from __future__ import annotations

from .errors import ConfigError
from .scenario_keys import SECTIONS, Key, format_value, keys


def _union(section: str) -> dict[str, type] | None:
    target = SECTIONS.get(section)
    return target if isinstance(target, dict) else None


def key_unit(key: str) -> str:
    """The unit of a dotted scenario key (``faults.right.onset`` -> ``s``; "" when it has
    none or the key is unknown)."""
    section, _, name = key.rpartition(".")
    kinds = _union(section)
    candidates = [f"{section}.{k}" for k in kinds] if kinds else [section]
    for cand in candidates:
        try:
            found = keys(cand)
        except ConfigError:            # not a scenario section: no unit
            return ""
        for k in found:
            if k.name == name and k.unit:
                return k.unit
    return ""


def key_label(key: str) -> str:
    """``faults.right.level`` or ``initial.theta (rad)``: a key with its unit, for axes."""
    unit = key_unit(key)
    return f"{key} ({unit})" if unit else key


def _row(section: str, k: Key) -> str:
    default = "—" if k.default is None else f"`{format_value(k.default)}`"
    path = f"{section}.{k.name}" if section else k.name
    return f"| `{path}` | {k.type} | {k.unit or ''} | {default} | {k.meaning.replace('|', chr(92) + '|')} |"


def scenario_keys_markdown() -> str:
    """Every section (one table each; a tagged-union section one table per kind), generated
    from :func:`wmr_ftc.scenario_keys.keys`."""
    head = ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
    lines = ["<!-- generated from wmr_ftc.scenario_keys (as `wmr-ftc scenario keys SECTION`): do not edit -->", ""]
    for section, target in SECTIONS.items():
        title = f"[{section}]" if section else "top level"
        lines += [f"### `{title}`" if section else "### top level", ""]
        if isinstance(target, dict):
            lines += [f"`kind` is one of {', '.join(f'`{k}`' for k in target)}; the other keys depend on it "
                      f"(`wmr-ftc scenario keys {section}.KIND`).", ""]
            for kind in target:
                rows = [k for k in keys(f"{section}.{kind}") if k.name != "kind"]
                lines += [f'`kind = "{kind}"`' + ("" if rows else ": no further keys"), ""]
                if rows:
                    lines += head + [_row(section, k) for k in rows] + [""]
        else:
            rows = [k for k in keys(section) if k.type != "table"]
            subsections = [k.name for k in keys(section) if k.type == "table"]
            if rows:
                lines += head + [_row(section, k) for k in rows] + [""]
            if subsections:
                lines += ["Sections: " + ", ".join(f"`[{section + '.' if section else ''}{s}]`" for s in subsections),
                          ""]
    return "\n".join(lines)


__all__ = ["key_label", "key_unit", "scenario_keys_markdown"]
