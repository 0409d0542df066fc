//! The synthetic camera: renders planar surfaces (the field's tags with their real 36h11 bit
//! patterns, clutter, decoys) as a calibrated camera — lens distortion included — would see them
//! from a given pose, then forms the image the way a sensor does: exposure gain, optics blur,
//! read and shot noise, 8-bit quantisation. Partial occlusion comes from image-space occluders.
//!
//! Used by tests (known truth for recall, corner error and pose error), the benchmark, and the
//! camera process's `synthetic` source that the demo drives.
//!
//! Pixel convention as everywhere: pixel (i, j) is centred on (i, j) and covers ±0.5 px, so the
//! truth corners it reports are directly comparable with the detector's.

pub mod rng;
pub mod scenario;
pub mod scene;

use nalgebra::{Isometry3, Point3, Vector3};

use super::geometry::tag_corners;
use super::model::CameraModel;
use rng::Rng;
pub use scene::{Content, Scene, Surface};

/// How the sensor turns radiance into 8-bit pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Imaging {
    /// Subsamples per pixel side (n² per pixel, anti-aliasing edges to ~1/n² px).
    pub supersample: u32,
    /// Gaussian optics / defocus blur, px (0 = sharp).
    pub blur_sigma_px: f64,
    /// Motion blur: the image path of a point during the exposure, px (a line centred on where
    /// the point is at mid-exposure, so the truth stays the mid-exposure pose); `[0, 0]` = none.
    pub motion_blur_px: [f64; 2],
    /// Read noise σ, digital numbers (0..255 scale).
    pub read_noise_dn: f64,
    /// Shot noise: variance added per DN of signal.
    pub shot_noise_dn: f64,
    /// Exposure × gain: 1 maps white paper under nominal light to ~220 DN; above saturates.
    pub exposure_gain: f64,
    /// Darkening towards the corners (0 = none, 0.3 = corners at 70 %).
    pub vignetting: f64,
    /// Image-space occluders (a bumper, a game piece, an arm) drawn over everything.
    pub occluders: Vec<Occluder>,
    pub seed: u64,
}

impl Default for Imaging {
    fn default() -> Self {
        Self {
            supersample: 4,
            blur_sigma_px: 0.5,
            motion_blur_px: [0.0, 0.0],
            read_noise_dn: 2.0,
            shot_noise_dn: 0.05,
            exposure_gain: 1.0,
            vignetting: 0.15,
            occluders: Vec::new(),
            seed: 1,
        }
    }
}

/// A convex image-space polygon of uniform radiance, in front of everything.
#[derive(Clone, Debug, PartialEq)]
pub struct Occluder {
    pub polygon_px: Vec<[f64; 2]>,
    /// Radiance 0..1.
    pub radiance: f32,
}

/// Ground truth for one field tag in a rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TagTruth {
    pub id: u16,
    /// Canonical order, OpenCV pixel convention, lens distortion applied.
    pub corners_px: [[f64; 2]; 4],
    /// All four corners at least 1 px inside the image, tag in front of and facing the camera.
    pub in_view: bool,
    /// Share of the tag's area covered by occluders or nearer surfaces (0..1).
    pub occluded_fraction: f64,
    /// Shortest side of the projected tag, px.
    pub min_side_px: f64,
    pub distance_m: f64,
    /// Angle between the tag's normal and the direction to the camera.
    pub view_angle_rad: f64,
}

/// A rendered frame and what is really in it.
#[derive(Clone, Debug)]
pub struct Rendered {
    pub width: u32,
    pub height: u32,
    pub luma: Vec<u8>,
    pub truth: Vec<TagTruth>,
}

/// Nominal radiance → DN scale at `exposure_gain` 1.
const DN_PER_RADIANCE: f64 = 255.0;

/// Precomputed per-pixel rays for one camera model, plus a background.
pub struct Renderer {
    model: CameraModel,
    /// Per pixel: undistorted normalised (x, y) of the pixel centre and its derivatives along u
    /// and v: [x, y, dx/du, dy/du, dx/dv, dy/dv]. NaN where the lens model does not invert.
    rays: Vec<[f32; 6]>,
    background: Vec<f32>,
}

