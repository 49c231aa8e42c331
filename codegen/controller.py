"""The controllers as discrete CasADi steps: TvUDE, UDE (constant gain) and PD + feedforward.

Every step has the same signature, so that one C core runs any of them:

    step(q, qd, q_des, qd_des, qdd_des, x, p, d) -> (tau, x_next, diag)

  q, qd                       measured joint positions and velocities        n each
  q_des, qd_des, qdd_des      setpoint                                       n each
  x                           controller state (`STATE`)                     2n + 1
  p                           run-time parameters (`params.PARAMS`)
  d                           derived parameters, `derive(p)` (`DERIVED`)    6n
  tau                         applied torque, saturated at ±τ_max             n
  diag = (e, S, d̂, κ, sat)   diagnostics                                    5n

Order within a step (sample j): the UDE filters advance to sample j with the torque applied
over the last period (eqs. 9–11, `ude`), then S (eq. 16), the gain (eq. 19, `adaptive_gain`,
TvUDE only), the torque (eq. 17, `torque_law`) and its saturation. The robot's geometry and
inertias are constants of the generated code; everything in p can change at run time.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from . import params as prm
from .adaptive_gain import gain_step
from .model import Robot
from .momentum import momentum_terms
from .names import CONTROLLERS
from .rnea import gravity_torque
from .torque_law import CORIOLIS, GAIN_FORMS, pd_ff_law, saturate, sliding, ude_law
from .ude import filter_coefficients, ude_carry, ude_estimate

# n each, then started; ude_carry: the UDE filters' one state (`ude`: the part of the next
# sample's filtered value known at this one), kappa: the gain of eq. (19)
STATE = ("ude_carry", "kappa")
# computed once per parameter change: the filter coefficients, and 1/k, 1 − a, λT so that the
# loop multiplies instead of dividing and does not recompute products of parameters
DERIVED = ("a", "b0", "b1", "inv_k", "one_minus_a", "lam_T")
# the run-time parameter a non-finite derived value is blamed on (tvude_set_params' answer)
DERIVED_FROM = {"a": "k", "b0": "k", "b1": "k", "inv_k": "k", "one_minus_a": "k",
                "lam_T": "lam"}
SETPOINT_INPUTS = ("q", "qd", "q_des", "qd_des", "qdd_des")


def state_size(n: int) -> int:
    return len(STATE) * n + 1


@dataclass(frozen=True)
class Layout:
    n: int

    def state(self, x, name: str):
        i = STATE.index(name)
        return x[i * self.n:(i + 1) * self.n]

    def started(self, x):
        return x[len(STATE) * self.n]

    def param(self, p, name: str):
        return p[prm.layout(self.n)[name]]


def _split(v, n, count):
    return [v[i * n:(i + 1) * n] for i in range(count)]


def build_step(robot: Robot, controller: str, first: bool | None = None,
               coriolis: str = "slotine-li", gain_form: str = "diagonal") -> ca.Function:
    """The discrete step of `controller` ('tvude', 'ude' or 'pd') as one SX function.

    `first`: None gives the general step (it reads `started` from the state); True / False
    give the step specialised for the first sample after a (re)start, and for every other one
    — what the C core runs, so that the steady loop carries no start-up branches.
    `coriolis`: the factorisation of C in the torque law (`torque_law.CORIOLIS`);
    `gain_form`: K = diag(κ) or M̂(q) diag(κ) (`torque_law.GAIN_FORMS`)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller '{controller}' (known: {', '.join(CONTROLLERS)})")
    if coriolis not in CORIOLIS:
        raise ValueError(f"unknown Coriolis factorisation '{coriolis}' "
                         f"(known: {', '.join(CORIOLIS)})")
    if gain_form not in GAIN_FORMS:
        raise ValueError(f"unknown gain form '{gain_form}' (known: {', '.join(GAIN_FORMS)})")
    n, chain = robot.n, robot.chain
    L = Layout(n)
    q, qd, q_des, qd_des, qdd_des = (ca.SX.sym(name, n) for name in SETPOINT_INPUTS)
    x = ca.SX.sym("x", state_size(n))
    p = ca.SX.sym("p", prm.size(n))
    d = ca.SX.sym("d", len(DERIVED) * n)
    a, b0, b1, inv_k, one_minus_a, lam_T = _split(d, n, len(DERIVED))
    par = {name: L.param(p, name) for name in prm.NAMES}
    specialised_first = first is True
    first = 1 - L.started(x) if first is None else float(first)
    e, ed, S, z, zd = sliding(q, qd, q_des, qd_des, qdd_des, par["eta"])
    st = {name: L.state(x, name) for name in STATE}

    if controller == "pd":
        tau_cmd = pd_ff_law(chain, e, ed, q_des, qd_des, qdd_des,
                            par["kp"], par["kd"], par["fc"], par["eps"])
        tau, sat = saturate(tau_cmd, par["tau_max"])
        new = dict(st)
        d_hat, kappa = ca.SX.zeros(n), ca.SX.zeros(n)
        # the estimator does not run: a later switch to UDE/TvUDE restarts it (started = 0)
        started = 0
    else:
        Pm, Hm = momentum_terms(chain, q, qd)
        d_hat, D_f, Y = ude_estimate(Pm, Hm, st["ude_carry"], first, par["warm_start"],
                                     inv_k, b0)
        kappa = par["kappa"]
        if controller == "tvude":
            kappa_prev = ca.if_else(first, par["kappa"], st["kappa"])
            kappa = gain_step(kappa_prev, S, lam_T, par["sigma"],
                              par["kappa"], par["kappa_max"], par["phi_abs"])
        tau_cmd = ude_law(chain, q, qd, z, zd, S, d_hat, kappa, coriolis, gain_form)
        tau, sat = saturate(tau_cmd, par["tau_max"])
        # the filters see the torque applied over the coming period, saturated
        new = dict(ude_carry=ude_carry(D_f, Y, tau, a, b1, one_minus_a), kappa=kappa)
        started = 1
    x_next = ca.vertcat(*[new[name] for name in STATE], started)
    diag = ca.vertcat(e, S, d_hat, kappa, sat)
    name = f"{controller}_step" + ("_first" if specialised_first and controller != "pd" else "")
    return ca.Function(name, [q, qd, q_des, qd_des, qdd_des, x, p, d],
                       [tau, x_next, diag], [*SETPOINT_INPUTS, "x", "p", "d"],
                       ["tau", "x_next", "diag"], {"cse": True})


def build_derive(robot: Robot) -> ca.Function:
    """Derived parameters (`DERIVED`: the UDE filter coefficients, 1/k, 1 − a, λT), computed
    when the parameters change."""
    n = robot.n
    p = ca.SX.sym("p", prm.size(n))
    T, k, lam = (Layout(n).param(p, name) for name in ("T", "k", "lam"))
    a, b0, b1, one_minus_a = filter_coefficients(T, k)
    derived = dict(a=a, b0=b0, b1=b1, inv_k=1 / k, one_minus_a=one_minus_a, lam_T=lam * T)
    return ca.Function("derive", [p], [ca.vertcat(*(derived[name] for name in DERIVED))],
                       ["p"], ["d"], {"cse": True})


def build_gravity(robot: Robot) -> ca.Function:
    """g(q), for the core's safe state (gravity compensation with damping)."""
    q = ca.SX.sym("q", robot.n)
    return ca.Function("gravity", [q], [gravity_torque(robot.chain, q)], ["q"], ["g"],
                       {"cse": True})
