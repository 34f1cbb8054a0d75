"""A real-time controller object: the paper's law, one sample at a time, on a robot.

``RealTimeController(scenario).step(t, pose, wheel_speeds) -> (u_right, u_left)`` evaluates
the same :func:`wmr_ftc.laws.control_law` as the engines (through
:func:`clamped_control_law`), inside ONE numba-compiled kernel that reads and
writes preallocated arrays only: ``step`` allocates no array; the only objects created
per call are the returned tuple of two Python floats.

What it returns, and what a robot sends
---------------------------------------
``step`` returns the **designed input u** of eqs (23)/(24) (N·m, right wheel first), after
the safety policy below. On a robot the actuator faults P(t) of eq (2) are unknown (that
is the point of the paper's controller), so u *is* the command: send it to the motor
drivers as the effort/torque set-point of each wheel; the faulty actuators then deliver
tau = P(t) u themselves. (In simulation the plant applies P(t); see
:mod:`wmr_ftc.engines.sampled`.)

Safety policy (:class:`SafetyPolicy`)
-------------------------------------
The barrier functions are logarithms that are undefined on and past an envelope. A real
measurement is noisy, so ``step`` never evaluates them there and never raises nor returns
NaN/inf for any measurement value:

* **non-finite measurement** (NaN or ±inf in t, x, y, theta, v1 or v2; or a pose/speed
  argument that is not 3/2 numbers): ``on_nonfinite="last_good"`` (default) replaces each
  bad component by its last finite value (at reset: the scenario's initial state, or the
  pose given to :meth:`RealTimeController.reset`); ``"hold"`` returns the previous output
  unchanged. Flag :data:`FLAG_NONFINITE` (:data:`FLAG_MALFORMED` for a malformed argument).
* **out-of-envelope measurement** (a normalised error |z_i| / k_i > 1 - epsilon):
  ``on_envelope="clamp"`` (default) projects the measurement onto the shrunk envelope
  (:func:`clamped_control_law`: e, z2, z3, z4 clamped at (1 - epsilon) k_i)
  and evaluates the law there; ``"hold"`` returns the previous output. Flags
  :data:`FLAG_CLAMP_E`, :data:`FLAG_CLAMP_Z2`, :data:`FLAG_CLAMP_Z3`, :data:`FLAG_CLAMP_Z4`.
  Near an envelope the law's gains grow like 1/epsilon: pair a small epsilon with
  ``u_max``.
* **out-of-range measurement** (finite but absurd: a time t - t0 outside [0, ``max_time``],
  or |x|, |y| (m), |theta| (rad), |v1|, |v2| (rad/s) above ``max_abs_state``): treated as a
  non-finite component (replaced by its last good value, or ``"hold"``); flag
  :data:`FLAG_OUT_OF_RANGE`. Without it, t = 1e30 gives a torque of ~4e4 N·m unflagged.
* **anything else** (an argument whose iteration raises, a string, a boolean, which is
  refused as a number): ``step`` and ``step_arrays`` never raise; the measurement is
  treated as malformed (flag :data:`FLAG_MALFORMED`) and, should even that fail, the
  previous output is returned with :data:`FLAG_BAD_OUTPUT`.
* **torque limit**: each |u_i| is clipped at ``u_max`` (N·m, default inf); flag
  :data:`FLAG_LIMITED`.
* a computed output that is still not finite (it cannot happen with finite inputs, but the
  guard is there) is replaced by the previous output; flag :data:`FLAG_BAD_OUTPUT`.

Every event is counted; :attr:`RealTimeController.diagnostics` returns the last signals,
the raw margins of the measurement, this step's flags and the counters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import laws
from ._jit import jit
from ._validate import in_range, limit, positive
from .controllers import Controller
from .errors import ConfigError, field_error
from .presets import paper_scenario
from .scenario import Scenario
from .user_laws import initial_law_state, law_slot, law_state_names

DEFAULT_EPSILON = 0.01

ON_ENVELOPE = {"clamp": 0, "hold": 1}
ON_NONFINITE = {"last_good": 0, "hold": 1}

# which normalised error clamped_control_law clamped (bits of its mask)
CLAMP_E, CLAMP_Z2, CLAMP_Z3, CLAMP_Z4 = 1, 2, 4, 8
# flags of one step (bit mask); the first four are CLAMP_*
FLAG_CLAMP_E = CLAMP_E
FLAG_CLAMP_Z2 = CLAMP_Z2
FLAG_CLAMP_Z3 = CLAMP_Z3
FLAG_CLAMP_Z4 = CLAMP_Z4
FLAG_NONFINITE = 16
FLAG_LIMITED = 32
FLAG_HELD = 64
FLAG_BAD_OUTPUT = 128
FLAG_MALFORMED = 256
FLAG_OUT_OF_RANGE = 512
FLAG_NAMES = {FLAG_CLAMP_E: "clamp_e", FLAG_CLAMP_Z2: "clamp_z2", FLAG_CLAMP_Z3: "clamp_z3",
              FLAG_CLAMP_Z4: "clamp_z4", FLAG_NONFINITE: "nonfinite", FLAG_LIMITED: "limited",
              FLAG_HELD: "held", FLAG_BAD_OUTPUT: "bad_output", FLAG_MALFORMED: "malformed",
              FLAG_OUT_OF_RANGE: "out_of_range"}
# plausibility of a measurement (SafetyPolicy defaults)
DEFAULT_MAX_TIME = 1e7          # s since reset (116 days)
DEFAULT_MAX_ABS_STATE = 1e6     # m, rad, rad/s: beyond it a pose or speed is a sensor fault
_CLAMP_ANY = FLAG_CLAMP_E | FLAG_CLAMP_Z2 | FLAG_CLAMP_Z3 | FLAG_CLAMP_Z4

# ---- configuration vector (float64): epsilon, policies, torque limit, time origin, plausibility
CFG_EPS, CFG_ON_ENVELOPE, CFG_ON_NONFINITE, CFG_U_MAX, CFG_T0, CFG_MAX_TIME, CFG_MAX_ABS = range(7)
CFG_SIZE = 7

# ---- memory vector: the last good measurement, the last output, then the diagnostics
M_T, M_X, M_Y, M_THETA, M_V1, M_V2, M_OUT1, M_OUT2 = range(8)
DIAG0 = 8
DIAG_NAMES = (
    "t", "x", "y", "theta", "v1", "v2",                  # the measurement used (after replacement)
    "e", "k", "phi1", "z2", "s2", "k2", "phi2", "alpha1", "alpha2",
    "z3", "z4", "k3", "k4", "phi3", "phi4", "rho3", "rho4",
    "u1_law", "u2_law",                                   # the law at the (projected) measurement
    "u1", "u2",                                           # the output (after hold / limit)
    "margin_e", "margin_z2", "margin_z3", "margin_z4",   # 1 - |z_i|/k_i of the raw measurement
    "flags", "steps", "n_clamped", "n_nonfinite", "n_limited", "n_held", "n_bad_output", "n_malformed",
    "n_out_of_range",
)
_D = {name: DIAG0 + i for i, name in enumerate(DIAG_NAMES)}
# then a stateful law's state xi and its derivative at the last sample (laws.LAW_STATES each):
# each sample first advances xi by (t_k - t_k-1) dxi_k-1 (forward Euler: the derivative the
# law returned at the last sample, held over the interval, as the command is), then evaluates
# the law at xi_k
XI0 = DIAG0 + len(DIAG_NAMES)
DXI0 = XI0 + laws.LAW_STATES
MEM_SIZE = DXI0 + laws.LAW_STATES
# diagnostics offsets as plain ints for the compiled kernel
_DT, _DX = _D["t"], _D["x"]
_DS0 = _D["e"]
_DU1L, _DU2L, _DU1, _DU2 = _D["u1_law"], _D["u2_law"], _D["u1"], _D["u2"]
_DME = _D["margin_e"]
_DFLAGS, _DSTEPS = _D["flags"], _D["steps"]
_DNCL, _DNNF, _DNLIM, _DNHELD, _DNBAD, _DNMAL = (_D["n_clamped"], _D["n_nonfinite"], _D["n_limited"],
                                                 _D["n_held"], _D["n_bad_output"], _D["n_malformed"])
_DNOOR = _D["n_out_of_range"]


@dataclass(frozen=True)
class SafetyPolicy:
    """What :meth:`RealTimeController.step` does with a measurement it cannot use as is.

    epsilon : float in (0, 1) — normalised errors are clamped at 1 - epsilon (default 0.01).
    on_envelope : ``"clamp"`` (project onto the shrunk envelope, default) or ``"hold"``
        (repeat the previous output).
    on_nonfinite : ``"last_good"`` (replace each NaN/inf component by its last finite value,
        default) or ``"hold"`` (repeat the previous output).
    u_max : float > 0 — clip each output |u_i| at u_max, N·m (default inf: no limit).
    max_time : float > 0 — a measurement time more than this after the reset (or before
        it) is out of range, s (default DEFAULT_MAX_TIME).
    max_abs_state : float > 0 — a |x|, |y| (m), |theta| (rad) or wheel speed (rad/s) above
        it is out of range (default DEFAULT_MAX_ABS_STATE).
    """

    epsilon: float = DEFAULT_EPSILON
    on_envelope: str = "clamp"
    on_nonfinite: str = "last_good"
    u_max: float = math.inf
    max_time: float = DEFAULT_MAX_TIME
    max_abs_state: float = DEFAULT_MAX_ABS_STATE

    def __post_init__(self) -> None:
        eps = in_range("policy.epsilon", self.epsilon, 0.0, 1.0, low_open=True)
        if eps >= 1.0:
            raise field_error("policy.epsilon", "a number in (0, 1)", self.epsilon)
        if self.on_envelope not in ON_ENVELOPE:
            raise field_error("policy.on_envelope", f"one of {sorted(ON_ENVELOPE)}", self.on_envelope)
        if self.on_nonfinite not in ON_NONFINITE:
            raise field_error("policy.on_nonfinite", f"one of {sorted(ON_NONFINITE)}", self.on_nonfinite)
        limit("policy.u_max", self.u_max)
        positive("policy.max_time", self.max_time)
        positive("policy.max_abs_state", self.max_abs_state)

    def encode(self, t0: float = 0.0) -> np.ndarray:
        return np.array([self.epsilon, ON_ENVELOPE[self.on_envelope], ON_NONFINITE[self.on_nonfinite],
                         self.u_max, t0, self.max_time, self.max_abs_state], dtype=float)


# ------------------------------------------------------------------ the law at a projected measurement
@jit
def clamped_control_law(params: np.ndarray, t: float, x: float, y: float, theta: float,
                        v1: float, v2: float, eps: float):
    """:func:`clamped_control_law_with` the built-in law (no state): ``(signals, mask,
    margin_e, margin_z2, margin_z3, margin_z4)``."""
    s, _, mask, m_e, m_z2, m_z3, m_z4 = clamped_control_law_with(None, params, t, x, y, theta, v1, v2, eps,
                                                                 laws.NO_LAW_STATE)
    return s, mask, m_e, m_z2, m_z3, m_z4


@jit
def clamped_control_law_with(law, params: np.ndarray, t: float, x: float, y: float, theta: float,
                             v1: float, v2: float, eps: float, xi):
    """:func:`wmr_ftc.laws.control_and_rate_with` (final law ``law``, None: the built-in one; its
    state ``xi``) at the measurement projected into the envelopes shrunk by ``eps``.

    A real robot measures its state with noise, so a measured error can lie on or past an
    envelope where the barrier logarithms (8), (13), (20) are undefined. This function
    moves such a measurement, one error at a time and along that error only, until every
    normalised error is at most ``1 - eps``, then evaluates the law (the equations
    themselves are not repeated here):
    1. e / k > 1 - eps: the position is moved along the error direction to
       e = (1 - eps) k, which keeps z2 and s2 (they depend on the direction only);
    2. |z2| / k2 > 1 - eps: the heading is turned to |z2| = (1 - eps) k2 keeping the
       sign of z2 and of s2 (z2 = sin(theta - beta), s2 = cos(theta - beta),
       beta = atan2(e_y, e_x));
    3. |z3| / k3 > 1 - eps (|z4| / k4): v1 (v2) is replaced by the wheel speed that puts
       z3 (z4) at (1 - eps) k3 with its sign, given the commands alpha1, alpha2 of the
       projected pose (eqs 16-17).

    Inside the shrunk envelopes nothing moves and the result is exactly the law's at
    ``(x, y, theta, v1, v2)``.

    ``params`` is the encoded scenario; t (s), x, y (m), theta (rad), v1, v2 (rad/s) finite
    numbers (a non-finite measurement must be replaced before this call); ``eps`` in (0, 1),
    the clamp margin. Returns ``(signals, dxi, mask, margin_e, margin_z2, margin_z3,
    margin_z4)``: the N_CONTROLLER_SIGNALS-tuple and the law state's derivative at the
    projected state, the OR of CLAMP_E, CLAMP_Z2, CLAMP_Z3, CLAMP_Z4 for what was clamped,
    and the normalised margins ``1 - |z_i| / k_i`` of the measurement as given (margin_z3,
    margin_z4: of the measured wheel speeds against the commands of the projected pose;
    <= 0: out of an envelope).
    """
    scale = 1.0 - eps
    mask = 0
    xd, yd, _, _ = laws.reference(params, t)
    ex, ey = xd - x, yd - y
    e = math.hypot(ex, ey)
    k, _ = laws.envelope_at(params, laws.ENV_K, t)
    margin_e = 1.0 - e / k
    if e > scale * k:                                        # (6) projected
        shrink = scale * k / e
        x = xd - ex * shrink
        y = yd - ey * shrink
        mask |= CLAMP_E
    margin_z2 = 1.0
    if e >= laws.E_FLOOR:
        z2 = (ex * math.sin(theta) - ey * math.cos(theta)) / e   # (9)
        s2 = (ex * math.cos(theta) + ey * math.sin(theta)) / e   # (10)
        k2, _ = laws.envelope_at(params, laws.ENV_K2, t)
        margin_z2 = 1.0 - abs(z2) / k2
        if abs(z2) > scale * k2:                             # (11) projected
            z2c = math.copysign(scale * k2, z2)
            beta = math.atan2(ey, ex)
            psi = math.asin(z2c)
            if s2 < 0.0 or (s2 == 0.0 and params[laws.CTRL0 + laws.C_DIRECTION] < 0.0):
                psi = math.pi - psi
            theta = beta + psi
            mask |= CLAMP_Z2
    s, dxi = laws.control_and_rate_with(law, params, t, x, y, theta, v1, v2, xi)
    z3, z4, k3, k4 = s[laws.S_Z3], s[laws.S_Z4], s[laws.S_K3], s[laws.S_K4]
    margin_z3, margin_z4 = 1.0 - abs(z3) / k3, 1.0 - abs(z4) / k4
    if abs(z3) > scale * k3:                                 # (18) projected, eq (16)
        v1 = 0.5 * s[laws.S_ALPHA1] + 0.5 * s[laws.S_ALPHA2] - math.copysign(scale * k3, z3)
        mask |= CLAMP_Z3
    if abs(z4) > scale * k4:                                 # eq (17)
        v2 = 0.5 * s[laws.S_ALPHA1] - 0.5 * s[laws.S_ALPHA2] - math.copysign(scale * k4, z4)
        mask |= CLAMP_Z4
    if mask & (CLAMP_Z3 | CLAMP_Z4):
        s, dxi = laws.control_and_rate_with(law, params, t, x, y, theta, v1, v2, xi)
    return s, dxi, mask, margin_e, margin_z2, margin_z3, margin_z4


# ------------------------------------------------------------------ the compiled kernel
@jit
def rt_reset(mem: np.ndarray, x: float, y: float, theta: float, v1: float, v2: float, xi0: np.ndarray) -> None:
    """Clear the memory vector, set the last good measurement (no output yet: u = 0) and the
    law's state to ``xi0`` (its initial values; empty for a law without state)."""
    for i in range(mem.shape[0]):
        mem[i] = 0.0
    for i in range(xi0.shape[0]):
        mem[XI0 + i] = xi0[i]
    mem[M_X] = x
    mem[M_Y] = y
    mem[M_THETA] = theta
    mem[M_V1] = v1
    mem[M_V2] = v2


