//! Design-time solvers: the continuous Lyapunov equation and the continuous
//! algebraic Riccati equation (CARE), for any dimension, with nalgebra.
//!
//! These run when a law is built (or in tests), never per sample: they
//! allocate. The per-sample 2x2 Riccati solution of the LQR law is the closed
//! form in [`crate::laws::lqr`].

use nalgebra::DMatrix;
use thiserror::Error;

/// Why a solver could not produce a solution.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolveError {
    /// The matrices do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// The linear system is singular (e.g. A has eigenvalues summing to zero
    /// for the Lyapunov equation: A is not stable).
    #[error("singular system: {0}")]
    Singular(&'static str),
    /// The iteration did not converge.
    #[error("{0} did not converge")]
    NoConvergence(&'static str),
}

fn square(name: &str, m: &DMatrix<f64>) -> Result<usize, SolveError> {
    if m.nrows() != m.ncols() {
        return Err(SolveError::Shape(format!(
            "{name} is {}x{}, not square",
            m.nrows(),
            m.ncols()
        )));
    }
    Ok(m.nrows())
}

/// Solves A^T P + P A = -Q for P (symmetric when Q is), through the
/// Kronecker form (I (x) A^T + A^T (x) I) vec(P) = -vec(Q). Unique when no
/// two eigenvalues of A sum to zero, in particular when A is stable.
pub fn lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, SolveError> {
    let n = square("A", a)?;
    if q.shape() != (n, n) {
        return Err(SolveError::Shape(format!(
            "Q is {}x{}, A is {n}x{n}",
            q.nrows(),
            q.ncols()
        )));
    }
    let eye = DMatrix::<f64>::identity(n, n);
    let at = a.transpose();
    let kron = eye.kronecker(&at) + at.kronecker(&eye);
    let rhs = -DMatrix::from_column_slice(n * n, 1, q.as_slice());
    let vec_p = kron
        .lu()
        .solve(&rhs)
        .ok_or(SolveError::Singular("Lyapunov equation"))?;
    let p = DMatrix::from_column_slice(n, n, vec_p.as_slice());
    Ok((&p + p.transpose()) * 0.5)
}

/// Solves the CARE A^T P + P A - P B R^-1 B^T P + Q = 0 for the stabilizing
/// P, by the matrix sign function of the Hamiltonian (Byers 1987, with
/// determinant scaling), refined by Newton-Kleinman steps until the residual
/// stops shrinking.
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, SolveError> {
    let n = square("A", a)?;
    let m = square("R", r)?;
    if b.shape() != (n, m) || q.shape() != (n, n) {
        return Err(SolveError::Shape(format!(
            "A {n}x{n}, B {}x{}, Q {}x{}, R {m}x{m}",
            b.nrows(),
            b.ncols(),
            q.nrows(),
            q.ncols()
        )));
    }
    let r_inv = r.clone().try_inverse().ok_or(SolveError::Singular("R"))?;
    let s = b * &r_inv * b.transpose();
    let mut h = DMatrix::<f64>::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(&(-&s));
    h.view_mut((n, 0), (n, n)).copy_from(&(-q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));

    let mut z = h;
    let dim = (2 * n) as f64;
    let mut converged = false;
    for _ in 0..100 {
        let det = z.determinant().abs();
        let z_inv = z.clone().try_inverse().ok_or(SolveError::Singular(
            "Hamiltonian (imaginary-axis eigenvalues)",
        ))?;
        let c = if det > 0.0 && det.is_finite() {
            det.powf(-1.0 / dim)
        } else {
            1.0
        };
        let next = (&z * c + z_inv / c) * 0.5;
        let change = (&next - &z).norm() / next.norm();
        z = next;
        if change < 1e-13 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(SolveError::NoConvergence("matrix sign iteration"));
    }
    // [W12; W22 + I] P = -[W11 + I; W21]
    let eye = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&z.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(z.view((n, n), (n, n)) + &eye));
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(z.view((0, 0), (n, n)) + &eye)));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-z.view((n, 0), (n, n))));
    let p = lhs
        .svd(true, true)
        .solve(&rhs, 1e-14)
        .map_err(|_| SolveError::Singular("sign-function subspace"))?;
    let mut p = (&p + p.transpose()) * 0.5;

    // Newton-Kleinman refinement: P <- lyap(A - S P, Q + P S P).
    let mut best = care_residual(a, &s, q, &p);
    for _ in 0..8 {
        let closed = a - &s * &p;
        let candidate = lyapunov(&closed, &(q + &p * &s * &p))?;
        let res = care_residual(a, &s, q, &candidate);
        if res < best {
            best = res;
            p = candidate;
        } else {
            break;
        }
    }
    Ok(p)
}

