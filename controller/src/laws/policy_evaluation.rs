//! IRL policy evaluation (paper eq. 41-45, after Vrabie et al. 2009): the
//! value x^T P x of the running policy identified from the trajectory alone,
//! without A.
//!
//! For each interval [t, t+T] the data give one equation (eq. 42)
//!
//! ```text
//! p_bar^T (x_bar(t) - x_bar(t+T)) = integral_t^{t+T} cost dt = V1(t+T) - V1(t)
//! ```
//!
//! with x_bar the quadratic basis (eq. 41): x_i x_j for i <= j, the
//! off-diagonal terms doubled, so that p_bar = [P_11, P_12, ..., P_nn] (the
//! upper triangle by rows). After N intervals the batch least-squares problem
//! min |X p_bar - Y| is solved. Eq. 45 prints p_bar = (X X^T)^-1 X Y with X
//! defined as the N x n(n+1)/2 matrix of stacked rows; with that X the
//! product X X^T is N x N and X Y does not exist, so the printed transposes
//! do not fit. We solve the problem it intends, min |X p_bar - Y|, by a QR
//! factorization updated row by row with Givens rotations (a fixed-size
//! triangular R and Q^T Y: no allocation, no storage of the rows, and none of
//! the squared conditioning of the normal equations (X^T X) p_bar = X^T Y,
//! which lose the 4-state example of the tests).
//!
//! Step (iii) of the paper ("verify whether p_bar satisfies the specified
//! conditions") is made concrete with three guards; a batch that fails one
//! leaves P unchanged:
//!
//! 1. excitation: the least eigenvalue of X^T X / N (= R^T R / N), in scaled
//!    coordinates (x / scale, so that both states weigh alike), must reach
//!    `min_excitation`. Once the twist has decayed the rows are nearly zero
//!    and a least-squares P would be fitted to rounding noise: this is the
//!    guard that keeps P bounded over a whole run;
//! 2. conditioning: the condition number of the scaled X,
//!    sqrt(lambda_max / lambda_min) of X^T X, must stay below `max_condition`
//!    (rows that all point the same way identify only one direction of P);
//! 3. P must be positive definite;
//! 4. the law P leads to must be certified (the caller's test, see
//!    [`crate::certified`]): refused as `Uncertified` otherwise.
//!
//! The data window is a choice (`[controller.irl] window`): separate
//! batches of N intervals (one solve per N T), or the last N intervals
//! solved again at the end of each interval (one solve per T). Each solve
//! is counted, accepted or refused.

use nalgebra::allocator::Allocator;
use nalgebra::{Const, DefaultAllocator, DimDiff, DimSub, SMatrix, SVector, U1};
use protocol::IrlOutcome;

use crate::config::IrlWindow;

impl PolicyEvaluator<2, 3> {
    /// The evaluator of the twist laws: intervals, batch size and guards from
    /// `[controller.irl]`, state scaled by the design's (phi_d, omega_m phi_d).
    pub fn for_twist(
        design: &crate::design::Design,
        config: &crate::config::ControllerConfig,
    ) -> Self {
        PolicyEvaluator::new(
            design.state_scale,
            design.irl_interval_samples,
            config.irl.intervals,
            Guards {
                min_excitation: config.irl.min_excitation,
                max_condition: config.irl.max_condition,
            },
        )
        .with_window(config.irl.window)
    }
}

/// What one observation produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Evaluation<const N: usize> {
    /// The batch is not complete.
    Pending,
    /// A batch was solved and P passed the guards.
    Accepted(SMatrix<f64, N, N>),
    /// A batch was solved (or attempted) and refused.
    Rejected(IrlOutcome),
}

/// The guards' thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guards {
    /// Least eigenvalue of the scaled X^T X / N (0 disables the guard).
    pub min_excitation: f64,
    /// Largest condition number of the scaled X (infinity disables it).
    pub max_condition: f64,
}

/// Batch least-squares policy evaluation for an n-state system with
/// M = n(n+1)/2 unknowns. Allocation-free.
#[derive(Debug, Clone)]
pub struct PolicyEvaluator<const N: usize, const M: usize> {
    scale: SVector<f64, N>,
    interval_samples: u32,
    intervals: usize,
    guards: Guards,
    start_basis: Option<SVector<f64, M>>,
    interval_cost: f64,
    interval_len: u32,
    interval_valid: bool,
    r: SMatrix<f64, M, M>,
    qty: SVector<f64, M>,
    rows: usize,
    window: IrlWindow,
    /// Sliding window: the last N rows, oldest overwritten first
    /// (allocated once, at construction).
    recent: Vec<(SVector<f64, M>, f64)>,
    next_recent: usize,
    accepted: u32,
    rejected: u32,
    last: IrlOutcome,
}

