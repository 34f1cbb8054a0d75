"""Named scenario presets and the TOML scenario format.

A scenario file mirrors :class:`~wmr_ftc.scenario.Scenario` section by section
(``wmr-ftc scenario show paper`` prints a complete one). Files are data, parsed with
``tomllib`` and validated with pydantic in strict mode: an unknown key, a wrong type or
a physically impossible value is a :class:`~wmr_ftc.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import tomli_w
from pydantic import ConfigDict, TypeAdapter, ValidationError

from ._io import elide, parse_toml, read_input_text
from . import controllers, disturbances, envelopes, faults, plant, references, scenario, scenario_keys
from .controllers import Controller
from .errors import ConfigError, closest
from .faults import paper_faults
from .scenario import Faults, InitialState, Scenario, Solver

_STRICT = ConfigDict(extra="forbid", strict=True)


def _configure_strict() -> None:
    """Make every scenario dataclass reject unknown keys and type coercion."""
    modules = (controllers, disturbances, envelopes, faults, plant, references, scenario)
    for module in modules:
        for obj in vars(module).values():
            if dataclasses.is_dataclass(obj) and isinstance(obj, type) and obj.__module__ == module.__name__:
                obj.__pydantic_config__ = _STRICT  # type: ignore[attr-defined]


_configure_strict()


def paper_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """Section 5 of Zhang & Chai: a circle, faults on both wheels from 20 s and 40 s.

    Circle of radius 5 at 0.1 rad/s, faults h1 (t >= 20 s) and h2 (t >= 40 s), k = 0.98 e^-0.3t + 0.02, k2 = 0.8 e^-0.3t + 0.1, k3 = k4 = 9.5 e^-0.3t + 0.5,
    lambda1 = lambda2 = 5, lambda3 = 10, x(0) = (4.1355, 3.9355, 0.7584, 0, 0).
    """
    ctrl = controllers.get_controller(controller)
    right, left = paper_faults()
    return Scenario(name="paper", horizon=horizon, faults=Faults(right=right, left=left),
                    controller=ctrl, initial=InitialState(), solver=Solver())


def figure_eight_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """A harder check: a figure-eight, a ramp fault on the right wheel, a sinusoidal disturbance."""
    ctrl = controllers.get_controller(controller)
    return Scenario(
        name="figure-eight", horizon=horizon,
        faults=Faults(right=faults.Ramp(onset=15.0, duration=10.0, level=0.35),
                      left=faults.Step(onset=35.0, level=0.5)),
        disturbance=disturbances.SinusoidDisturbance(amplitude_right=0.2, amplitude_left=-0.15, omega=0.7),
        reference=references.FigureEight(amplitude=5.0, omega=0.1, center_x=0.0, center_y=0.0),
        initial=InitialState(x=0.3, y=-0.4, theta=2.0), controller=ctrl)


def not_strongly_controllable_scenario(controller: str | Controller = "mixed_gain", horizon: float = 60.0) -> Scenario:
    """Faults that take the robot out of strong controllability (BP + (BP)^T indefinite, Remark 1).

    See :func:`wmr_ftc.stress.not_strongly_controllable`."""
    from .stress import not_strongly_controllable

    return not_strongly_controllable(controller, horizon=horizon)


PRESETS: dict[str, Callable[..., Scenario]] = {
    "paper": paper_scenario,
    "figure-eight": figure_eight_scenario,
    "not-strongly-controllable": not_strongly_controllable_scenario,
}


def get_preset(name: str, **kwargs: Any) -> Scenario:
    """A preset scenario by name (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ConfigError(f"`scenario`: expected one of {sorted(PRESETS)}, got {name!r}{closest(name, PRESETS)}")
    return PRESETS[name](**kwargs)


@lru_cache(maxsize=1)
def _adapter() -> TypeAdapter:
    return TypeAdapter(Scenario)


# the discriminator tags pydantic inserts in a location (e.g. faults.right.sinusoid.offset)
_KIND_TAGS = {*scenario_keys.FAULT_KINDS, *scenario_keys.DISTURBANCE_KINDS, *scenario_keys.REFERENCE_KINDS}


def _location(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for i, p in enumerate(loc) if not (i > 0 and str(p) in _KIND_TAGS)]
    return ".".join(parts)


def _unknown_key(loc: tuple[Any, ...]) -> str:
    """The unknown-key message: the keys accepted at that place for that kind, the closest one."""
    parts = [str(p) for p in loc]
    key, section = parts[-1], parts[:-1]
    kind = section.pop() if len(section) > 1 and section[-1] in _KIND_TAGS else None
    where = ".".join(section + [key])
    accepted = scenario_keys.accepted_keys(tuple(section), kind)
    if not accepted:
        return f"`{where}`: unknown key (remove it or check its spelling)"
    place = f"`[{'.'.join(section)}]`" if section else "the top level"
    of_kind = f" with kind = {kind!r}" if kind else ""
    return (f"`{where}`: unknown key; {place}{of_kind} accepts {', '.join(accepted)}"
            f"{closest(key, accepted)}")


def _describe(error: dict[str, Any]) -> str:
    loc = error.get("loc", ())
    where = _location(loc) or "scenario"
    kind = error.get("type", "")
    received = error.get("input")
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        return _unknown_key(loc)
    if kind == "value_error":
        inner = error.get("ctx", {}).get("error")
        text = str(inner) if inner is not None else error.get("msg", "")
        # messages of the leaf classes name the bare field; give it its full location
        match = re.match(r"`([A-Za-z_0-9]+)`(.*)", text, re.S)
        if match and where != "scenario":
            return f"`{where}.{match.group(1)}`{match.group(2)}"
        return text
    if kind == "union_tag_invalid":
        expected = error.get("ctx", {}).get("expected_tags", "")
        tag = error.get("ctx", {}).get("tag")
        choices = [c.strip(" '") for c in str(expected).split(",")]
        return f"`{where}.kind`: expected one of {expected}, got {tag!r}{closest(tag, choices)}"
    if kind == "literal_error":
        choices = re.findall(r"'([^']*)'", str(error.get("ctx", {}).get("expected", "")))
        return f"`{where}`: {error.get('msg', 'invalid value').lower()}, got {received!r}{closest(received, choices)}"
    if kind == "union_tag_not_found":
        return f"`{where}.kind`: missing (every `{where}` section needs `kind = ...`)"
    return f"`{where}`: {error.get('msg', 'invalid value').lower()}, got {elide(repr(received))}"


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a parsed TOML document (a plain dict) into a :class:`Scenario`."""
    if not isinstance(data, dict):
        raise ConfigError(f"`scenario`: expected a table of sections, got {type(data).__name__}")
    try:
        # JSON mode: strict types (no "1.0" -> 1.0 coercion) while nested tables stay plain dicts
        return _adapter().validate_json(json.dumps(data, allow_nan=True))
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        # an infeasible initial state is raised by Scenario itself; keep its type
        for err in errors:
            inner = err.get("ctx", {}).get("error")
            if isinstance(inner, ConfigError) and err.get("loc") == ():
                raise inner from None
        raise ConfigError("; ".join(_describe(e) for e in errors[:5])) from None


def scenario_from_toml(text: str, *, source: str = "<string>") -> Scenario:
    """Parse and validate a TOML scenario document."""
    return scenario_from_dict(parse_toml(text, source))


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario TOML file, or a preset by name (``"paper"``)."""
    path_str = str(path)
    if path_str in PRESETS and not Path(path_str).exists():
        return get_preset(path_str)
    text = read_input_text(path, "scenario file")
    return scenario_from_toml(text, source=path_str)


def scenario_to_dict(scn: Scenario) -> dict[str, Any]:
    """The scenario as plain data (the TOML layout); absent optional sections are left out."""
    return _adapter().dump_python(scn, mode="python", exclude_none=True)


def scenario_to_toml(scn: Scenario, *, comments: bool = False) -> str:
    """The scenario as a complete TOML document (round-trips through :func:`scenario_from_toml`);
    with ``comments``, ``kind`` first in each table and the kinds and units in comments."""
    data = scenario_to_dict(scn)
    return scenario_keys.commented_toml(data) if comments else tomli_w.dumps(data)
