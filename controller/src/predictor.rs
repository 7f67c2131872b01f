//! Delay compensation ahead of the law (`controller.prediction_delay_s`):
//! a Smith-type state predictor. A sample reports the crane at its sample
//! time t_k; the command computed from it acts a loop delay tau later (the
//! state's way to the controller plus the command's way back, and a drive's
//! latch). A law designed for a prompt loop then acts on a state tau old,
//! which is phase lag: on the lab rig, whose closed loop is some 3x faster
//! than the paper's crane, 20-40 ms of it made the adaptive laws settle
//! 2-4x later than nominal (docs/robustness.md). The predictor hands the
//! law the state at t_k + tau instead, integrated on the nominal model of
//! eq. 21 from the sample, with the input the plant will have over that
//! interval: the trolley position the sample measured (what is applied at
//! t_k), then each command already sent for an earlier sample, from the
//! time it acts (its sample time + tau).
//!
//! Chosen: tau is configured (the deployment's measured round trip, the
//! robustness matrix's link), not estimated online: an estimate from the
//! samples' stamps would mix the plant's and the controller's clocks,
//! which the loop deliberately never compares. Lost or refused commands
//! are predicted as applied; the next sample's measured trolley position
//! corrects that. Off (0) by default: the laws then see the sample as the
//! paper's do.

use std::collections::VecDeque;

use nalgebra::Vector2;

use crate::design::TwistModel;

/// The integration step of the prediction, s (the plant's physics step).
const STEP_S: f64 = 1e-3;

/// Predicts the twist state a loop delay ahead.
#[derive(Debug, Clone)]
pub struct DelayPredictor {
    model: TwistModel,
    delay_ns: u64,
    /// (sample time ns, u m) of the commands sent, oldest first.
    sent: VecDeque<(u64, f64)>,
}

impl DelayPredictor {
    /// A predictor `delay_s` ahead on `model`; `None` for no delay.
    pub fn new(model: TwistModel, delay_s: f64) -> Option<Self> {
        (delay_s > 0.0).then(|| DelayPredictor {
            model,
            delay_ns: (delay_s * 1e9).round() as u64,
            sent: VecDeque::new(),
        })
    }

    /// The state [phi, phi'] at `sample_time_ns` + the delay, from the
    /// sample's state `x`, the trolley position it measured `applied_m` and
    /// the commands sent for earlier samples.
    pub fn predict(
        &mut self,
        sample_time_ns: u64,
        x: Vector2<f64>,
        applied_m: f64,
        rope_length_m: f64,
    ) -> Vector2<f64> {
        // Commands that acted by the sample time are in its measurement.
        while self
            .sent
            .front()
            .is_some_and(|(t, _)| t + self.delay_ns <= sample_time_ns)
        {
            self.sent.pop_front();
        }
        let (a, b) = (self.model.a(), self.model.b_vec(rope_length_m));
        let end_ns = sample_time_ns + self.delay_ns;
        let (mut x, mut t_ns, mut u) = (x, sample_time_ns, applied_m);
        let acts: Vec<(u64, f64)> = self
            .sent
            .iter()
            .filter(|(t, _)| *t < sample_time_ns)
            .map(|&(t, u)| (t + self.delay_ns, u))
            .chain(std::iter::once((end_ns, 0.0)))
            .collect();
        for (until_ns, next_u) in acts {
            let span_s = (until_ns - t_ns) as f64 * 1e-9;
            let steps = (span_s / STEP_S).ceil().max(1.0) as u32;
            let h = span_s / f64::from(steps);
            let f = |x: Vector2<f64>| a * x + b * u;
            for _ in 0..steps {
                // RK4: the input is constant over the segment.
                let k1 = f(x);
                let k2 = f(x + k1 * (h / 2.0));
                let k3 = f(x + k2 * (h / 2.0));
                let k4 = f(x + k3 * h);
                x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            (t_ns, u) = (until_ns, next_u);
        }
        x
    }

    /// Forgets the commands in flight (a new stream of samples).
    pub fn clear(&mut self) {
        self.sent.clear();
    }

    /// The command `u_m` sent for the sample at `sample_time_ns`.
    pub fn sent(&mut self, sample_time_ns: u64, u_m: f64) {
        self.sent.push_back((sample_time_ns, u_m));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> TwistModel {
        TwistModel {
            a21: -4.0,
            a22: -0.5,
            b_times_l: 2.0,
        }
    }

    /// The exact solution of x' = A x + B u with constant u over t.
    fn exact(x: Vector2<f64>, u: f64, l: f64, t: f64) -> Vector2<f64> {
        let m = model();
        let a = m.a();
        let b = m.b_vec(l);
        // Augmented exponential: d/dt [x; 1] = [A, B u; 0, 0] [x; 1].
        let mut big = nalgebra::Matrix3::zeros();
        big.fixed_view_mut::<2, 2>(0, 0).copy_from(&a);
        big.fixed_view_mut::<2, 1>(0, 2).copy_from(&(b * u));
        let e = (big * t).exp();
        let out = e * nalgebra::Vector3::new(x[0], x[1], 1.0);
        Vector2::new(out[0], out[1])
    }

    #[test]
    fn no_delay_is_no_predictor() {
        assert!(DelayPredictor::new(model(), 0.0).is_none());
    }

    #[test]
    fn the_prediction_is_the_models_solution_with_the_commands_in_flight() {
        let mut p = DelayPredictor::new(model(), 0.03).unwrap();
        let x0 = Vector2::new(0.1, -0.2);
        // Nothing in flight: the measured trolley position for the whole 30 ms.
        let got = p.predict(0, x0, 0.05, 10.0);
        let want = exact(x0, 0.05, 10.0, 0.03);
        assert!((got - want).norm() < 1e-9, "{got} vs {want}");
        // A command sent for the sample at 0 acts from 30 ms on: at the
        // sample at 10 ms it is in flight, and acts for the last 10 ms.
        p.sent(0, -0.1);
        let got = p.predict(10_000_000, x0, 0.05, 10.0);
        let want = exact(exact(x0, 0.05, 10.0, 0.02), -0.1, 10.0, 0.01);
        assert!((got - want).norm() < 1e-9, "{got} vs {want}");
        // At 40 ms it has acted: the sample's measurement holds it.
        let got = p.predict(40_000_000, x0, -0.1, 10.0);
        assert!((got - exact(x0, -0.1, 10.0, 0.03)).norm() < 1e-9);
        assert!(p.sent.is_empty());
    }
}
