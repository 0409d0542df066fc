//! The joint optimisation: robot poses at the camera frames and every tag's 6-DoF pose, from the
//! corners, the odometry between frames and the gauge; then the per-tag covariance.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Instant;

use anyhow::{Result, bail};
use nalgebra::{DVector, Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3};
use phil_camera_model::geometry::{plane_corners, tag_corners, tag_from_plane};
use phil_camera_model::pose::ippe;
use tiny_solver::loss_functions::CauchyLoss;
use tiny_solver::optimizer::Optimizer;
use tiny_solver::sparse::SparseLinearSolver;
use tiny_solver::{LevenbergMarquardtOptimizer, OptimizerOptions, Problem};

use super::factors::{
    Blend, CornerFactor, OdometryFactor, PoseFactor, PosePart, PriorFactor, TagFrame,
};
use super::odometry::{Odometry, Pose2, between, compose, wrap};
use super::problem::{MapProblem, Measurement};

/// Who fixes the map's frame (the gauge: the data alone fix it only up to a rigid motion).
#[derive(Clone, Debug)]
pub enum Gauge {
    /// The robot was at `pose` (field x, y, yaw) at `t_s`.
    Start { t_s: f64, pose: Pose2 },
    /// Tag `id` is at `field_from_tag`.
    PinTag {
        id: u32,
        field_from_tag: Isometry3<f64>,
    },
    /// The tags start at a nominal layout and each is held near it by a robust prior
    /// (`sigma_m`, `sigma_rad`); tags whose estimate ends more than `threshold_m` /
    /// `threshold_rad` from nominal are reported as moved.
    Nominal {
        layout: BTreeMap<u32, Isometry3<f64>>,
        sigma_m: f64,
        sigma_rad: f64,
        threshold_m: f64,
        threshold_rad: f64,
    },
}

/// How to solve.
#[derive(Clone, Debug)]
pub struct MapOptions {
    pub gauge: Gauge,
    /// One robot pose per this much time where there are observations (s); the observations
    /// in between are placed by the dead reckoning from it.
    pub frame_spacing_s: f64,
    /// Use only these camera ids; `None` = all.
    pub cameras: Option<Vec<u32>>,
    /// Cauchy scale of a corner residual (in σ of the whitened 8-vector's norm) and of a
    /// single-tag pose's position or orientation (3-vectors).
    pub corner_cauchy: f64,
    pub pose_cauchy: f64,
    /// Rounds of (solve, re-estimate each camera's pixel noise from its residuals).
    pub noise_rounds: usize,
    pub max_iterations: usize,
    /// Odometry noise per frame interval: σ = floor + fraction × distance (turned angle).
    pub odometry_sigma_floor_m: f64,
    pub odometry_sigma_per_m: f64,
    pub gyro_sigma_floor_rad: f64,
    pub gyro_sigma_per_rad: f64,
    /// Prior σ of the wheel distance scale around 1.
    pub wheel_scale_sigma: f64,
    /// Prior σ of the gyro's bias around 0 (rad/s), solved for the whole run. Without a gyro
    /// (heading from the wheel difference) the bias is held at 0.
    pub gyro_bias_sigma_rad_s: f64,
    /// Refine each camera's focal lengths (a scale on fx and on fy, prior 1 ± this σ), its
    /// single-tag range scale (prior 1 ± its learned range noise) and its clock offset (prior
    /// 0 ± `clock_offset_sigma_s`); `None` keeps the calibration and the timestamps as given.
    pub focal_scale_sigma: Option<f64>,
    pub clock_offset_sigma_s: f64,
    /// With a start gauge and refined cameras: solve a second time with the calibration and
    /// timestamps as given, and move the refined map rigidly onto that one (see
    /// [`build_map`]).
    pub frame_from_given_calibration: bool,
    /// Print progress on stderr.
    pub progress: bool,
}

impl MapOptions {
    /// The defaults: 10 frames/s; 2 % slip on the wheel distance (plus 0.5 mm), gyro 1 % of the
    /// turned angle (plus 0.5 mrad); wheel scale ± 5 %; gyro bias ± 0.02 rad/s (≈ 1°/s, an
    /// uncalibrated MEMS gyro); focal lengths refined, ± 10 %; Cauchy at 4σ. Sensor-class
    /// numbers, not fitted to a dataset.
    pub fn new(gauge: Gauge) -> Self {
        Self {
            gauge,
            frame_spacing_s: 0.1,
            cameras: None,
            corner_cauchy: 4.0,
            pose_cauchy: 3.0,
            noise_rounds: 3,
            max_iterations: 60,
            odometry_sigma_floor_m: 0.0005,
            odometry_sigma_per_m: 0.02,
            gyro_sigma_floor_rad: 0.0005,
            gyro_sigma_per_rad: 0.01,
            wheel_scale_sigma: 0.05,
            gyro_bias_sigma_rad_s: 0.02,
            focal_scale_sigma: Some(0.1),
            clock_offset_sigma_s: 0.1,
            frame_from_given_calibration: true,
            progress: false,
        }
    }
}

/// One placed tag.
#[derive(Clone, Debug)]
pub struct TagEstimate {
    pub id: u32,
    /// WPILib tag frame in field coordinates.
    pub field_from_tag: Isometry3<f64>,
    /// Covariance of (rotation vector in the tag frame [rad], position [m]).
    pub covariance: Matrix6<f64>,
    /// √(trace) of the position covariance (m) and of the rotation covariance (rad).
    pub sigma_m: f64,
    pub sigma_rad: f64,
    pub observations: usize,
    pub frames: usize,
    /// Observations the robust loss kept at more than half weight.
    pub inliers: usize,
    /// Nominal mode: distance (m) and angle (rad) from the nominal pose, and whether that is
    /// more than the threshold.
    pub deviation: Option<(f64, f64, bool)>,
}

/// A tag that was seen but not placed, and why.
#[derive(Clone, Debug)]
pub struct Unplaced {
    pub id: u32,
    pub observations: usize,
    pub reason: String,
}

/// A camera's share and its learned corner noise.
#[derive(Clone, Debug)]
pub struct CameraStats {
    pub id: u32,
    pub observations: usize,
    /// Robust noise learned from its residuals: corners (px), or for single-tag poses
    /// (relative range, bearing rad, orientation rad); and the share of its observations the
    /// robust loss kept at more than half weight.
    pub sigma_px: Option<f64>,
    pub pose_sigma: Option<[f64; 3]>,
    pub inlier_share: f64,
    /// The solved focal-length scales (fx, fy) and range scale (single-tag poses); 1 when not
    /// refined.
    pub focal_scale: [f64; 3],
    /// The solved clock offset of its captures (s, added to their times).
    pub clock_offset_s: f64,
    /// Its learned angular noise (corner σ over focal length, or single-tag bearing σ; rad),
    /// the worse of the refined and as-given solves, over the least of all cameras'; `None`
    /// when it is the only camera (see [`build_map`]).
    pub noise_ratio: Option<f64>,
    /// Whether the map uses it; `false`: the gate left it out, and `why` says so.
    pub used: bool,
    pub why: Option<String>,
}

/// A camera whose learned angular noise is more than this many times the best camera's adds
/// under 1/25 of the information per look, and that learned noise is mostly its calibration
/// error, a bias more looks do not average away: it is kept out of the tags better cameras
/// place (see [`build_map`]). Good cameras differ by less: the practice-space demo's rear
/// camera, reading the far walls, learns 2.4× its front camera's noise; trial 0's C920 10.3×.
pub const GATE_NOISE_RATIO: f64 = 5.0;

