"""The scenario format as a table: every section, kind, key, type, unit and default.

Owns :data:`UNITS` (the unit of every scenario key) and :func:`scenario_keys`, which walks
the validation models themselves (the frozen dataclasses of :class:`~wmr_ftc.scenario.Scenario`
and their discriminated unions), so the table cannot drift from what the loader accepts.
:func:`scenario_keys_markdown` renders it (the documentation's scenario-format page is
generated from it); :func:`key_unit` labels plot axes of sampled keys.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any

# unit of each key by its dotted path (wildcard "*" for one level: faults.*.onset);
# "–" dimensionless, "" not a quantity
UNITS: dict[str, str] = {
    "horizon": "s",
    "robot.b": "m", "robot.d": "m", "robot.r": "m", "robot.m_c": "kg", "robot.m_w": "kg",
    "robot.I_c": "kg·m²", "robot.I_w": "kg·m²", "robot.I_m": "kg·m²",
    "robot.friction_right": "N·m·s/rad", "robot.friction_left": "N·m·s/rad",
    "faults.tau_max": "N·m",
    "faults.*.onset": "s", "faults.*.duration": "s", "faults.*.period": "s",
    "faults.*.level": "–", "faults.*.before": "–", "faults.*.offset": "–", "faults.*.amplitude": "–",
    "faults.*.fraction": "–", "faults.*.omega": "rad/s", "faults.*.phase": "rad", "faults.*.torque": "N·m",
    "disturbance.right": "N·m", "disturbance.left": "N·m", "disturbance.amplitude_right": "N·m",
    "disturbance.amplitude_left": "N·m", "disturbance.omega": "rad/s", "disturbance.phase_right": "rad",
    "disturbance.phase_left": "rad", "disturbance.std": "N·m", "disturbance.cutoff": "rad/s",
    "disturbance.terms": "–",
    "reference.radius": "m", "reference.amplitude": "m", "reference.omega": "rad/s", "reference.phase": "rad",
    "reference.center_x": "m", "reference.center_y": "m", "reference.x0": "m", "reference.y0": "m",
    "reference.vx": "m/s", "reference.vy": "m/s",
    "envelopes.k.k0": "m", "envelopes.k.k_inf": "m", "envelopes.k2.k0": "–", "envelopes.k2.k_inf": "–",
    "envelopes.k3.k0": "rad/s", "envelopes.k3.k_inf": "rad/s", "envelopes.k4.k0": "rad/s",
    "envelopes.k4.k_inf": "rad/s", "envelopes.*.mu": "1/s",
    "controller.lambda1": "–", "controller.lambda2": "–", "controller.lambda3": "–",
    "initial.x": "m", "initial.y": "m", "initial.theta": "rad", "initial.v1": "rad/s", "initial.v2": "rad/s",
    "solver.rtol": "–", "solver.atol": "–", "solver.output_dt": "s", "solver.max_steps": "–",
    "sampled.rate_hz": "Hz", "sampled.noise_x": "m", "sampled.noise_y": "m", "sampled.noise_theta": "rad",
    "sampled.noise_wheel": "rad/s", "sampled.encoder_cpr": "counts/rev", "sampled.u_max": "N·m",
    "sampled.u_rate_max": "N·m/s", "sampled.epsilon": "–", "sampled.max_step": "s",
}


@dataclass(frozen=True)
class KeyInfo:
    """One scenario key: ``key`` is its dotted TOML path (``faults.right.onset``); ``kind``
    the ``kind = "..."`` it belongs to (or "" for a plain section)."""

    section: str
    kind: str
    key: str
    type: str
    unit: str
    default: Any
    doc: str


def key_unit(key: str) -> str:
    """The unit of a dotted scenario key ("" when it has none, e.g. ``solver.method``)."""
    if key in UNITS:
        return UNITS[key]
    parts = key.split(".")
    for i in range(1, len(parts) - 1):
        pattern = ".".join(parts[:i] + ["*"] + parts[i + 1:])
        if pattern in UNITS:
            return UNITS[pattern]
    return ""


def key_label(key: str) -> str:
    """``faults.right.level (–)``: a key with its unit, for axes."""
    unit = key_unit(key)
    return f"{key} ({unit})" if unit else key


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if tp is bool:
        return "bool"
    if tp is int:
        return "int"
    if tp is float:
        return "float"
    if tp is str:
        return "string"
    return getattr(tp, "__name__", str(tp))


def _first_line(obj: Any) -> str:
    doc = (obj.__doc__ or "").strip()
    return " ".join(doc.split("\n\n")[0].split())


def _members(tp: Any) -> list[type] | None:
    """The classes of a discriminated union (``Annotated[A | B, Field(discriminator)]``)."""
    if typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if len(args) > 1 and all(dataclasses.is_dataclass(a) for a in args):
        return args
    return None


def _walk(cls: type, prefix: str, section: str, kind: str, default: Any, out: list[KeyInfo]) -> None:
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        if f.name.startswith("_") or (f.name == "kind" and kind):
            continue
        tp = hints[f.name]
        path = f"{prefix}{f.name}"
        value = getattr(default, f.name, dataclasses.MISSING) if default is not None else dataclasses.MISSING
        if value is dataclasses.MISSING:
            value = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING)
        members = _members(tp)
        optional = [a for a in typing.get_args(tp) if a is not type(None)]
        if members:
            for member in members:
                name = typing.get_args(typing.get_type_hints(member)["kind"])[0]
                sub_default = value if type(value) is member else None
                out.append(KeyInfo(path, name, f"{path}.kind", "string", "", name, _first_line(member)))
                _walk(member, f"{path}.", path, name, sub_default, out)
        elif dataclasses.is_dataclass(tp) or (len(optional) == 1 and dataclasses.is_dataclass(optional[0])
                                               and typing.get_origin(tp) in (typing.Union, getattr(
                                                   __import__("types"), "UnionType", None))):
            sub = tp if dataclasses.is_dataclass(tp) else optional[0]
            sub_default = value if dataclasses.is_dataclass(value) else None
            _walk(sub, f"{path}.", path, "", sub_default, out)
        else:
            shown = None if value is dataclasses.MISSING else value
            out.append(KeyInfo(section or "(top level)", kind, path, _type_name(tp), key_unit(path), shown,
                               _field_doc(cls, f.name)))


def _field_doc(cls: type, name: str) -> str:
    """The description of ``name`` in the class docstring (``name : text``), else ""."""
    doc = cls.__doc__ or ""
    for line in doc.splitlines():
        for piece in line.split("  "):
            piece = piece.strip()
            head, sep, text = piece.partition(" : ")
            if sep and name in [h.strip() for h in head.split(",")]:
                return text.strip()
    return ""


def scenario_keys() -> list[KeyInfo]:
    """Every key of the scenario format, walked from :class:`~wmr_ftc.scenario.Scenario`."""
    from .scenario import Scenario

    out: list[KeyInfo] = []
    _walk(Scenario, "", "", "", None, out)
    return out


def _fmt_default(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf" if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def scenario_keys_markdown() -> str:
    """The key table as Markdown: one table per section, kinds as sub-headings."""
    from . import scenario as scenario_module

    lines = ["<!-- generated by wmr_ftc.scenario_reference.scenario_keys_markdown(): do not edit -->", ""]
    by_section: dict[str, list[KeyInfo]] = {}
    for info in scenario_keys():
        by_section.setdefault(info.section, []).append(info)
    docs = {"robot": "RobotParams", "faults": "Faults", "envelopes": "Envelopes", "controller": "Controller",
            "initial": "InitialState", "solver": "Solver", "sampled": "SampledData"}
    for section, infos in by_section.items():
        title = "top level" if section == "(top level)" else f"[{section}]"
        lines += [f"### `{title}`" if section != "(top level)" else "### top level", ""]
        top = section.split(".")[0]
        cls = getattr(scenario_module, docs.get(top, ""), None)
        if cls is not None and "." not in section:
            lines += [_first_line(cls), ""]
        if section == "sampled":
            lines += ["Optional: without it the controller is the paper's continuous-time law on exact state.", ""]
        kinds = list(dict.fromkeys(i.kind for i in infos))
        for kind in kinds:
            rows = [i for i in infos if i.kind == kind]
            if kind:
                intro = next((i.doc for i in rows if i.key.endswith(".kind")), "")
                lines += [f'`kind = "{kind}"`: {intro}', ""]
                rows = [i for i in rows if not i.key.endswith(".kind")]
                if not rows:
                    lines += ["(no further keys)", ""]
                    continue
            lines += ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
            lines += [f"| `{i.key}` | {i.type} | {i.unit or ''} | `{_fmt_default(i.default)}` | "
                      f"{i.doc.replace('|', '/')} |" for i in rows]
            lines.append("")
    return "\n".join(lines)


__all__ = ["KeyInfo", "UNITS", "key_label", "key_unit", "scenario_keys", "scenario_keys_markdown"]
