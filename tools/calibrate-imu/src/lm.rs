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
        let m = (self.f)(&self.x).len();
        let mut j = DMatrix::zeros(m, self.x.len());
        for c in 0..self.x.len() {
            let h = 1e-6 * self.x[c].abs().max(1.0);
            let (mut lo, mut hi) = (self.x.clone(), self.x.clone());
            lo[c] -= h;
            hi[c] += h;
            let d = ((self.f)(&hi) - (self.f)(&lo)) / (2.0 * h);
            j.set_column(c, &d);
        }
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

/// Minimises `‖f(x)‖²` from `x0`.
pub fn minimize(f: impl Fn(&DVector<f64>) -> DVector<f64>, x0: DVector<f64>) -> Fit {
    let (problem, report) = LevenbergMarquardt::new()
        .with_patience(200)
        .minimize(Problem { f, x: x0 });
    Fit {
        params: problem.x,
        evaluations: report.number_of_evaluations,
        converged: report.termination.was_successful(),
        termination: format!("{:?}", report.termination),
    }
}
