//! What a map is written as: WPILib `AprilTagFieldLayout` JSON, a Limelight `.fmap`, and the
//! comparison against a reference layout.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use phil_camera_model::field::{FieldLayout, FieldTag};

use super::solve::TagEstimate;

/// Field size for the layout: a rectangle centred on the origin holding every tag, rounded up
/// to 0.1 m (the layout format requires one; the map's origin is not a field corner).
pub fn centred_field_size(tags: &[TagEstimate]) -> (f64, f64) {
    let up = |v: f64| (v * 10.0).ceil() / 10.0;
    let mx = tags
        .iter()
        .map(|t| t.field_from_tag.translation.x.abs())
        .fold(0.0, f64::max);
    let my = tags
        .iter()
        .map(|t| t.field_from_tag.translation.y.abs())
        .fold(0.0, f64::max);
    (up(2.0 * mx), up(2.0 * my))
}

/// WPILib `AprilTagFieldLayout` JSON of the placed tags ([`FieldLayout::to_json`]).
pub fn layout_json(tags: &[TagEstimate], length_m: f64, width_m: f64) -> anyhow::Result<Value> {
    let tags = tags
        .iter()
        .map(|t| FieldTag {
            id: t.id as u16,
            field_from_tag: t.field_from_tag,
        })
        .collect();
    Ok(FieldLayout::new(length_m, width_m, tags)?.to_json())
}

/// Limelight's family name for a tag family.
pub fn limelight_family(family: &str) -> String {
    let f = family.to_ascii_lowercase();
    for known in ["36h11", "16h5", "25h9"] {
        if f.contains(known) {
            return format!("apriltag3_{known}_classic");
        }
    }
    f
}

/// A Limelight `.fmap`: each tag's 4×4 field-from-tag transform, row-major, metres, size in
/// mm. `origin_shift_m` is subtracted from every translation (Limelight's FRC maps have their
/// origin at the field centre).
pub fn fmap_json(
    tags: &[TagEstimate],
    family: &str,
    tag_size_m: f64,
    origin_shift_m: [f64; 2],
) -> Value {
    let fid: Vec<Value> = tags
        .iter()
        .map(|t| {
            let r = t.field_from_tag.rotation.to_rotation_matrix();
            let m = r.matrix();
            let p = t.field_from_tag.translation.vector;
            let tr = [p.x - origin_shift_m[0], p.y - origin_shift_m[1], p.z];
            let mut flat = Vec::with_capacity(16);
            for i in 0..3 {
                for j in 0..3 {
                    flat.push(m[(i, j)]);
                }
                flat.push(tr[i]);
            }
            flat.extend([0.0, 0.0, 0.0, 1.0]);
            json!({
                "family": limelight_family(family),
                "id": t.id,
                "size": tag_size_m * 1000.0,
                "transform": flat,
                "unique": 1,
            })
        })
        .collect();
    json!({"type": "frc", "fiducials": fid})
}

/// Errors of a map against a reference layout, over the tags both have.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    pub common: usize,
    /// Per tag: (id, position error m, orientation error rad).
    pub per_tag: Vec<(u32, f64, f64)>,
    /// The same after the best rigid motion of the map onto the reference (how good the map's
    /// shape is, whatever its gauge).
    pub aligned: Vec<(u32, f64, f64)>,
}

fn pct(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    phil_tools_common::stats::percentile(&mut v, p).unwrap_or(f64::NAN)
}

impl Comparison {
    pub fn summary(list: &[(u32, f64, f64)]) -> Value {
        let pos: Vec<f64> = list.iter().map(|e| e.1).collect();
        let rot: Vec<f64> = list.iter().map(|e| e.2.to_degrees()).collect();
        json!({
            "median_m": pct(&pos, 50.0), "p90_m": pct(&pos, 90.0), "max_m": pct(&pos, 100.0),
            "median_deg": pct(&rot, 50.0), "p90_deg": pct(&rot, 90.0), "max_deg": pct(&rot, 100.0),
        })
    }

    pub fn to_json(&self) -> Value {
        json!({
            "common_tags": self.common,
            "raw": Self::summary(&self.per_tag),
            "rigidly_aligned": Self::summary(&self.aligned),
        })
    }
}

