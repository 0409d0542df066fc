//! Drivetrain readings → the robot's mean body twist over one odometry interval.

use phil_wire::{DriveReading, ModuleState};

use crate::kinematics;

use super::config::EkfConfig;

/// Which drivetrain model produced a twist (differential ones carry the track-scale state).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveKind {
    Differential,
    Modules,
    ChassisSpeeds,
}

/// What the wheels say of the robot's motion: its mean body-frame velocity over an interval (or,
/// for chassis speeds, at an instant), with how far to trust it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelVelocity {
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
    /// Interval length (0 for chassis speeds at an instant: the newest sample's, before the
    /// next one is in).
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

/// WheelVelocity over `(t_a, t_b]` from two integrated readings. Distances are used, not the speed
/// fields: the integrated distance is exact however the stamps jitter; speeds are a fallback for
/// robots that send zero distances.
///
/// Long on purpose: one `match` over the drive kinds (differential, modules, chassis speeds),
/// each arm a few lines of kinematics.
pub fn interval_twist(
    cfg: &EkfConfig,
    a: &DriveReading,
    b: &DriveReading,
    dt_s: f64,
) -> Result<WheelVelocity, TwistError> {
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
            Ok(WheelVelocity {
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
            let mut disp = [[0.0f64; 2]; phil_wire::MAX_MODULES];
            let mut moving = false;
            for i in 0..n {
                disp[i] = kinematics::module_displacement(&ma[i], &mb[i]);
                // Robots that send zero distances: the mean reported speed along the same
                // direction.
                if ma[i].distance_m == 0.0 && mb[i].distance_m == 0.0 {
                    let dir = kinematics::module_displacement(
                        &ModuleState {
                            distance_m: 0.0,
                            ..ma[i]
                        },
                        &ModuleState {
                            distance_m: 1.0,
                            ..mb[i]
                        },
                    );
                    let dist = 0.5 * (ma[i].speed_mps + mb[i].speed_mps) * dt_s;
                    disp[i] = [dir[0] * dist, dir[1] * dist];
                }
                moving |= disp[i][0].hypot(disp[i][1]) / dt_s > still;
            }
            let fit = kinematics::fit_modules(&cfg.module_positions_m[..n], &disp[..n])
                .ok_or(TwistError::ModuleCount)?;
            // Reading noise: every displacement component carries its module's speed variance
            // (× dt², in distance units); least squares propagates it as var · (AᵀA)⁻¹.
            let mean_var = disp[..n]
                .iter()
                .map(|d| reading_speed_var(cfg, d[0].hypot(d[1]) / dt_s, dt_s))
                .sum::<f64>()
                / n as f64;
            let cov = fit.normal_inverse * mean_var;
            Ok(WheelVelocity {
                vx_mps: fit.twist.dx_m / dt_s,
                vy_mps: fit.twist.dy_m / dt_s,
                w_rad_s: fit.twist.dtheta_rad / dt_s,
                kind: DriveKind::Modules,
                moving,
                module_residual_mps: fit.residual_rms_m / dt_s,
                dt_s,
                reading_var: [cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]],
            })
        }
        (DriveReading::ChassisSpeeds { .. }, DriveReading::ChassisSpeeds { .. }) => {
            // The interval's mean: the trapezoid of the speeds at its two ends (the speed at
            // one end, held over the interval, turns with the robot: a glide at 180°/s would
            // drift 0.9° off its line per 10 ms interval).
            let (ta, tb) = (chassis_twist(cfg, a), chassis_twist(cfg, b));
            Ok(WheelVelocity {
                vx_mps: 0.5 * (ta.vx_mps + tb.vx_mps),
                vy_mps: 0.5 * (ta.vy_mps + tb.vy_mps),
                w_rad_s: 0.5 * (ta.w_rad_s + tb.w_rad_s),
                moving: ta.moving || tb.moving,
                dt_s,
                ..tb
            })
        }
        _ => Err(TwistError::Mismatch),
    }
}

/// Chassis speeds are instantaneous: they measure the velocity at their own stamp.
pub fn chassis_twist(cfg: &EkfConfig, r: &DriveReading) -> WheelVelocity {
    match *r {
        DriveReading::ChassisSpeeds {
            vx_mps,
            vy_mps,
            omega_rad_s,
        } => WheelVelocity {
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
        _ => WheelVelocity {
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
