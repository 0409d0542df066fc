//! IMU pre-processing, after the 2018 WPI PHIL study: a static detector (windowed variance
//! against a threshold learned from a known-still interval, Tedaldi et al. 2014), the mounting
//! tilt from gravity, and the accelerometer bias re-estimated in every static interval.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::config::EkfConfig;

/// Samples the static-detector window holds (at 200 Hz this caps the window at 0.16 s).
pub const WINDOW_CAP: usize = 32;

#[derive(Clone, Copy, Debug, Default)]
struct WinSample {
    t_us: u64,
    accel: [f64; 3],
    gyro: [f64; 3],
    has_gyro: bool,
}

/// Running sums of the known-still learning interval.
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: u64,
    sum: [f64; 3],
    sum_sq: [f64; 3],
    start_us: u64,
    last_us: u64,
}

impl Moments {
    fn add(&mut self, t_us: u64, v: &[f64; 3]) {
        if self.n == 0 {
            self.start_us = t_us;
        }
        self.n += 1;
        self.last_us = t_us;
        for (i, x) in v.iter().enumerate() {
            self.sum[i] += x;
            self.sum_sq[i] += x * x;
        }
    }
    fn mean(&self) -> [f64; 3] {
        let n = self.n.max(1) as f64;
        [self.sum[0] / n, self.sum[1] / n, self.sum[2] / n]
    }
    /// Trace of the covariance.
    fn var_trace(&self) -> f64 {
        let n = self.n.max(1) as f64;
        (0..3)
            .map(|i| (self.sum_sq[i] / n - (self.sum[i] / n).powi(2)).max(0.0))
            .sum()
    }
    fn span_s(&self) -> f64 {
        self.last_us.saturating_sub(self.start_us) as f64 * 1e-6
    }
}

/// What one IMU sample told the pre-processor.
#[derive(Clone, Copy, Debug, Default)]
pub struct ImuFrame {
    /// Specific force in the levelled robot frame, bias removed, gravity removed (m/s²).
    pub accel_level_m_s2: Option<[f64; 3]>,
    /// Robot is standing still (IMU quiet, and wheels still if the robot has wheels).
    pub is_static: bool,
    /// This sample started a new static interval.
    pub static_started: bool,
}

/// Pre-processor state; `Copy`-sized so that saved history states stay cheap.
#[derive(Clone, Debug)]
pub struct ImuPre {
    win: [WinSample; WINDOW_CAP],
    head: usize,
    len: usize,
    learn_acc: Moments,
    learn_gyro: Moments,
    learn_gyro_n: u64,
    pub learned: bool,
    thr_acc_var: f64,
    thr_gyro_var: f64,
    /// Rotation from the IMU's (robot-axis-mapped) frame to the levelled robot frame.
    pub r_level: Matrix3<f64>,
    /// Accelerometer bias in the levelled frame (m/s²), from the latest static interval.
    pub accel_bias_m_s2: [f64; 3],
    static_now: bool,
    interval: Moments,
}

impl Default for ImuPre {
    fn default() -> Self {
        Self {
            win: [WinSample::default(); WINDOW_CAP],
            head: 0,
            len: 0,
            learn_acc: Moments::default(),
            learn_gyro: Moments::default(),
            learn_gyro_n: 0,
            learned: false,
            thr_acc_var: f64::INFINITY,
            thr_gyro_var: f64::INFINITY,
            r_level: Matrix3::identity(),
            accel_bias_m_s2: [0.0; 3],
            static_now: false,
            interval: Moments::default(),
        }
    }
}

