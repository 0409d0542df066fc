//! Random but reproducible test views: a camera placed at a chosen distance and viewing angle
//! from a field tag, looking roughly at it, with randomised imaging conditions and, optionally,
//! tag-like clutter. Shared by the tests, the benchmark and the peer comparison so they all judge
//! the same frames.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::rng::Rng;
use super::scene::{Content, Scene, Surface};
use super::{Imaging, Occluder};
use crate::camera::family;
use crate::camera::field::FieldLayout;
use crate::camera::model::CameraModel;

/// Ranges the random views are drawn from.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRanges {
    pub distance_m: (f64, f64),
    /// Largest angle between the tag's normal and the direction to the camera.
    pub max_view_angle_rad: f64,
    /// Camera roll about its optical axis, ±.
    pub max_roll_rad: f64,
    pub blur_sigma_px: (f64, f64),
    pub read_noise_dn: (f64, f64),
    pub exposure_gain: (f64, f64),
    /// Chance that an occluder covers part of the target tag.
    pub occlusion_chance: f64,
    /// Tag-like decoys added in front of the camera (random-bit tags, non-field 36h11 tags,
    /// checkerboards).
    pub decoys: usize,
    /// Further decoys with other families' layouts (tag16h5, tag25h9: random codes).
    pub other_family_decoys: usize,
    /// Chance that a frame is motion-blurred, and the blur path's length range, px.
    pub motion_blur_chance: f64,
    pub motion_blur_px: (f64, f64),
}

impl Default for ViewRanges {
    /// What the acceptance tests use: 0.5–6 m, up to 60° off the tag's normal, noise and blur.
    fn default() -> Self {
        Self {
            distance_m: (0.5, 6.0),
            max_view_angle_rad: 60f64.to_radians(),
            max_roll_rad: 15f64.to_radians(),
            blur_sigma_px: (0.0, 1.0),
            read_noise_dn: (0.5, 4.0),
            exposure_gain: (0.7, 1.3),
            occlusion_chance: 0.0,
            decoys: 0,
            other_family_decoys: 0,
            motion_blur_chance: 0.0,
            motion_blur_px: (0.0, 0.0),
        }
    }
}

impl ViewRanges {
    /// Hard frames: most field tags 12–40 px on their shortest side at 640×480 (1.8–7 m), a third
    /// of the frames motion-blurred by 2–5 px, occluders on a quarter of the target tags,
    /// tag-like decoys (random-bit and non-field 36h11 tags, checkerboards, 16h5 / 25h9 codes)
    /// over the cluttered background.
    pub fn hard() -> Self {
        Self {
            distance_m: (1.8, 7.0),
            max_view_angle_rad: 55f64.to_radians(),
            max_roll_rad: 20f64.to_radians(),
            blur_sigma_px: (0.3, 1.2),
            read_noise_dn: (1.0, 5.0),
            exposure_gain: (0.6, 1.3),
            occlusion_chance: 0.25,
            decoys: 3,
            other_family_decoys: 2,
            motion_blur_chance: 1.0 / 3.0,
            motion_blur_px: (2.0, 5.0),
        }
    }
}

/// One generated view.
#[derive(Clone, Debug)]
pub struct View {
    pub field_from_optical: Isometry3<f64>,
    pub target_id: u16,
    pub distance_m: f64,
    pub view_angle_rad: f64,
    pub scene: Scene,
    pub imaging: Imaging,
}