/// Compares `tags` with `reference` (id → field_from_tag).
pub fn compare(tags: &[TagEstimate], reference: &BTreeMap<u32, Isometry3<f64>>) -> Comparison {
    let pairs: Vec<(u32, Isometry3<f64>, Isometry3<f64>)> = tags
        .iter()
        .filter_map(|t| reference.get(&t.id).map(|r| (t.id, t.field_from_tag, *r)))
        .collect();
    let err = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        (
            (a.translation.vector - b.translation.vector).norm(),
            a.rotation.angle_to(&b.rotation),
        )
    };
    let per_tag = pairs
        .iter()
        .map(|(id, a, b)| {
            let (d, r) = err(a, b);
            (*id, d, r)
        })
        .collect();
    let align = rigid_fit(
        &pairs
            .iter()
            .map(|(_, a, b)| (a.translation.vector, b.translation.vector))
            .collect::<Vec<_>>(),
    );
    let aligned = pairs
        .iter()
        .map(|(id, a, b)| {
            let (d, r) = err(&(align * a), b);
            (*id, d, r)
        })
        .collect();
    Comparison {
        common: pairs.len(),
        per_tag,
        aligned,
    }
}

/// Least-squares rigid motion taking the first points onto the second (Kabsch).
pub fn rigid_fit(pairs: &[(Vector3<f64>, Vector3<f64>)]) -> Isometry3<f64> {
    rigid_fit_weighted(pairs, &vec![1.0; pairs.len()])
}

/// [`rigid_fit`] with a weight per pair.
pub fn rigid_fit_weighted(pairs: &[(Vector3<f64>, Vector3<f64>)], w: &[f64]) -> Isometry3<f64> {
    let n: f64 = w.iter().sum();
    if pairs.len() < 3 || pairs.len() != w.len() || n.is_nan() || n <= 0.0 {
        return Isometry3::identity();
    }
    let ca = pairs
        .iter()
        .zip(w)
        .map(|(p, w)| p.0 * *w)
        .sum::<Vector3<f64>>()
        / n;
    let cb = pairs
        .iter()
        .zip(w)
        .map(|(p, w)| p.1 * *w)
        .sum::<Vector3<f64>>()
        / n;
    let mut h = Matrix3::zeros();
    for ((a, b), w) in pairs.iter().zip(w) {
        h += (a - ca) * (b - cb).transpose() * *w;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Isometry3::identity();
    };
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rot * ca;
    Isometry3::from_parts(Translation3::from(t), rot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    /// The fit recovers a known motion, and a pair with (almost) no weight does not pull it.
    #[test]
    fn weighted_rigid_fit_recovers_the_motion_and_ignores_the_unweighted() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.03, -0.02, 0.01),
            UnitQuaternion::from_euler_angles(0.01, -0.005, 0.012),
        );
        let pts = [
            Vector3::new(1.0, 0.2, 0.1),
            Vector3::new(-0.8, 1.5, 0.2),
            Vector3::new(0.3, -1.1, 0.05),
            Vector3::new(1.6, 1.2, 0.15),
        ];
        let moved = |v: Vector3<f64>| (truth * Point3::from(v)).coords;
        let mut pairs: Vec<(Vector3<f64>, Vector3<f64>)> =
            pts.iter().map(|p| (*p, moved(*p))).collect();
        // A tag the two maps disagree on by 30 cm.
        pairs.push((
            Vector3::new(0.0, 0.0, 0.1),
            moved(Vector3::new(0.3, 0.0, 0.1)),
        ));
        let mut w = vec![1.0; pairs.len()];
        w[4] = 1e-9;
        let fit = rigid_fit_weighted(&pairs, &w);
        let p = Point3::new(0.5, 0.5, 0.1);
        assert!((fit * p - truth * p).norm() < 1e-6, "{fit:?}");
        assert!(fit.rotation.angle_to(&truth.rotation) < 1e-6);
        // Unweighted, the disagreement moves it.
        let plain = rigid_fit(&pairs);
        assert!((plain * p - truth * p).norm() > 0.01);
        // Bad weights: the identity, not a panic.
        assert_eq!(rigid_fit_weighted(&pairs, &[0.0; 5]), Isometry3::identity());
        assert_eq!(rigid_fit_weighted(&pairs, &[1.0; 2]), Isometry3::identity());
    }
}
