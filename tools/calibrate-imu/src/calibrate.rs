//! The whole method: still period → detector threshold → accelerometer fit per multiplier, the
//! best one kept → gyroscope fit.

use std::ops::Range;

use anyhow::{Result, bail};
use nalgebra::Vector3;
use phil_fusion::imu_calibration::{AccelCalibration, GyroCalibration, ImuCalibration};

use crate::gyro::{self, Pose};
use crate::lm::Fit;
use crate::{Sample, accel, detector};

/// Neighbouring static intervals closer than this in gravity direction are one orientation.
const MIN_ROTATION_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// How to calibrate.
#[derive(Clone, Debug)]
pub struct Options {
    /// The initial still period, seconds from the first sample.
    pub init_s: f64,
    /// Width of the static detector's variance window, seconds.
    pub window_s: f64,
    /// Static intervals shorter than this are not used, seconds.
    pub min_interval_s: f64,
    /// The threshold multipliers searched (Tedaldi et al.: small integers).
    pub multipliers: Vec<f64>,
    /// Fewer static intervals than this is no calibration (9 parameters per triad; the paper
    /// recommends 36–50 orientations).
    pub min_intervals: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            init_s: 30.0,
            window_s: 1.0,
            min_interval_s: 1.0,
            multipliers: (2..=10).map(f64::from).collect(),
            min_intervals: 12,
        }
    }
}

/// Mean and standard deviation of both triads over a still stretch: the noise figures.
#[derive(Clone, Copy, Debug)]
pub struct Still {
    pub samples: usize,
    pub accel_mean_g: [f64; 3],
    pub accel_std_g: [f64; 3],
    pub gyro_mean_rad_s: [f64; 3],
    pub gyro_std_rad_s: [f64; 3],
}

impl Still {
    pub fn of(samples: &[Sample]) -> Still {
        let n = samples.len().max(1) as f64;
        let stat = |get: &dyn Fn(&Sample) -> [f64; 3]| {
            let mut mean = [0.0; 3];
            let mut std = [0.0; 3];
            for k in 0..3 {
                mean[k] = samples.iter().map(|s| get(s)[k]).sum::<f64>() / n;
                std[k] = (samples
                    .iter()
                    .map(|s| (get(s)[k] - mean[k]).powi(2))
                    .sum::<f64>()
                    / n)
                    .sqrt();
            }
            (mean, std)
        };
        let (accel_mean_g, accel_std_g) = stat(&|s| s.accel_g);
        let (gyro_mean_rad_s, gyro_std_rad_s) = stat(&|s| s.gyro_rad_s);
        Still {
            samples: samples.len(),
            accel_mean_g,
            accel_std_g,
            gyro_mean_rad_s,
            gyro_std_rad_s,
        }
    }

    pub fn describe(&self) -> String {
        let f =
            |v: [f64; 3], k: f64| format!("[{:.5}, {:.5}, {:.5}]", v[0] * k, v[1] * k, v[2] * k);
        format!(
            "{} samples; accel mean {} g (|a| {:.4} g), σ {} g; gyro mean {} deg/s, σ {} deg/s",
            self.samples,
            f(self.accel_mean_g, 1.0),
            Vector3::from(self.accel_mean_g).norm(),
            f(self.accel_std_g, 1.0),
            f(self.gyro_mean_rad_s, 1f64.to_degrees()),
            f(self.gyro_std_rad_s, 1f64.to_degrees()),
        )
    }
}

/// One multiplier the search tried.
#[derive(Clone, Debug)]
pub struct Trial {
    pub multiplier: f64,
    pub intervals: usize,
    /// Distinct orientations among them (a rotation of more than 5° between neighbours).
    pub orientations: usize,
    /// RMS of the accelerometer fit's magnitude residuals, g (`None`: too few intervals).
    pub residual_rms_g: Option<f64>,
}

/// A `before → after` figure.
#[derive(Clone, Copy, Debug)]
pub struct BeforeAfter {
    pub before: f64,
    pub after: f64,
}

/// One static interval's residuals.
#[derive(Clone, Copy, Debug)]
pub struct IntervalResidual {
    pub start_s: f64,
    pub end_s: f64,
    pub samples: usize,
    /// Magnitude of the interval's mean reading before / after calibration, g.
    pub magnitude_g: BeforeAfter,
    /// Angle between this interval's gravity direction and the previous one's carried here by
    /// the gyro, before / after calibration, degrees (`None` for the first interval).
    pub gravity_direction_deg: Option<BeforeAfter>,
}

