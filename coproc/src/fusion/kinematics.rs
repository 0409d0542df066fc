//! Forward kinematics: wheel motion to robot-frame motion (x forward, y left, θ CCW).

use nalgebra::{Matrix3, Vector3};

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

/// Swerve / mecanum: the rigid-body motion that best explains (least squares) each module's
/// displacement vector `[dx, dy]` at its position `[x, y]`.
///
/// A rigid motion (dx, dy, dθ) moves a point at (x, y) by (dx − dθ·y, dy + dθ·x). Stacking that for
/// every module gives an over-determined linear system, solved here by its normal equations.
/// `None` when fewer than two modules are given or they sit on one point.
pub fn modules(positions_m: &[[f64; 2]], displacements_m: &[[f64; 2]]) -> Option<Twist> {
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
    let n = n as f64;
    let ata = Matrix3::new(n, 0.0, -sy, 0.0, n, sx, -sy, sx, sr2);
    // Modules all on one point make the rotation unobservable.
    if ata.determinant().abs() < 1e-12 {
        return None;
    }
    let sol = ata.lu().solve(&rhs)?;
    let t = Twist {
        dx_m: sol[0],
        dy_m: sol[1],
        dtheta_rad: sol[2],
    };
    (t.dx_m.is_finite() && t.dy_m.is_finite() && t.dtheta_rad.is_finite()).then_some(t)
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
    fn differential_turn() {
        let t = differential(-0.3, 0.3, 0.6);
        assert_eq!(t.dx_m, 0.0);
        assert!((t.dtheta_rad - 1.0).abs() < 1e-12);
    }
}
