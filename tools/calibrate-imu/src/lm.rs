//! Levenberg–Marquardt (the `levenberg-marquardt` crate, MINPACK's algorithm) on a residual
//! function of a parameter vector, with a central-difference Jacobian.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
use nalgebra::{DMatrix, DVector, Dyn};

/// What a fit ended with.
#[derive(Clone, Debug)]
pub struct Fit {
    pub params: DVector<f64>,
    /// Residual function evaluations LM made (the Jacobian's are not counted).
    pub evaluations: usize,
    /// Why LM stopped (`Converged { .. }` when it did).
    pub termination: String,
    pub converged: bool,
    /// Each parameter's 1σ: `√diag(s²·(JᵀJ)⁻¹)` at the solution, `s² = ‖r‖²/(m − n)` (the
    /// residual variance). NaN where `JᵀJ` is singular (a parameter the data do not determine).
    /// One pooled variance for every residual, so residuals of different kinds must be weighted
    /// to one unit first (the gyro fit does).
    pub sigma: Vec<f64>,
    /// The parameters' correlation matrix (rows), from the same covariance.
    pub correlation: Vec<Vec<f64>>,
    /// RMS of the residuals at the solution.
    pub residual_rms: f64,
}

struct Problem<F> {
    f: F,
    x: DVector<f64>,
}

impl<F: Fn(&DVector<f64>) -> DVector<f64>> LeastSquaresProblem<f64, Dyn, Dyn> for Problem<F> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = (self.f)(&self.x);
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let j = jacobian(&self.f, &self.x);
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

fn jacobian(f: &impl Fn(&DVector<f64>) -> DVector<f64>, x: &DVector<f64>) -> DMatrix<f64> {
    let m = f(x).len();
    let mut j = DMatrix::zeros(m, x.len());
    for c in 0..x.len() {
        let h = 1e-6 * x[c].abs().max(1.0);
        let (mut lo, mut hi) = (x.clone(), x.clone());
        lo[c] -= h;
        hi[c] += h;
        let d = (f(&hi) - f(&lo)) / (2.0 * h);
        j.set_column(c, &d);
    }
    j
}

/// The covariance `s²·(JᵀJ)⁻¹` at `x` → (σ, correlation, residual rms).
fn uncertainty(
    f: &impl Fn(&DVector<f64>) -> DVector<f64>,
    x: &DVector<f64>,
) -> (Vec<f64>, Vec<Vec<f64>>, f64) {
    let r = f(x);
    let (m, n) = (r.len(), x.len());
    let rms = (r.norm_squared() / m.max(1) as f64).sqrt();
    let nan = || (vec![f64::NAN; n], vec![vec![f64::NAN; n]; n], rms);
    if m <= n {
        return nan();
    }
    let j = jacobian(f, x);
    let s2 = r.norm_squared() / (m - n) as f64;
    let Some(inv) = (j.transpose() * &j).try_inverse() else {
        return nan();
    };
    let cov = inv * s2;
    let sigma: Vec<f64> = (0..n).map(|i| cov[(i, i)].max(0.0).sqrt()).collect();
    let correlation = (0..n)
        .map(|i| {
            (0..n)
                .map(|k| cov[(i, k)] / (sigma[i] * sigma[k]))
                .collect()
        })
        .collect();
    (sigma, correlation, rms)
}

/// Minimises `‖f(x)‖²` from `x0`.
pub fn minimize(f: impl Fn(&DVector<f64>) -> DVector<f64>, x0: DVector<f64>) -> Fit {
    let (problem, report) = LevenbergMarquardt::new()
        .with_patience(200)
        .minimize(Problem { f, x: x0 });
    let (sigma, correlation, residual_rms) = uncertainty(&problem.f, &problem.x);
    Fit {
        sigma,
        correlation,
        residual_rms,
        params: problem.x,
        evaluations: report.number_of_evaluations,
        converged: report.termination.was_successful(),
        termination: format!("{:?}", report.termination),
    }
}
