"""Active fault-tolerant control with an adaptive estimate of the actuators' effectiveness, as a
user law with a state.

An actuator that keeps a fraction p_i in (0, 1] of its effectiveness (eq (2): tau_i = p_i u_i)
divides the loop gain of a wheel-speed loop by 1 / p_i. The adaptive FTC laws of the literature
(Tao, Chen & Joshi, *Adaptive Control of Systems with Actuator Failures*, Springer 2004, ch. 2–3;
for wheeled robots e.g. Pham, Nguyen & Bui, "An adaptive fault tolerant control for a wheeled
mobile robot under actuator fault and dead zone", ICSSE 2023) multiply the nominal command by an
estimate theta_hat_i of that inverse effectiveness, updated by a Lyapunov-based adaptive law and
kept in a known box by projection (Ioannou & Sun, *Robust Adaptive Control*, 1996, sec. 8.5),
with leakage (sigma-modification, Ioannou & Kokotovic 1983) so that the estimate comes back
when a fault recovers (the scenarios' intermittent and sinusoidal faults do). Here:

* outer loop: Kanayama's wheel-speed commands v_i_c (:func:`wmr_ftc.baselines.kanayama.wheel_speed_commands`);
* nominal command, the speed error s_i = v_i_c - v_i:  nu_i = k_v s_i;
* control:   u_i = theta_hat_i nu_i;
* adaptation (the law's state, one estimate per wheel, initially 1: no fault assumed):

      d theta_hat_i / dt = Proj_[1, theta_max]( gamma s_i nu_i - sigma (theta_hat_i - 1) ),

  where the projection stops the update at a bound it would cross (zero rate when
  theta_hat_i >= theta_max and the rate is > 0, or theta_hat_i <= 1 and the rate is < 0).

Why the update: for one wheel with the speed dynamics J v_dot = p u + w, the error
s = v_c - v and V = J s^2 / 2 + p (theta_hat - theta*)^2 / (2 gamma) with theta* = 1 / p give,
without leakage and inside the box, V_dot = -k_v s^2 + s (J v_c_dot - w): the estimate grows
while the error persists and restores the loop gain k_v that the fault took. The real plant's
wheels are coupled through the inverse mass matrix (eq (1)), which the law does not use (no
model, like the paper's). theta_hat is an estimate of the gain the loop needs, not a
consistent estimate of 1 / p_i (that would need persistent excitation); it is recorded in
every result (``result["theta_hat1"]``).

The law knows nothing of the PPC envelopes: it is a whole controller (``structure="whole"``),
judged on the performance spec e < k (6) alone.

Gains (defaults): Kanayama's k_x = 1 1/s, k_y = 4 1/m^2, k_theta = 4 1/m; k_v = 5 N·m·s/rad
(as the Kanayama baseline, so that the two differ only by the adaptation); gamma = 0.05
1/(N·m·s) (theta_hat grows by gamma k_v s^2 per second: 0.25 per second at a 1 rad/s speed
error; measured on the paper scenario, gamma = 1 drives an estimate to theta_max within the
start-up's ~10 rad/s speed error and the peak |u| to 428 N·m, against 114 at 0.05 and 83 for
Kanayama's fixed loop);
sigma = 0.1 1/s (a recovered fault's estimate decays with a 10 s time constant); theta_max =
10 (faults down to p = 0.1, the scenarios' smallest default level is 0.2).
"""

from __future__ import annotations

from .._jit import jit
from ..user_laws import control_law
from .kanayama import wheel_speed_commands

THETA_MIN = 1.0  # the lower bound of the projection: no actuator delivers more than it is asked


@jit
def projected_rate(theta_hat: float, rate: float, theta_max: float) -> float:
    """The projection of an update ``rate`` onto the box [THETA_MIN, theta_max] at
    ``theta_hat``: zero where it would push the estimate out of the box, else ``rate``."""
    if theta_hat >= theta_max and rate > 0.0:
        return 0.0
    if theta_hat <= THETA_MIN and rate < 0.0:
        return 0.0
    return rate


@control_law(gains={"k_x": 1.0, "k_y": 4.0, "k_theta": 4.0, "k_v": 5.0, "gamma": 0.05, "sigma": 0.1,
                    "theta_max": 10.0},
             structure="whole", states={"theta_hat1": 1.0, "theta_hat2": 1.0}, units={"theta_hat1": "1",
                                                                                     "theta_hat2": "1"})
def adaptive_ftc(t, state, ref, env, ppc, robot, gains, xi):
    """(u1, u2, d theta_hat1/dt, d theta_hat2/dt): Kanayama's commands, a P speed loop scaled by
    the adaptive inverse-effectiveness estimates, and their projected update (module notes)."""
    k_v, gamma, sigma, theta_max = gains[3], gains[4], gains[5], gains[6]
    v1_c, v2_c = wheel_speed_commands(state, ref, robot, gains[0], gains[1], gains[2])
    s1 = v1_c - state[3]
    s2 = v2_c - state[4]
    nu1 = k_v * s1
    nu2 = k_v * s2
    rate1 = projected_rate(xi[0], gamma * s1 * nu1 - sigma * (xi[0] - THETA_MIN), theta_max)
    rate2 = projected_rate(xi[1], gamma * s2 * nu2 - sigma * (xi[1] - THETA_MIN), theta_max)
    return xi[0] * nu1, xi[1] * nu2, rate1, rate2