/// What the solver made.
#[derive(Clone, Debug)]
pub struct MapResult {
    pub tags: Vec<TagEstimate>,
    pub unplaced: Vec<Unplaced>,
    /// Robot field pose at each frame (robot clock, s).
    pub trajectory: Vec<(f64, Pose2)>,
    pub cameras: Vec<CameraStats>,
    pub wheel_scale: f64,
    /// The gyro's solved bias (rad/s; 0 without a gyro).
    pub gyro_bias_rad_s: f64,
    /// Observations not used: unknown camera, non-finite, outside the odometry, not solvable.
    pub rejected: BTreeMap<String, usize>,
    pub seconds: f64,
}

impl MapResult {
    /// Median of the tags' position σ (m).
    pub fn median_sigma_m(&self) -> Option<f64> {
        let mut v: Vec<f64> = self.tags.iter().map(|t| t.sigma_m).collect();
        phil_tools_common::stats::percentile(&mut v, 50.0)
    }
}

/// The factor(s) of one observation.
enum Built {
    Corner(Box<CornerFactor>),
    /// Position and orientation halves.
    Pose(Box<(PoseFactor, PoseFactor)>),
}

/// A point in one map and the same point in another.
type PointPair = (Vector3<f64>, Vector3<f64>);

/// One solve's problem, factors and solution.
type Solved = (Problem, Vec<Built>, HashMap<String, DVector<f64>>);