@jit
def rt_step(params: np.ndarray, cfg: np.ndarray, mem: np.ndarray, t: float, x: float, y: float,
            theta: float, v1: float, v2: float, extra_flags: int) -> tuple[float, float]:
    """:func:`rt_step_with` the built-in law of the scenario."""
    return rt_step_with(None, params, cfg, mem, t, x, y, theta, v1, v2, extra_flags)


@jit
def rt_step_with(law, params: np.ndarray, cfg: np.ndarray, mem: np.ndarray, t: float, x: float, y: float,
                 theta: float, v1: float, v2: float, extra_flags: int) -> tuple[float, float]:
    """One controller sample: safety policy, clamped law, limit; writes ``mem`` only. ``law``:
    None for the built-in law, else a user law's slot (:func:`wmr_ftc.user_laws.law_slot`).

    ``t`` is the time of the measurement in the caller's clock; the law is evaluated at
    ``t - cfg[CFG_T0]``. Returns the output (u1, u2), N·m. Allocates nothing.
    """
    flags = extra_flags
    held_nf = False
    t_prev = mem[M_T]
    # 1. non-finite, then out-of-range (finite but absurd) measurement components
    bad = not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)
               and math.isfinite(v1) and math.isfinite(v2))
    big = cfg[CFG_MAX_ABS]
    t_rel = t - cfg[CFG_T0]
    bad_t = not (t_rel >= 0.0 and t_rel <= cfg[CFG_MAX_TIME])
    bad_x = not abs(x) <= big
    bad_y = not abs(y) <= big
    bad_th = not abs(theta) <= big
    bad_v1 = not abs(v1) <= big
    bad_v2 = not abs(v2) <= big
    if bad or extra_flags != 0:
        flags |= FLAG_NONFINITE
    if (math.isfinite(t) and bad_t) or (math.isfinite(x) and bad_x) or (math.isfinite(y) and bad_y) or \
            (math.isfinite(theta) and bad_th) or (math.isfinite(v1) and bad_v1) or (math.isfinite(v2) and bad_v2):
        flags |= FLAG_OUT_OF_RANGE
    if flags & (FLAG_NONFINITE | FLAG_OUT_OF_RANGE):
        if cfg[CFG_ON_NONFINITE] == 1.0:
            held_nf = True
        if bad_t:
            t = mem[M_T] + cfg[CFG_T0]
        if bad_x:
            x = mem[M_X]
        if bad_y:
            y = mem[M_Y]
        if bad_th:
            theta = mem[M_THETA]
        if bad_v1:
            v1 = mem[M_V1]
        if bad_v2:
            v2 = mem[M_V2]
    tl = t - cfg[CFG_T0]
    mem[M_T] = tl
    mem[M_X] = x
    mem[M_Y] = y
    mem[M_THETA] = theta
    mem[M_V1] = v1
    mem[M_V2] = v2
    mem[_DT] = tl
    mem[_DX] = x
    mem[_DX + 1] = y
    mem[_DX + 2] = theta
    mem[_DX + 3] = v1
    mem[_DX + 4] = v2
    # 2. the law (its state advanced to tl) at the measurement projected into the shrunk envelopes
    xi = _advanced_state(law, mem, tl - t_prev)
    s, dxi, mask, m_e, m_z2, m_z3, m_z4 = clamped_control_law_with(law, params, tl, x, y, theta, v1, v2,
                                                                   cfg[CFG_EPS], xi)
    if not _keep_rate(law, mem, dxi):
        flags |= FLAG_BAD_OUTPUT
    flags |= mask
    for j in range(laws.S_E, laws.S_U1):  # e ... rho4: DIAG_NAMES follows control_law's order
        mem[_DS0 + j - laws.S_E] = s[j]
    mem[_DU1L] = s[laws.S_U1]
    mem[_DU2L] = s[laws.S_U2]
    mem[_DME] = m_e
    mem[_DME + 1] = m_z2
    mem[_DME + 2] = m_z3
    mem[_DME + 3] = m_z4
    u1 = s[laws.S_U1]
    u2 = s[laws.S_U2]
    # 3. hold policies
    if held_nf or (mask != 0 and cfg[CFG_ON_ENVELOPE] == 1.0):
        u1 = mem[M_OUT1]
        u2 = mem[M_OUT2]
        flags |= FLAG_HELD
    # 4. torque limit
    u_max = cfg[CFG_U_MAX]
    if u1 > u_max:
        u1 = u_max
        flags |= FLAG_LIMITED
    elif u1 < -u_max:
        u1 = -u_max
        flags |= FLAG_LIMITED
    if u2 > u_max:
        u2 = u_max
        flags |= FLAG_LIMITED
    elif u2 < -u_max:
        u2 = -u_max
        flags |= FLAG_LIMITED
    # 5. last guard: never a non-finite output
    if not (math.isfinite(u1) and math.isfinite(u2)):
        u1 = mem[M_OUT1]
        u2 = mem[M_OUT2]
        flags |= FLAG_BAD_OUTPUT
    mem[M_OUT1] = u1
    mem[M_OUT2] = u2
    mem[_DU1] = u1
    mem[_DU2] = u2
    mem[_DFLAGS] = flags
    mem[_DSTEPS] += 1.0
    if flags & _CLAMP_ANY:
        mem[_DNCL] += 1.0
    if flags & FLAG_NONFINITE:
        mem[_DNNF] += 1.0
    if flags & FLAG_LIMITED:
        mem[_DNLIM] += 1.0
    if flags & FLAG_HELD:
        mem[_DNHELD] += 1.0
    if flags & FLAG_BAD_OUTPUT:
        mem[_DNBAD] += 1.0
    if flags & FLAG_MALFORMED:
        mem[_DNMAL] += 1.0
    if flags & FLAG_OUT_OF_RANGE:
        mem[_DNOOR] += 1.0
    return u1, u2


