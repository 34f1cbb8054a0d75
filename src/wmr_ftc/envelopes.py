"""Performance functions (6), (11), (18) and the feasibility conditions (7), (12), (19)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import laws
from ._validate import finite, positive
from .errors import ConfigError


@dataclass(frozen=True)
class Envelope:
    """k(t) = (k0 - k_inf) exp(-mu t) + k_inf, with k0 > k_inf > 0 and mu > 0."""

    k0: float
    k_inf: float
    mu: float

    def validate(self, name: str) -> None:
        positive(f"envelopes.{name}.k_inf", self.k_inf)
        positive(f"envelopes.{name}.mu", self.mu)
        finite(f"envelopes.{name}.k0", self.k0)
        if not self.k0 > self.k_inf:
            raise ConfigError(f"`envelopes.{name}.k0`: expected k0 > k_inf = {self.k_inf}, got {self.k0!r} "
                              f"(eq ({_EQUATION[name]}) needs a shrinking envelope)")

    def __call__(self, t: float) -> tuple[float, float]:
        """(k(t), k_dot(t))."""
        return laws.envelope(self.k0, self.k_inf, self.mu, float(t))

    def encode(self) -> np.ndarray:
        return np.array([self.k0, self.k_inf, self.mu])


_EQUATION = {"k": "6", "k2": "11", "k3": "18", "k4": "18"}


@dataclass(frozen=True)
class Envelopes:
    """The four performance functions of the controller; defaults are Section 5's."""

    k: Envelope = Envelope(1.0, 0.02, 0.3)
    k2: Envelope = Envelope(0.9, 0.1, 0.3)
    k3: Envelope = Envelope(10.0, 0.5, 0.3)
    k4: Envelope = Envelope(10.0, 0.5, 0.3)

    def __post_init__(self) -> None:
        for name in ("k", "k2", "k3", "k4"):
            getattr(self, name).validate(name)
        if not self.k2.k0 < 1.0:
            raise ConfigError(f"`envelopes.k2.k0`: expected k2(0) < 1, got {self.k2.k0!r} (condition (12))")

    def encode(self) -> np.ndarray:
        return np.concatenate([self.k.encode(), self.k2.encode(), self.k3.encode(), self.k4.encode()])