fn noise_text(stats: &[CameraStats]) -> String {
    stats
        .iter()
        .map(|c| match (c.sigma_px, c.pose_sigma) {
            (Some(px), _) => format!("camera {} {px:.2} px", c.id),
            (None, Some(p)) => format!(
                "camera {} range {:.1} %, bearing {:.2}°, orientation {:.1}°",
                c.id,
                100.0 * p[0],
                p[1].to_degrees(),
                p[2].to_degrees()
            ),
            _ => format!("camera {}", c.id),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// An observation ready for the solver.
struct Obs {
    t_s: f64,
    camera: usize,
    tag: u32,
    meas: Measurement,
    segment: usize,
    /// The tag in the optical frame from this observation alone (IPPE, better solution).
    optical_from_tag: Isometry3<f64>,
    /// The nearest frame.
    node: usize,
    /// The frame on the other side of the capture, and the capture's place from it.
    blend: Option<(usize, Blend)>,
    /// Corner noise class by the tag's shortest side in the image (see [`SIZE_CLASSES_PX`]).
    size_class: usize,
}

/// Upper bounds of the corner-noise classes, shortest side in px: a camera's corners on tags
/// under 20 px are several times noisier (and biased: a threshold edge on 1–2 px cells) than
/// on large ones, so each class learns its own noise, relative to the camera's.
const SIZE_CLASSES_PX: [f64; 2] = [20.0, 40.0];

/// The noise class of a measurement.
fn size_class(m: &Measurement) -> usize {
    match m {
        Measurement::Corners { corners_px, .. } => {
            let side = (0..4)
                .map(|k| {
                    let (a, b) = (corners_px[k], corners_px[(k + 1) % 4]);
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(f64::INFINITY, f64::min);
            SIZE_CLASSES_PX.iter().filter(|&&b| side >= b).count()
        }
        Measurement::TagPose { .. } => SIZE_CLASSES_PX.len(),
    }
}

fn planar(p: &Pose2) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[2]),
    )
}

fn to_planar(iso: &Isometry3<f64>) -> Pose2 {
    let m = iso.rotation.to_rotation_matrix();
    let m = m.matrix();
    [
        iso.translation.x,
        iso.translation.y,
        m[(1, 0)].atan2(m[(0, 0)]),
    ]
}

fn median(v: &mut [f64]) -> f64 {
    phil_tools_common::stats::percentile(v, 50.0).unwrap_or(0.0)
}

/// A robust central pose of many estimates: median position, and the rotation with the least
/// summed angle to the others (a single flipped estimate cannot pull it).
fn robust_mean(poses: &[Isometry3<f64>]) -> Isometry3<f64> {
    let mut xs: Vec<f64> = poses.iter().map(|p| p.translation.x).collect();
    let mut ys: Vec<f64> = poses.iter().map(|p| p.translation.y).collect();
    let mut zs: Vec<f64> = poses.iter().map(|p| p.translation.z).collect();
    let step = (poses.len() / 150).max(1);
    let sample: Vec<&Isometry3<f64>> = poses.iter().step_by(step).collect();
    let best = sample
        .iter()
        .min_by(|a, b| {
            let cost = |p: &Isometry3<f64>| -> f64 {
                sample
                    .iter()
                    .map(|q| p.rotation.angle_to(&q.rotation).min(0.5))
                    .sum()
            };
            cost(a).total_cmp(&cost(b))
        })
        .map(|p| p.rotation)
        .unwrap_or_else(UnitQuaternion::identity);
    Isometry3::from_parts(
        Translation3::new(median(&mut xs), median(&mut ys), median(&mut zs)),
        best,
    )
}

/// Builds the map.
///
/// With the start gauge, the map's frame reaches the tags only through the cameras: the robot
/// is placed by the start pose and the odometry, each tag by what a camera with its mount and
/// calibration saw from there. A refined calibration (focal scales, range scale, clock offset)
/// gives the map a better shape, but turns and shifts it as a whole against the mount, which was
/// calibrated with the camera as given (trial 0: the horizontal focal scale alone turns the map
/// 0.7° and moves it 3 cm). A localizer using that mount and calibration needs the map in the
/// frame they define; so the map is solved twice, refined and as given, and the refined one is
/// moved by the rigid motion that best takes its tags onto the other's. A pinned tag or a
/// nominal layout fixes the frame on the tags themselves, so those gauges solve once.
///
/// With several cameras, a badly calibrated one must not make the map worse than the others
/// make it alone. Its learned noise down-weights it, but that noise is mostly its calibration
/// error, a bias that many observations do not average away and that still reaches the path,
/// the other cameras' refined calibration and the frame. So after the first build, a camera
/// whose learned angular noise is more than [`GATE_NOISE_RATIO`] times the best camera's
/// ([`CameraStats::noise_ratio`], the worse of the refined and as-given solves) is left out
/// (`used: false`, with `why`) and the map is built again from the others; the tags only it
/// saw are reported unplaced (its observations of them would still bend the path). A camera
/// alone is never gated.
pub fn build_map(problem: &MapProblem, opts: &MapOptions) -> Result<MapResult> {
    let started = Instant::now();
    let first = build_framed(problem, opts)?;
    // The gate: the camera with the least learned angular noise is trusted, and so is any
    // within GATE_NOISE_RATIO of it; the others are left out.
    let judged: Vec<(u32, f64)> = first
        .cameras
        .iter()
        .filter_map(|c| c.noise_ratio.map(|z| (c.id, z)))
        .collect();
    let excluded: BTreeSet<u32> = judged
        .iter()
        .filter(|(_, z)| *z > GATE_NOISE_RATIO)
        .map(|c| c.0)
        .collect();
    if opts.progress && !judged.is_empty() {
        eprintln!(
            "phil-map: learned angular noise over the best camera's (limit {GATE_NOISE_RATIO}): {}",
            judged
                .iter()
                .map(|(id, z)| format!("camera {id} {z:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if excluded.is_empty() {
        let mut r = first;
        r.seconds = started.elapsed().as_secs_f64();
        return Ok(r);
    }
    let id_of = |o: &super::problem::Observation| problem.cameras.get(o.camera).map(|c| c.id);
    let wanted = |id: u32| opts.cameras.as_ref().is_none_or(|only| only.contains(&id));
    // Tags a trusted camera sees in two frames or more.
    let mut trusted_frames: BTreeMap<u32, BTreeSet<u64>> = BTreeMap::new();
    for o in &problem.observations {
        if let Some(id) = id_of(o)
            && wanted(id)
            && !excluded.contains(&id)
        {
            trusted_frames
                .entry(o.tag_id)
                .or_default()
                .insert(o.t_s.to_bits());
        }
    }
    let covered = |tag: u32| trusted_frames.get(&tag).is_some_and(|f| f.len() >= 2);
    // A gated camera's observations leave the problem: even of a tag only it sees, they would
    // bend the path between the frames that see it. Such tags are reported, not placed.
    let mut own: BTreeMap<u32, BTreeMap<u32, usize>> = BTreeMap::new();
    let mut filtered = problem.clone();
    filtered.observations.retain(|o| match id_of(o) {
        Some(id) if excluded.contains(&id) => {
            if !covered(o.tag_id) {
                *own.entry(id).or_default().entry(o.tag_id).or_default() += 1;
            }
            false
        }
        _ => true,
    });
    let mut why: BTreeMap<u32, String> = BTreeMap::new();
    for (id, z) in &judged {
        if excluded.contains(id) {
            let tags = match own.get(id) {
                Some(t) if !t.is_empty() => format!("{:?}", t.keys().collect::<Vec<_>>()),
                _ => "none".to_string(),
            };
            why.insert(
                *id,
                format!(
                    "its learned angular noise is {z:.1}× the best camera's (limit \
                     {GATE_NOISE_RATIO}): not used; tags only it sees, not placed: {tags}"
                ),
            );
        }
    }
    if opts.progress {
        for (id, w) in &why {
            eprintln!("phil-map: camera {id} {w}");
        }
    }
    let mut r = build_framed(&filtered, opts)?;
    for (id, tags) in &own {
        for (tag, n) in tags {
            if r.tags.iter().any(|t| t.id == *tag) || r.unplaced.iter().any(|u| u.id == *tag) {
                continue;
            }
            r.unplaced.push(Unplaced {
                id: *tag,
                observations: *n,
                reason: format!(
                    "seen only by camera {id}, which is not used (its learned angular noise \
                     is over {GATE_NOISE_RATIO}× the best camera's)"
                ),
            });
        }
    }
    r.unplaced.sort_by_key(|u| u.id);
    let mut cams: Vec<CameraStats> = Vec::new();
    for c in &first.cameras {
        let mut s = r
            .cameras
            .iter()
            .find(|s| s.id == c.id)
            .cloned()
            .unwrap_or_else(|| CameraStats {
                observations: 0,
                ..c.clone()
            });
        s.noise_ratio = c.noise_ratio;
        s.used = !excluded.contains(&c.id);
        s.why = why.get(&c.id).cloned();
        cams.push(s);
    }
    r.cameras = cams;
    r.seconds = started.elapsed().as_secs_f64();
    Ok(r)
}

/// [`build_map`] without the camera gate: the refined solve, moved into the frame of the
/// calibration as given; each camera's noise ratio is the worse of the two solves'.
fn build_framed(problem: &MapProblem, opts: &MapOptions) -> Result<MapResult> {
    let started = Instant::now();
    let mut refined = solve_map(problem, opts)?;
    if opts.frame_from_given_calibration
        && opts.focal_scale_sigma.is_some()
        && matches!(opts.gauge, Gauge::Start { .. })
    {
        let mut given_opts = opts.clone();
        given_opts.focal_scale_sigma = None;
        if opts.progress {
            eprintln!("phil-map: the frame, from the calibration as given");
        }
        let given = solve_map(problem, &given_opts)?;
        for c in refined.cameras.iter_mut() {
            if let Some(g) = given.cameras.iter().find(|g| g.id == c.id) {
                c.noise_ratio = match (c.noise_ratio, g.noise_ratio) {
                    (Some(a), Some(b)) => Some(a.max(b)),
                    (a, b) => a.or(b),
                };
            }
        }
        // Each tag weighs by how well both solves place it (a tag only the poorer camera
        // sees says little about the frame).
        let (pairs, weights): (Vec<PointPair>, Vec<f64>) = refined
            .tags
            .iter()
            .filter_map(|t| {
                let g = given.tags.iter().find(|g| g.id == t.id)?;
                let var = t.sigma_m.powi(2) + g.sigma_m.powi(2);
                Some((
                    (
                        t.field_from_tag.translation.vector,
                        g.field_from_tag.translation.vector,
                    ),
                    if var > 0.0 { 1.0 / var } else { 1.0 },
                ))
            })
            .unzip();
        if pairs.len() >= 3 {
            move_rigidly(
                &mut refined,
                &super::output::rigid_fit_weighted(&pairs, &weights),
            );
        }
    }
    refined.seconds = started.elapsed().as_secs_f64();
    Ok(refined)
}

/// Applies `fit` to every tag (pose and covariance) and to the trajectory (its planar part).
fn move_rigidly(r: &mut MapResult, fit: &Isometry3<f64>) {
    let rot = fit.rotation.to_rotation_matrix().into_inner();
    for t in r.tags.iter_mut() {
        t.field_from_tag = fit * t.field_from_tag;
        // (rotation vector in the tag frame, position in the field): only the position turns.
        let mut j = Matrix6::identity();
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&rot);
        t.covariance = j * t.covariance * j.transpose();
    }
    let planar_fit = to_planar(fit);
    for (_, p) in r.trajectory.iter_mut() {
        let q = compose(&planar_fit, p);
        *p = [q[0], q[1], wrap(q[2])];
    }
}

/// One solve of the joint problem.
fn solve_map(problem: &MapProblem, opts: &MapOptions) -> Result<MapResult> {
    let started = Instant::now();
    if !(problem.tag_size_m.is_finite() && problem.tag_size_m > 0.0) {
        bail!("tag size {} m is not a positive number", problem.tag_size_m);
    }
    if problem.cameras.is_empty() {
        bail!("no cameras");
    }
    for cam in &problem.cameras {
        cam.model
            .validate()
            .map_err(|e| anyhow::anyhow!("camera {} ({}): {e}", cam.id, cam.name))?;
    }
    if !(opts.frame_spacing_s.is_finite() && opts.frame_spacing_s > 0.0) {
        bail!("frame spacing must be positive");
    }
    let odo = Odometry::new(problem)?;
    let mut rejected: BTreeMap<String, usize> = BTreeMap::new();
    let mut reject = |why: &str| *rejected.entry(why.to_string()).or_default() += 1;
    let plane = plane_corners(problem.tag_size_m);
    let plane_from_tag =
        Isometry3::from_parts(Translation3::identity(), tag_from_plane().inverse());

    // --- Observations: checked, located in the odometry, a first pose each.
    let mut obs: Vec<Obs> = Vec::new();
    for o in &problem.observations {
        let Some(cam) = problem.cameras.get(o.camera) else {
            reject("unknown camera");
            continue;
        };
        if let Some(only) = &opts.cameras
            && !only.contains(&cam.id)
        {
            continue;
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let finite = o.t_s.is_finite()
            && match &o.measurement {
                Measurement::Corners {
                    corners_px,
                    sigma_px,
                } => pos(*sigma_px) && corners_px.iter().flatten().all(|v| v.is_finite()),
                Measurement::TagPose {
                    optical_from_tag,
                    sigma,
                } => {
                    pos(sigma.range_rel)
                        && pos(sigma.bearing_rad)
                        && pos(sigma.rotation_rad)
                        && optical_from_tag
                            .translation
                            .vector
                            .iter()
                            .all(|v| v.is_finite())
                        && optical_from_tag
                            .rotation
                            .coords
                            .iter()
                            .all(|v| v.is_finite())
                        && optical_from_tag.translation.z > 1e-3
                }
            };
        if !finite {
            reject("non-finite values");
            continue;
        }
        let Some(segment) = odo.segment(o.t_s) else {
            reject("outside the odometry");
            continue;
        };
        let optical_from_tag = match &o.measurement {
            Measurement::TagPose {
                optical_from_tag, ..
            } => *optical_from_tag,
            Measurement::Corners { corners_px, .. } => {
                let mut norm = [[0.0; 2]; 4];
                let mut ok = true;
                for (n, px) in norm.iter_mut().zip(corners_px.iter()) {
                    match cam.model.undistort(*px) {
                        Some(u) => *n = u,
                        None => ok = false,
                    }
                }
                let Some([(best, _), _]) = ok.then(|| ippe::square_poses(&norm, &plane)).flatten()
                else {
                    reject("corners give no pose");
                    continue;
                };
                best * plane_from_tag
            }
        };
        obs.push(Obs {
            t_s: o.t_s,
            camera: o.camera,
            tag: o.tag_id,
            meas: o.measurement,
            segment,
            optical_from_tag,
            node: 0,
            blend: None,
            size_class: size_class(&o.measurement),
        });
    }
    obs.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));

    // --- Tags seen in a single frame cannot be placed (no parallax, and no second look to
    // outvote a misread).
    let mut unplaced: Vec<Unplaced> = Vec::new();
    let mut frames_of: BTreeMap<u32, BTreeSet<(usize, u64)>> = BTreeMap::new();
    for o in &obs {
        frames_of
            .entry(o.tag)
            .or_default()
            .insert((o.camera, o.t_s.to_bits()));
    }
    let count_of = |id: u32, obs: &[Obs]| obs.iter().filter(|o| o.tag == id).count();
    let single: BTreeSet<u32> = frames_of
        .iter()
        .filter(|(_, f)| f.len() < 2)
        .map(|(id, _)| *id)
        .collect();
    for &id in &single {
        unplaced.push(Unplaced {
            id,
            observations: count_of(id, &obs),
            reason: "seen in only one frame".into(),
        });
    }
    obs.retain(|o| !single.contains(&o.tag));

    // --- Frames: one robot pose per spacing interval with observations, plus the start.
    let mut node_t: Vec<(f64, usize)> = Vec::new();
    for o in &obs {
        match node_t.last() {
            Some(&(t, seg)) if seg == o.segment && o.t_s - t < opts.frame_spacing_s => {}
            _ => node_t.push((o.t_s, o.segment)),
        }
    }
    if let Gauge::Start { t_s, .. } = &opts.gauge {
        let Some(seg) = odo.segment(*t_s) else {
            bail!(
                "the start time {t_s:.3} s is outside the wheel samples ({:.3}..{:.3} s)",
                odo.start_s(),
                odo.end_s()
            );
        };
        node_t.push((*t_s, seg));
    }
    node_t.sort_by(|a, b| a.0.total_cmp(&b.0));
    node_t.dedup_by(|a, b| a.0 == b.0);
    for o in obs.iter_mut() {
        // Nearest frame of the same segment.
        let i = node_t.partition_point(|n| n.0 <= o.t_s);
        let mut best: Option<(usize, f64)> = None;
        for j in [i.wrapping_sub(1), i] {
            if let Some(&(t, seg)) = node_t.get(j)
                && seg == o.segment
                && best.is_none_or(|b| (t - o.t_s).abs() < b.1)
            {
                best = Some((j, (t - o.t_s).abs()));
            }
        }
        o.node = best.map(|b| b.0).unwrap_or(0);
    }
    let node_dr: Vec<Pose2> = node_t
        .iter()
        .map(|(t, _)| odo.at(*t).map(|a| a.0).unwrap_or([0.0; 3]))
        .collect();
    // The robot's velocity at a capture (its frame then): what a clock offset of the camera
    // turns into a pose error.
    let velocity_of = |o: &Obs| -> [f64; 3] {
        let h = 0.05;
        let twice = |(d, a, b): (Pose2, f64, f64)| ([2.0 * d[0], 2.0 * d[1], 2.0 * d[2]], a, b);
        odo.delta(o.t_s - h, o.t_s + h)
            .or_else(|| odo.delta(o.t_s, o.t_s + h).map(twice))
            .or_else(|| odo.delta(o.t_s - h, o.t_s).map(twice))
            .map(|(d, _, _)| [d[0] / (2.0 * h), d[1] / (2.0 * h), d[2] / (2.0 * h)])
            .unwrap_or([0.0; 3])
    };
    let offset_of = |o: &Obs| -> Pose2 {
        odo.delta(node_t[o.node].0, o.t_s)
            .map(|d| d.0)
            .unwrap_or([0.0; 3])
    };

    // --- First guess, spreading out from the gauge: a segment's place from the tags it sees,
    // a tag's from the segments that see it.
    let mount = |cam: usize| problem.cameras[cam].robot_from_optical;
    let mut seg_frame: HashMap<usize, Pose2> = HashMap::new();
    let mut tag_init: BTreeMap<u32, Isometry3<f64>> = BTreeMap::new();
    let mut anchored_tags: BTreeSet<u32> = BTreeSet::new();
    match &opts.gauge {
        Gauge::Start { t_s, pose } => {
            let (dr, _, _) = odo.at(*t_s).expect("checked above");
            let seg = odo.segment(*t_s).expect("checked above");
            // node = frame ⊕ dr  ⇒  frame = pose ⊕ dr⁻¹
            seg_frame.insert(seg, compose(pose, &between(&dr, &[0.0; 3])));
        }
        Gauge::PinTag { id, field_from_tag } => {
            if !frames_of.contains_key(id) {
                bail!("the pinned tag {id} is never seen");
            }
            if single.contains(id) {
                bail!("the pinned tag {id} is seen in only one frame");
            }
            tag_init.insert(*id, *field_from_tag);
            anchored_tags.insert(*id);
        }
        Gauge::Nominal { layout, .. } => {
            for (id, pose) in layout {
                if frames_of.contains_key(id) && !single.contains(id) {
                    tag_init.insert(*id, *pose);
                    anchored_tags.insert(*id);
                }
            }
            if anchored_tags.is_empty() {
                bail!("none of the nominal layout's tags is seen in two frames or more");
            }
        }
    }
    let segments: BTreeSet<usize> = obs.iter().map(|o| o.segment).collect();
    let tags_seen: BTreeSet<u32> = obs.iter().map(|o| o.tag).collect();
    loop {
        let mut changed = false;
        for &seg in &segments {
            if seg_frame.contains_key(&seg) {
                continue;
            }
            let mut cands: Vec<Pose2> = Vec::new();
            for o in obs.iter().filter(|o| o.segment == seg) {
                if let Some(tag) = tag_init.get(&o.tag) {
                    let robot = tag * o.optical_from_tag.inverse() * mount(o.camera).inverse();
                    let (dr, _, _) = odo.at(o.t_s).expect("located");
                    cands.push(compose(&to_planar(&robot), &between(&dr, &[0.0; 3])));
                }
            }
            if cands.len() >= 2 {
                let mut x: Vec<f64> = cands.iter().map(|c| c[0]).collect();
                let mut y: Vec<f64> = cands.iter().map(|c| c[1]).collect();
                let (mut s, mut co): (Vec<f64>, Vec<f64>) =
                    cands.iter().map(|c| c[2].sin_cos()).unzip();
                let yaw = median(&mut s).atan2(median(&mut co));
                seg_frame.insert(seg, [median(&mut x), median(&mut y), yaw]);
                changed = true;
            }
        }
        for &id in &tags_seen {
            if tag_init.contains_key(&id) {
                continue;
            }
            let poses: Vec<Isometry3<f64>> = obs
                .iter()
                .filter(|o| o.tag == id)
                .filter_map(|o| {
                    let frame = seg_frame.get(&o.segment)?;
                    let (dr, _, _) = odo.at(o.t_s)?;
                    Some(planar(&compose(frame, &dr)) * mount(o.camera) * o.optical_from_tag)
                })
                .collect();
            if !poses.is_empty() {
                tag_init.insert(id, robust_mean(&poses));
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    // What the spreading never reached is not linked to the gauge.
    let lost: BTreeSet<u32> = tags_seen
        .iter()
        .filter(|id| !tag_init.contains_key(id))
        .copied()
        .collect();
    if !lost.is_empty() {
        let mut groups: BTreeMap<BTreeSet<usize>, Vec<u32>> = BTreeMap::new();
        for &id in &lost {
            let segs: BTreeSet<usize> = obs
                .iter()
                .filter(|o| o.tag == id)
                .map(|o| o.segment)
                .collect();
            groups.entry(segs).or_default().push(id);
        }
        for (segs, ids) in &groups {
            for &id in ids {
                unplaced.push(Unplaced {
                    id,
                    observations: count_of(id, &obs),
                    reason: format!(
                        "not connected to the gauge: seen only in odometry segment(s) {segs:?} \
                         (a stretch between wheel-log gaps > {:.1} s) together with tags {ids:?}, \
                         none of which is linked to the {}",
                        super::odometry::MAX_WHEEL_GAP_S,
                        match opts.gauge {
                            Gauge::Start { .. } => "start pose",
                            Gauge::PinTag { .. } => "pinned tag",
                            Gauge::Nominal { .. } => "nominal layout",
                        }
                    ),
                });
            }
        }
    }
    obs.retain(|o| seg_frame.contains_key(&o.segment) && tag_init.contains_key(&o.tag));
    unplaced.sort_by_key(|u| u.id);
    if obs.is_empty() {
        bail!(
            "no tag can be placed ({} unplaced: {})",
            unplaced.len(),
            unplaced
                .iter()
                .map(|u| format!("{} {}", u.id, u.reason))
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    let used_nodes: BTreeSet<usize> = obs.iter().map(|o| o.node).collect();
    let mut node_init: Vec<Option<Pose2>> = vec![None; node_t.len()];
    for (i, (_, seg)) in node_t.iter().enumerate() {
        if let Some(frame) = seg_frame.get(seg) {
            node_init[i] = Some(compose(frame, &node_dr[i]));
        }
    }
    let start_node = match &opts.gauge {
        Gauge::Start { t_s, .. } => node_t.iter().position(|n| n.0 == *t_s),
        _ => None,
    };
    // The frames in the problem: those with observations, the start, and the frames between
    // them in a segment (odometry links them in a chain).
    let keep: Vec<bool> = (0..node_t.len())
        .map(|i| node_init[i].is_some() && (used_nodes.contains(&i) || start_node == Some(i)))
        .collect();
    // A capture between two frames of its segment is placed from both, weighted by time.
    for o in obs.iter_mut() {
        let b = node_t.partition_point(|n| n.0 <= o.t_s);
        let Some(a) = b.checked_sub(1) else { continue };
        if b >= node_t.len() || !(keep[a] && keep[b]) {
            continue;
        }
        if node_t[a].1 != o.segment || node_t[b].1 != o.segment {
            continue;
        }
        let toward_b = (o.t_s - node_t[a].0) / (node_t[b].0 - node_t[a].0);
        let (other, weight) = if o.node == a {
            (b, toward_b)
        } else {
            (a, 1.0 - toward_b)
        };
        if weight > 1e-6
            && let Some((offset, _, _)) = odo.delta(node_t[other].0, o.t_s)
        {
            o.blend = Some((other, Blend { offset, weight }));
        }
    }

    let tag_frames: BTreeMap<u32, TagFrame> = tag_init
        .iter()
        .map(|(id, p)| (*id, TagFrame::new(p)))
        .collect();
    let corners3: [Vector3<f64>; 4] =
        tag_corners(problem.tag_size_m).map(|p: Point3<f64>| p.coords);
    let node_name = |i: usize| format!("n{i}");
    let tag_name = |id: u32| format!("t{id}");

    let focal_name = |ci: usize| format!("k{ci}");
    let mut values: HashMap<String, DVector<f64>> = HashMap::new();
    for (i, k) in keep.iter().enumerate() {
        if *k {
            values.insert(
                node_name(i),
                DVector::from_row_slice(&node_init[i].unwrap()),
            );
        }
    }
    // The robot stands where it was told it starts until it first moves: every frame of that
    // stretch is at the start pose. (Pinning the start instant alone, the map's heading would
    // hang on one gyro reading, with that reading's noise.) Standing: the wheels have not
    // moved and the gyro's net turn is under 10 mrad (its drift and noise over a few seconds;
    // the turn summed over every reading grows with the reading noise, so not that).
    let standing: Vec<usize> = match (&opts.gauge, start_node) {
        (Gauge::Start { t_s, pose }, Some(s)) => {
            let still = |i: &usize| {
                node_t[*i].1 == node_t[s].1
                    && odo
                        .delta(*t_s, node_t[*i].0)
                        .is_some_and(|(d, path, _)| path < 1e-3 && d[2].abs() < 0.01)
            };
            let v: Vec<usize> = (s..node_t.len())
                .take_while(still)
                .filter(|i| keep[*i])
                .collect();
            for i in &v {
                values.insert(node_name(*i), DVector::from_row_slice(pose));
            }
            v
        }
        _ => Vec::new(),
    };
    for id in tag_frames.keys() {
        values.insert(tag_name(*id), DVector::zeros(6));
    }
    values.insert("s".into(), DVector::from_element(1, 1.0));
    values.insert("g".into(), DVector::from_element(1, 0.0));
    // A heading from a gyro (a recording's dead reckoning, or a heading stream) drifts with the
    // gyro's bias; one from the wheel difference does not.
    let has_gyro = !problem.track.is_empty() || problem.heading.len() >= 2;
    let cams_used: BTreeSet<usize> = obs.iter().map(|o| o.camera).collect();
    for ci in &cams_used {
        // (fx scale, fy scale, range scale, clock offset s)
        values.insert(focal_name(*ci), DVector::from_vec(vec![1.0, 1.0, 1.0, 0.0]));
    }
    // Per camera, the learned multipliers of the stated noise: [corners, range, bearing,
    // orientation], then the corners' by size class relative to the camera's.
    let mut scale = vec![[1.0_f64; 7]; problem.cameras.len()];
    // Per camera, √((1+ρ)/(1−ρ)) for the correlation ρ of its errors from one frame window to
    // the next on the same tag: the number of independent looks it really has.
    let mut corr = vec![1.0_f64; problem.cameras.len()];
    let mut cam_stats: Vec<CameraStats> = Vec::new();
    // A camera's errors on one tag within one frame window are not independent (the same
    // calibration error, nearly the same image spot, the same robot pose error): the window
    // counts as one look, so each of its n observations gets √n times the noise.
    // The frames of the start stand see the same image again and again (its detection errors
    // repeat): one window, one look.
    let window_of = |node: usize| {
        if standing.contains(&node) {
            standing[0]
        } else {
            node
        }
    };
    let mut window: HashMap<(usize, usize, u32), usize> = HashMap::new();
    for o in &obs {
        *window
            .entry((window_of(o.node), o.camera, o.tag))
            .or_default() += 1;
    }
    let build = |o: &Obs, scale: &[[f64; 7]], corr: &[f64]| -> Built {
        let cam = &problem.cameras[o.camera];
        let m = cam.robot_from_optical;
        let inflate =
            (window[&(window_of(o.node), o.camera, o.tag)] as f64).sqrt() * corr[o.camera];
        let mut k = scale[o.camera].map(|v| v * inflate);
        k[0] *= scale[o.camera][4 + o.size_class];
        let (r_robot_optical, t_robot_optical) = (
            m.rotation.to_rotation_matrix().into_inner(),
            m.translation.vector,
        );
        match &o.meas {
            Measurement::Corners {
                corners_px,
                sigma_px,
            } => Built::Corner(Box::new(CornerFactor {
                offset: offset_of(o),
                velocity: velocity_of(o),
                blend: o.blend.map(|b| b.1),
                r_robot_optical,
                t_robot_optical,
                tag: tag_frames[&o.tag],
                corners: corners3,
                measured_px: *corners_px,
                model: cam.model,
                inv_sigma_px: 1.0 / (sigma_px * k[0]).max(0.05),
            })),
            Measurement::TagPose {
                optical_from_tag,
                sigma,
            } => {
                let t = optical_from_tag.translation.vector;
                // A single-tag pose's range and orientation errors grow with distance (the tag
                // shrinks in the image); the stated σ are at 1 m.
                let at = (t.norm() / 1.0).max(0.25);
                let u = t.normalize();
                let e1 = {
                    let c = u.cross(&Vector3::y());
                    if c.norm() > 1e-6 {
                        c.normalize()
                    } else {
                        Vector3::x()
                    }
                };
                let e2 = u.cross(&e1);
                let base = PoseFactor {
                    offset: offset_of(o),
                    velocity: velocity_of(o),
                    blend: o.blend.map(|b| b.1),
                    r_robot_optical,
                    t_robot_optical,
                    tag: tag_frames[&o.tag],
                    part: PosePart::Position,
                    t_meas: t,
                    e1,
                    e2,
                    r_meas: optical_from_tag.rotation.to_rotation_matrix().into_inner(),
                    sigma: [
                        (sigma.range_rel * at * k[1]).max(1e-4),
                        (sigma.bearing_rad * k[2]).max(1e-5),
                    ],
                };
                let mut rot = base.clone();
                rot.part = PosePart::Rotation;
                rot.sigma = [(sigma.rotation_rad * at * k[3]).max(1e-4), 1.0];
                Built::Pose(Box::new((base, rot)))
            }
        }
    };
    let node_name_ref = &node_name;
    let tag_name_ref = &tag_name;
    let focal_name_ref = &focal_name;
    // Whether an observation is an inlier, and its residuals relative to the stated noise,
    // by noise group.
    let assess = |b: &Built,
                  o: &Obs,
                  values: &HashMap<String, DVector<f64>>|
     -> (bool, f64, Vec<(usize, f64)>) {
        let node = &values[&node_name_ref(o.node)];
        let other = o.blend.map(|(j, _)| &values[&node_name_ref(j)]);
        let tag = &values[&tag_name_ref(o.tag)];
        match (b, &o.meas) {
            (Built::Corner(f), Measurement::Corners { sigma_px, .. }) => {
                let f = f.as_ref();
                let e = f.pixel_errors(node, tag, &values[&focal_name_ref(o.camera)], other);
                let s2: f64 = e.iter().map(|v| (v * f.inv_sigma_px).powi(2)).sum();
                (
                    s2 < opts.corner_cauchy.powi(2),
                    0.0,
                    e.iter().map(|v| (0, v / sigma_px)).collect(),
                )
            }
            (Built::Pose(pair), Measurement::TagPose { sigma, .. }) => {
                let (fp, fr) = pair.as_ref();
                let focal = &values[&focal_name_ref(o.camera)];
                let p = fp.raw(node, tag, focal, other);
                let r = fr.raw(node, tag, focal, other);
                let at = fp.t_meas.norm().max(0.25);
                let s2: f64 = (p[0] / fp.sigma[0]).powi(2)
                    + (p[1] / fp.sigma[1]).powi(2)
                    + (p[2] / fp.sigma[1]).powi(2);
                (
                    s2 < opts.pose_cauchy.powi(2),
                    fp.t_meas.norm(),
                    vec![
                        (1, p[0] / (sigma.range_rel * at)),
                        (2, p[1] / sigma.bearing_rad),
                        (2, p[2] / sigma.bearing_rad),
                        (3, r[0] / (sigma.rotation_rad * at)),
                        (3, r[1] / (sigma.rotation_rad * at)),
                        (3, r[2] / (sigma.rotation_rad * at)),
                    ],
                )
            }
            _ => unreachable!("a factor is built from its own measurement"),
        }
    };
    let rounds = opts.noise_rounds.max(1);
    let mut final_problem = None;
    // One solve with the given noise scales, from the given values.
    let solve_once = |scale: &[[f64; 7]],
                      corr: &[f64],
                      values: &HashMap<String, DVector<f64>>,
                      learned: bool|
     -> Result<Solved> {
        let mut p = Problem::new();
        let mut built: Vec<Built> = Vec::with_capacity(obs.len());
        for o in &obs {
            let b = build(o, scale, corr);
            let mut names = vec![node_name(o.node), tag_name(o.tag), focal_name(o.camera)];
            if let Some((j, _)) = o.blend {
                names.push(node_name(j));
            }
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            match &b {
                Built::Corner(f) => {
                    p.add_residual_block(
                        8,
                        &names,
                        Box::new(f.as_ref().clone()),
                        Some(Box::new(CauchyLoss::new(opts.corner_cauchy))),
                    );
                }
                Built::Pose(pair) => {
                    for f in [&pair.0, &pair.1] {
                        p.add_residual_block(
                            3,
                            &names,
                            Box::new(f.clone()),
                            Some(Box::new(CauchyLoss::new(opts.pose_cauchy))),
                        );
                    }
                }
            }
            built.push(b);
        }
        let mut prev: Option<usize> = None;
        for i in 0..node_t.len() {
            if !keep[i] {
                continue;
            }
            if let Some(j) = prev
                && node_t[j].1 == node_t[i].1
                && let Some((d, path, turn)) = odo.delta(node_t[j].0, node_t[i].0)
            {
                p.add_residual_block(
                    3,
                    &[&node_name(j), &node_name(i), "s", "g"],
                    Box::new(OdometryFactor {
                        delta: d,
                        dt_s: node_t[i].0 - node_t[j].0,
                        sigma_xy_m: opts.odometry_sigma_floor_m + opts.odometry_sigma_per_m * path,
                        sigma_yaw_rad: if problem.heading.len() >= 2 {
                            opts.gyro_sigma_floor_rad + opts.gyro_sigma_per_rad * turn
                        } else {
                            // Wheel-difference heading: slip and track error, several times worse.
                            5.0 * (opts.gyro_sigma_floor_rad + opts.gyro_sigma_per_rad * turn)
                        },
                    }),
                    None,
                );
            }
            prev = Some(i);
        }
        p.add_residual_block(
            1,
            &["s"],
            Box::new(PriorFactor {
                mean: vec![1.0],
                sigma: vec![opts.wheel_scale_sigma],
            }),
            None,
        );
        p.add_residual_block(
            1,
            &["g"],
            Box::new(PriorFactor {
                mean: vec![0.0],
                sigma: vec![opts.gyro_bias_sigma_rad_s],
            }),
            None,
        );
        if !has_gyro {
            p.fix_variable("g", 0);
        }
        for ci in &cams_used {
            match opts.focal_scale_sigma {
                Some(sig) => {
                    // A camera's ranges share one scale error (its focal length, the marker size
                    // it assumed), as uncertain as one of its ranges: a camera with poor ranges
                    // cannot set the map's scale, a good one still does.
                    let range_sigma = {
                        let mut v: Vec<f64> = obs
                            .iter()
                            .filter(|o| o.camera == *ci)
                            .filter_map(|o| match &o.meas {
                                Measurement::TagPose { sigma, .. } => Some(sigma.range_rel),
                                _ => None,
                            })
                            .collect();
                        if v.is_empty() {
                            sig
                        } else if !learned {
                            // Until the ranges' noise is learned, they are taken at face value.
                            1e-4
                        } else {
                            median(&mut v) * scale[*ci][1]
                        }
                    };
                    p.add_residual_block(
                        4,
                        &[&focal_name(*ci)],
                        Box::new(PriorFactor {
                            mean: vec![1.0, 1.0, 1.0, 0.0],
                            sigma: vec![
                                sig,
                                sig,
                                range_sigma.clamp(1e-4, sig),
                                opts.clock_offset_sigma_s,
                            ],
                        }),
                        None,
                    );
                }
                None => {
                    for k in 0..4 {
                        p.fix_variable(&focal_name(*ci), k);
                    }
                }
            }
        }
        match &opts.gauge {
            Gauge::Start { .. } => {
                for s in &standing {
                    for k in 0..3 {
                        p.fix_variable(&node_name(*s), k);
                    }
                }
            }
            Gauge::PinTag { id, .. } => {
                for k in 0..6 {
                    p.fix_variable(&tag_name(*id), k);
                }
            }
            Gauge::Nominal {
                sigma_m, sigma_rad, ..
            } => {
                for id in &anchored_tags {
                    p.add_residual_block(
                        6,
                        &[&tag_name(*id)],
                        Box::new(PriorFactor {
                            mean: vec![0.0; 6],
                            sigma: vec![
                                *sigma_rad, *sigma_rad, *sigma_rad, *sigma_m, *sigma_m, *sigma_m,
                            ],
                        }),
                        // A moved tag must be free to leave: the prior's pull is bounded.
                        Some(Box::new(CauchyLoss::new(1.5))),
                    );
                }
            }
        }
        let lm = LevenbergMarquardtOptimizer::default();
        let solved = lm
            .optimize(
                &p,
                values,
                Some(OptimizerOptions {
                    max_iteration: opts.max_iterations,
                    ..Default::default()
                }),
            )
            .ok_or_else(|| anyhow::anyhow!("the solver failed (no solution)"))?;
        Ok((p, built, solved))
    };
    for round in 0..rounds {
        if opts.progress {
            eprintln!(
                "phil-map: round {}/{rounds}: {} frames, {} tags, {} observations{}",
                round + 1,
                keep.iter().filter(|k| **k).count(),
                tag_frames.len(),
                obs.len(),
                if round == 0 {
                    String::new()
                } else {
                    format!(", noise {}", noise_text(&cam_stats))
                }
            );
        }
        let (p, built, solved) = solve_once(&scale, &corr, &values, round > 0)?;
        values = solved;
        // Each camera's noise from its residuals, per kind: the median absolute error is robust
        // to the misreads and flips the loss is there for.
        cam_stats.clear();
        // Error correlation between consecutive windows, per camera (normalised errors,
        // clipped at 3σ so misreads do not decide it).
        for (ci, c) in corr.iter_mut().enumerate() {
            let mut last: HashMap<u32, (usize, f64, Vec<f64>)> = HashMap::new();
            let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
            for (b, o) in built.iter().zip(obs.iter()) {
                if o.camera != ci {
                    continue;
                }
                let (_, _, errs) = assess(b, o, &values);
                let k = scale[ci];
                let e: Vec<f64> = errs
                    .iter()
                    .map(|(g, v)| (v / k[*g]).clamp(-3.0, 3.0))
                    .collect();
                if let Some((node, t, prev)) = last.get(&o.tag)
                    && *node != o.node
                    && o.t_s - t < 1.0
                    && prev.len() == e.len()
                {
                    for (a, b) in prev.iter().zip(e.iter()) {
                        sxy += a * b;
                        sxx += a * a;
                        syy += b * b;
                    }
                }
                last.insert(o.tag, (o.node, o.t_s, e));
            }
            if sxx > 0.0 && syy > 0.0 {
                let rho = (sxy / (sxx * syy).sqrt()).clamp(0.0, 0.95);
                *c = ((1.0 + rho) / (1.0 - rho)).sqrt();
            }
        }
        for (ci, cam) in problem.cameras.iter().enumerate() {
            // (range m, signed error relative to the stated noise) per group.
            let mut groups: [Vec<(f64, f64)>; 4] = Default::default();
            let mut by_class: [Vec<f64>; 3] = Default::default();
            let mut n = 0usize;
            let mut inl = 0usize;
            for (b, o) in built.iter().zip(obs.iter()) {
                if o.camera != ci {
                    continue;
                }
                let (inlier, range_m, errs) = assess(b, o, &values);
                n += 1;
                inl += usize::from(inlier);
                for (g, e) in errs {
                    if g == 0 {
                        by_class[o.size_class].push(e.abs());
                    }
                    groups[g].push((range_m, e));
                }
            }
            if n == 0 {
                continue;
            }
            for (g, errs) in groups.iter().enumerate() {
                if errs.is_empty() {
                    continue;
                }
                let mut v: Vec<f64> = errs.iter().map(|e| e.1.abs()).collect();
                let k = 1.4826 * median(&mut v);
                if k.is_finite() && k > 0.0 {
                    scale[ci][g] = k;
                }
            }
            // A class with too few corners to say keeps the camera's noise.
            for (c, v) in by_class.iter_mut().enumerate() {
                let k = 1.4826 * median(v) / scale[ci][0];
                scale[ci][4 + c] = if v.len() >= 8 * 50 && k.is_finite() && k > 0.0 {
                    k
                } else {
                    1.0
                };
            }
            let stated = |g: usize| -> f64 {
                let v: Vec<f64> = obs
                    .iter()
                    .filter(|o| o.camera == ci)
                    .filter_map(|o| match (&o.meas, g) {
                        (Measurement::Corners { sigma_px, .. }, 0) => Some(*sigma_px),
                        (Measurement::TagPose { sigma, .. }, 1) => Some(sigma.range_rel),
                        (Measurement::TagPose { sigma, .. }, 2) => Some(sigma.bearing_rad),
                        (Measurement::TagPose { sigma, .. }, 3) => Some(sigma.rotation_rad),
                        _ => None,
                    })
                    .collect();
                let mut v = v;
                median(&mut v) * scale[ci][g]
            };
            cam_stats.push(CameraStats {
                id: cam.id,
                observations: n,
                sigma_px: (!groups[0].is_empty()).then(|| stated(0)),
                pose_sigma: (!groups[1].is_empty()).then(|| [stated(1), stated(2), stated(3)]),
                inlier_share: inl as f64 / n as f64,
                focal_scale: values
                    .get(&focal_name(ci))
                    .map(|v| [v[0], v[1], v[2]])
                    .unwrap_or([1.0; 3]),
                clock_offset_s: values.get(&focal_name(ci)).map(|v| v[3]).unwrap_or(0.0),
                noise_ratio: None,
                used: true,
                why: None,
            });
        }
        final_problem = Some((p, built));
    }
    let (p, built) = final_problem.expect("at least one round");
    // Each camera's learned angular noise against the best camera's.
    let angular: Vec<Option<f64>> = cam_stats
        .iter()
        .map(|c| {
            let cam = problem.cameras.iter().find(|m| m.id == c.id)?;
            c.sigma_px
                .map(|px| px / cam.model.fx_px)
                .or(c.pose_sigma.map(|p| p[1]))
        })
        .collect();
    let least = angular
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if cam_stats.len() >= 2 && least > 0.0 && least.is_finite() {
        for (c, a) in cam_stats.iter_mut().zip(&angular) {
            c.noise_ratio = a.map(|a| a / least);
        }
    }

    // --- Covariance of every tag: the tag blocks of (JᵀJ)⁻¹ at the solution, with the
    // robust weights as they ended.
    let cov = tag_covariances(&p, &values, &tag_frames, &tag_name)?;
    let mut tags: Vec<TagEstimate> = Vec::new();
    for (id, frame) in &tag_frames {
        let pose = frame.pose(&values[&tag_name(*id)]);
        let covariance = cov.get(id).copied().unwrap_or_else(Matrix6::zeros);
        let mut n = 0;
        let mut inl = 0;
        for (b, o) in built.iter().zip(obs.iter()) {
            if o.tag != *id {
                continue;
            }
            n += 1;
            inl += usize::from(assess(b, o, &values).0);
        }
        let deviation = match &opts.gauge {
            Gauge::Nominal {
                layout,
                threshold_m,
                threshold_rad,
                ..
            } => layout.get(id).map(|nom| {
                let d = (pose.translation.vector - nom.translation.vector).norm();
                let a = pose.rotation.angle_to(&nom.rotation);
                (d, a, d > *threshold_m || a > *threshold_rad)
            }),
            _ => None,
        };
        tags.push(TagEstimate {
            id: *id,
            field_from_tag: pose,
            covariance,
            sigma_m: (covariance[(3, 3)] + covariance[(4, 4)] + covariance[(5, 5)])
                .max(0.0)
                .sqrt(),
            sigma_rad: (covariance[(0, 0)] + covariance[(1, 1)] + covariance[(2, 2)])
                .max(0.0)
                .sqrt(),
            observations: n,
            frames: frames_of.get(id).map(|f| f.len()).unwrap_or(0),
            inliers: inl,
            deviation,
        });
    }
    let trajectory: Vec<(f64, Pose2)> = (0..node_t.len())
        .filter(|i| keep[*i])
        .map(|i| {
            let v = &values[&node_name(i)];
            (node_t[i].0, [v[0], v[1], wrap(v[2])])
        })
        .collect();
    Ok(MapResult {
        tags,
        unplaced,
        trajectory,
        cameras: cam_stats,
        wheel_scale: values["s"][0],
        gyro_bias_rad_s: values["g"][0],
        rejected,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The 6×6 marginal covariance of each tag variable: columns of (JᵀJ)⁻¹ by one sparse
/// Cholesky factorisation and a solve per tag column.
fn tag_covariances(
    p: &Problem,
    values: &HashMap<String, DVector<f64>>,
    tags: &BTreeMap<u32, TagFrame>,
    tag_name: &dyn Fn(u32) -> String,
) -> Result<BTreeMap<u32, Matrix6<f64>>> {
    let blocks = p.initialize_parameter_blocks(values);
    let cols = p.get_variable_name_to_col_idx_dict(&blocks);
    let dim: usize = blocks
        .iter()
        .filter(|(k, _)| cols.contains_key(*k))
        .map(|(_, b)| b.tangent_size() - b.fixed_variables.len())
        .sum();
    let sym = p.build_symbolic_structure(&blocks, dim, &cols);
    let (_, jac) = p.compute_residual_and_jacobian(&blocks, &cols, &sym);
    let jtj = jac
        .as_ref()
        .transpose()
        .to_col_major()
        .map_err(|e| anyhow::anyhow!("covariance: {e:?}"))?
        * jac.as_ref();
    let mut out = BTreeMap::new();
    let free: Vec<(u32, usize)> = tags
        .keys()
        .filter_map(|id| {
            let name = tag_name(*id);
            let b = blocks.get(&name)?;
            (b.fixed_variables.is_empty()).then(|| cols.get(&name).map(|c| (*id, *c)))?
        })
        .collect();
    if free.is_empty() {
        return Ok(out);
    }
    let mut rhs = faer::Mat::<f64>::zeros(dim, 6 * free.len());
    for (k, (_, c)) in free.iter().enumerate() {
        for j in 0..6 {
            rhs[(c + j, 6 * k + j)] = 1.0;
        }
    }
    let mut solver = tiny_solver::SparseCholeskySolver::new();
    let x = match solver.solve_jtj(&rhs, &jtj) {
        Some(x) => x,
        None => {
            // A direction no measurement and no prior fixes (a tag whose every look the robust
            // loss set aside, a clock offset of a camera that only saw tags standing still):
            // a ridge of 1e-9 of the mean information gives it a finite, huge σ instead of
            // failing the whole map; determined variables do not notice.
            let n = jtj.nrows();
            let mean_diag = (0..n)
                .map(|i| jtj.as_ref().get(i, i).copied().unwrap_or(0.0).abs())
                .sum::<f64>()
                / n.max(1) as f64;
            let ridge_entries: Vec<faer::sparse::Triplet<usize, usize, f64>> = (0..n)
                .map(|i| faer::sparse::Triplet::new(i, i, 1e-9 * mean_diag.max(1e-12)))
                .collect();
            let ridge = faer::sparse::SparseColMat::try_new_from_triplets(n, n, &ridge_entries)
                .map_err(|e| anyhow::anyhow!("covariance: {e:?}"))?;
            let regularised = faer::sparse::ops::add(jtj.as_ref(), ridge.as_ref())
                .map_err(|e| anyhow::anyhow!("covariance: {e:?}"))?;
            tiny_solver::SparseCholeskySolver::new()
                .solve_jtj(&rhs, &regularised)
                .ok_or_else(|| anyhow::anyhow!("covariance: the information matrix is singular"))?
        }
    };
    for (k, (id, c)) in free.iter().enumerate() {
        let m = Matrix6::from_fn(|r, q| x[(c + r, 6 * k + q)]);
        out.insert(*id, (m + m.transpose()) * 0.5);
    }
    Ok(out)
}
