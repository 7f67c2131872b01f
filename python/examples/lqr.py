"""LQR on the nominal twist model (eq. 21), written in Python.

u = -K x, K = R^-1 B^T P, P the stabilizing solution of the CARE, in the
closed form of controller/src/laws/lqr.rs and in its order of operations,
so that this law and the Rust one command the same bits; with the
design's gain schedule, K is recomputed at every sample from the
measured rope length.

    python examples/lqr.py --config scenarios/paper-digital.toml --crane 1 \
        --connect unixsock-stream//tmp/plant-1.sock
"""

import math
import sys

from rtg.loop import LawInput, saturate, serve


def care_2x2(a21, a22, b, q, r):
    """Closed-form CARE for A = [0, 1; a21, a22], B = [0; b]: K and P."""
    alpha1, alpha2 = -a21, -a22
    s = b * b / r
    p12 = (-alpha1 + math.sqrt(alpha1 * alpha1 + q[0] * s)) / s
    p22 = (-alpha2 + math.sqrt(alpha2 * alpha2 + s * (2.0 * p12 + q[1]))) / s
    p11 = alpha1 * p22 + alpha2 * p12 + s * p12 * p22
    return (b / r * p12, b / r * p22), (p11, p12, p22)


class Lqr:
    def __init__(self, design):
        if design["prediction_delay_s"]:
            raise ValueError("this example has no delay predictor: use a design without prediction_delay_s")
        self.a21, self.a22 = design["a21"], design["a22"]
        self.b_times_l = design["b_times_l"]
        self.q, self.r = design["q"], design["r"]
        self.limit_m = design["skew_limit_m"]
        self.schedule = design["lqr_schedule_on_rope_length"]
        self.k, self.p = self.gain_at(design["rope_length_m"])

    def gain_at(self, rope_length_m):
        return care_2x2(self.a21, self.a22, self.b_times_l / rope_length_m, self.q, self.r)

    def update(self, x: LawInput) -> float:
        if self.schedule:
            self.k, self.p = self.gain_at(x.rope_length_m)
        return saturate(-(self.k[0] * x.twist_angle_rad + self.k[1] * x.twist_rate_rad_s), self.limit_m)


if __name__ == "__main__":
    sys.exit(serve(Lqr))
