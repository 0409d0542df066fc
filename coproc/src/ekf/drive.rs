//! Drivetrain readings → the robot's mean body twist over one odometry interval.

use nalgebra::{Matrix3, Vector3};
use phil_wire::DriveReading;

use super::config::EkfConfig;

/// Which drivetrain model produced a twist (differential ones carry the track-scale state).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveKind {
    Differential,
    Modules,
    ChassisSpeeds,
}

/// Mean body-frame velocity over an interval (or, for chassis speeds, at an instant).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Twist {
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Yaw rate as the wheels see it (differential: with the nominal track width).
    pub w_rad_s: f64,
    pub kind: DriveKind,
    /// Any wheel/module faster than `wheel_still_mps`.
    pub moving: bool,
    /// Swerve/mecanum: RMS disagreement of the modules with one rigid-body motion (m/s); large
    /// means a module slips.
    pub module_residual_mps: f64,
    /// Interval length (0 for instantaneous chassis speeds).
    pub dt_s: f64,
    /// Variances of `vx`, `vy` and `w` from the noise of the two readings that bound the interval
    /// ([`reading_speed_var`]): ∝ 1/dt², so huge for intervals of microseconds. It does not
    /// accumulate into the position (consecutive intervals share a reading, so their errors
    /// cancel), only into what the twist is compared with.
    pub reading_var: [f64; 3],
}

/// Variance of one wheel's (or module's) mean speed over an interval of `dt_s` at about
/// `speed_mps`, from the noise of the two distance readings that bound it: each is off by the
/// encoder's quantisation (`wheel_distance_sigma_m`) and by the speed times the error of its
/// stamp (`wheel_time_sigma_s`: when the distance was measured vs when it says it was).
pub fn reading_speed_var(cfg: &EkfConfig, speed_mps: f64, dt_s: f64) -> f64 {
    let per_reading =
        cfg.wheel_distance_sigma_m.powi(2) + (speed_mps * cfg.wheel_time_sigma_s).powi(2);
    2.0 * per_reading / (dt_s * dt_s).max(1e-18)
}

/// Why a reading pair gave no twist.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwistError {
    /// The two readings are of different drive kinds or module counts.
    Mismatch,
    /// The module count does not match the configured module positions (or is < 2).
    ModuleCount,
    /// Zero-length interval.
    NoTime,
}

