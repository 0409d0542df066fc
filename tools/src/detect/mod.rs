//! `phil-detect`'s work: the camera pipeline's detection and multi-tag solve on image files,
//! one JSON object per image.
//!
//! Uses exactly the co-processor's code (`phil_coproc::camera`): the same detector settings,
//! corner refinement, undistortion and PnP, so what it prints is what the camera process sees.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use phil_coproc::camera::calib;
use phil_coproc::camera::detect::{Detection, Detector, DetectorConfig, Rejections, TagFilter};
use phil_coproc::camera::field::FieldLayout;
use phil_coproc::camera::geometry::field_from_camera;
use phil_coproc::camera::model::CameraModel;
use phil_coproc::camera::pose::{self, TagObservation};
use phil_coproc::camera::source::files::{is_image_path, list_images, load_luma};
use serde_json::{Value, json};

/// Floor of the corner noise behind the covariance; as the camera process's default.
const MIN_CORNER_SIGMA_PX: f64 = 0.2;

/// Everything loaded once for a run.
pub struct Detect {
    detector: Detector,
    filter: TagFilter,
    field: FieldLayout,
    calibration: CameraModel,
    tag_size_m: f64,
}

impl Detect {
    pub fn new(
        calibration: &Path,
        field: &str,
        tag_size_m: f64,
        detector: &DetectorConfig,
    ) -> Result<Self> {
        if !(tag_size_m.is_finite() && tag_size_m > 0.0) {
            anyhow::bail!("--tag-size must be a positive number of metres");
        }
        let calibration = calib::load(calibration)?;
        let field = FieldLayout::resolve(field).context("--field")?;
        let filter = TagFilter::new(detector, field.tags.iter().map(|t| t.id));
        Ok(Self {
            detector: Detector::new(detector)?,
            filter,
            field,
            calibration,
            tag_size_m,
        })
    }

    /// The image files the arguments name (directories expanded in name order).
    pub fn files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        for a in args {
            if a.is_dir() {
                out.extend(list_images(a)?);
            } else if a.is_file() && !is_image_path(a) {
                anyhow::bail!("{} is not a PNG or PGM/PNM file", a.display());
            } else {
                out.push(a.clone());
            }
        }
        Ok(out)
    }

    /// One image's JSON object; an image that cannot be processed gets an `error` field.
    pub fn run(&mut self, path: &Path) -> Value {
        match self.try_run(path) {
            Ok(v) => v,
            Err(e) => json!({
                "file": path.display().to_string(),
                "error": format!("{e:#}"),
                "detections": [],
                "camera_pose": null,
            }),
        }
    }

    fn try_run(&mut self, path: &Path) -> Result<Value> {
        let (w, h, luma) = load_luma(path)?;
        // A calibration made at another resolution of the same aspect ratio scales.
        let model = self.calibration.scaled_to(w, h)?;
        self.detector.set_lens(Some(model));
        let raw = self.detector.detect(w, h, &luma)?;
        let mut rejected = Rejections::default();
        let accepted = self.filter.apply(&raw, &mut rejected);
        let detections: Vec<Value> = accepted.iter().map(detection_json).collect();
        let pose = self.camera_pose(&model, &accepted);
        Ok(json!({
            "file": path.display().to_string(),
            "detections": detections,
            "camera_pose": pose,
            "rejected": rejected.total(),
        }))
    }

    fn camera_pose(&self, model: &CameraModel, accepted: &[Detection]) -> Value {
        let mut obs = Vec::with_capacity(accepted.len());
        for d in accepted {
            let (Some(tag), Some(corners)) =
                (self.field.tag(d.id), undistort_all(model, &d.corners_px))
            else {
                continue;
            };
            obs.push(TagObservation {
                id: d.id,
                corners_norm: corners,
                field_from_tag: tag.field_from_tag,
            });
        }
        let Some(s) = pose::solve(
            &obs,
            self.tag_size_m,
            [model.fx_px, model.fy_px],
            MIN_CORNER_SIGMA_PX,
        ) else {
            return Value::Null;
        };
        let cam = field_from_camera(&s.field_from_optical());
        let t = cam.translation.vector;
        let q = cam.rotation;
        json!({
            "x": t.x, "y": t.y, "z": t.z,
            "qw": q.w, "qx": q.i, "qy": q.j, "qz": q.k,
            "reprojection_error_px": s.rms_px,
            "tags_used": s.tags_used,
            "ambiguity": s.ambiguity,
        })
    }
}

fn undistort_all(model: &CameraModel, c: &[[f64; 2]; 4]) -> Option<[[f64; 2]; 4]> {
    Some([
        model.undistort(c[0])?,
        model.undistort(c[1])?,
        model.undistort(c[2])?,
        model.undistort(c[3])?,
    ])
}

