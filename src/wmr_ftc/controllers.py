"""The controller variants: one structure (8)–(22), three final laws, gains as data.

``mixed_gain``     u = lambda3 ||phi|| rho phi            eq (23), the paper's law
``variable_gain``  u = lambda3 ||rho phi|| rho phi        eq (24) of [21], sign corrected:
                   in this paper z_i = command - v (eqs 16-17), so u must grow with phi,
                   as in (23); the printed minus belongs to [21]'s z = v - command.
``fixed_gain``     u = lambda3 rho phi                    conventional decoupled PPC
``variable_gain_printed``  eq (24) exactly as printed (minus sign), kept to show that it
                   drives the errors out of their envelopes.

A user-defined final law is named by its import path, ``law = "package.module:function"``
(or a name given by :func:`wmr_ftc.user_laws.register_law`), with its own parameters in
``gains``; see :mod:`wmr_ftc.user_laws`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from . import laws, user_laws
from ._validate import positive
from .errors import did_you_mean, field_error

LAWS: dict[str, int] = dict(laws.BUILTIN_LAWS)
COMPARED = ("mixed_gain", "variable_gain", "fixed_gain")

LawName = Literal["mixed_gain", "variable_gain", "fixed_gain", "variable_gain_printed"]


@dataclass(frozen=True)
class Controller:
    """A control law by name and its gains (Section 5: lambda1 = lambda2 = 5, lambda3 = 10).

    ``law`` is a built-in law (:data:`LAWS`) or a user law (``"package.module:function"``
    or a registered name, :mod:`wmr_ftc.user_laws`); ``gains`` are a user law's own
    parameters (a table name -> value, or a list in its declared order; None for a built-in
    law). lambda1 and lambda2 shape the PPC signals (14), (15) a user law also receives.
    ``policy_file`` is the file a policy factory builds its policy from
    (:func:`wmr_ftc.user_laws.policy`). ``initial_state`` overrides, by name, the initial values of a user law's own state (None:
    the values it declares; see "A law with a state" in :mod:`wmr_ftc.user_laws`).
    """

    law: str = "mixed_gain"
    lambda1: float = 5.0
    lambda2: float = 5.0
    lambda3: float = 10.0
    gains: dict[str, float] | list[float] | None = None
    initial_state: dict[str, float] | None = None
    policy_file: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.law, str):
            raise field_error("controller.law", f"one of {sorted(LAWS)} or \"package.module:function\"", self.law)
        if self.law not in LAWS and not user_laws.is_user_law(self.law):
            raise field_error("controller.law", f"one of {sorted(LAWS)} or a user law \"package.module:function\"",
                              self.law, hint=did_you_mean(self.law, [*LAWS, *user_laws.registered()]))
        for name in ("lambda1", "lambda2", "lambda3"):
            positive(f"controller.{name}", getattr(self, name))
        if self.policy_file is not None and not isinstance(self.policy_file, str):
            raise field_error("controller.policy_file", "a path (a string)", self.policy_file)
        if self.law in LAWS:
            if self.policy_file is not None:
                raise field_error("controller.policy_file", f"no policy file for the built-in law {self.law}",
                                  self.policy_file)
            if self.initial_state is not None:
                raise field_error("controller.initial_state", f"no initial state for the built-in law {self.law} "
                                  "(it has no state of its own)", self.initial_state)
            if self.gains is not None:
                raise field_error("controller.gains", f"no gains for the built-in law {self.law} (its gains are "
                                  "lambda1, lambda2, lambda3)", self.gains)
        else:
            user_laws.validate(self)  # resolves, validates the gains and compiles (a policy: loads it)

    def __hash__(self) -> int:
        gains: Any = self.gains
        frozen = tuple(sorted(gains.items())) if isinstance(gains, dict) else (tuple(gains) if gains else gains)
        xi0 = tuple(sorted(self.initial_state.items())) if self.initial_state else None
        return hash((self.law, self.lambda1, self.lambda2, self.lambda3, frozen, xi0, self.policy_file))

    @property
    def structure(self) -> str:
        """What the law is judged on (:data:`wmr_ftc.user_laws.STRUCTURES`): ``"ppc"`` for the
        built-in laws and a user law's declared default, ``"whole"`` for a whole controller."""
        return user_laws.structure_of(self.law)

    @property
    def code(self) -> int:
        """The law's code in the parameter vector: a built-in law's, ``LAW_WHOLE_CONTROLLER`` for
        a whole controller, else mixed_gain's (unused: the engines call the user law)."""
        if self.law not in LAWS and self.structure == "whole":
            return laws.LAW_WHOLE_CONTROLLER
        return LAWS.get(self.law, laws.LAW_MIXED_GAIN)


def get_controller(name_or_instance: "str | Controller", **gains: float) -> Controller:
    """Registry lookup by name, or pass an instance through."""
    if isinstance(name_or_instance, Controller):
        if gains:
            raise TypeError("gains given together with a Controller instance: use dataclasses.replace")
        return name_or_instance
    if name_or_instance not in LAWS and not user_laws.is_user_law(name_or_instance):
        raise field_error("controller", f"one of {sorted(LAWS)} or a user law \"package.module:function\"",
                          name_or_instance, hint=did_you_mean(name_or_instance, LAWS))
    return Controller(law=name_or_instance, **gains)  # type: ignore[arg-type]
