"""Control laws for tests/test_user_laws.py (importable as ``user_law_examples`` from tests/)."""

import math
import types

from wmr_ftc.baselines.kanayama import kanayama
from wmr_ftc.user_laws import control_law


@control_law(gains={"lambda3": 10.0})
def mixed_copy(t, state, ref, env, ppc, robot, gains):
    """Eq (23) written again from the PPC signals: u_i = lambda3 ||(phi3, phi4)|| rho_i phi_i."""
    phi3 = ppc[11]
    phi4 = ppc[12]
    gain = gains[0] * math.sqrt(phi3 * phi3 + phi4 * phi4)
    return gain * ppc[13] * phi3, gain * ppc[14] * phi4


@control_law()
def nan_law(t, state, ref, env, ppc, robot, gains):
    """Never finite."""
    return math.nan, 0.0


@control_law(gains={"t_fail": 1.0})
def late_nan_law(t, state, ref, env, ppc, robot, gains):
    """Eq (23) until t_fail, then an infinite command."""
    if t > gains[0]:
        return math.inf, 0.0
    phi3 = ppc[11]
    phi4 = ppc[12]
    gain = 10.0 * math.sqrt(phi3 * phi3 + phi4 * phi4)
    return gain * ppc[13] * phi3, gain * ppc[14] * phi4


def not_compilable(t, state, ref, env, ppc, robot, gains):
    """Uses a Python object numba cannot type."""
    return {"u1": 1.0}, 0.0


def untypable(t, state, ref, env, ppc, robot, gains):
    """Calls a Python object numba cannot type."""
    return float(len(set([object()]))), 0.0


def returns_one_value(t, state, ref, env, ppc, robot, gains):
    """The wrong output: one number, not (u1, u2)."""
    return 1.0


NOT_A_FUNCTION = 3.0


@control_law(gains={"lambda3": 10.0}, structure="whole")
def mixed_whole(t, state, ref, env, ppc, robot, gains):
    """mixed_copy declared a whole controller: the same u, judged on e < k alone."""
    phi3 = ppc[11]
    phi4 = ppc[12]
    gain = gains[0] * math.sqrt(phi3 * phi3 + phi4 * phi4)
    return gain * ppc[13] * phi3, gain * ppc[14] * phi4


# Kanayama's law (the same code) declared a final law on the PPC structure, the default: judged on
# z2, z3, z4 too
kanayama_ppc = control_law(gains={"k_x": 1.0, "k_y": 4.0, "k_theta": 4.0, "k_v": 5.0})(
    types.FunctionType(kanayama.__code__, kanayama.__globals__, "kanayama_ppc"))


@control_law(gains={"k_p": 8.0, "k_d": 0.01})
def pd_ppc(t, state, ref, env, ppc, robot, gains):
    """A proportional law on the PPC signals with a wheel-speed damping term (the issue-29
    replay case): u_i = k_p rho_i phi_i - k_d v_i."""
    return gains[0] * ppc[13] * ppc[11] - gains[1] * state[3], gains[0] * ppc[14] * ppc[12] - gains[1] * state[4]