/// Everything a calibration found.
#[derive(Clone, Debug)]
pub struct Calibration {
    /// The result, in the axes of the input samples (`robot_from_sensor` identity).
    pub imu: ImuCalibration,
    pub still: Still,
    /// `ς_init`, g².
    pub init_variance_g2: f64,
    pub multiplier: f64,
    pub threshold_g2: f64,
    pub search: Vec<Trial>,
    /// The detector's statistic per sample (for the plot), g².
    pub window_variance_g2: Vec<f64>,
    pub intervals: Vec<Range<usize>>,
    /// Spread (σ) of the static intervals' mean magnitude, g.
    pub magnitude_std_g: BeforeAfter,
    /// RMS of `1 − |a|` over the static intervals, g.
    pub magnitude_rms_error_g: BeforeAfter,
    /// RMS angle between each interval's gravity direction and the previous one's carried by
    /// the gyro: before = identity with the static-mean bias, after = the fit. Degrees.
    pub gravity_direction_rms_deg: BeforeAfter,
    /// Per static interval, in time order.
    pub residuals: Vec<IntervalResidual>,
    pub accel_fit: Fit,
    /// The full gyro model's fit, its residuals weighted by `gyro_weights` (so its
    /// `residual_rms` is ≈ 1): every parameter's σ and correlations, whichever model is applied.
    pub gyro_fit: Fit,
    pub gyro_weights: gyro::Weights,
    /// The full gyro model's parameters (`imu.gyro` when it is the model selected).
    pub gyro_full: GyroCalibration,
    /// The gyro model applied (`imu.gyro`): the one that predicts held-out poses best.
    pub gyro_model: gyro::Model,
    /// Each gyro model's held-out transition error, degrees (`None`: too few poses to split).
    pub gyro_held_out_deg: Option<Vec<(gyro::Model, f64)>>,
}

fn mean_accel(samples: &[Sample], r: &Range<usize>) -> Vector3<f64> {
    samples[r.clone()]
        .iter()
        .map(|s| Vector3::from(s.accel_g))
        .sum::<Vector3<f64>>()
        / r.len() as f64
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}

fn std(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
    rms(v.iter().map(|x| x - m))
}

/// The row rate of a log: the median sample spacing, Hz.
pub fn rate_hz(samples: &[Sample]) -> Option<f64> {
    let mut dt: Vec<f64> = samples.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    let mid = phil_tools_common::stats::percentile(&mut dt, 50.0)?;
    (mid > 0.0).then(|| 1.0 / mid)
}

