//! AprilTag 36h11 detection: a small safe wrapper around the reference C library (3.4.5, through
//! `apriltag-sys`), and the filter that keeps only trustworthy decodes of this field's tags.
//!
//! Corners come out in OpenCV's pixel convention (pixel centres at integers): the C library's
//! are 0.5 px off from it (its (0, 0) is the top-left corner of the top-left pixel), which this
//! wrapper removes, so everything downstream shares one convention.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::family::Pattern;
use super::frame::check_size;
use super::model::CameraModel;
use super::refine::refine_tag_corners;

/// The C library's corner convention minus OpenCV's, px.
pub const C_LIBRARY_CORNER_OFFSET_PX: f64 = 0.5;

/// Detector tuning. The defaults are the reference library's, not WPILib's: WPILib raises
/// `min_cluster_pixels` to 300 and the critical angle to 45°, which drops small (distant) and
/// steeply tilted tags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// Quad search on an image decimated by this factor (1 = full resolution). 2 is ~3× faster
    /// at 640×480 but loses tags narrower than ~25 px; edge refinement keeps the corners sharp.
    pub decimate: f32,
    /// Gaussian blur σ applied before the quad search (0 = none); helps very noisy sensors.
    pub blur_sigma_px: f32,
    /// The C library's own edge refinement. Off by default: in 3.4.5 it moves the quads of
    /// small tags enough that some no longer decode; the `refine` module refines the corners of
    /// the decoded tags instead (`subpixel_refine`).
    pub refine_edges: bool,
    /// phil's sub-pixel corner refinement on the full-resolution image, after decoding: edges
    /// re-located at the half-way intensity, straight lines fitted (in undistorted coordinates
    /// when the pipeline knows the lens), corners intersected.
    pub subpixel_refine: bool,
    /// Tags whose shortest side is under this (px) then get each edge from a model of their
    /// decoded cells blurred by a fitted Gaussian (0 = never, the default). The threshold
    /// refinement reads small tags 0.3–0.8 % large, their ranges short; at 24 the model takes
    /// that to ~0.1 % (`cargo run --release -p phil-coproc --example size_bias`: +0.53 % →
    /// +0.085 % under 20 px; WPILib +1.34 %) and the hard-frame corner error from 0.187 to
    /// 0.106 px mean, for ~40 % more detection time. Not yet the default: the pose covariance's
    /// corner-noise floor (`min_corner_sigma_px`, 0.2) was set for the threshold's corners and
    /// would need lowering with it.
    pub cell_model_below_px: f64,
    /// Sharpening of the decoded bit image; helps small tags (1.0 finds ~5 % more of the
    /// 12–20 px tags of the hard-frame set than the library's 0.25).
    pub decode_sharpening: f64,
    /// Smallest connected edge cluster considered a quad candidate, pixels.
    pub min_cluster_pixels: u32,
    /// Quads with a corner angle closer than this to 0° or 180° are rejected.
    pub critical_angle_rad: f32,
    /// Largest mean squared error of a quad edge's line fit, px².
    pub max_line_fit_mse: f32,
    /// Smallest local intensity range (0..255) the binarisation treats as an edge. The main
    /// speed knob on a noisy sensor: at 5 (the library's default) sensor noise in flat regions
    /// turns into edge clutter that costs 5–10× the time, while any tag worth a pose spans far
    /// more than 30 DN between black and white.
    pub min_white_black_diff: u8,
    /// A second quad search on an unsharp-masked copy of the image (this much of the detail
    /// above a σ = 1 px blur added back; 0 = no second pass), keeping the tags the first pass
    /// missed: it restores the bit contrast that motion and defocus blur take from small tags.
    pub sharpened_pass: f64,
    /// Most corrected bit errors accepted (36h11 codes are 11 bits apart; 0–2 are safe: a random
    /// pattern lands within 2 bits of one of this field's codes about once in 3 million). 2, as
    /// WPILib's default: small and blurred tags often lose a second bit.
    pub max_hamming: u8,
    /// Smallest decision margin accepted: the decoder's confidence, from the weakest bit.
    pub min_decision_margin: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            decimate: 1.0,
            blur_sigma_px: 0.0,
            refine_edges: false,
            subpixel_refine: true,
            cell_model_below_px: 0.0,
            decode_sharpening: 1.0,
            min_cluster_pixels: 5,
            critical_angle_rad: 10f32.to_radians(),
            max_line_fit_mse: 10.0,
            min_white_black_diff: 30,
            sharpened_pass: 2.0,
            max_hamming: 2,
            min_decision_margin: 15.0,
        }
    }
}