@jit
def _advanced_state(law, mem: np.ndarray, dt: float):
    """The law's state at this sample: xi + dt dxi of the last sample (dt > 0 only: the first
    sample, a repeated or an earlier time leave it), written back to ``mem``; as a
    LAW_STATES-tuple (laws.NO_LAW_STATE for the built-in law)."""
    if law is None:
        return laws.NO_LAW_STATE
    if mem[_DSTEPS] > 0.0 and dt > 0.0:
        for i in range(laws.LAW_STATES):
            mem[XI0 + i] += dt * mem[DXI0 + i]
    # law_state_of reads xi at entries 5.. of the engines' state vector [x, y, theta, v1, v2, xi]:
    # the view that ends the n_states entries of xi and starts 5 before them
    return laws.law_state_of(law, mem[XI0 - 5:XI0 + law[2]])


@jit
def _keep_rate(law, mem: np.ndarray, dxi) -> bool:
    """Store the law state's derivative for the next sample; False (the last finite one kept)
    where it is not finite."""
    if law is None:
        return True
    ok = True
    for i in range(laws.LAW_STATES):
        if math.isfinite(dxi[i]):
            mem[DXI0 + i] = dxi[i]
        else:
            ok = False
    return ok


@jit
def rt_step_buffer(buf: np.ndarray, t: float, x: float, y: float, theta: float, v1: float,
                   v2: float) -> tuple[float, float]:
    """:func:`rt_step` on one buffer ``[params | cfg | mem]`` (one array to dispatch on)."""
    n = laws.N_PARAMS
    return rt_step(buf[:n], buf[n:n + CFG_SIZE], buf[n + CFG_SIZE:], t, x, y, theta, v1, v2, 0)


