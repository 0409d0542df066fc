//! Forward kinematics: wheel motion to robot-frame motion (x forward, y left, θ CCW).

use nalgebra::{Matrix3, Vector3};
use phil_wire::ModuleState;

/// A planar motion (or, divided by time, a velocity) in the robot frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist {
    pub dx_m: f64,
    pub dy_m: f64,
    pub dtheta_rad: f64,
}

impl Twist {
    pub fn scaled(self, k: f64) -> Twist {
        Twist {
            dx_m: self.dx_m * k,
            dy_m: self.dy_m * k,
            dtheta_rad: self.dtheta_rad * k,
        }
    }
}

/// Differential drive: wheel travel to motion; the rotation comes from the wheel difference.
pub fn differential(d_left_m: f64, d_right_m: f64, track_width_m: f64) -> Twist {
    Twist {
        dx_m: (d_left_m + d_right_m) / 2.0,
        dy_m: 0.0,
        dtheta_rad: (d_right_m - d_left_m) / track_width_m,
    }
}

/// One module's displacement `[dx, dy]` (robot frame) between two readings: the distance it
/// rolled along the mean of its two steering directions (exact for a module that turns at a
/// steady rate while it rolls, and the same as the newer angle when it does not turn).
pub fn module_displacement(a: &ModuleState, b: &ModuleState) -> [f64; 2] {
    let d = b.distance_m - a.distance_m;
    let (sa, ca) = a.angle_rad.sin_cos();
    let (sb, cb) = b.angle_rad.sin_cos();
    let (mut c, mut s) = (ca + cb, sa + sb);
    let norm = c.hypot(s);
    if norm > 1e-9 {
        c /= norm;
        s /= norm;
    } else {
        // A half-turn flip between the readings: the newer direction.
        (c, s) = (cb, sb);
    }
    [d * c, d * s]
}

/// The least-squares rigid motion of a set of modules, with what the fit says about itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModuleFit {
    pub twist: Twist,
    /// RMS disagreement of the modules with that one rigid motion (m): large means one slips.
    pub residual_rms_m: f64,
    /// (AᵀA)⁻¹ of the normal equations: each displacement component's variance times this is
    /// the twist's covariance.
    pub normal_inverse: Matrix3<f64>,
}

/// Swerve / mecanum: the rigid-body motion that best explains (least squares) each module's
/// displacement vector `[dx, dy]` at its position `[x, y]`.
///
/// A rigid motion (dx, dy, dθ) moves a point at (x, y) by (dx − dθ·y, dy + dθ·x). Stacking that for
/// every module gives an over-determined linear system, solved here by its normal equations.
/// `None` when fewer than two modules are given, they sit on one point, or the input is not
/// finite.
pub fn fit_modules(positions_m: &[[f64; 2]], displacements_m: &[[f64; 2]]) -> Option<ModuleFit> {
    let n = positions_m.len().min(displacements_m.len());
    if n < 2 {
        return None;
    }
    let (mut sx, mut sy, mut sr2) = (0.0, 0.0, 0.0);
    let mut rhs = Vector3::zeros();
    for (p, d) in positions_m.iter().zip(displacements_m).take(n) {
        let ([x, y], [dx, dy]) = (*p, *d);
        sx += x;
        sy += y;
        sr2 += x * x + y * y;
        rhs += Vector3::new(dx, dy, -y * dx + x * dy);
    }
    let nf = n as f64;
    let ata = Matrix3::new(nf, 0.0, -sy, 0.0, nf, sx, -sy, sx, sr2);
    // Modules all on one point make the rotation unobservable.
    if ata.determinant().abs() < 1e-12 {
        return None;
    }
    let normal_inverse = ata.try_inverse()?;
    let sol = normal_inverse * rhs;
    let twist = Twist {
        dx_m: sol[0],
        dy_m: sol[1],
        dtheta_rad: sol[2],
    };
    if !(twist.dx_m.is_finite() && twist.dy_m.is_finite() && twist.dtheta_rad.is_finite()) {
        return None;
    }
    let sq: f64 = positions_m
        .iter()
        .zip(displacements_m)
        .take(n)
        .map(|([x, y], [dx, dy])| {
            let ex = twist.dx_m - twist.dtheta_rad * y - dx;
            let ey = twist.dy_m + twist.dtheta_rad * x - dy;
            ex * ex + ey * ey
        })
        .sum();
    Some(ModuleFit {
        twist,
        residual_rms_m: (sq / nf).sqrt(),
        normal_inverse,
    })
}