impl DetectorConfig {
    /// Semantic checks; errors name the key.
    pub fn validate(&self) -> Result<()> {
        if !(self.decimate.is_finite() && (1.0..=8.0).contains(&self.decimate)) {
            bail!("decimate must be 1..=8");
        }
        if !(self.blur_sigma_px.is_finite() && (0.0..=10.0).contains(&self.blur_sigma_px)) {
            bail!("blur_sigma_px must be 0..=10");
        }
        if !(self.cell_model_below_px.is_finite()
            && (0.0..=200.0).contains(&self.cell_model_below_px))
        {
            bail!("cell_model_below_px must be 0..=200");
        }
        if !(self.sharpened_pass.is_finite() && (0.0..=8.0).contains(&self.sharpened_pass)) {
            bail!("sharpened_pass must be 0..=8");
        }
        if !(self.decode_sharpening.is_finite() && (0.0..=10.0).contains(&self.decode_sharpening)) {
            bail!("decode_sharpening must be 0..=10");
        }
        if !(self.critical_angle_rad.is_finite()
            && (0.0..std::f32::consts::FRAC_PI_2).contains(&self.critical_angle_rad))
        {
            bail!("critical_angle_rad must be in [0, π/2)");
        }
        if !(self.max_line_fit_mse.is_finite() && self.max_line_fit_mse > 0.0) {
            bail!("max_line_fit_mse must be positive");
        }
        if self.max_hamming > 2 {
            bail!("max_hamming must be 0..=2 (more invites false IDs and costs memory)");
        }
        if !self.min_decision_margin.is_finite() || self.min_decision_margin < 0.0 {
            bail!("min_decision_margin must be a non-negative number");
        }
        if self.min_cluster_pixels > 1_000_000 {
            bail!("min_cluster_pixels is implausibly large");
        }
        Ok(())
    }
}

/// One decoded tag, before the field filter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub id: u16,
    pub hamming: u8,
    pub decision_margin: f32,
    /// Canonical order (bottom-left, bottom-right, top-right, top-left of the tag seen from its
    /// front), OpenCV pixel convention.
    pub corners_px: [[f64; 2]; 4],
}

/// The reference AprilTag detector with the 36h11 family, single-threaded.
pub struct Detector {
    td: *mut apriltag_sys::apriltag_detector_t,
    family: *mut apriltag_sys::apriltag_family_t,
    config: DetectorConfig,
    /// Lens for the corner refinement (edges are straight only once undistorted).
    lens: Option<CameraModel>,
    /// The cells of every tag decoded so far (the small-tag edge model draws them).
    patterns: std::collections::HashMap<u16, Pattern>,
}

// SAFETY: the detector and family are owned exclusively by this value and only touched through
// `&mut self`; the C library keeps no thread-local state.
unsafe impl Send for Detector {}