@jit
def rt_step_malformed(buf: np.ndarray) -> tuple[float, float]:
    """:func:`rt_step` for a measurement that is not 3 + 2 numbers: all of it replaced."""
    n = laws.N_PARAMS
    nan = math.nan
    return rt_step(buf[:n], buf[n:n + CFG_SIZE], buf[n + CFG_SIZE:], nan, nan, nan, nan, nan, nan,
                   FLAG_MALFORMED)


@jit
def rt_step_buffer_with(law, buf: np.ndarray, t: float, x: float, y: float, theta: float, v1: float,
                        v2: float) -> tuple[float, float]:
    """:func:`rt_step_buffer` with a user law's slot ``law``."""
    n = laws.N_PARAMS
    return rt_step_with(law, buf[:n], buf[n:n + CFG_SIZE], buf[n + CFG_SIZE:], t, x, y, theta, v1, v2, 0)


@jit
def rt_step_malformed_with(law, buf: np.ndarray) -> tuple[float, float]:
    """:func:`rt_step_malformed` with a user law's slot ``law``."""
    n = laws.N_PARAMS
    nan = math.nan
    return rt_step_with(law, buf[:n], buf[n:n + CFG_SIZE], buf[n + CFG_SIZE:], nan, nan, nan, nan, nan, nan,
                        FLAG_MALFORMED)