/// Optical-frame orientation looking along `forward` (field), image "up" towards field +z,
/// rolled by `roll_rad`.
pub fn look_rotation(forward: &Vector3<f64>, roll_rad: f64) -> UnitQuaternion<f64> {
    let z = forward.normalize();
    let mut x = z.cross(&Vector3::z());
    if x.norm() < 1e-6 {
        x = Vector3::x();
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let m = Matrix3::from_columns(&[x, y, z]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_rad)
}

/// A camera at `position` whose image shows `target` (field point) at pixel `at_px`.
pub fn aim(
    model: &CameraModel,
    position: &Vector3<f64>,
    target: &Vector3<f64>,
    at_px: [f64; 2],
    roll_rad: f64,
) -> Isometry3<f64> {
    let look = look_rotation(&(target - position), roll_rad);
    let ray = model
        .undistort(at_px)
        .map(|n| Vector3::new(n[0], n[1], 1.0).normalize())
        .unwrap_or_else(Vector3::z);
    let q = UnitQuaternion::rotation_between(&Vector3::z(), &ray)
        .unwrap_or_else(UnitQuaternion::identity);
    Isometry3::from_parts(Translation3::from(*position), look * q.inverse())
}

/// Draws a view of a random field tag.
pub fn random_view(
    field: &FieldLayout,
    model: &CameraModel,
    tag_size_m: f64,
    ranges: &ViewRanges,
    rng: &mut Rng,
) -> anyhow::Result<View> {
    let tag = field.tags[rng.below(field.tags.len())];
    let distance_m = rng.range(ranges.distance_m.0, ranges.distance_m.1);
    let theta = rng.range(-1.0, 1.0) * ranges.max_view_angle_rad;
    // Elevation within the same cone, mostly from below (cameras sit lower than most tags).
    let max_phi = (ranges.max_view_angle_rad.powi(2) - theta * theta)
        .max(0.0)
        .sqrt();
    let phi = rng.range(-max_phi.min(0.6), 0.3 * max_phi.min(0.6));
    let dir = Vector3::new(phi.cos() * theta.cos(), phi.cos() * theta.sin(), phi.sin());
    let view_angle_rad = dir.x.clamp(-1.0, 1.0).acos();
    let cam_in_tag = dir * distance_m;
    let position = tag.field_from_tag * nalgebra::Point3::from(cam_in_tag);
    let target = tag.field_from_tag.translation.vector;
    // Keep the whole tag (plus a margin) inside the image wherever its centre lands.
    let half_px = 0.5 * tag_size_m * model.fx_px / distance_m * 1.3 + 6.0;
    let (w, h) = (model.width_px as f64, model.height_px as f64);
    let mx = half_px.min(0.45 * w);
    let my = half_px.min(0.45 * h);
    let at_px = [rng.range(mx, w - 1.0 - mx), rng.range(my, h - 1.0 - my)];
    let roll = rng.range(-1.0, 1.0) * ranges.max_roll_rad;
    let field_from_optical = aim(model, &position.coords, &target, at_px, roll);

    let mut scene = Scene::field(field, tag_size_m)?;
    for s in &mut scene.surfaces {
        s.illumination = rng.range(0.7, 1.15) as f32;
    }
    let mut imaging = Imaging {
        supersample: 4,
        blur_sigma_px: rng.range(ranges.blur_sigma_px.0, ranges.blur_sigma_px.1),
        motion_blur_px: [0.0, 0.0],
        read_noise_dn: rng.range(ranges.read_noise_dn.0, ranges.read_noise_dn.1),
        shot_noise_dn: 0.05,
        exposure_gain: rng.range(ranges.exposure_gain.0, ranges.exposure_gain.1),
        vignetting: rng.range(0.0, 0.3),
        occluders: Vec::new(),
        seed: rng.next_u64(),
    };
    if rng.chance(ranges.occlusion_chance) {
        imaging.occluders.push(edge_occluder(at_px, half_px, rng));
    }
    for _ in 0..ranges.decoys {
        scene
            .surfaces
            .push(decoy(field, &field_from_optical, tag_size_m, rng)?);
    }
    for _ in 0..ranges.other_family_decoys {
        let mut s = decoy(field, &field_from_optical, tag_size_m, rng)?;
        s.content = other_family(tag_size_m * rng.range(0.6, 1.4), rng);
        scene.surfaces.push(s);
    }
    // Drawn only when asked for, so sets without motion blur keep their random sequence.
    if ranges.motion_blur_chance > 0.0 && rng.chance(ranges.motion_blur_chance) {
        let len = rng.range(ranges.motion_blur_px.0, ranges.motion_blur_px.1);
        let dir = rng.range(0.0, std::f64::consts::TAU);
        imaging.motion_blur_px = [len * dir.cos(), len * dir.sin()];
    }
    Ok(View {
        field_from_optical,
        target_id: tag.id,
        distance_m,
        view_angle_rad,
        scene,
        imaging,
    })
}

/// A bar covering one side of the tag centred at `at_px` (half size `half_px`), up to ~40 %.
fn edge_occluder(at_px: [f64; 2], half_px: f64, rng: &mut Rng) -> Occluder {
    let depth = rng.range(0.2, 0.8) * half_px;
    let (x, y) = (at_px[0], at_px[1]);
    let far = 4.0 * half_px;
    let polygon_px = match rng.below(4) {
        0 => vec![
            [x - far, y + half_px - depth],
            [x + far, y + half_px - depth],
            [x + far, y + far],
            [x - far, y + far],
        ],
        1 => vec![
            [x - far, y - far],
            [x + far, y - far],
            [x + far, y - half_px + depth],
            [x - far, y - half_px + depth],
        ],
        2 => vec![
            [x - far, y - far],
            [x - half_px + depth, y - far],
            [x - half_px + depth, y + far],
            [x - far, y + far],
        ],
        _ => vec![
            [x + half_px - depth, y - far],
            [x + far, y - far],
            [x + far, y + far],
            [x + half_px - depth, y + far],
        ],
    };
    Occluder {
        polygon_px,
        radiance: rng.range(0.05, 0.6) as f32,
    }
}

/// A random code in the layout of tag16h5 (4×4 data bits) or tag25h9 (5×5): quiet zone, black
/// border, bits.
fn other_family(size_m: f64, rng: &mut Rng) -> Content {
    let data = if rng.chance(0.5) { 4 } else { 5 };
    let n = data + 4;
    let cells = (0..n * n)
        .map(|i| {
            let (r, c) = (i / n, i % n);
            let ring = r.min(c).min(n - 1 - r).min(n - 1 - c);
            match ring {
                0 => true,
                1 => false,
                _ => rng.chance(0.5),
            }
        })
        .collect();
    Content::OtherFamily { cells, n, size_m }
}

/// A tag-like surface 1–4 m in front of the camera: random bits inside a proper 36h11 border, a
/// real 36h11 tag whose ID the field does not have, or a checkerboard.
fn decoy(
    field: &FieldLayout,
    field_from_optical: &Isometry3<f64>,
    tag_size_m: f64,
    rng: &mut Rng,
) -> anyhow::Result<Surface> {
    let d = rng.range(1.0, 4.0);
    let off = Vector3::new(rng.range(-0.5, 0.5) * d, rng.range(-0.35, 0.35) * d, d);
    let centre = field_from_optical * nalgebra::Point3::from(off);
    // Facing the camera within ±40°.
    let to_cam = (field_from_optical.translation.vector - centre.coords).normalize();
    let tilt = UnitQuaternion::from_euler_angles(
        rng.range(-0.5, 0.5),
        rng.range(-0.5, 0.5),
        rng.range(-0.7, 0.7),
    );
    let normal = tilt * to_cam;
    let z = normal;
    let mut x = Vector3::z().cross(&z);
    if x.norm() < 1e-6 {
        x = Vector3::x();
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    let field_from_plane = Isometry3::from_parts(Translation3::from(centre.coords), rot);
    let size_m = tag_size_m * rng.range(0.6, 1.4);
    let content = match rng.below(3) {
        0 => {
            let mut cells = family::pattern(0)?;
            for row in cells.iter_mut().take(8).skip(2) {
                for c in row.iter_mut().take(8).skip(2) {
                    *c = rng.chance(0.5);
                }
            }
            Content::Cells {
                cells,
                size_m,
                black: 0.06,
                white: 0.85,
            }
        }
        1 => {
            // 36h11 IDs the field does not use.
            let mut id = rng.below(family::NCODES as usize) as u16;
            while field.contains(id) {
                id = rng.below(family::NCODES as usize) as u16;
            }
            Content::Cells {
                cells: family::pattern(id)?,
                size_m,
                black: 0.06,
                white: 0.85,
            }
        }
        _ => Content::Checker {
            cell_m: size_m / rng.range(3.0, 8.0),
            dark: 0.06,
            light: 0.85,
        },
    };
    Ok(Surface {
        field_from_plane,
        half_extent_m: [0.5 * size_m * 1.6; 2],
        content,
        panel: rng.range(0.5, 0.9) as f32,
        illumination: rng.range(0.7, 1.1) as f32,
        truth_id: None,
    })
}
