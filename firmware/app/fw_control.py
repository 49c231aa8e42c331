"""The control step: the generated C module `tvude` where it is built in, else the generated
portable MicroPython step (tvude_controller, from `tvude codegen`).

Only the C module runs without allocating (the portable step computes in Python floats, which
are heap objects here), so the loop locks the heap only with it (NATIVE).
"""

from array import array

try:
    import tvude as _core

    NATIVE = True
except ImportError:
    import tvude_controller as _core

    NATIVE = False

SAFE = _core.SAFE
BAD_INPUT = _core.BAD_INPUT
BAD_OUTPUT = _core.BAD_OUTPUT
MODES = (_core.MODE_TVUDE, _core.MODE_UDE, _core.MODE_PD)

if NATIVE:
    all_finite = _core.all_finite
else:
    from math import isfinite

    def all_finite(v):
        for x in v:
            if not isfinite(x):
                return False
        return True


class Control:
    def __init__(self, n):
        self.n = n
        self.ctl = _core.Controller()
        self.diag = array("d", [0.0] * (5 * n))      # e, S, d_hat, kappa, sat
        mv = memoryview(self.diag)
        self.e = mv[0:n]
        self.d_hat = mv[2 * n:3 * n]
        self.kappa = mv[3 * n:4 * n]
        self.zero = array("d", [0.0] * n)
        # the core has no "enter safe state" call: a non-finite input is its defined way in
        # (tvude.h: gravity compensation with damping, latched until reset)
        self.nan = array("d", [float("nan")] * n)
        self.status = 0

    def step(self, q, qd, q_des, qd_des, qdd_des, tau):
        self.status = self.ctl.step(q, qd, q_des, qd_des, qdd_des, tau)
        return self.status

    def bind(self, q, qd, q_des, qd_des, qdd_des, tau):
        """step() on these six buffers as a call without arguments, made once (the loop's:
        six arguments from bytecode cost more than the C core's checks of them): the C
        module's Controller.bind, else the portable step in a closure. Returns the status
        (the caller keeps it in self.status)."""
        if NATIVE:
            return self.ctl.bind(q, qd, q_des, qd_des, qdd_des, tau)
        ctl = self.ctl

        def step():
            return ctl.step(q, qd, q_des, qd_des, qdd_des, tau)

        return step

    def safe(self, q, qd, tau):
        """The core's safe torques, clip(g(q) - kd qd, tau_max), latched until reset()."""
        self.status = self.ctl.step(q, qd, q, self.zero, self.nan, tau)
        return self.status

    def diagnostics(self):
        """Refresh self.e, self.d_hat, self.kappa from the last step."""
        if NATIVE:
            self.ctl.diagnostics(self.diag)
        else:
            d = self.ctl.diag
            for i in range(5 * self.n):
                self.diag[i] = d[i]

    def set_mode(self, mode):
        if mode not in MODES:
            return False
        self.ctl.set_mode(mode)
        return True

    def get_params(self, out):
        """The core's flat parameter vector into `out` (array('d'))."""
        if NATIVE:
            self.ctl.get_params(out)
        else:
            for i in range(len(out)):
                out[i] = self.ctl.params[i]

    def set_params(self, p):
        """Apply a flat parameter vector (between steps): 0, or -(1 + index of a bad one)."""
        return self.ctl.set_params(p)

    def reset(self):
        self.ctl.reset()
        self.status = 0