/// Calibrates both triads from a log that starts with a still period followed by static
/// orientations separated by rotations.
pub fn calibrate(samples: &[Sample], opts: &Options) -> Result<Calibration> {
    if samples.len() < 10 {
        bail!("{} samples: far too few for a calibration", samples.len());
    }
    if let Some(k) = samples.iter().position(|s| {
        !(s.t_s.is_finite() && s.accel_g.iter().chain(&s.gyro_rad_s).all(|v| v.is_finite()))
    }) {
        bail!("sample {k} is not finite");
    }
    if let Some(k) = samples.windows(2).position(|w| w[1].t_s <= w[0].t_s) {
        bail!("sample {}: time does not increase", k + 1);
    }
    let t0 = samples[0].t_s;
    let init_end = samples.partition_point(|s| s.t_s - t0 < opts.init_s);
    let still = Still::of(&samples[..init_end]);
    let duration = samples[samples.len() - 1].t_s - t0;
    if duration <= opts.init_s {
        bail!(
            "no rotations found: the log is {duration:.1} s long, no longer than the {:.0} s \
             initial still period; still period: {}",
            opts.init_s,
            still.describe()
        );
    }
    // The detector counts samples: its window is sized by the mean sample rate (a CSV log
    // without its repeated rows has fewer samples than rows).
    let rate = (samples.len() - 1) as f64 / duration;
    let init_variance = detector::variance_norm(&samples[..init_end]);
    let half = ((opts.window_s * rate / 2.0).round() as usize).max(1);
    let min_len = ((opts.min_interval_s * rate).round() as usize).max(2);
    let variance = detector::window_variance(samples, half);

    let mut search = Vec::new();
    struct Best {
        multiplier: f64,
        residual_g: f64,
        intervals: Vec<Range<usize>>,
        cal: AccelCalibration,
        fit: Fit,
    }
    let mut best: Option<Best> = None;
    for &k in &opts.multipliers {
        let intervals = detector::static_intervals(&variance, k * init_variance, min_len);
        let means: Vec<_> = intervals.iter().map(|r| mean_accel(samples, r)).collect();
        // Still stretches split by a bump are one orientation: count those a rotation separates.
        let orientations = 1 + means
            .windows(2)
            .filter(|w| w[0].angle(&w[1]) > MIN_ROTATION_RAD)
            .count();
        let mut trial = Trial {
            multiplier: k,
            intervals: intervals.len(),
            orientations,
            residual_rms_g: None,
        };
        if orientations >= opts.min_intervals {
            let (cal, fit) = accel::fit(&means);
            let res = rms(accel::residuals(&cal, &means).iter().copied());
            trial.residual_rms_g = Some(res);
            if fit.converged && best.as_ref().is_none_or(|b| res < b.residual_g) {
                best = Some(Best {
                    multiplier: k,
                    residual_g: res,
                    intervals,
                    cal,
                    fit,
                });
            }
        }
        search.push(trial);
    }
    let Some(Best {
        multiplier,
        intervals,
        cal: accel_cal,
        fit: accel_fit,
        ..
    }) = best
    else {
        let most = search.iter().map(|t| t.orientations).max().unwrap_or(0);
        bail!(
            "no rotations found: at most {most} distinct static orientation(s) at any threshold \
             multiplier ({:?}), need at least {} (36–50 orientations recommended, each held still for a \
             few seconds, separated by rotations); still period: {}",
            opts.multipliers,
            opts.min_intervals,
            still.describe()
        );
    };

    let means: Vec<_> = intervals.iter().map(|r| mean_accel(samples, r)).collect();
    let raw_mag: Vec<f64> = means.iter().map(|m| m.norm()).collect();
    let cal_mag: Vec<f64> = means.iter().map(|m| accel_cal.correct(m).norm()).collect();
    let poses: Vec<Pose> = intervals
        .iter()
        .zip(&means)
        .map(|(r, m)| Pose::new(r.clone(), accel_cal.correct(m).normalize()))
        .collect();
    let initial = gyro::initial(samples, &poses);
    let (gyro_full, gyro_fit, gyro_weights) = gyro::fit(samples, &poses);
    if !gyro_fit.converged {
        bail!(
            "the gyroscope fit did not converge ({})",
            gyro_fit.termination
        );
    }
    let gyro_held_out_deg = gyro::cross_validate(samples, &poses);
    let gyro_model = gyro::select(gyro_held_out_deg.as_deref());
    let gyro_cal = if gyro_model == gyro::Model::Full {
        gyro_full.clone()
    } else {
        let (cal, fit, _) = gyro::fit_model(samples, &poses, gyro_model);
        if !fit.converged {
            bail!(
                "the gyroscope fit ({}) did not converge ({})",
                gyro_model.name(),
                fit.termination
            );
        }
        cal
    };
    let (dir_before, dir_after) = (
        gyro::transition_errors_deg(&initial, samples, &poses),
        gyro::transition_errors_deg(&gyro_cal, samples, &poses),
    );
    let t0 = samples[0].t_s;
    let residuals = intervals
        .iter()
        .enumerate()
        .map(|(i, r)| IntervalResidual {
            start_s: samples[r.start].t_s - t0,
            end_s: samples[r.end - 1].t_s - t0,
            samples: r.len(),
            magnitude_g: BeforeAfter {
                before: raw_mag[i],
                after: cal_mag[i],
            },
            gravity_direction_deg: i.checked_sub(1).map(|k| BeforeAfter {
                before: dir_before[k],
                after: dir_after[k],
            }),
        })
        .collect();
    Ok(Calibration {
        imu: ImuCalibration::new(accel_cal, gyro_cal.clone()),
        still,
        init_variance_g2: init_variance,
        multiplier,
        threshold_g2: multiplier * init_variance,
        search,
        window_variance_g2: variance,
        magnitude_std_g: BeforeAfter {
            before: std(&raw_mag),
            after: std(&cal_mag),
        },
        magnitude_rms_error_g: BeforeAfter {
            before: rms(raw_mag.iter().map(|m| 1.0 - m)),
            after: rms(cal_mag.iter().map(|m| 1.0 - m)),
        },
        gravity_direction_rms_deg: BeforeAfter {
            before: rms(dir_before.iter().copied()),
            after: rms(dir_after.iter().copied()),
        },
        residuals,
        intervals,
        accel_fit,
        gyro_fit,
        gyro_weights,
        gyro_full,
        gyro_model,
        gyro_held_out_deg,
    })
}