impl Detector {
    pub fn new(config: &DetectorConfig) -> Result<Self> {
        config.validate()?;
        // SAFETY: create functions return owned objects or null; fields are plain values set
        // before the first detect, as the library documents.
        unsafe {
            let family = apriltag_sys::tag36h11_create();
            if family.is_null() {
                bail!("cannot create the AprilTag 36h11 family (out of memory)");
            }
            let td = apriltag_sys::apriltag_detector_create();
            if td.is_null() {
                apriltag_sys::tag36h11_destroy(family);
                bail!("cannot create the AprilTag detector (out of memory)");
            }
            apriltag_sys::apriltag_detector_add_family_bits(td, family, config.max_hamming as i32);
            (*td).nthreads = 1;
            (*td).quad_decimate = config.decimate;
            (*td).quad_sigma = config.blur_sigma_px;
            (*td).refine_edges = config.refine_edges;
            (*td).decode_sharpening = config.decode_sharpening;
            (*td).debug = false;
            (*td).qtp.min_cluster_pixels = config.min_cluster_pixels as i32;
            (*td).qtp.critical_rad = config.critical_angle_rad;
            (*td).qtp.cos_critical_rad = config.critical_angle_rad.cos();
            (*td).qtp.max_line_fit_mse = config.max_line_fit_mse;
            (*td).qtp.min_white_black_diff = config.min_white_black_diff as i32;
            Ok(Self {
                td,
                family,
                config: config.clone(),
                lens: None,
                patterns: std::collections::HashMap::new(),
            })
        }
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// The lens the images come through, so corner refinement fits straight edges where they
    /// really are straight; `None` fits them in raw pixels.
    pub fn set_lens(&mut self, lens: Option<CameraModel>) {
        self.lens = lens.filter(|m| !m.distortion.is_zero());
    }

    /// Tag `id`'s cells, from the family table once per ID.
    fn pattern(&mut self, id: u16) -> Option<Pattern> {
        if let Some(p) = self.patterns.get(&id) {
            return Some(*p);
        }
        let p = super::family::pattern(id).ok()?;
        self.patterns.insert(id, p);
        Some(p)
    }

    /// Every 36h11 decode in a packed 8-bit grayscale image (up to `max_hamming` bit errors), in
    /// the library's order (then the sharpened pass's additions). Filtering by margin and ID is
    /// [`TagFilter`]'s job.
    pub fn detect(&mut self, width: u32, height: u32, luma: &[u8]) -> Result<Vec<Detection>> {
        check_size(width, height)?;
        if luma.len() != width as usize * height as usize {
            bail!(
                "{width}x{height} image needs {} bytes, got {}",
                width as usize * height as usize,
                luma.len()
            );
        }
        let mut out = self.library_detect(width, height, luma)?;
        if self.config.sharpened_pass > 0.0 {
            let sharp = unsharp(
                width as usize,
                height as usize,
                luma,
                self.config.sharpened_pass,
            );
            // Sharpening scales edge contrast and noise alike by up to 1 + amount; so does the
            // edge threshold here, which keeps the amplified noise from flooding the quad search.
            let wb = (self.config.min_white_black_diff as f64 * (1.0 + self.config.sharpened_pass))
                .round()
                .min(255.0) as i32;
            // SAFETY: a plain field of the detector we own, read at the next detect.
            unsafe { (*self.td).qtp.min_white_black_diff = wb };
            let second = self.library_detect(width, height, &sharp);
            // SAFETY: as above.
            unsafe {
                (*self.td).qtp.min_white_black_diff = self.config.min_white_black_diff as i32
            };
            for d in second? {
                let seen = out
                    .iter()
                    .any(|o| o.id == d.id && mean_corner_dist(&o.corners_px, &d.corners_px) < 3.0);
                if !seen {
                    out.push(d);
                }
            }
        }
        if self.config.subpixel_refine {
            for d in &mut out {
                let pattern = self.pattern(d.id);
                refine_tag_corners(
                    luma,
                    width,
                    height,
                    &mut d.corners_px,
                    self.lens.as_ref(),
                    pattern.as_ref(),
                    self.config.cell_model_below_px,
                );
            }
        }
        Ok(out)
    }

    /// One run of the C library, corners in OpenCV's convention; sizes already checked.
    fn library_detect(&mut self, width: u32, height: u32, luma: &[u8]) -> Result<Vec<Detection>> {
        let mut image = apriltag_sys::image_u8_t {
            width: width as i32,
            height: height as i32,
            stride: width as i32,
            // The library only reads the input image.
            buf: luma.as_ptr() as *mut u8,
        };
        let mut out = Vec::new();
        // SAFETY: `image` describes `luma` exactly (checked by the caller) and outlives the call;
        // the returned zarray holds `size` pointers to detections we own and free below.
        unsafe {
            let za = apriltag_sys::apriltag_detector_detect(self.td, &mut image);
            if za.is_null() {
                bail!("AprilTag detection failed (out of memory)");
            }
            let n = (*za).size.max(0) as usize;
            let dets = (*za).data as *const *mut apriltag_sys::apriltag_detection_t;
            for i in 0..n {
                let d = *dets.add(i);
                if d.is_null() {
                    continue;
                }
                let d = &*d;
                let mut corners = [[0.0; 2]; 4];
                for (c, p) in corners.iter_mut().zip(d.p.iter()) {
                    *c = [
                        p[0] - C_LIBRARY_CORNER_OFFSET_PX,
                        p[1] - C_LIBRARY_CORNER_OFFSET_PX,
                    ];
                }
                if !(0..=u16::MAX as i32).contains(&d.id) || !(0..=255).contains(&d.hamming) {
                    continue;
                }
                out.push(Detection {
                    id: d.id as u16,
                    hamming: d.hamming as u8,
                    decision_margin: d.decision_margin,
                    corners_px: corners,
                });
            }
            apriltag_sys::apriltag_detections_destroy(za);
        }
        Ok(out)
    }
}

/// `src + amount · (src − G₁ ∗ src)`, G₁ a σ = 1 px Gaussian ([1 4 6 4 1]/16 separable), clamped.
fn unsharp(w: usize, h: usize, src: &[u8], amount: f64) -> Vec<u8> {
    const K: [u32; 5] = [1, 4, 6, 4, 1];
    let mut tmp = vec![0u32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0;
            for (i, k) in K.iter().enumerate() {
                let xx = (x + i).saturating_sub(2).min(w - 1);
                acc += k * src[y * w + xx] as u32;
            }
            tmp[y * w + x] = acc;
        }
    }
    let a = (amount * 256.0).round() as i32;
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0;
            for (i, k) in K.iter().enumerate() {
                let yy = (y + i).saturating_sub(2).min(h - 1);
                acc += k * tmp[yy * w + x];
            }
            // acc is 256 × the blurred value.
            let v = src[y * w + x] as i32;
            let detail = 256 * v - acc as i32;
            out[y * w + x] = (v + (a * detail) / 65536).clamp(0, 255) as u8;
        }
    }
    out
}

