"""The paper's classical Lyapunov MRAC (section 3.1, eq. 22-33), in Python.

    reference model (eq. 22):  x_m' = A_m x_m,  r = 0
    control (eq. 23):          u = G r - F x
    error (eq. 25):            e = x_m - x
    adaptive law (eq. 33):     F' = -P_F B^T P e x^T

P solves A_m^T P + P A_m = -Q (eq. 29 with A_m: the plant's A is only
marginally stable), B is the nominal B at the measured rope length, the
law is integrated by forward Euler after u, frozen while u saturates or
the plant edge overrides the command, and x_m takes one RK4 step per
sample: as controller/src/laws/mrac.rs, from rtg-controller's design. What
this example leaves out is the Rust law's certified projection of F onto
its gain box: it counts the samples where the projection would have acted
and says so at exit.

    python examples/mrac.py --config scenarios/paper-digital.toml --crane 1 \
        --connect unixsock-stream//tmp/plant-1.sock
"""

import sys

from rtg.loop import LawInput, saturate, serve


class Mrac:
    def __init__(self, design):
        self.b_times_l = design["b_times_l"]
        self.a_m = ((0.0, 1.0), tuple(design["a_m"]))
        p00, p01, p11 = design["lyapunov_p"]
        self.p = ((p00, p01), (p01, p11))
        self.limit_m = design["skew_limit_m"]
        self.gain_f = design["adaptation_gain_f"]
        self.from_rest = design["reference_start"] == "rest"
        self.f = list(design["f_0"])
        self.box = design.get("gain_box")
        self.x_m = None
        self.outside_box = 0

    def _a_m_times(self, v):
        (a, b), (c, d) = self.a_m
        return (a * v[0] + b * v[1], c * v[0] + d * v[1])

    def update(self, x: LawInput) -> float:
        phi, rate = x.twist_angle_rad, x.twist_rate_rad_s
        if self.x_m is None:
            self.x_m = (0.0, 0.0) if self.from_rest else (phi, rate)
        x_m = self.x_m
        u_raw = 0.0 - (self.f[0] * phi + self.f[1] * rate)
        u = saturate(u_raw, self.limit_m)
        if u == u_raw and not x.command_overridden:
            e = (x_m[0] - phi, x_m[1] - rate)
            b = self.b_times_l / x.rope_length_m
            pe = (self.p[0][0] * e[0] + self.p[0][1] * e[1], self.p[1][0] * e[0] + self.p[1][1] * e[1])
            bpe = 0.0 * pe[0] + b * pe[1]
            step = x.dt_s * self.gain_f * bpe
            self.f = [self.f[0] - step * phi, self.f[1] - step * rate]
            if self.box and any(not (lo <= f <= hi) for f, lo, hi in zip(self.f, self.box["lo"], self.box["hi"])):
                self.outside_box += 1
        h = x.dt_s
        k1 = self._a_m_times(x_m)
        k2 = self._a_m_times((x_m[0] + 0.5 * h * k1[0], x_m[1] + 0.5 * h * k1[1]))
        k3 = self._a_m_times((x_m[0] + 0.5 * h * k2[0], x_m[1] + 0.5 * h * k2[1]))
        k4 = self._a_m_times((x_m[0] + h * k3[0], x_m[1] + h * k3[1]))
        self.x_m = tuple(x_m[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(2))
        return u

    def report(self) -> str:
        return (
            f"mrac.py: F = [{self.f[0]:.6g}, {self.f[1]:.6g}]; outside the certified gain box "
            f"(where the Rust law projects) after {self.outside_box} samples"
        )


if __name__ == "__main__":
    sys.exit(serve(Mrac))