fn detection_json(d: &Detection) -> Value {
    json!({
        "id": d.id,
        "corners": d.corners_px.iter().map(|c| [c[0], c[1]]).collect::<Vec<_>>(),
        "hamming": d.hamming,
        "margin": d.decision_margin,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_coproc::camera::model::Distortion;
    use phil_coproc::camera::render::scenario::aim;
    use phil_coproc::camera::render::{Imaging, Renderer, Scene};
    use phil_coproc::camera::source::files::write_pgm;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("phil-detect-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A rendered frame of 2026 tags 25 and 26 from 2.5 m, its calibration file and the truth.
    fn fixture(dir: &Path) -> (PathBuf, PathBuf, nalgebra::Isometry3<f64>) {
        let field = FieldLayout::preset("2026-welded").unwrap();
        let mut model = CameraModel::ideal(640, 480, 70f64.to_radians());
        model.distortion = Distortion::from_opencv(&[-0.1, 0.04, 0.0, 0.0, 0.0]).unwrap();
        let t25 = field.tag(25).unwrap().field_from_tag;
        let target = t25.translation.vector + nalgebra::Vector3::new(0.0, -0.18, 0.0);
        let pos = target + nalgebra::Vector3::new(-2.5, 0.3, -0.5);
        let cam = aim(&model, &pos, &target, [320.0, 240.0], 0.05);
        let r = Renderer::new(model, 4).render(
            &Scene::field(&field, 0.1651).unwrap(),
            &cam,
            &Imaging::default(),
        );
        let img = dir.join("frame.pgm");
        write_pgm(&img, r.width, r.height, &r.luma).unwrap();
        let cal = dir.join("cal.json");
        std::fs::write(
            &cal,
            format!(
                r#"{{"resolution":{{"width":640,"height":480}},"cameraIntrinsics":{{"rows":3,"cols":3,"type":6,"data":[{f},0,{cx},0,{f},{cy},0,0,1]}},"distCoeffs":{{"rows":1,"cols":5,"type":6,"data":[-0.1,0.04,0,0,0]}}}}"#,
                f = model.fx_px,
                cx = model.cx_px,
                cy = model.cy_px
            ),
        )
        .unwrap();
        (img, cal, cam)
    }

    #[test]
    fn prints_detections_and_the_camera_pose() {
        let dir = scratch("pose");
        let (img, cal, truth) = fixture(&dir);
        let mut d = Detect::new(&cal, "2026-welded", 0.1651, &DetectorConfig::default()).unwrap();
        let v = d.run(&img);
        let ids: Vec<u64> = v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["id"].as_u64().unwrap())
            .collect();
        assert!(ids.contains(&25) && ids.contains(&26), "{v}");
        let p = &v["camera_pose"];
        assert_eq!(p["tags_used"].as_u64(), Some(ids.len() as u64));
        let t = truth.translation.vector;
        let e = ((p["x"].as_f64().unwrap() - t.x).powi(2)
            + (p["y"].as_f64().unwrap() - t.y).powi(2)
            + (p["z"].as_f64().unwrap() - t.z).powi(2))
        .sqrt();
        assert!(e < 0.05, "camera position error {e} m: {v}");
        // WPILib camera axes: x along the optical axis.
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            p["qw"].as_f64().unwrap(),
            p["qx"].as_f64().unwrap(),
            p["qy"].as_f64().unwrap(),
            p["qz"].as_f64().unwrap(),
        ));
        let fwd = q * nalgebra::Vector3::x();
        let want = truth.rotation * nalgebra::Vector3::z();
        assert!((fwd - want).norm() < 0.02, "{fwd} vs {want}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_inputs_are_errors_in_the_output_or_up_front() {
        let dir = scratch("bad");
        let (_, cal, _) = fixture(&dir);
        let mut d = Detect::new(&cal, "2026-welded", 0.1651, &DetectorConfig::default()).unwrap();
        std::fs::write(dir.join("broken.png"), b"nope").unwrap();
        let v = d.run(&dir.join("broken.png"));
        assert!(v["error"].as_str().unwrap().contains("broken.png"), "{v}");
        assert!(v["camera_pose"].is_null());
        assert!(Detect::new(&cal, "no-such-field", 0.1651, &DetectorConfig::default()).is_err());
        assert!(
            Detect::new(
                &dir.join("missing.yaml"),
                "2026",
                0.1651,
                &DetectorConfig::default()
            )
            .is_err()
        );
        assert!(
            Detect::files(std::slice::from_ref(&cal)).is_err(),
            "a JSON file is not an image"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