fn mean_corner_dist(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|k| ((a[k][0] - b[k][0]).powi(2) + (a[k][1] - b[k][1]).powi(2)).sqrt())
        .sum::<f64>()
        / 4.0
}

impl Drop for Detector {
    fn drop(&mut self) {
        // SAFETY: both were created in `new` and are freed once, detector first (it refers to
        // the family).
        unsafe {
            apriltag_sys::apriltag_detector_destroy(self.td);
            apriltag_sys::tag36h11_destroy(self.family);
        }
    }
}

/// Why a decode was not used, counted per reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// More corrected bits than allowed.
    pub hamming: u64,
    /// Decision margin below the threshold.
    pub margin: u64,
    /// A valid 36h11 code that is not a tag of this field.
    pub unknown_id: u64,
    /// The same ID twice in one frame: at least one is a reflection or a false decode, and which
    /// one cannot be told, so both go.
    pub duplicate_id: u64,
    /// Non-finite corners, or a quad too small or self-intersecting to trust.
    pub degenerate: u64,
}

impl Rejections {
    pub fn total(&self) -> u64 {
        self.hamming + self.margin + self.unknown_id + self.duplicate_id + self.degenerate
    }
    pub fn add(&mut self, o: &Rejections) {
        self.hamming += o.hamming;
        self.margin += o.margin;
        self.unknown_id += o.unknown_id;
        self.duplicate_id += o.duplicate_id;
        self.degenerate += o.degenerate;
    }
}

/// Keeps the decodes worth a pose: few bit errors, confident, a tag this field has, seen once.
pub struct TagFilter {
    pub max_hamming: u8,
    pub min_decision_margin: f32,
    /// `allowed[id]`: the field has this tag.
    allowed: Vec<bool>,
}

/// A quad with a side shorter than this (px) cannot give a usable pose.
const MIN_SIDE_PX: f64 = 4.0;

impl TagFilter {
    pub fn new(config: &DetectorConfig, ids: impl IntoIterator<Item = u16>) -> Self {
        let mut allowed = vec![false; u16::MAX as usize + 1];
        for id in ids {
            allowed[id as usize] = true;
        }
        Self {
            max_hamming: config.max_hamming,
            min_decision_margin: config.min_decision_margin,
            allowed,
        }
    }

    /// Splits `detections` into the accepted ones (returned) and counted rejections.
    pub fn apply(&self, detections: &[Detection], rejected: &mut Rejections) -> Vec<Detection> {
        let mut kept: Vec<Detection> = Vec::with_capacity(detections.len());
        for d in detections {
            if d.hamming > self.max_hamming {
                rejected.hamming += 1;
            } else if !d.decision_margin.is_finite() || d.decision_margin < self.min_decision_margin
            {
                rejected.margin += 1;
            } else if !self.allowed[d.id as usize] {
                rejected.unknown_id += 1;
            } else if !well_formed(&d.corners_px) {
                rejected.degenerate += 1;
            } else {
                kept.push(*d);
            }
        }
        let mut ids: Vec<u16> = kept.iter().map(|d| d.id).collect();
        ids.sort_unstable();
        let dup: Vec<u16> = ids
            .windows(2)
            .filter(|w| w[0] == w[1])
            .map(|w| w[0])
            .collect();
        if !dup.is_empty() {
            kept.retain(|d| {
                let bad = dup.contains(&d.id);
                rejected.duplicate_id += bad as u64;
                !bad
            });
        }
        kept
    }
}

