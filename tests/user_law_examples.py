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


# ---------------------------------------------------------------------------- laws with a state
@control_law(gains={"lambda3": 10.0}, states={"clock": 0.5, "area": 0.0}, units={"clock": "s", "area": "m s"})
def clocked_mixed(t, state, ref, env, ppc, robot, gains, xi):
    """The paper's law (23) with two states it does not use: a clock (d/dt = 1) and the
    integral of the position error e (d/dt = e): analytic values to check every engine."""
    gain = gains[0] * math.sqrt(ppc[11] ** 2 + ppc[12] ** 2)
    return gain * ppc[13] * ppc[11], gain * ppc[14] * ppc[12], 1.0, ppc[2]


@control_law(gains={"lambda3": 10.0})
def mixed_memoryless(t, state, ref, env, ppc, robot, gains):
    """clocked_mixed without its states: the same arithmetic for u (benchmarks/law_state.py)."""
    gain = gains[0] * math.sqrt(ppc[11] ** 2 + ppc[12] ** 2)
    return gain * ppc[13] * ppc[11], gain * ppc[14] * ppc[12]


@control_law(states={"a": 0.0, "b": 0.0}, units={"a": "1", "b": "1"})
def one_rate_for_two_states(t, state, ref, env, ppc, robot, gains, xi):
    """Declares two states and returns one rate: refused."""
    return 0.0, 0.0, 1.0


@control_law(states={"blow": 0.0}, units={"blow": "1"})
def nan_rate_at_start(t, state, ref, env, ppc, robot, gains, xi):
    """A state derivative that is NaN at t = 0: refused."""
    return 0.0, 0.0, math.nan


@control_law(gains={"lambda3": 10.0}, states={"fuse": 0.0}, units={"fuse": "1"})
def state_fails_at_50ms(t, state, ref, env, ppc, robot, gains, xi):
    """The paper's law (23) with a state whose derivative sqrt(0.05 - t) is NaN after t = 0.05 s:
    the run ends there with integration_failure naming the state."""
    gain = gains[0] * math.sqrt(ppc[11] ** 2 + ppc[12] ** 2)
    return gain * ppc[13] * ppc[11], gain * ppc[14] * ppc[12], math.sqrt(0.05 - t)


# ---------------------------------------------------------------------------- policies (observation -> action)
from wmr_ftc.user_laws import policy  # noqa: E402


def _rt_policy():
    """The paper's law through RealTimeController on the observation: a policy that must give the
    sampled engine's own run with the built-in law, sample for sample."""
    import wmr_ftc
    ctrl = {"c": None}

    def act(obs):
        if ctrl["c"] is None or obs[0] == 0.0:
            ctrl["c"] = wmr_ftc.RealTimeController(wmr_ftc.paper_scenario())
        return ctrl["c"].step(obs[0], obs[1:4], obs[4:6])
    return act


paper_law_policy = policy(_rt_policy())


@policy
def zero_policy(obs):
    """Commands nothing."""
    return (0.0, 0.0)


@policy
def nan_after_100ms(obs):
    """A policy whose action turns NaN at t >= 0.1 s."""
    return (math.nan, 0.0) if obs[0] >= 0.1 else (0.0, 0.0)


@policy(factory=True)
def gain_policy(path):
    """A factory: a proportional heading-free policy whose gain is read from a JSON file."""
    import json
    gain = json.loads(open(path).read())["gain"]

    def act(obs):
        return (gain * (obs[6] - obs[1]), gain * (obs[7] - obs[2]))
    return act


@policy
def time_as_command(obs):
    """Commands (t, -t), N·m: the held command shows which sample's command is applied."""
    return (obs[0], -obs[0])


@policy
def raises_after_100ms(obs):
    """A policy that raises at t >= 0.1 s."""
    if obs[0] >= 0.1:
        raise RuntimeError("no model for this state")
    return (0.0, 0.0)
