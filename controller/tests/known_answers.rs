//! Known answers: Lemma 1 (policy evaluation recovers the Lyapunov solution)
//! and Vrabie's policy iteration on the load-frequency-control example of
//! Vrabie, Pastravanu, Abu-Khalaf, Lewis (Automatica 2009), converging to the
//! Riccati solution.

use controller::laws::policy_evaluation::{Evaluation, Guards, PolicyEvaluator};
use controller::linalg::{care, lyapunov};
use nalgebra::{DMatrix, SMatrix, SVector};

/// RK4 over x' = (A - B K) x with the running cost x^T Q x + u^T R u as an
/// extra state, the control u = -K x evaluated at every integration step.
/// Returns the state and the cost integrated over one step.
fn rk4_closed_loop<const N: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
    k: &SVector<f64, N>,
    q: &SMatrix<f64, N, N>,
    r: f64,
    x: &SVector<f64, N>,
    h: f64,
) -> (SVector<f64, N>, f64) {
    let f = |x: &SVector<f64, N>| {
        let u = -k.dot(x);
        (a * x + b * u, x.dot(&(q * x)) + r * u * u)
    };
    let (k1, c1) = f(x);
    let (k2, c2) = f(&(x + k1 * (h / 2.0)));
    let (k3, c3) = f(&(x + k2 * (h / 2.0)));
    let (k4, c4) = f(&(x + k3 * h));
    (
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0),
        (c1 + 2.0 * c2 + 2.0 * c3 + c4) * (h / 6.0),
    )
}

fn to_dmatrix<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> DMatrix<f64> {
    DMatrix::from_column_slice(R, C, m.as_slice())
}

fn relative(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

/// Lemma 1 on the paper's crane: F fixed (the model-matching gain of the
/// paper-digital design, at l = 20 m), the cost x^T Q x only (eq. 34): the
/// policy evaluation recovers the solution of eq. 38.
#[test]
fn lemma_1_policy_evaluation_recovers_the_lyapunov_solution() {
    let j = 40_000.0 * (144.0 + 2.438f64.powi(2)) / 12.0;
    let a = SMatrix::<f64, 2, 2>::new(0.0, 1.0, -0.01 / j, -0.01 * 12.0 / (2.0 * j));
    let b = SVector::<f64, 2>::new(0.0, 40_000.0 * 9.81 * 12.0 / (2.0 * 20.0 * j));
    let phi_d = 2.5f64.to_radians();
    let w = (b[1] * 0.4 / phi_d).sqrt();
    let f = SVector::<f64, 2>::new(
        (w * w + a[(1, 0)]) / b[1],
        (2.0f64.sqrt() * w + a[(1, 1)]) / b[1],
    );
    let q = SMatrix::<f64, 2, 2>::new(phi_d.powi(-2), 0.0, 0.0, (w * phi_d).powi(-2));
    let h = 1e-3;
    let mut evaluator = PolicyEvaluator::<2, 3>::new(
        [phi_d, w * phi_d],
        100, // T = 0.1 s
        6,
        Guards {
            min_excitation: 1e-12,
            max_condition: 1e12,
        },
    );
    let mut x = SVector::<f64, 2>::new(phi_d, 0.0);
    evaluator.observe(&[x[0], x[1]], 0.0, true);
    let mut estimate = None;
    for _ in 0..600 {
        let (next, cost) = rk4_closed_loop(&a, &b, &f, &q, 0.0, &x, h);
        x = next;
        if let Evaluation::Accepted(p) = evaluator.observe(&[x[0], x[1]], cost, true) {
            estimate = Some(p);
            break;
        }
    }
    let p = to_dmatrix(&estimate.expect("one batch of 6 intervals is accepted"));
    let closed = to_dmatrix(&(a - b * f.transpose()));
    let exact = lyapunov(&closed, &to_dmatrix(&q)).unwrap();
    let rel = relative(&p, &exact);
    assert!(rel < 1e-6, "relative error {rel:e}: {p} vs {exact}");
}

/// Vrabie et al. 2009, section 5 (load frequency control of a power
/// system): from K_0, policy evaluation over 10 intervals of T = 0.05 s, then
/// K_{i+1} = R^-1 B^T P_i, converges to the Riccati solution.
#[test]
fn vrabie_policy_iteration_converges_to_the_riccati_solution() {
    #[rustfmt::skip]
    let a = SMatrix::<f64, 4, 4>::from_row_slice(&[
        -0.0665, 11.5, 0.0, 0.0,
        0.0, -2.5, 2.5, 0.0,
        -9.5, 0.0, -13.736, -13.736,
        0.6, 0.0, 0.0, 0.0,
    ]);
    let b = SVector::<f64, 4>::new(0.0, 0.0, 13.736, 0.0);
    let q = SMatrix::<f64, 4, 4>::identity();
    let r = 1.0;
    let mut k = SVector::<f64, 4>::new(0.8267, 1.7003, 0.7049, 0.4142);
    let mut x = SVector::<f64, 4>::new(0.0, 0.1, 0.0, 0.0);
    let h = 1e-4;
    let mut evaluator = PolicyEvaluator::<4, 10>::new(
        [1.0; 4],
        500, // T = 0.05 s
        10,
        Guards {
            min_excitation: 0.0,
            max_condition: f64::INFINITY,
        },
    );
    evaluator.observe(&[x[0], x[1], x[2], x[3]], 0.0, true);
    // Iterate until the policy stops changing (Vrabie's stopping rule,
    // |P_i - P_i-1| small), as the state's excitation lasts only a few
    // seconds: later batches carry too little information to improve P
    // (that is what the laws' excitation guard is for).
    let mut previous: Option<SMatrix<f64, 4, 4>> = None;
    let mut converged = None;
    let mut updates = 0;
    for _ in 0..(20 * 5000) {
        let (next, cost) = rk4_closed_loop(&a, &b, &k, &q, r, &x, h);
        x = next;
        if let Evaluation::Accepted(p) = evaluator.observe(&[x[0], x[1], x[2], x[3]], cost, true) {
            k = (p * b) / r;
            updates += 1;
            if let Some(prev) = previous {
                if (p - prev).norm() < 1e-3 * p.norm() {
                    converged = Some(p);
                    break;
                }
            }
            previous = Some(p);
        }
    }
    let p = to_dmatrix(&converged.expect("policy iteration converges"));
    assert!(updates <= 6, "took {updates} policy updates");
    let exact = care(
        &to_dmatrix(&a),
        &to_dmatrix(&b),
        &to_dmatrix(&q),
        &DMatrix::from_element(1, 1, r),
    )
    .unwrap();
    let rel = relative(&p, &exact);
    assert!(
        rel < 1e-3,
        "relative error {rel:e} after {updates} updates:\n{p}\nvs\n{exact}"
    );
}