_STEP_SIGNATURE = "UniTuple(float64, 2)(float64[::1], float64, float64, float64, float64, float64, float64)"
_typed_step = None
_typed_user_steps: dict[Any, Any] = {}


class _UserStep:
    """The step kernel of a user law: its slot bound to :func:`rt_step_buffer_with`, the
    measurement converted to float64 first (as the typed kernel's dispatcher does)."""

    def __init__(self, law: Any) -> None:
        self.law = law

    def __call__(self, buf: np.ndarray, t: Any, x: Any, y: Any, theta: Any, v1: Any, v2: Any) -> tuple[float, float]:
        for v in (t, x, y, theta, v1, v2):
            if isinstance(v, (str, bytes)):  # float("1") would accept it; the typed kernel does not
                raise TypeError("a measurement is a number")
        return rt_step_buffer_with(self.law, buf, float(t), float(x), float(y), float(theta), float(v1), float(v2))

    def malformed(self, buf: np.ndarray) -> tuple[float, float]:
        return rt_step_malformed_with(self.law, buf)


def typed_step_kernel():
    """:func:`rt_step_buffer` compiled for one fixed signature (built on first use, cached on
    disk): any real number (int, numpy float32, bool) is converted to float64 by the
    dispatcher instead of triggering a new compilation inside a control loop."""
    global _typed_step
    if _typed_step is None:
        _typed_step = jit(rt_step_buffer.py_func, signature=_STEP_SIGNATURE)
    return _typed_step