/// Twist over `(t_a, t_b]` from two integrated readings. Distances are used, not the speed
/// fields: the integrated distance is exact however the stamps jitter; speeds are a fallback for
/// robots that send zero distances.
pub fn interval_twist(
    cfg: &EkfConfig,
    a: &DriveReading,
    b: &DriveReading,
    dt_s: f64,
) -> Result<Twist, TwistError> {
    if dt_s <= 0.0 {
        return Err(TwistError::NoTime);
    }
    let still = cfg.wheel_still_mps;
    match (a, b) {
        (
            DriveReading::Differential {
                left_m: la,
                right_m: ra,
                left_mps: lva,
                right_mps: rva,
            },
            DriveReading::Differential {
                left_m: lb,
                right_m: rb,
                left_mps: lvb,
                right_mps: rvb,
            },
        ) => {
            let (mut vl, mut vr) = ((lb - la) / dt_s, (rb - ra) / dt_s);
            let speeds_only = [la, lb, ra, rb].iter().all(|d| **d == 0.0);
            if speeds_only {
                vl = 0.5 * (lva + lvb);
                vr = 0.5 * (rva + rvb);
            }
            let (var_l, var_r) = (
                reading_speed_var(cfg, vl, dt_s),
                reading_speed_var(cfg, vr, dt_s),
            );
            Ok(Twist {
                vx_mps: 0.5 * (vl + vr),
                vy_mps: 0.0,
                w_rad_s: (vr - vl) / cfg.track_width_m,
                kind: DriveKind::Differential,
                moving: vl.abs() > still || vr.abs() > still,
                module_residual_mps: 0.0,
                dt_s,
                reading_var: [
                    0.25 * (var_l + var_r),
                    0.0,
                    (var_l + var_r) / cfg.track_width_m.powi(2),
                ],
            })
        }
        (
            DriveReading::Modules {
                count: ca,
                modules: ma,
            },
            DriveReading::Modules {
                count: cb,
                modules: mb,
            },
        ) => {
            if ca != cb {
                return Err(TwistError::Mismatch);
            }
            let n = *ca as usize;
            if n < 2 || n != cfg.module_positions_m.len() || n > ma.len() {
                return Err(TwistError::ModuleCount);
            }
            // Least squares rigid motion: module i moves by d_i (dx + dy·ẑ×r_i + dθ ẑ×r_i).
            let mut ata = Matrix3::<f64>::zeros();
            let mut atb = Vector3::<f64>::zeros();
            let mut disp = [[0.0f64; 2]; phil_wire::MAX_MODULES];
            let mut moving = false;
            for i in 0..n {
                let [px, py] = cfg.module_positions_m[i];
                let d = mb[i].distance_m - ma[i].distance_m;
                let (sa, ca_) = ma[i].angle_rad.sin_cos();
                let (sb, cb_) = mb[i].angle_rad.sin_cos();
                // Mean steering direction over the interval.
                let (mut dc, mut ds) = (ca_ + cb_, sa + sb);
                let norm = (dc * dc + ds * ds).sqrt();
                if norm > 1e-9 {
                    dc /= norm;
                    ds /= norm;
                } else {
                    dc = cb_;
                    ds = sb;
                }
                let mut dist = d;
                if d == 0.0 && ma[i].distance_m == 0.0 && mb[i].distance_m == 0.0 {
                    dist = 0.5 * (ma[i].speed_mps + mb[i].speed_mps) * dt_s;
                }
                disp[i] = [dist * dc, dist * ds];
                moving |= dist.abs() / dt_s > still;
                let rows = [([1.0, 0.0, -py], disp[i][0]), ([0.0, 1.0, px], disp[i][1])];
                for (row, rhs) in rows {
                    let r = Vector3::from(row);
                    ata += r * r.transpose();
                    atb += r * rhs;
                }
            }
            let sol = ata
                .try_inverse()
                .map(|inv| inv * atb)
                .ok_or(TwistError::ModuleCount)?;
            // Reading noise: every displacement component carries its module's speed variance
            // (× dt², in distance units); least squares propagates it as var · (AᵀA)⁻¹.
            let mean_var = (0..n)
                .map(|i| {
                    let speed = disp[i][0].hypot(disp[i][1]) / dt_s;
                    reading_speed_var(cfg, speed, dt_s)
                })
                .sum::<f64>()
                / n as f64;
            let cov = ata.try_inverse().unwrap_or_else(Matrix3::identity) * mean_var;
            let mut sq = 0.0;
            for (i, d) in disp.iter().enumerate().take(n) {
                let [px, py] = cfg.module_positions_m[i];
                let ex = sol[0] - sol[2] * py - d[0];
                let ey = sol[1] + sol[2] * px - d[1];
                sq += ex * ex + ey * ey;
            }
            Ok(Twist {
                vx_mps: sol[0] / dt_s,
                vy_mps: sol[1] / dt_s,
                w_rad_s: sol[2] / dt_s,
                kind: DriveKind::Modules,
                moving,
                module_residual_mps: (sq / n as f64).sqrt() / dt_s,
                dt_s,
                reading_var: [cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]],
            })
        }
        (DriveReading::ChassisSpeeds { .. }, DriveReading::ChassisSpeeds { .. }) => {
            Ok(chassis_twist(cfg, b))
        }
        _ => Err(TwistError::Mismatch),
    }
}

/// Chassis speeds are instantaneous: they measure the velocity at their own stamp.
pub fn chassis_twist(cfg: &EkfConfig, r: &DriveReading) -> Twist {
    match *r {
        DriveReading::ChassisSpeeds {
            vx_mps,
            vy_mps,
            omega_rad_s,
        } => Twist {
            vx_mps,
            vy_mps,
            w_rad_s: omega_rad_s,
            kind: DriveKind::ChassisSpeeds,
            moving: vx_mps.hypot(vy_mps) > cfg.wheel_still_mps
                || omega_rad_s.abs() * 0.3 > cfg.wheel_still_mps,
            module_residual_mps: 0.0,
            dt_s: 0.0,
            reading_var: [0.0; 3],
        },
        _ => Twist {
            vx_mps: 0.0,
            vy_mps: 0.0,
            w_rad_s: 0.0,
            kind: DriveKind::ChassisSpeeds,
            moving: false,
            module_residual_mps: 0.0,
            dt_s: 0.0,
            reading_var: [0.0; 3],
        },
    }
}

/// Whether the drivetrain reading can be used with this config at all.
pub fn reading_ok(cfg: &EkfConfig, r: &DriveReading) -> bool {
    match r {
        DriveReading::Modules { count, .. } => {
            let n = *count as usize;
            (2..=phil_wire::MAX_MODULES).contains(&n) && n == cfg.module_positions_m.len()
        }
        _ => true,
    }
}