/// Finite, convex, consistently wound, with sides of a usable length.
fn well_formed(c: &[[f64; 2]; 4]) -> bool {
    if c.iter().flatten().any(|v| !v.is_finite()) {
        return false;
    }
    let mut sign = 0.0;
    for i in 0..4 {
        let a = c[i];
        let b = c[(i + 1) % 4];
        let n = c[(i + 2) % 4];
        let side = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        if side < MIN_SIDE_PX {
            return false;
        }
        let cross = (b[0] - a[0]) * (n[1] - b[1]) - (b[1] - a[1]) * (n[0] - b[0]);
        if cross == 0.0 || (sign != 0.0 && cross.signum() != sign) {
            return false;
        }
        sign = cross.signum();
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(id: u16, hamming: u8, margin: f32) -> Detection {
        Detection {
            id,
            hamming,
            decision_margin: margin,
            corners_px: [[10.0, 50.0], [50.0, 50.0], [50.0, 10.0], [10.0, 10.0]],
        }
    }

    #[test]
    fn filter_counts_each_reason() {
        let cfg = DetectorConfig {
            max_hamming: 1,
            ..Default::default()
        };
        let f = TagFilter::new(&cfg, [1u16, 2, 3]);
        let mut r = Rejections::default();
        let mut degenerate = det(3, 0, 80.0);
        degenerate.corners_px[2] = [f64::NAN, 1.0];
        let kept = f.apply(
            &[
                det(1, 0, 80.0),
                det(2, 2, 80.0),
                det(2, 0, 3.0),
                det(9, 0, 80.0),
                degenerate,
                det(3, 0, 80.0),
                det(3, 1, 60.0),
            ],
            &mut r,
        );
        assert_eq!(kept.iter().map(|d| d.id).collect::<Vec<_>>(), vec![1]);
        assert_eq!(
            r,
            Rejections {
                hamming: 1,
                margin: 1,
                unknown_id: 1,
                duplicate_id: 2,
                degenerate: 1
            }
        );
    }

    #[test]
    fn empty_and_bad_images() {
        let mut d = Detector::new(&DetectorConfig::default()).unwrap();
        assert!(d.detect(64, 64, &vec![128; 64 * 64]).unwrap().is_empty());
        assert!(d.detect(64, 64, &[0; 10]).is_err());
        assert!(d.detect(4, 4, &[0; 16]).is_err());
        let bad = DetectorConfig {
            max_hamming: 5,
            ..Default::default()
        };
        assert!(Detector::new(&bad).is_err());
        for cell_model_below_px in [-1.0, f64::NAN, 1e6] {
            let bad = DetectorConfig {
                cell_model_below_px,
                ..Default::default()
            };
            let e = Detector::new(&bad).err().unwrap().to_string();
            assert!(e.contains("cell_model_below_px"), "{e}");
        }
    }

    #[test]
    fn unsharp_leaves_flat_areas_and_steepens_edges() {
        let (w, h) = (16, 8);
        let flat = vec![100u8; w * h];
        assert_eq!(unsharp(w, h, &flat, 2.0), flat);
        // A soft step 60 → 180 across x = 6..10: sharpening overshoots on both sides.
        let img: Vec<u8> = (0..w * h)
            .map(|i| match i % w {
                0..=5 => 60,
                6 => 90,
                7 => 120,
                8 => 150,
                _ => 180,
            })
            .collect();
        let s = unsharp(w, h, &img, 2.0);
        assert!(
            s[w * 4 + 5] < 60 && s[w * 4 + 9] > 180,
            "{:?}",
            &s[w * 4..w * 5]
        );
        assert_eq!(s[w * 4], 60);
        assert!(
            Detector::new(&DetectorConfig {
                sharpened_pass: -1.0,
                ..Default::default()
            })
            .is_err()
        );
    }

    #[test]
    fn self_intersecting_quads_are_degenerate() {
        assert!(well_formed(&[
            [0.0, 0.0],
            [10.0, 0.0],
            [10.0, 10.0],
            [0.0, 10.0]
        ]));
        assert!(!well_formed(&[
            [0.0, 0.0],
            [10.0, 10.0],
            [10.0, 0.0],
            [0.0, 10.0]
        ]));
        assert!(!well_formed(&[
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0]
        ]));
    }
}