impl ImuPre {
    /// Feeds one sample. `wheels_still`: `Some(true/false)` when the robot reports wheels,
    /// `None` when it has none (then the IMU alone decides). `gyro_bias` is the filter's
    /// current z-bias estimate.
    ///
    /// Long on purpose: the static detector's windows and the calibration they feed are updated
    /// together, sample by sample, from the same running sums.
    pub fn push(
        &mut self,
        cfg: &EkfConfig,
        t_us: u64,
        accel: Option<[f64; 3]>,
        gyro: Option<[f64; 3]>,
        wheels_still: Option<bool>,
        gyro_bias_rad_s: f64,
    ) -> ImuFrame {
        let Some(a) = accel else {
            // Without an accelerometer there is no static detector; ZUPTs need one.
            self.static_now = false;
            return ImuFrame::default();
        };
        let known_still = wheels_still.unwrap_or(true);
        // Window.
        let idx = (self.head + self.len) % WINDOW_CAP;
        self.win[idx] = WinSample {
            t_us,
            accel: a,
            gyro: gyro.unwrap_or([0.0; 3]),
            has_gyro: gyro.is_some(),
        };
        if self.len < WINDOW_CAP {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % WINDOW_CAP;
        }
        let window_us = (cfg.static_window_s * 1e6) as u64;
        while self.len > 1 && t_us.saturating_sub(self.win[self.head].t_us) > window_us {
            self.head = (self.head + 1) % WINDOW_CAP;
            self.len -= 1;
        }

        // Learning from the known-still interval.
        if !self.learned {
            if known_still {
                self.learn_acc.add(t_us, &a);
                if let Some(g) = gyro {
                    self.learn_gyro.add(t_us, &g);
                    self.learn_gyro_n += 1;
                }
                if self.learn_acc.span_s() >= cfg.static_learn_s && self.learn_acc.n >= 10 {
                    self.finish_learning(cfg);
                }
            } else {
                self.learn_acc = Moments::default();
                self.learn_gyro = Moments::default();
                self.learn_gyro_n = 0;
            }
        }

        let level = self.r_level * Vector3::from(a);
        let lin = [
            level[0] - self.accel_bias_m_s2[0],
            level[1] - self.accel_bias_m_s2[1],
            level[2] - self.accel_bias_m_s2[2] - cfg.gravity_m_s2,
        ];
        if !self.learned {
            return ImuFrame {
                accel_level_m_s2: Some(lin),
                is_static: false,
                static_started: false,
            };
        }

        // Static test on the window.
        let mut acc = Moments::default();
        let mut gyr = Moments::default();
        let mut all_gyro = true;
        for k in 0..self.len {
            let s = &self.win[(self.head + k) % WINDOW_CAP];
            acc.add(s.t_us, &s.accel);
            if s.has_gyro {
                gyr.add(s.t_us, &s.gyro);
            } else {
                all_gyro = false;
            }
        }
        let enough = self.len >= 3 && acc.span_s() >= 0.5 * cfg.static_window_s;
        // Quiet, and at rest: a steady push (a robot shoved sideways at a constant 4 m/s²) is
        // as quiet as standing still, but its mean specific force is not gravity plus the bias
        // (to within how far the bias drifts between standstills).
        let m = self.r_level * Vector3::from(acc.mean());
        let mean_lin = Vector3::new(
            m[0] - self.accel_bias_m_s2[0],
            m[1] - self.accel_bias_m_s2[1],
            m[2] - self.accel_bias_m_s2[2] - cfg.gravity_m_s2,
        );
        let at_rest = mean_lin.norm() < cfg.static_max_accel_m_s2;
        let mut quiet = enough && at_rest && acc.var_trace() < self.thr_acc_var;
        if quiet && all_gyro && gyr.n > 0 {
            let rate = (gyr.mean()[2] - gyro_bias_rad_s).abs();
            quiet = gyr.var_trace() < self.thr_gyro_var && rate < cfg.static_max_rate_rad_s;
        }
        let is_static = quiet && known_still;
        let started = is_static && !self.static_now;
        if started {
            self.interval = Moments::default();
        }
        self.static_now = is_static;
        if is_static {
            // Accelerometer bias, re-estimated in every static interval (tilt fixed at learning).
            self.interval.add(t_us, &[level[0], level[1], level[2]]);
            if self.interval.n >= 5 {
                let m = self.interval.mean();
                self.accel_bias_m_s2 = [m[0], m[1], m[2] - cfg.gravity_m_s2];
            }
        }
        ImuFrame {
            accel_level_m_s2: Some(lin),
            is_static,
            static_started: started,
        }
    }

    fn finish_learning(&mut self, cfg: &EkfConfig) {
        self.learned = true;
        let f = cfg.static_threshold_factor;
        self.thr_acc_var = (f * self.learn_acc.var_trace()).max(cfg.static_min_accel_var_m2_s4);
        self.thr_gyro_var = if self.learn_gyro_n > 0 {
            (f * self.learn_gyro.var_trace()).max(cfg.static_min_gyro_var_rad2_s2)
        } else {
            f64::INFINITY
        };
        // Mounting tilt: the rotation that takes the measured gravity direction to +z.
        let m = Vector3::from(self.learn_acc.mean());
        let norm = m.norm();
        if norm > 0.5 * cfg.gravity_m_s2 && norm < 2.0 * cfg.gravity_m_s2 {
            let r =
                Rotation3::rotation_between(&m, &Vector3::z()).unwrap_or_else(Rotation3::identity);
            self.r_level = *r.matrix();
            self.accel_bias_m_s2 = [0.0, 0.0, norm - cfg.gravity_m_s2];
        }
    }

    /// Accelerometer tilt (rad) removed by the base-frame rotation.
    pub fn tilt_rad(&self) -> f64 {
        let c = self.r_level[(2, 2)].clamp(-1.0, 1.0);
        c.acos()
    }
}