impl Renderer {
    /// Precomputes the rays (a few tens of ms at 640×480) and a cluttered background.
    pub fn new(model: CameraModel, background_seed: u64) -> Self {
        let (w, h) = (model.width_px as usize, model.height_px as usize);
        let mut base = vec![[f32::NAN; 2]; w * h];
        for v in 0..h {
            for u in 0..w {
                if let Some(n) = model.undistort([u as f64, v as f64]) {
                    base[v * w + u] = [n[0] as f32, n[1] as f32];
                }
            }
        }
        let mut rays = vec![[f32::NAN; 6]; w * h];
        for v in 0..h {
            for u in 0..w {
                let c = base[v * w + u];
                let (ul, ur) = (u.saturating_sub(1), (u + 1).min(w - 1));
                let (vu, vd) = (v.saturating_sub(1), (v + 1).min(h - 1));
                let du = (ur - ul).max(1) as f32;
                let dv = (vd - vu).max(1) as f32;
                let a = base[v * w + ur];
                let b = base[v * w + ul];
                let cc = base[vd * w + u];
                let d = base[vu * w + u];
                rays[v * w + u] = [
                    c[0],
                    c[1],
                    (a[0] - b[0]) / du,
                    (a[1] - b[1]) / du,
                    (cc[0] - d[0]) / dv,
                    (cc[1] - d[1]) / dv,
                ];
            }
        }
        let background = clutter_background(w, h, background_seed);
        Self {
            model,
            rays,
            background,
        }
    }

    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// Renders `scene` from the camera at `field_from_optical`.
    pub fn render(
        &self,
        scene: &Scene,
        field_from_optical: &Isometry3<f64>,
        imaging: &Imaging,
    ) -> Rendered {
        let (w, h) = (self.model.width_px as usize, self.model.height_px as usize);
        let mut radiance = self.background.clone();
        let mut depth = vec![f32::INFINITY; w * h];
        let optical_from_field = field_from_optical.inverse();
        let offsets = subsample_offsets(imaging.supersample.clamp(1, 8) as usize);
        for s in &scene.surfaces {
            self.draw_surface(s, &optical_from_field, &offsets, &mut radiance, &mut depth);
        }
        for o in &imaging.occluders {
            draw_occluder(o, w, h, &offsets, &mut radiance, &mut depth);
        }
        let truth = scene
            .surfaces
            .iter()
            .filter_map(|s| self.truth_for(s, &optical_from_field, imaging, &depth))
            .collect();
        let luma = form_image(&radiance, w, h, imaging);
        Rendered {
            width: w as u32,
            height: h as u32,
            luma,
            truth,
        }
    }

    fn draw_surface(
        &self,
        s: &Surface,
        optical_from_field: &Isometry3<f64>,
        offsets: &[(f32, f32)],
        radiance: &mut [f32],
        depth: &mut [f32],
    ) {
        let w = self.model.width_px as usize;
        let pose = optical_from_field * s.field_from_plane;
        let normal = pose.rotation * Vector3::z();
        let centre = pose.translation.vector;
        // Back faces are not drawn (the back of a tag panel is not a tag).
        let nc = normal.dot(&centre);
        if nc >= 0.0 {
            return;
        }
        let Some((x0, y0, x1, y1)) = self.bbox(&pose, s.half_extent_m) else {
            return;
        };
        let rot_t = pose.rotation.inverse().to_rotation_matrix();
        let rt = rot_t.matrix();
        let (n0, n1, n2) = (normal.x as f32, normal.y as f32, normal.z as f32);
        let ncf = nc as f32;
        let (c0, c1, c2) = (centre.x as f32, centre.y as f32, centre.z as f32);
        let r: [[f32; 3]; 3] = [
            [rt[(0, 0)] as f32, rt[(0, 1)] as f32, rt[(0, 2)] as f32],
            [rt[(1, 0)] as f32, rt[(1, 1)] as f32, rt[(1, 2)] as f32],
            [rt[(2, 0)] as f32, rt[(2, 1)] as f32, rt[(2, 2)] as f32],
        ];
        let (hx, hy) = (s.half_extent_m[0] as f32, s.half_extent_m[1] as f32);
        let nsub = offsets.len() as f32;
        for v in y0..=y1 {
            for u in x0..=x1 {
                let i = v * w + u;
                let ray = self.rays[i];
                if ray[0].is_nan() {
                    continue;
                }
                let mut sum = 0.0f32;
                let mut hits = 0u32;
                let mut zsum = 0.0f32;
                for &(dx, dy) in offsets {
                    {
                        let rx = ray[0] + ray[2] * dx + ray[4] * dy;
                        let ry = ray[1] + ray[3] * dx + ray[5] * dy;
                        let denom = n0 * rx + n1 * ry + n2;
                        if denom >= 0.0 {
                            continue;
                        }
                        let t = ncf / denom;
                        if t <= 0.0 {
                            continue;
                        }
                        let (px, py, pz) = (t * rx - c0, t * ry - c1, t - c2);
                        let lx = r[0][0] * px + r[0][1] * py + r[0][2] * pz;
                        let ly = r[1][0] * px + r[1][1] * py + r[1][2] * pz;
                        if lx.abs() > hx || ly.abs() > hy {
                            continue;
                        }
                        sum += s.radiance_at(lx as f64, ly as f64);
                        hits += 1;
                        zsum += t;
                    }
                }
                if hits == 0 {
                    continue;
                }
                let z = zsum / hits as f32;
                if z >= depth[i] {
                    continue;
                }
                let cover = hits as f32 / nsub;
                radiance[i] = sum / nsub + (1.0 - cover) * radiance[i];
                depth[i] = z;
            }
        }
    }

