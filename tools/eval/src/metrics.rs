//! Errors of a trajectory against the truth.

use serde::Serialize;

/// Position and heading errors over a run.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct Errors {
    pub position_rmse_m: f64,
    pub position_max_m: f64,
    pub final_error_m: f64,
    pub heading_rmse_deg: f64,
    /// Samples compared.
    pub samples: usize,
}

/// `est` and `truth` are matched (x, y, yaw) rows.
pub fn errors(est: &[[f64; 3]], truth: &[[f64; 3]]) -> Errors {
    let n = est.len().min(truth.len());
    if n == 0 {
        return Errors::default();
    }
    let (mut se, mut sh, mut mx, mut last) = (0.0, 0.0, 0.0f64, 0.0);
    for (e, t) in est.iter().zip(truth.iter()).take(n) {
        let d = (e[0] - t[0]).hypot(e[1] - t[1]);
        let h = phil_fusion::angle::wrap(e[2] - t[2]).to_degrees();
        se += d * d;
        sh += h * h;
        mx = mx.max(d);
        last = d;
    }
    Errors {
        position_rmse_m: (se / n as f64).sqrt(),
        position_max_m: mx,
        final_error_m: last,
        heading_rmse_deg: (sh / n as f64).sqrt(),
        samples: n,
    }
}