/// Frobenius norm of the CARE residual with S = B R^-1 B^T.
pub fn care_residual(
    a: &DMatrix<f64>,
    s: &DMatrix<f64>,
    q: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> f64 {
    (a.transpose() * p + p * a - p * s * p + q).norm()
}

/// The LQR gain K = R^-1 B^T P.
pub fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), SolveError> {
    let p = care(a, b, q, r)?;
    let r_inv = r.clone().try_inverse().ok_or(SolveError::Singular("R"))?;
    Ok((r_inv * b.transpose() * &p, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn m(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(rows, cols, v)
    }

    #[test]
    fn lyapunov_matches_the_closed_form_2x2() {
        // A = [0 1; -w^2 -2 z w], Q = diag(q1, q2): the closed form below is
        // solved by hand from the three scalar equations.
        let (w, z, q1, q2): (f64, f64, f64, f64) = (1.5, 0.7, 3.0, 0.5);
        let a = m(2, 2, &[0.0, 1.0, -w * w, -2.0 * z * w]);
        let q = m(2, 2, &[q1, 0.0, 0.0, q2]);
        let p = lyapunov(&a, &q).unwrap();
        let p12 = q1 / (2.0 * w * w);
        let p22 = (q2 + 2.0 * p12) / (4.0 * z * w);
        let p11 = 2.0 * z * w * p12 + w * w * p22;
        let expected = m(2, 2, &[p11, p12, p12, p22]);
        assert!((&p - &expected).norm() < 1e-12, "{p} vs {expected}");
    }

    #[test]
    fn care_matches_the_closed_form_for_the_double_integrator() {
        // A = [0 1; 0 0], B = [0; 1], Q = diag(q, 0)... with Q = I, R = 1:
        // P = [sqrt 3, 1; 1, sqrt 3], K = [1, sqrt 3].
        let a = m(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = m(2, 1, &[0.0, 1.0]);
        let (k, p) = lqr_gain(&a, &b, &DMatrix::identity(2, 2), &m(1, 1, &[1.0])).unwrap();
        let s3 = 3f64.sqrt();
        assert!((&p - m(2, 2, &[s3, 1.0, 1.0, s3])).norm() < 1e-12, "{p}");
        assert!((&k - m(1, 2, &[1.0, s3])).norm() < 1e-12, "{k}");
    }

    #[test]
    fn random_stable_systems_have_small_residuals() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        for trial in 0..50 {
            let n = 2 + trial % 4;
            let mut a = DMatrix::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
            // Shift the spectrum into the left half plane.
            let shift = a
                .clone()
                .complex_eigenvalues()
                .iter()
                .map(|e| e.re)
                .fold(f64::MIN, f64::max);
            a -= DMatrix::identity(n, n) * (shift + 0.5);
            let l = DMatrix::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
            let q = &l * l.transpose() + DMatrix::identity(n, n) * 0.1;
            let p = lyapunov(&a, &q).unwrap();
            let res = (a.transpose() * &p + &p * &a + &q).norm() / q.norm();
            assert!(res < 1e-9, "trial {trial}: lyapunov residual {res}");

            let b = DMatrix::from_fn(n, 1 + trial % 2, |_, _| rng.gen_range(-1.0..1.0));
            let r = DMatrix::identity(b.ncols(), b.ncols());
            let p = care(&a, &b, &q, &r).unwrap();
            let s = &b * &b.transpose();
            let res = care_residual(&a, &s, &q, &p) / q.norm();
            assert!(res < 1e-9, "trial {trial}: care residual {res}");
            // The stabilizing solution: A - S P is stable.
            let closed = &a - &s * &p;
            assert!(closed.complex_eigenvalues().iter().all(|e| e.re < 0.0));
        }
    }

    #[test]
    fn shape_errors_are_named() {
        let e = lyapunov(&DMatrix::zeros(2, 3), &DMatrix::zeros(2, 2)).unwrap_err();
        assert!(e.to_string().contains("2x3"), "{e}");
    }
}