_BOOL_TYPES = (bool, np.bool_)


def _number(name: str, value: Any) -> float:
    """A finite real number (int, float, numpy scalar; not a boolean, not a string) as float."""
    if isinstance(value, _BOOL_TYPES) or isinstance(value, (str, bytes)):
        raise field_error(name, "a finite number", value)
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise field_error(name, "a finite number", value) from None
    if not math.isfinite(number):
        raise field_error(name, "a finite number", value)
    return number


def _numbers(name: str, values: Any, parts: tuple[str, ...]) -> tuple[float, ...]:
    try:
        items = list(values)
    except Exception:  # noqa: BLE001 - any failure to iterate is bad input
        raise field_error(name, f"{len(parts)} numbers ({', '.join(parts)})", values) from None
    if len(items) != len(parts):
        raise field_error(name, f"{len(parts)} numbers ({', '.join(parts)})", values)
    return tuple(_number(f"{name}.{part}", item) for part, item in zip(parts, items))


def _as_scenario(config: Any) -> Scenario:
    if isinstance(config, Scenario):
        return config
    if isinstance(config, (Controller, str)):
        return paper_scenario(config)
    raise ConfigError(f"`scenario_or_controller_config`: expected a wmr_ftc.Scenario, a Controller or a law "
                      f"name, got {type(config).__name__}")