    /// Pixel bounding box of a surface, from its outline projected with distortion; the whole
    /// image when part of it is behind the camera.
    fn bbox(
        &self,
        optical_from_plane: &Isometry3<f64>,
        half: [f64; 2],
    ) -> Option<(usize, usize, usize, usize)> {
        let (w, h) = (self.model.width_px as f64, self.model.height_px as f64);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let k = 12;
        let mut all_in_front = true;
        for i in 0..=k {
            let a = -1.0 + 2.0 * i as f64 / k as f64;
            for (x, y) in [(a, -1.0), (a, 1.0), (-1.0, a), (1.0, a)] {
                let p = optical_from_plane * Point3::new(x * half[0], y * half[1], 0.0);
                match self.model.project(&p.coords) {
                    Some(px) if p.z > 0.05 => {
                        lo = [lo[0].min(px[0]), lo[1].min(px[1])];
                        hi = [hi[0].max(px[0]), hi[1].max(px[1])];
                    }
                    _ => all_in_front = false,
                }
            }
        }
        if !all_in_front {
            if !lo[0].is_finite() {
                return None;
            }
            return Some((0, 0, w as usize - 1, h as usize - 1));
        }
        let x0 = (lo[0] - 2.0).floor().max(0.0);
        let y0 = (lo[1] - 2.0).floor().max(0.0);
        let x1 = (hi[0] + 2.0).ceil().min(w - 1.0);
        let y1 = (hi[1] + 2.0).ceil().min(h - 1.0);
        (x0 <= x1 && y0 <= y1).then_some((x0 as usize, y0 as usize, x1 as usize, y1 as usize))
    }

