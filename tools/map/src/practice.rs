//! A synthetic practice space with exact truth: a room with tags taped at random heights and
//! yaws on its walls and on carts, a robot driving a mapping lap, and the sensors it records
//! (wheels with scale error and slip, a gyro with scale error, bias and noise, cameras seeing
//! tag corners through a distorted lens with pixel noise and a few misreads).
//!
//! [`PracticeSpace::generate`] makes everything from one seed; [`PracticeSpace::problem`] is the
//! phil-map input. The room and the lap ([`PracticeSpace::tags`], [`PracticeSpace::pose_at`])
//! can drive a renderer instead of the projected corners (phil-demo's practice space).

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use phil_camera_model::geometry::{Mount, isometry_from_pose2d, tag_corners};
use phil_camera_model::model::{CameraModel, Distortion};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use super::odometry::Pose2;
use super::problem::{HeadingSample, MapCamera, MapProblem, Measurement, Observation, WheelSample};

/// What to generate.
#[derive(Clone, Debug)]
pub struct PracticeConfig {
    pub seed: u64,
    /// Room floor: x ∈ [0, length], y ∈ [0, width] (m).
    pub length_m: f64,
    pub width_m: f64,
    pub wall_tags: usize,
    pub cart_tags: usize,
    pub tag_size_m: f64,
    /// Least distance between two tags' centres (m): 0 lets tags overlap, which the synthetic
    /// observations here ignore but a rendered room turns into tags hidden behind others.
    pub min_tag_gap_m: f64,
    pub duration_s: f64,
    pub speed_m_s: f64,
    pub camera_fps: f64,
    /// Corner noise (px, 1σ) and the share of detections that are misreads (wrong id or a
    /// corner off by tens of pixels).
    pub pixel_sigma_px: f64,
    pub misread_share: f64,
    /// Wheel distance scale error (both wheels), extra left/right difference, and per-sample
    /// slip (relative, 1σ).
    pub wheel_scale_error: f64,
    pub wheel_slip: f64,
    /// Gyro scale error, bias (rad/s) and angle noise per sample (rad).
    pub gyro_scale_error: f64,
    pub gyro_bias_rad_s: f64,
    pub gyro_noise_rad: f64,
    /// Tags moved from their nominal pose after the layout was written: (id, shift in field
    /// coordinates, m). The observations see the moved tags; [`PracticeSpace::nominal`] is the
    /// layout before.
    pub moved: Vec<(u32, [f64; 3])>,
    /// One camera whose images do not match its calibration, as a badly calibrated camera's.
    pub bad_camera: Option<BadCamera>,
}

/// A camera (index into the mounts) that sees through focal lengths `focal_factor` times the
/// calibration it reports, with its own pixel noise and misread share.
#[derive(Clone, Copy, Debug)]
pub struct BadCamera {
    pub index: usize,
    pub focal_factor: f64,
    pub pixel_sigma_px: f64,
    pub misread_share: f64,
}

impl Default for PracticeConfig {
    /// A 10 × 8 m room, 24 wall and 8 cart tags (6.5″ 36h11), a 60 s lap at 0.6 m/s, two
    /// 1280×800 cameras at 20 fps; wheels 1.5 % long with 1 % slip; gyro 0.5 % scale,
    /// 0.05°/s bias.
    fn default() -> Self {
        Self {
            seed: 1,
            length_m: 10.0,
            width_m: 8.0,
            wall_tags: 24,
            cart_tags: 8,
            tag_size_m: 0.1651,
            min_tag_gap_m: 0.0,
            duration_s: 60.0,
            speed_m_s: 0.6,
            camera_fps: 20.0,
            pixel_sigma_px: 0.5,
            misread_share: 0.01,
            wheel_scale_error: 0.015,
            wheel_slip: 0.01,
            gyro_scale_error: 0.005,
            gyro_bias_rad_s: 0.05_f64.to_radians(),
            gyro_noise_rad: 0.0003,
            moved: Vec::new(),
            bad_camera: None,
        }
    }
}