class RealTimeController:
    """The controller (8)–(24) as a sampled, stateful object for a robot's control loop.

    Parameters
    ----------
    scenario_or_controller_config : Scenario, Controller or law name
        A :class:`~wmr_ftc.scenario.Scenario` supplies the reference, the envelopes, the
        gains, the robot geometry (r, b) and the driving direction; a
        :class:`~wmr_ftc.controllers.Controller` or a law name (``"mixed_gain"``…) uses the
        paper's Section 5 scenario with that controller. The scenario's faults and
        disturbance are the plant's, unknown to the controller, and are not used.
    policy : SafetyPolicy
        What to do with unusable measurements (see the module documentation).

    Examples
    --------
    >>> ctrl = RealTimeController(paper_scenario())
    >>> ctrl.reset(0.0)
    >>> u_right, u_left = ctrl.step(0.0, (4.1355, 3.9355, 0.7584), (0.0, 0.0))
    """

    def __init__(self, scenario_or_controller_config: Any = "mixed_gain", *,
                 policy: SafetyPolicy | None = None) -> None:
        policy = SafetyPolicy() if policy is None else policy
        if not isinstance(policy, SafetyPolicy):
            raise ConfigError(f"`policy`: expected a wmr_ftc.realtime.SafetyPolicy, got {type(policy).__name__}")
        self.scenario = _as_scenario(scenario_or_controller_config)
        self.policy = policy
        # one preallocated buffer [params | cfg | mem]: a single array for numba to dispatch on
        n = laws.N_PARAMS
        self._buf = np.concatenate([self.scenario.encode(), policy.encode(), np.zeros(MEM_SIZE)])
        self._params = self._buf[:n]
        self._cfg = self._buf[n:n + CFG_SIZE]
        self._mem = self._buf[n + CFG_SIZE:]
        law = law_slot(self.scenario.controller)
        self._user = None if law is None else _UserStep(law)
        self._kernel = typed_step_kernel() if law is None else self._user
        self.reset(0.0)

    def reset(self, t0: float = 0.0, pose: Sequence[float] | None = None,
              wheel_speeds: Sequence[float] | None = None) -> None:
        """Start a run: ``t0`` is the caller's clock at the scenario's t = 0 (the law is
        evaluated at ``t - t0``); ``pose`` (x, y, theta) and ``wheel_speeds`` (v1, v2)
        seed the last good measurement (default: the scenario's initial state). Clears
        the diagnostics and the counters; the previous output becomes u = 0. Bad
        arguments (not numbers, booleans, non-finite, wrong length) raise ConfigError only."""
        t0 = _number("t0", t0)
        init = self.scenario.initial
        x, y, theta = (init.x, init.y, init.theta) if pose is None else _numbers("pose", pose, ("x", "y", "theta"))
        v1, v2 = (init.v1, init.v2) if wheel_speeds is None else _numbers("wheel_speeds", wheel_speeds, ("v1", "v2"))
        self._cfg[CFG_T0] = t0
        rt_reset(self._mem, x, y, theta, v1, v2, initial_law_state(self.scenario.controller))

    def step(self, t: float, pose: Sequence[float], wheel_speeds: Sequence[float]) -> tuple[float, float]:
        """One control sample. Never raises and never returns NaN or inf: an unusable
        measurement gives a flagged safe output (see the safety policy).

        Parameters
        ----------
        t : float, s — the measurement time (caller's clock, see :meth:`reset`).
        pose : (x, y, theta) — m, m, rad.
        wheel_speeds : (v1, v2) — rad/s, right wheel first.

        Returns
        -------
        (u_right, u_left) : tuple of float, N·m — the designed input u to send to the
            actuators as their torque command (never NaN or inf; see the safety policy).
        """
        try:
            x, y, theta = pose
            v1, v2 = wheel_speeds
            if (isinstance(t, _BOOL_TYPES) or isinstance(x, _BOOL_TYPES) or isinstance(y, _BOOL_TYPES)
                    or isinstance(theta, _BOOL_TYPES) or isinstance(v1, _BOOL_TYPES) or isinstance(v2, _BOOL_TYPES)):
                return self._malformed()
            return self._kernel(self._buf, t, x, y, theta, v1, v2)
        except Exception:  # noqa: BLE001 - not 3 + 2 numbers, or anything else: a flagged safe output
            return self._malformed()

    def step_arrays(self, t: float, x: float, y: float, theta: float, v1: float, v2: float) -> tuple[float, float]:
        """:meth:`step` with the measurement as six scalars (skips the unpacking)."""
        try:
            if (isinstance(t, _BOOL_TYPES) or isinstance(x, _BOOL_TYPES) or isinstance(y, _BOOL_TYPES)
                    or isinstance(theta, _BOOL_TYPES) or isinstance(v1, _BOOL_TYPES) or isinstance(v2, _BOOL_TYPES)):
                return self._malformed()
            return self._kernel(self._buf, t, x, y, theta, v1, v2)
        except Exception:  # noqa: BLE001
            return self._malformed()

    def _malformed(self) -> tuple[float, float]:
        """The output for a measurement that is not 3 + 2 numbers (all of it replaced); if
        even that fails, the previous output, flagged."""
        try:
            if self._user is not None:
                return self._user.malformed(self._buf)
            return rt_step_malformed(self._buf)
        except Exception:  # noqa: BLE001 - the last guard: never raise from step
            mem = self._mem
            mem[_DFLAGS] = FLAG_MALFORMED | FLAG_BAD_OUTPUT
            mem[_DSTEPS] += 1.0
            mem[_DNMAL] += 1.0
            mem[_DNBAD] += 1.0
            u1, u2 = float(mem[M_OUT1]), float(mem[M_OUT2])
            return (u1, u2) if math.isfinite(u1) and math.isfinite(u2) else (0.0, 0.0)

    @property
    def diagnostics(self) -> dict[str, Any]:
        """The last step's signals (``e``, ``k``, ``z2``…``z4``, ``phi*``, ``rho*``, ``u*``),
        the raw measurement margins ``margin_*`` (<= 0: out of the envelope), ``flags`` (a
        list of names) and the counters. Builds a new dict: read it when needed, not in
        the hot loop (:attr:`diagnostics_array` is the preallocated vector itself)."""
        out: dict[str, Any] = {}
        for name in DIAG_NAMES:
            value = float(self._mem[_D[name]])
            if name == "flags":
                bits = int(value)
                out["flag_bits"] = bits
                out["flags"] = [label for bit, label in FLAG_NAMES.items() if bits & bit]
            elif name == "steps" or name.startswith("n_"):
                out[name] = int(value)
            else:
                out[name] = value
        return out

    @property
    def diagnostics_array(self) -> np.ndarray:
        """The preallocated diagnostics vector (read-only view), entries as :data:`DIAG_NAMES`."""
        view = self._mem[DIAG0:XI0]
        view.flags.writeable = False
        return view

    @property
    def law_state(self) -> dict[str, float]:
        """The law's own state xi at the last sample, by its declared names (empty for a law
        without state; see :func:`wmr_ftc.user_laws.control_law`)."""
        names = law_state_names(self.scenario.controller)
        return {name: float(self._mem[XI0 + i]) for i, name in enumerate(names)}

    @property
    def last_output(self) -> tuple[float, float]:
        return float(self._mem[M_OUT1]), float(self._mem[M_OUT2])