    fn truth_for(
        &self,
        s: &Surface,
        optical_from_field: &Isometry3<f64>,
        imaging: &Imaging,
        depth: &[f32],
    ) -> Option<TagTruth> {
        let id = s.truth_id?;
        let Content::Cells { size_m, .. } = s.content else {
            return None;
        };
        let (w, h) = (self.model.width_px as f64, self.model.height_px as f64);
        // Tag corners: tag frame = plane frame relabelled, so use the plane's own corners.
        let plane_from_tag = s.plane_from_tag();
        let field_from_tag = s.field_from_plane * plane_from_tag;
        let optical_from_tag = optical_from_field * field_from_tag;
        let cam_in_tag = optical_from_tag.inverse().translation.vector;
        let distance_m = cam_in_tag.norm();
        let view_angle_rad = (cam_in_tag.x / distance_m.max(1e-12))
            .clamp(-1.0, 1.0)
            .acos();
        let facing = cam_in_tag.x > 0.0;
        let mut corners = [[f64::NAN; 2]; 4];
        let mut in_front = true;
        for (c, p) in corners.iter_mut().zip(tag_corners(size_m)) {
            let q = optical_from_tag * p;
            match self.model.project(&q.coords) {
                Some(px) if q.z > 0.0 => *c = px,
                _ => in_front = false,
            }
        }
        let inside = corners
            .iter()
            .all(|c| c[0] >= 1.0 && c[1] >= 1.0 && c[0] <= w - 2.0 && c[1] <= h - 2.0);
        let min_side_px = (0..4)
            .map(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        let occluded_fraction = if in_front && inside {
            self.occlusion(&corners, &optical_from_tag, imaging, depth)
        } else {
            0.0
        };
        Some(TagTruth {
            id,
            corners_px: corners,
            in_view: in_front && inside && facing,
            occluded_fraction,
            min_side_px: if min_side_px.is_finite() {
                min_side_px
            } else {
                0.0
            },
            distance_m,
            view_angle_rad,
        })
    }

    /// Share of sample points inside the tag quad that an occluder or a nearer surface covers.
    fn occlusion(
        &self,
        c: &[[f64; 2]; 4],
        optical_from_tag: &Isometry3<f64>,
        imaging: &Imaging,
        depth: &[f32],
    ) -> f64 {
        let w = self.model.width_px as usize;
        let k = 8;
        let mut covered = 0;
        let mut total = 0;
        for i in 0..k {
            for j in 0..k {
                let (a, b) = ((i as f64 + 0.5) / k as f64, (j as f64 + 0.5) / k as f64);
                // Bilinear point of the quad (BL, BR, TR, TL).
                let p = [
                    (1.0 - a) * (1.0 - b) * c[0][0]
                        + a * (1.0 - b) * c[1][0]
                        + a * b * c[2][0]
                        + (1.0 - a) * b * c[3][0],
                    (1.0 - a) * (1.0 - b) * c[0][1]
                        + a * (1.0 - b) * c[1][1]
                        + a * b * c[2][1]
                        + (1.0 - a) * b * c[3][1],
                ];
                total += 1;
                if imaging
                    .occluders
                    .iter()
                    .any(|o| inside_convex(&o.polygon_px, p))
                {
                    covered += 1;
                    continue;
                }
                // Nearer surface: the depth buffer there is well in front of the tag's depth.
                let (u, v) = (p[0].round() as usize, p[1].round() as usize);
                let tag_z = optical_from_tag.translation.z as f32;
                if let Some(&d) = depth.get(v * w + u)
                    && d < 0.9 * tag_z
                {
                    covered += 1;
                }
            }
        }
        covered as f64 / total as f64
    }
}

fn inside_convex(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    if poly.len() < 3 {
        return false;
    }
    let mut sign = 0.0;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if cross != 0.0 {
            if sign != 0.0 && cross.signum() != sign {
                return false;
            }
            sign = cross.signum();
        }
    }
    true
}

/// Subsample positions within a pixel: an n×n grid sheared so that all n² samples have distinct
/// x and distinct y offsets. A plain grid puts an axis-aligned edge on only n coverage levels
/// (a 1/n px position error); this one resolves it to 1/n² px.
fn subsample_offsets(n: usize) -> Vec<(f32, f32)> {
    let n = n.max(1);
    let mut v = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let x = (i as f32 + (j as f32 + 0.5) / n as f32) / n as f32 - 0.5;
            let y = (j as f32 + (i as f32 + 0.5) / n as f32) / n as f32 - 0.5;
            v.push((x, y));
        }
    }
    v
}