/// The generated space.
#[derive(Clone, Debug)]
pub struct PracticeSpace {
    pub config: PracticeConfig,
    /// Where the tags really are (WPILib tag frames, field = room coordinates).
    pub tags: BTreeMap<u32, Isometry3<f64>>,
    /// The layout before [`PracticeConfig::moved`] was applied.
    pub nominal: BTreeMap<u32, Isometry3<f64>>,
    pub mounts: Vec<Mount>,
    pub camera_model: CameraModel,
    /// True robot poses at 100 Hz.
    pub truth: Vec<(f64, Pose2)>,
    pub problem: MapProblem,
    /// Detections turned into misreads.
    pub misreads: usize,
}

/// The room's lap: an ellipse around the room centre with a slow weave, so the cameras see the
/// walls and carts from changing angles.
fn lap_pose(cfg: &PracticeConfig, t_s: f64) -> Pose2 {
    let (cx, cy) = (cfg.length_m / 2.0, cfg.width_m / 2.0);
    let (a, b) = (0.3 * cfg.length_m, 0.28 * cfg.width_m);
    // Arc length ≈ speed × t on an ellipse: advance the angle by the local speed.
    let perimeter = std::f64::consts::PI * (3.0 * (a + b) - ((3.0 * a + b) * (a + 3.0 * b)).sqrt());
    let phase = std::f64::consts::TAU * cfg.speed_m_s * t_s / perimeter;
    let weave = 1.0 + 0.08 * (3.0 * phase).sin();
    let at = |p: f64| {
        let w = 1.0 + 0.08 * (3.0 * p).sin();
        (cx + a * w * p.cos(), cy + b * w * p.sin())
    };
    let (x, y) = (cx + a * weave * phase.cos(), cy + b * weave * phase.sin());
    let (x2, y2) = at(phase + 1e-4);
    [x, y, (y2 - y).atan2(x2 - x)]
}

