"""External disturbance torques tau_d(t) per wheel; the plant's D(t) of eq (1) is M^-1 tau_d.

All models encode into the same block (a constant plus up to ``laws.N_DIST_TERMS``
sinusoids per wheel) evaluated by :func:`wmr_ftc.laws.disturbance_torque`. Randomness
(band-limited noise) comes only from the ``seed`` field, so a scenario replays exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Union

import numpy as np

from . import laws
from ._validate import finite, integer, non_negative, positive
from .errors import field_error


def _block(constant: tuple[float, float], terms: list[list[tuple[float, float, float]]]) -> np.ndarray:
    block = np.zeros(laws.DIST_SIZE)
    block[0:2] = constant
    offset = laws.DIST_TERMS0 - laws.DIST0
    for wheel in range(2):
        block[laws.DIST_ACTIVE0 - laws.DIST0 + wheel] = len(terms[wheel])
        for n, (amp, omega, phase) in enumerate(terms[wheel]):
            j = offset + wheel * laws.N_DIST_TERMS * 3 + 3 * n
            block[j: j + 3] = (amp, omega, phase)
    return block


@dataclass(frozen=True)
class NoDisturbance:
    """tau_d = 0 (the paper's Section 5 states none)."""

    kind: Literal["none"] = "none"

    def encode(self) -> np.ndarray:
        return _block((0.0, 0.0), [[], []])


@dataclass(frozen=True)
class ConstantDisturbance:
    """tau_d = (right, left), N·m."""

    right: float = 0.0
    left: float = 0.0
    kind: Literal["constant"] = "constant"

    def __post_init__(self) -> None:
        finite("disturbance.right", self.right)
        finite("disturbance.left", self.left)

    def encode(self) -> np.ndarray:
        return _block((self.right, self.left), [[], []])


@dataclass(frozen=True)
class SinusoidDisturbance:
    """tau_d,i = amplitude_i sin(omega t + phase_i), N·m."""

    amplitude_right: float = 0.0
    amplitude_left: float = 0.0
    omega: float = 1.0
    phase_right: float = 0.0
    phase_left: float = 0.0
    kind: Literal["sinusoid"] = "sinusoid"

    def __post_init__(self) -> None:
        for name in ("amplitude_right", "amplitude_left", "omega", "phase_right", "phase_left"):
            finite(f"disturbance.{name}", getattr(self, name))

    def encode(self) -> np.ndarray:
        return _block((0.0, 0.0), [[(self.amplitude_right, self.omega, self.phase_right)],
                                   [(self.amplitude_left, self.omega, self.phase_left)]])


@dataclass(frozen=True)
class BandLimitedNoise:
    """Seeded band-limited noise: a sum of ``terms`` sinusoids with frequencies uniform in
    (0, cutoff] rad/s and random phases, scaled to the standard deviation ``std`` N·m
    per wheel. Smooth (so integrable at tight tolerance) and bounded by std·sqrt(2·terms).
    """

    std: float = 0.0
    cutoff: float = 10.0
    terms: int = 16
    seed: int = 0
    kind: Literal["noise"] = "noise"

    def __post_init__(self) -> None:
        non_negative("disturbance.std", self.std)
        positive("disturbance.cutoff", self.cutoff)
        if integer("disturbance.terms", self.terms, 1) > laws.N_DIST_TERMS:
            raise field_error("disturbance.terms", f"an integer in [1, {laws.N_DIST_TERMS}]", self.terms)
        integer("disturbance.seed", self.seed, 0)

    def encode(self) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        # each term of amplitude a has variance a^2 / 2; equal amplitudes give total std.
        amp = self.std * np.sqrt(2.0 / self.terms)
        terms = []
        for _ in range(2):
            omegas = rng.uniform(0.0, self.cutoff, self.terms)
            phases = rng.uniform(0.0, 2.0 * np.pi, self.terms)
            terms.append([(amp, float(w), float(p)) for w, p in zip(omegas, phases)])
        return _block((0.0, 0.0), terms)


Disturbance = Union[NoDisturbance, ConstantDisturbance, SinusoidDisturbance, BandLimitedNoise]