fn draw_occluder(
    o: &Occluder,
    w: usize,
    h: usize,
    offsets: &[(f32, f32)],
    radiance: &mut [f32],
    depth: &mut [f32],
) {
    if o.polygon_px.len() < 3 {
        return;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &o.polygon_px {
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    if !(lo[0].is_finite() && hi[0].is_finite()) {
        return;
    }
    let x0 = (lo[0].floor() - 1.0).max(0.0) as usize;
    let y0 = (lo[1].floor() - 1.0).max(0.0) as usize;
    let x1 = (hi[0].ceil() + 1.0).min(w as f64 - 1.0).max(0.0) as usize;
    let y1 = (hi[1].ceil() + 1.0).min(h as f64 - 1.0).max(0.0) as usize;
    let nsub = offsets.len() as f32;
    for v in y0..=y1 {
        for u in x0..=x1 {
            let mut hits = 0u32;
            for &(dx, dy) in offsets {
                if inside_convex(&o.polygon_px, [u as f64 + dx as f64, v as f64 + dy as f64]) {
                    hits += 1;
                }
            }
            if hits > 0 {
                let i = v * w + u;
                let cover = hits as f32 / nsub;
                radiance[i] = cover * o.radiance + (1.0 - cover) * radiance[i];
                depth[i] = 0.0;
            }
        }
    }
}

/// A mid-grey, cluttered world behind the field elements: gradients, rectangles and bars, so
/// the detector sees plenty of edges that are not tags.
fn clutter_background(w: usize, h: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let g0 = rng.range(0.25, 0.5) as f32;
    let gx = rng.range(-0.15, 0.15) as f32;
    let gy = rng.range(-0.15, 0.15) as f32;
    let mut bg = vec![0.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            bg[v * w + u] =
                g0 + gx * (u as f32 / w as f32 - 0.5) + gy * (v as f32 / h as f32 - 0.5);
        }
    }
    for _ in 0..40 {
        let rw = rng.range(4.0, 0.3 * w as f64) as usize;
        let rh = rng.range(4.0, 0.3 * h as f64) as usize;
        let x = rng.below(w);
        let y = rng.below(h);
        let val = rng.range(0.05, 0.9) as f32;
        for v in y..(y + rh).min(h) {
            for u in x..(x + rw).min(w) {
                bg[v * w + u] = val;
            }
        }
    }
    bg
}

/// Radiance → 8-bit pixels: vignetting and exposure, blur, noise, quantisation.
fn form_image(radiance: &[f32], w: usize, h: usize, im: &Imaging) -> Vec<u8> {
    let mut img: Vec<f32> = Vec::with_capacity(w * h);
    let gain = (im.exposure_gain * DN_PER_RADIANCE) as f32;
    let (cx, cy) = (0.5 * (w as f32 - 1.0), 0.5 * (h as f32 - 1.0));
    let r2max = cx * cx + cy * cy;
    let vig = im.vignetting as f32;
    for v in 0..h {
        for u in 0..w {
            let (dx, dy) = (u as f32 - cx, v as f32 - cy);
            let fall = 1.0 - vig * (dx * dx + dy * dy) / r2max;
            img.push(radiance[v * w + u] * gain * fall);
        }
    }
    if im.motion_blur_px[0].hypot(im.motion_blur_px[1]) > 0.5 {
        motion_blur(&mut img, w, h, im.motion_blur_px);
    }
    if im.blur_sigma_px > 0.05 {
        gaussian_blur(&mut img, w, h, im.blur_sigma_px as f32);
    }
    let mut rng = Rng::new(im.seed);
    let read2 = (im.read_noise_dn * im.read_noise_dn) as f32;
    let shot = im.shot_noise_dn as f32;
    img.iter()
        .map(|&x| {
            let x = x.clamp(0.0, 255.0);
            let sigma = (read2 + shot * x).sqrt();
            let n = if sigma > 0.0 {
                rng.gaussian() as f32 * sigma
            } else {
                0.0
            };
            (x + n).round().clamp(0.0, 255.0) as u8
        })
        .collect()
}

/// Linear motion blur: the mean of bilinear samples every ~0.5 px along `path_px`, centred on
/// each pixel, edges clamped.
fn motion_blur(img: &mut [f32], w: usize, h: usize, path_px: [f64; 2]) {
    let len = path_px[0].hypot(path_px[1]);
    let n = ((2.0 * len).ceil() as usize).max(2) + 1;
    let steps: Vec<(f32, f32)> = (0..n)
        .map(|k| {
            let t = k as f64 / (n - 1) as f64 - 0.5;
            ((t * path_px[0]) as f32, (t * path_px[1]) as f32)
        })
        .collect();
    let src = img.to_vec();
    let at = |x: f32, y: f32| {
        let x = x.clamp(0.0, (w - 1) as f32);
        let y = y.clamp(0.0, (h - 1) as f32);
        let (x0, y0) = ((x as usize).min(w - 2), (y as usize).min(h - 2));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let p = |xx: usize, yy: usize| src[yy * w + xx];
        (1.0 - fx) * (1.0 - fy) * p(x0, y0)
            + fx * (1.0 - fy) * p(x0 + 1, y0)
            + (1.0 - fx) * fy * p(x0, y0 + 1)
            + fx * fy * p(x0 + 1, y0 + 1)
    };
    for v in 0..h {
        for u in 0..w {
            let acc: f32 = steps
                .iter()
                .map(|&(dx, dy)| at(u as f32 + dx, v as f32 + dy))
                .sum();
            img[v * w + u] = acc / n as f32;
        }
    }
}

/// Separable Gaussian, edges clamped.
fn gaussian_blur(img: &mut [f32], w: usize, h: usize, sigma: f32) {
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let mut tmp = vec![0.0f32; w * h];
    for v in 0..h {
        let row = &img[v * w..(v + 1) * w];
        for u in 0..w {
            let mut acc = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let x = (u as isize + k as isize - radius).clamp(0, w as isize - 1) as usize;
                acc += kv * row[x];
            }
            tmp[v * w + u] = acc;
        }
    }
    for v in 0..h {
        for u in 0..w {
            let mut acc = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let y = (v as isize + k as isize - radius).clamp(0, h as isize - 1) as usize;
                acc += kv * tmp[y * w + u];
            }
            img[v * w + u] = acc;
        }
    }
}
