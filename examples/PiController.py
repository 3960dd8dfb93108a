"""A sampled PI controller with dmservo's controller interface, written with pythonfmu.

What a replacement controller must declare (``fmus/INTERFACE.md``, "Controller"), and how it
does so here:

* inputs ``theta_ref`` and ``theta_m`` (rad) and the output ``u`` (V) by these names; ``e`` (rad)
  as the ACAC controller has it.  pythonfmu 0.7 writes no units: ``dmservo swap`` says so and
  keeps the system's;
* outputs with ``initial=Fmi2Initial.exact`` (pythonfmu writes no InitialUnknowns, so an output
  without it fails validation);
* sampling at ``Ts``: the master steps by 1 ms (Ts/10), so ``do_step`` computes u(k) when a step
  starts on a sample instant t_k and holds it until the next one (zero-order hold).

Build: ``pythonfmu build -f examples/PiController.py`` gives ``PiController.fmu``.
"""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class PiController(Fmi2Slave):
    """u(k) = clamp(k_p err(k) + I(k), +-u_max), err = theta_ref - theta_m, I(k) = I(k-1) + k_i Ts err(k)
    unless u is saturated in the direction of err (conditional integration against windup)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta_ref = self.theta_m = 0.0
        self.u = self.e = 0.0
        self.Ts, self.k_p, self.k_i, self.u_max = 0.01, 300.0, 800.0, 50.0
        self._next_sample = 0  # index k of the next sample instant k Ts
        self._integral = 0.0
        inputs = {"theta_ref": "reference angle theta_r, rad", "theta_m": "measured load angle theta_m, rad"}
        outputs = {"u": "command u(k), V, held over [t_k, t_k + Ts)", "e": "tracking error theta_m - theta_ref, rad"}
        parameters = {"k_p": "proportional gain, V/rad", "k_i": "integral gain, V/(rad.s)", "u_max": "|u| limit, V"}
        for name, text in inputs.items():
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        description=text))
        for name, text in outputs.items():
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.exact, description=text))
        self.register_variable(Real("Ts", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    description="sample period, s"))
        for name, text in parameters.items():
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable,
                                        description=text))

    def do_step(self, current_time, step_size):
        if step_size > self.Ts * (1 + 1e-9):
            return False  # a step longer than Ts would skip samples: fmi2Discard
        k = round(current_time / self.Ts)
        if k >= self._next_sample and abs(current_time - k * self.Ts) <= 1e-6 * self.Ts:
            err = self.theta_ref - self.theta_m
            u = self.k_p * err + self._integral + self.k_i * self.Ts * err
            if abs(u) < self.u_max or u * err < 0:
                self._integral += self.k_i * self.Ts * err
            self.u = max(-self.u_max, min(self.u_max, self.k_p * err + self._integral))
            self.e = -err
            self._next_sample = k + 1
        return True
