//! Synthetic calibration logs with exact, analytic truth: an initial still period, then static
//! orientations (uniformly random) joined by rotations about a fixed body axis whose angle
//! follows `Θ·(1 − cos(πt/T))/2`, so the true body rate is `axis·θ̇` at any instant. The sensor
//! reports the truth through a known miscalibration ([`AccelCalibration::distort`],
//! [`GyroCalibration::distort`]) plus white Gaussian noise.

use nalgebra::{UnitQuaternion, Vector3};
use phil_fusion::imu_calibration::{AccelCalibration, GyroCalibration};

use crate::Sample;

/// What to simulate.
#[derive(Clone, Debug)]
pub struct Spec {
    pub rate_hz: f64,
    pub init_s: f64,
    /// Orientations after the initial one.
    pub orientations: usize,
    pub static_s: f64,
    pub rotation_s: f64,
    pub accel_noise_g: f64,
    pub gyro_noise_rad_s: f64,
    /// The sensor's true miscalibration.
    pub accel: AccelCalibration,
    pub gyro: GyroCalibration,
    pub seed: u64,
}

impl Default for Spec {
    /// A navX-like sensor: noise as measured on the 2018 study's still logs (≈ 0.002 g,
    /// ≈ 0.08 deg/s), misalignments of a few mrad, scales within 3 %.
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            init_s: 30.0,
            orientations: 45,
            static_s: 4.0,
            rotation_s: 1.5,
            accel_noise_g: 0.002,
            gyro_noise_rad_s: 0.0015,
            accel: AccelCalibration {
                misalignment: [0.004, -0.003, 0.006],
                scale: [1.012, 0.985, 1.021],
                bias_g: [0.031, -0.018, 0.024],
            },
            gyro: GyroCalibration {
                misalignment: [0.005, -0.004, 0.003, -0.006, 0.002, 0.007],
                scale: [1.015, 0.975, 1.03],
                bias_rad_s: [0.012, -0.008, 0.005],
            },
            seed: 7,
        }
    }
}

/// Deterministic Gaussian noise (xorshift64*, Box–Muller).
pub struct Noise(u64);

impl Noise {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    pub fn gauss(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn vector(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.gauss(), self.gauss(), self.gauss()) * sigma
    }
}

/// The log, and the true orientation (world from body) at each sample.
pub fn generate(spec: &Spec) -> (Vec<Sample>, Vec<UnitQuaternion<f64>>) {
    let mut noise = Noise::new(spec.seed);
    let dt = 1.0 / spec.rate_hz;
    let (mut samples, mut truth) = (Vec::new(), Vec::new());
    let mut emit = |q: UnitQuaternion<f64>, w: Vector3<f64>, noise: &mut Noise| {
        // Specific force of a body at rest: +1 g along world up, in body axes.
        let f = q.inverse_transform_vector(&Vector3::z());
        let a = spec.accel.distort(&f) + noise.vector(spec.accel_noise_g);
        let g = spec.gyro.distort(&w) + noise.vector(spec.gyro_noise_rad_s);
        samples.push(Sample {
            t_s: samples.len() as f64 * dt,
            accel_g: a.into(),
            gyro_rad_s: g.into(),
        });
        truth.push(q);
    };
    let mut q = UnitQuaternion::identity();
    let still = |n: f64| (n * spec.rate_hz).round() as usize;
    for _ in 0..still(spec.init_s) {
        emit(q, Vector3::zeros(), &mut noise);
    }
    for _ in 0..spec.orientations {
        let next = random_orientation(&mut noise);
        let delta = q.inverse() * next;
        let (axis, angle) = delta.axis_angle().unwrap_or((Vector3::x_axis(), 0.0));
        let n = still(spec.rotation_s);
        let period = n as f64 * dt;
        let start = q;
        for k in 1..=n {
            let t = k as f64 * dt;
            let phase = std::f64::consts::PI * t / period;
            let theta = angle * (1.0 - phase.cos()) / 2.0;
            let theta_dot = angle * std::f64::consts::PI / (2.0 * period) * phase.sin();
            q = start * UnitQuaternion::from_axis_angle(&axis, theta);
            emit(q, axis.into_inner() * theta_dot, &mut noise);
        }
        q = next;
        for _ in 0..still(spec.static_s) {
            emit(q, Vector3::zeros(), &mut noise);
        }
    }
    (samples, truth)
}

/// Uniform on SO(3) (Shoemake).
fn random_orientation(noise: &mut Noise) -> UnitQuaternion<f64> {
    let (u1, u2, u3) = (noise.uniform(), noise.uniform(), noise.uniform());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    ))
}