impl PracticeSpace {
    /// A wall tag: on one of the four walls, facing into the room, yawed ±25°, tilted ±10°.
    fn wall_tag(rng: &mut StdRng, l: f64, w: f64) -> Isometry3<f64> {
        let wall = rng.random_range(0..4);
        let along = rng.random_range(0.1..0.9);
        let (x, y, face) = match wall {
            0 => (along * l, 0.0, std::f64::consts::FRAC_PI_2),
            1 => (l, along * w, std::f64::consts::PI),
            2 => (along * l, w, -std::f64::consts::FRAC_PI_2),
            _ => (0.0, along * w, 0.0),
        };
        let yaw = face + rng.random_range(-25.0_f64..25.0).to_radians();
        let pitch = rng.random_range(-10.0_f64..10.0).to_radians();
        let z = rng.random_range(0.3..1.8);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, pitch, yaw),
        )
    }

    /// A cart tag: near the room centre, inside the lap, any yaw.
    fn cart_tag(rng: &mut StdRng, l: f64, w: f64) -> Isometry3<f64> {
        let r = rng.random_range(0.0..0.45);
        let ang = rng.random_range(0.0..std::f64::consts::TAU);
        let (x, y) = (
            l / 2.0 + r * 0.3 * l * ang.cos(),
            w / 2.0 + r * 0.28 * w * ang.sin(),
        );
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let z = rng.random_range(0.4..1.2);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    /// Generates the room, the lap and the recordings.
    pub fn generate(config: &PracticeConfig) -> Self {
        let cfg = config.clone();
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        let mut nominal = BTreeMap::new();
        let (l, w) = (cfg.length_m, cfg.width_m);
        // Wall tags, then cart tags, each taped at least `min_tag_gap_m` from the others (a
        // crowded config gives up after a few hundred tries rather than looping).
        let min_gap_m = cfg.min_tag_gap_m;
        let kinds = std::iter::repeat_n(false, cfg.wall_tags)
            .chain(std::iter::repeat_n(true, cfg.cart_tags));
        for (id, cart) in (0u32..).zip(kinds) {
            let draw = |rng: &mut StdRng| {
                if cart {
                    Self::cart_tag(rng, l, w)
                } else {
                    Self::wall_tag(rng, l, w)
                }
            };
            let mut pose = draw(&mut rng);
            for _ in 0..500 {
                let p = pose.translation.vector;
                if nominal
                    .values()
                    .all(|t: &Isometry3<f64>| (t.translation.vector - p).norm() >= min_gap_m)
                {
                    break;
                }
                pose = draw(&mut rng);
            }
            nominal.insert(id, pose);
        }
        let mut tags = nominal.clone();
        for (mid, shift) in &cfg.moved {
            if let Some(t) = tags.get_mut(mid) {
                t.translation.vector += Vector3::from(*shift);
            }
        }
        let mounts = vec![
            // Front, tilted up 10°; left side, tilted up 15°.
            Mount::new([0.3, 0.0, 0.5], [0.0, -10f64.to_radians(), 0.0]),
            Mount::new(
                [0.0, 0.3, 0.45],
                [0.0, -15f64.to_radians(), 90f64.to_radians()],
            ),
        ];
        let camera_model = CameraModel {
            width_px: 1280,
            height_px: 800,
            fx_px: 910.0,
            fy_px: 912.0,
            cx_px: 641.5,
            cy_px: 398.0,
            distortion: Distortion::from_opencv(&[-0.27, 0.09, 0.0006, -0.0004, -0.013])
                .expect("valid coefficients"),
        };

        // Truth at 100 Hz and the sensors.
        let dt = 0.01;
        let n = (cfg.duration_s / dt).round() as usize;
        let truth: Vec<(f64, Pose2)> = (0..=n)
            .map(|k| {
                let t = k as f64 * dt;
                (t, lap_pose(&cfg, t))
            })
            .collect();
        let track = 0.6;
        let slip = Normal::new(0.0, cfg.wheel_slip).expect("σ ≥ 0");
        let gyro_noise = Normal::new(0.0, cfg.gyro_noise_rad).expect("σ ≥ 0");
        let mut wheels = vec![WheelSample {
            t_s: 0.0,
            left_m: 0.0,
            right_m: 0.0,
        }];
        let mut heading = vec![HeadingSample {
            t_s: 0.0,
            yaw_rad: 0.3,
        }];
        let (mut left, mut right, mut gyro) = (0.0, 0.0, 0.3);
        for k in 1..truth.len() {
            let (a, b) = (truth[k - 1].1, truth[k].1);
            let ds = (b[0] - a[0]).hypot(b[1] - a[1]);
            let dyaw = super::odometry::wrap(b[2] - a[2]);
            let (dl, dr) = (ds - dyaw * track / 2.0, ds + dyaw * track / 2.0);
            let s = 1.0 + cfg.wheel_scale_error;
            left += dl * s * (1.0 + slip.sample(&mut rng)) * 0.998;
            right += dr * s * (1.0 + slip.sample(&mut rng)) * 1.002;
            gyro += dyaw * (1.0 + cfg.gyro_scale_error)
                + cfg.gyro_bias_rad_s * dt
                + gyro_noise.sample(&mut rng);
            // Wheels at 50 Hz, gyro at 100 Hz.
            if k % 2 == 0 {
                wheels.push(WheelSample {
                    t_s: truth[k].0,
                    left_m: left,
                    right_m: right,
                });
            }
            heading.push(HeadingSample {
                t_s: truth[k].0,
                yaw_rad: super::odometry::wrap(gyro),
            });
        }

        // Cameras.
        let good_pix = Normal::new(0.0, cfg.pixel_sigma_px).expect("σ ≥ 0");
        // Per camera: the lens it really sees through, its pixel noise and misread share.
        let seen: Vec<(CameraModel, Normal<f64>, f64)> = (0..mounts.len())
            .map(|ci| match cfg.bad_camera {
                Some(b) if b.index == ci => {
                    let mut m = camera_model;
                    m.fx_px *= b.focal_factor;
                    m.fy_px *= b.focal_factor;
                    (
                        m,
                        Normal::new(0.0, b.pixel_sigma_px).expect("σ ≥ 0"),
                        b.misread_share,
                    )
                }
                _ => (camera_model, good_pix, cfg.misread_share),
            })
            .collect();
        let corners = tag_corners(cfg.tag_size_m);
        let mut observations = Vec::new();
        let mut misreads = 0;
        let frames = (cfg.duration_s * cfg.camera_fps).floor() as usize;
        let ids: Vec<u32> = tags.keys().copied().collect();
        for f in 0..frames {
            for (ci, mount) in mounts.iter().enumerate() {
                let (lens, pix, misread_share) = seen[ci];
                // The cameras are not synchronised: the second is half a frame later.
                let t = (f as f64 + 0.5 * ci as f64) / cfg.camera_fps;
                if t > cfg.duration_s {
                    continue;
                }
                let p = lap_pose(&cfg, t);
                let robot = isometry_from_pose2d(&phil_wire::Pose2d::new(p[0], p[1], p[2]));
                let optical = mount.field_from_optical(&robot);
                let from_field = optical.inverse();
                for (tid, tag) in &tags {
                    let centre = from_field * Point3::from(tag.translation.vector);
                    let range = centre.coords.norm();
                    if centre.z < 0.3 || range > 7.0 {
                        continue;
                    }
                    // Facing the camera within 70°.
                    let normal = tag.rotation * Vector3::x();
                    let to_cam = (optical.translation.vector - tag.translation.vector).normalize();
                    if normal.dot(&to_cam) < 20f64.to_radians().sin() {
                        continue;
                    }
                    let mut px = [[0.0; 2]; 4];
                    let mut ok = true;
                    for (k, c) in corners.iter().enumerate() {
                        let pc = from_field * (tag * c);
                        match lens.project(&pc.coords) {
                            Some(uv)
                                if (8.0..lens.width_px as f64 - 8.0).contains(&uv[0])
                                    && (8.0..lens.height_px as f64 - 8.0).contains(&uv[1]) =>
                            {
                                px[k] = [uv[0] + pix.sample(&mut rng), uv[1] + pix.sample(&mut rng)]
                            }
                            _ => ok = false,
                        }
                    }
                    // Too small to decode below ~14 px a side.
                    let side = ((px[1][0] - px[0][0]).hypot(px[1][1] - px[0][1])
                        + (px[2][0] - px[1][0]).hypot(px[2][1] - px[1][1]))
                        / 2.0;
                    if !ok || side < 14.0 {
                        continue;
                    }
                    let mut tag_id = *tid;
                    if rng.random_bool(misread_share) {
                        misreads += 1;
                        if rng.random_bool(0.5) {
                            tag_id = ids[rng.random_range(0..ids.len())];
                        } else {
                            let k = rng.random_range(0..4);
                            px[k][0] += rng.random_range(-40.0..40.0);
                            px[k][1] += rng.random_range(-40.0..40.0);
                        }
                    }
                    observations.push(Observation {
                        t_s: t,
                        camera: ci,
                        tag_id,
                        measurement: Measurement::Corners {
                            corners_px: px,
                            sigma_px: 1.0,
                        },
                    });
                }
            }
        }
        let cameras = mounts
            .iter()
            .enumerate()
            .map(|(i, m)| MapCamera {
                id: i as u32 + 1,
                name: ["front", "left"][i.min(1)].to_string(),
                robot_from_optical: m.robot_from_optical(),
                model: camera_model,
            })
            .collect();
        let problem = MapProblem {
            wheels,
            track: Vec::new(),
            heading,
            track_width_m: track,
            cameras,
            observations,
            tag_size_m: cfg.tag_size_m,
            tag_family: "36h11".into(),
        };
        Self {
            config: cfg,
            tags,
            nominal,
            mounts,
            camera_model,
            truth,
            problem,
            misreads,
        }
    }

    /// The true robot pose at `t_s` (the lap, exact).
    pub fn pose_at(&self, t_s: f64) -> Pose2 {
        lap_pose(&self.config, t_s)
    }

    /// The start pose: the gauge of a map in room coordinates.
    pub fn start(&self) -> (f64, Pose2) {
        (0.0, self.pose_at(0.0))
    }
}