impl<const N: usize, const M: usize> PolicyEvaluator<N, M>
where
    // What nalgebra's symmetric eigendecomposition asks of a dimension; every
    // fixed size meets it.
    Const<N>: DimSub<U1>,
    Const<M>: DimSub<U1>,
    DefaultAllocator: Allocator<Const<N>, DimDiff<Const<N>, U1>>
        + Allocator<DimDiff<Const<N>, U1>>
        + Allocator<Const<M>, DimDiff<Const<M>, U1>>
        + Allocator<DimDiff<Const<M>, U1>>,
{
    /// An evaluator over intervals of `interval_samples` observations,
    /// solving every `intervals` intervals, with the state scaled by `scale`.
    pub fn new(scale: [f64; N], interval_samples: u32, intervals: usize, guards: Guards) -> Self {
        const { assert!(M == N * (N + 1) / 2, "M must be n(n+1)/2") };
        PolicyEvaluator {
            scale: SVector::from(scale),
            interval_samples: interval_samples.max(1),
            intervals,
            guards,
            start_basis: None,
            interval_cost: 0.0,
            interval_len: 0,
            interval_valid: true,
            r: SMatrix::zeros(),
            qty: SVector::zeros(),
            rows: 0,
            window: IrlWindow::Batches,
            recent: Vec::new(),
            next_recent: 0,
            accepted: 0,
            rejected: 0,
            last: IrlOutcome::NoAttempt,
        }
    }

    /// The same evaluator with the data window `window`.
    pub fn with_window(mut self, window: IrlWindow) -> Self {
        self.window = window;
        self.recent = Vec::with_capacity(match window {
            IrlWindow::Batches => 0,
            IrlWindow::Sliding => self.intervals,
        });
        self
    }

    /// The quadratic basis of eq. 41 in scaled coordinates.
    fn basis(&self, x: &SVector<f64, N>) -> SVector<f64, M> {
        let xs = x.component_div(&self.scale);
        let mut out = SVector::<f64, M>::zeros();
        let mut k = 0;
        for i in 0..N {
            for j in i..N {
                let twice = if i == j { 1.0 } else { 2.0 };
                out[k] = twice * xs[i] * xs[j];
                k += 1;
            }
        }
        out
    }

    /// Feeds the state at the end of one step and the cost integrated over
    /// that step (V1's increment, eq. 44). `valid` is false when the step
    /// did not follow the policy being evaluated (u saturated): the interval
    /// is then dropped.
    pub fn observe(&mut self, x: &[f64; N], cost_increment: f64, valid: bool) -> Evaluation<N> {
        self.observe_certified(x, cost_increment, valid, |_| true)
    }

    /// [`PolicyEvaluator::observe`], with a P that passes the guards
    /// accepted only if `certify` holds for it (the law it leads to is
    /// certified), else refused as [`IrlOutcome::Uncertified`].
    pub fn observe_certified(
        &mut self,
        x: &[f64; N],
        cost_increment: f64,
        valid: bool,
        certify: impl FnOnce(&SMatrix<f64, N, N>) -> bool,
    ) -> Evaluation<N> {
        let x = SVector::from(*x);
        let basis = self.basis(&x);
        let Some(start) = self.start_basis else {
            self.start_basis = Some(basis);
            return Evaluation::Pending;
        };
        self.interval_cost += cost_increment;
        self.interval_valid &= valid;
        self.interval_len += 1;
        if self.interval_len < self.interval_samples {
            return Evaluation::Pending;
        }
        let completed = self.interval_valid;
        if completed {
            let row = (start - basis, self.interval_cost);
            match self.window {
                IrlWindow::Batches => {
                    self.add_row(row.0, row.1);
                    self.rows += 1;
                }
                IrlWindow::Sliding => {
                    if self.recent.len() < self.intervals {
                        self.recent.push(row);
                    } else {
                        self.recent[self.next_recent] = row;
                    }
                    self.next_recent = (self.next_recent + 1) % self.intervals;
                    self.rows = self.recent.len();
                }
            }
        }
        self.start_basis = Some(basis);
        self.interval_cost = 0.0;
        self.interval_len = 0;
        self.interval_valid = true;
        // Sliding: a solve at the end of every interval that added a row,
        // once N are in.
        if self.rows < self.intervals || (self.window == IrlWindow::Sliding && !completed) {
            return Evaluation::Pending;
        }
        if self.window == IrlWindow::Sliding {
            self.r = SMatrix::zeros();
            self.qty = SVector::zeros();
            for i in 0..self.recent.len() {
                let (a, y) = self.recent[i];
                self.add_row(a, y);
            }
        }
        let result = match self.solve() {
            Evaluation::Accepted(p) if !certify(&p) => {
                Evaluation::Rejected(IrlOutcome::Uncertified)
            }
            other => other,
        };
        self.r = SMatrix::zeros();
        self.qty = SVector::zeros();
        if self.window == IrlWindow::Batches {
            self.rows = 0;
        }
        match result {
            Evaluation::Accepted(_) => self.accepted += 1,
            Evaluation::Rejected(why) => {
                self.rejected += 1;
                self.last = why;
            }
            Evaluation::Pending => {}
        }
        if let Evaluation::Accepted(_) = result {
            self.last = IrlOutcome::Accepted;
        }
        result
    }

    /// Folds one row (a, y) into R and Q^T Y with Givens rotations.
    fn add_row(&mut self, mut a: SVector<f64, M>, mut y: f64) {
        for i in 0..M {
            if a[i] == 0.0 {
                continue;
            }
            let (rii, ai) = (self.r[(i, i)], a[i]);
            let norm = rii.hypot(ai);
            let (c, s) = (rii / norm, ai / norm);
            for j in i..M {
                let (rij, aj) = (self.r[(i, j)], a[j]);
                self.r[(i, j)] = c * rij + s * aj;
                a[j] = c * aj - s * rij;
            }
            let zi = self.qty[i];
            self.qty[i] = c * zi + s * y;
            y = c * y - s * zi;
        }
    }

    fn solve(&self) -> Evaluation<N> {
        let normal = self.r.transpose() * self.r;
        let eig = normal.symmetric_eigen();
        let (lo, hi) = eig
            .eigenvalues
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
                (lo.min(e), hi.max(e))
            });
        let g = self.guards;
        let excitation = lo / self.rows as f64;
        if g.min_excitation > 0.0 && (excitation.is_nan() || excitation < g.min_excitation) {
            return Evaluation::Rejected(IrlOutcome::LowExcitation);
        }
        // lambda_min <= 0 (rank deficient to rounding) gives NaN: refused.
        let condition = (hi / lo).sqrt();
        if g.max_condition.is_finite() && (condition.is_nan() || condition > g.max_condition) {
            return Evaluation::Rejected(IrlOutcome::IllConditioned);
        }
        // Back-substitution R p_bar = Q^T Y.
        let mut p_bar = SVector::<f64, M>::zeros();
        for i in (0..M).rev() {
            if self.r[(i, i)] == 0.0 {
                return Evaluation::Rejected(IrlOutcome::IllConditioned);
            }
            let tail: f64 = ((i + 1)..M).map(|j| self.r[(i, j)] * p_bar[j]).sum();
            p_bar[i] = (self.qty[i] - tail) / self.r[(i, i)];
        }
        // Unscale: x^T P x = xs^T Ps xs with xs = x / scale.
        let mut p = SMatrix::<f64, N, N>::zeros();
        let mut k = 0;
        for i in 0..N {
            for j in i..N {
                let v = p_bar[k] / (self.scale[i] * self.scale[j]);
                p[(i, j)] = v;
                p[(j, i)] = v;
                k += 1;
            }
        }
        let positive = p.symmetric_eigen().eigenvalues.iter().all(|&e| e > 0.0);
        if positive && p.iter().all(|v| v.is_finite()) {
            Evaluation::Accepted(p)
        } else {
            Evaluation::Rejected(IrlOutcome::NotPositiveDefinite)
        }
    }

    /// Batches accepted so far.
    pub fn accepted(&self) -> u32 {
        self.accepted
    }

    /// Batches refused so far.
    pub fn rejected(&self) -> u32 {
        self.rejected
    }

    /// The last batch's outcome.
    pub fn last_outcome(&self) -> IrlOutcome {
        self.last
    }
}
