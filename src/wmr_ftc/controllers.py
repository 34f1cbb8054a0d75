"""The controller variants: one structure (8)–(22), three final laws, gains as data.

``mixed_gain``     u = lambda3 ||phi|| rho phi            eq (23), the paper's law
``variable_gain``  u = lambda3 ||rho phi|| rho phi        eq (24) of [21], sign corrected:
                   in this paper z_i = command - v (eqs 16-17), so u must grow with phi,
                   as in (23); the printed minus belongs to [21]'s z = v - command.
``fixed_gain``     u = lambda3 rho phi                    conventional decoupled PPC
``variable_gain_printed``  eq (24) exactly as printed (minus sign), kept to show that it
                   drives the errors out of their envelopes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from . import laws
from ._validate import positive
from .errors import did_you_mean, field_error

LAWS: dict[str, int] = {
    "mixed_gain": laws.LAW_MIXED_GAIN,
    "variable_gain": laws.LAW_VARIABLE_GAIN,
    "fixed_gain": laws.LAW_FIXED_GAIN,
    "variable_gain_printed": laws.LAW_VARIABLE_GAIN_PRINTED,
}
COMPARED = ("mixed_gain", "variable_gain", "fixed_gain")

LawName = Literal["mixed_gain", "variable_gain", "fixed_gain", "variable_gain_printed"]


@dataclass(frozen=True)
class Controller:
    """A control law by name and its gains (Section 5: lambda1 = lambda2 = 5, lambda3 = 10)."""

    law: LawName = "mixed_gain"
    lambda1: float = 5.0
    lambda2: float = 5.0
    lambda3: float = 10.0

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise field_error("controller.law", f"one of {sorted(LAWS)}", self.law, hint=did_you_mean(self.law, LAWS))
        for name in ("lambda1", "lambda2", "lambda3"):
            positive(f"controller.{name}", getattr(self, name))

    @property
    def code(self) -> int:
        return LAWS[self.law]


def get_controller(name_or_instance: "str | Controller", **gains: float) -> Controller:
    """Registry lookup by name, or pass an instance through."""
    if isinstance(name_or_instance, Controller):
        if gains:
            raise TypeError("gains given together with a Controller instance: use dataclasses.replace")
        return name_or_instance
    if name_or_instance not in LAWS:
        raise field_error("controller", f"one of {sorted(LAWS)}", name_or_instance,
                          hint=did_you_mean(name_or_instance, LAWS))
    return Controller(law=name_or_instance, **gains)  # type: ignore[arg-type]