/// [`fit_modules`]' motion alone.
pub fn modules(positions_m: &[[f64; 2]], displacements_m: &[[f64; 2]]) -> Option<Twist> {
    fit_modules(positions_m, displacements_m).map(|f| f.twist)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: [[f64; 2]; 4] = [[0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]];

    fn rigid(t: Twist, positions: &[[f64; 2]]) -> Vec<[f64; 2]> {
        positions
            .iter()
            .map(|[x, y]| [t.dx_m - t.dtheta_rad * y, t.dy_m + t.dtheta_rad * x])
            .collect()
    }

    #[test]
    fn recovers_rigid_motion_exactly() {
        let t = Twist {
            dx_m: 0.1,
            dy_m: -0.05,
            dtheta_rad: 0.2,
        };
        let got = modules(&SQUARE, &rigid(t, &SQUARE)).unwrap();
        assert!((got.dx_m - t.dx_m).abs() < 1e-12);
        assert!((got.dy_m - t.dy_m).abs() < 1e-12);
        assert!((got.dtheta_rad - t.dtheta_rad).abs() < 1e-12);
        // Off-centre, non-square layouts too.
        let odd = [[0.5, 0.2], [0.1, -0.4], [-0.3, 0.0]];
        let got = modules(&odd, &rigid(t, &odd)).unwrap();
        assert!((got.dtheta_rad - t.dtheta_rad).abs() < 1e-12);
    }

    #[test]
    fn degenerate_layouts_are_refused() {
        assert_eq!(modules(&SQUARE[..1], &[[0.0, 0.0]]), None);
        assert_eq!(
            modules(&[[0.1, 0.1], [0.1, 0.1]], &[[0.0; 2], [0.0; 2]]),
            None
        );
    }

    #[test]
    fn fit_reports_a_slipping_module() {
        let t = Twist {
            dx_m: 0.1,
            dy_m: 0.0,
            dtheta_rad: 0.0,
        };
        let mut disp = rigid(t, &SQUARE);
        assert!(fit_modules(&SQUARE, &disp).unwrap().residual_rms_m < 1e-12);
        disp[0][0] += 0.04;
        assert!(fit_modules(&SQUARE, &disp).unwrap().residual_rms_m > 0.01);
    }

    #[test]
    fn a_turning_module_rolls_along_its_mean_direction() {
        let m = |d: f64, a: f64| ModuleState {
            distance_m: d,
            angle_rad: a,
            speed_mps: 0.0,
        };
        let [dx, dy] = module_displacement(&m(0.0, 0.0), &m(1.0, 0.2));
        assert!((dx - 0.1f64.cos()).abs() < 1e-12 && (dy - 0.1f64.sin()).abs() < 1e-12);
        let [dx, dy] = module_displacement(&m(0.0, 0.5), &m(-0.5, 0.5));
        assert!((dx + 0.5 * 0.5f64.cos()).abs() < 1e-12 && (dy + 0.5 * 0.5f64.sin()).abs() < 1e-12);
    }

    #[test]
    fn differential_turn() {
        let t = differential(-0.3, 0.3, 0.6);
        assert_eq!(t.dx_m, 0.0);
        assert!((t.dtheta_rad - 1.0).abs() < 1e-12);
    }
}
