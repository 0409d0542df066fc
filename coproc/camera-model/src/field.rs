//! Field layouts: where each AprilTag is, in WPILib's `AprilTagFieldLayout` JSON format.
//!
//! The official 2024–2026 FRC layouts are built in (copies of WPILib's files under
//! `coproc/fields/`); a practice space uses its own file in the same format.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;

use super::geometry::tag_corners;

/// Highest AprilTag 36h11 ID (the family has 587 codes).
pub const MAX_TAG_ID: u16 = 586;

/// Built-in layouts: (name, aliases, JSON text).
pub const PRESETS: [(&str, &[&str], &str); 5] = [
    (
        "2024-crescendo",
        &["2024", "k2024crescendo"],
        include_str!("../../fields/k2024Crescendo.json"),
    ),
    (
        "2025-reefscape-welded",
        &["2025-welded", "2025", "k2025reefscapewelded"],
        include_str!("../../fields/k2025ReefscapeWelded.json"),
    ),
    (
        "2025-reefscape-andymark",
        &["2025-andymark", "k2025reefscapeandymark"],
        include_str!("../../fields/k2025ReefscapeAndyMark.json"),
    ),
    (
        "2026-rebuilt-welded",
        &["2026-welded", "2026", "k2026rebuiltwelded"],
        include_str!("../../fields/k2026RebuiltWelded.json"),
    ),
    (
        "2026-rebuilt-andymark",
        &["2026-andymark", "k2026rebuiltandymark"],
        include_str!("../../fields/k2026RebuiltAndyMark.json"),
    ),
];

/// One tag on the field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldTag {
    pub id: u16,
    /// Tag frame (x out of the face, y right seen from the front, z up) in field coordinates.
    pub field_from_tag: Isometry3<f64>,
}

/// Every tag of one field, indexed by ID.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldLayout {
    /// Field size from the layout (0 when a custom layout gives none): bounds for sanity checks.
    pub length_m: f64,
    pub width_m: f64,
    pub tags: Vec<FieldTag>,
    /// `index[id]` = position in `tags`.
    index: Vec<Option<usize>>,
}

#[derive(Deserialize)]
struct JsonLayout {
    #[serde(default)]
    field: Option<JsonField>,
    tags: Vec<JsonTag>,
}

#[derive(Deserialize)]
struct JsonField {
    length: f64,
    width: f64,
}

#[derive(Deserialize)]
struct JsonTag {
    #[serde(rename = "ID")]
    id: i64,
    pose: JsonPose,
}

#[derive(Deserialize)]
struct JsonPose {
    translation: JsonXyz,
    rotation: JsonRotation,
}

#[derive(Deserialize)]
struct JsonXyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Deserialize)]
struct JsonRotation {
    quaternion: JsonQuat,
}

#[derive(Deserialize)]
#[serde(rename_all = "UPPERCASE")]
struct JsonQuat {
    w: f64,
    x: f64,
    y: f64,
    z: f64,
}

impl FieldLayout {
    /// Parses WPILib `AprilTagFieldLayout` JSON.
    pub fn from_json_str(text: &str) -> Result<Self> {
        let j: JsonLayout = serde_json::from_str(text).context("not a WPILib field layout")?;
        let (length_m, width_m) = match j.field {
            Some(f) => (f.length, f.width),
            None => (0.0, 0.0),
        };
        if !(length_m.is_finite() && width_m.is_finite() && length_m >= 0.0 && width_m >= 0.0) {
            bail!("field size must be non-negative numbers");
        }
        let mut tags = Vec::with_capacity(j.tags.len());
        for t in &j.tags {
            if !(0..=MAX_TAG_ID as i64).contains(&t.id) {
                bail!(
                    "tag ID {} is outside AprilTag 36h11's 0..={MAX_TAG_ID}",
                    t.id
                );
            }
            let id = t.id as u16;
            let tr = &t.pose.translation;
            let q = &t.pose.rotation.quaternion;
            let vals = [tr.x, tr.y, tr.z, q.w, q.x, q.y, q.z];
            if vals.iter().any(|v| !v.is_finite()) {
                bail!("tag {id}: pose has a non-finite number");
            }
            let quat = Quaternion::new(q.w, q.x, q.y, q.z);
            let norm = quat.norm();
            if (norm - 1.0).abs() > 1e-3 {
                bail!("tag {id}: rotation quaternion has norm {norm}, not 1");
            }
            tags.push(FieldTag {
                id,
                field_from_tag: Isometry3::from_parts(
                    Translation3::new(tr.x, tr.y, tr.z),
                    UnitQuaternion::from_quaternion(quat),
                ),
            });
        }
        Self::new(length_m, width_m, tags)
    }

    /// A layout from tags; IDs must be unique.
    pub fn new(length_m: f64, width_m: f64, mut tags: Vec<FieldTag>) -> Result<Self> {
        if tags.is_empty() {
            bail!("the layout has no tags");
        }
        tags.sort_by_key(|t| t.id);
        let mut index = vec![None; MAX_TAG_ID as usize + 1];
        for (i, t) in tags.iter().enumerate() {
            if t.id > MAX_TAG_ID {
                bail!(
                    "tag ID {} is outside AprilTag 36h11's 0..={MAX_TAG_ID}",
                    t.id
                );
            }
            if index[t.id as usize].is_some() {
                bail!("tag ID {} appears twice", t.id);
            }
            index[t.id as usize] = Some(i);
        }
        Ok(Self {
            length_m,
            width_m,
            tags,
            index,
        })
    }

    /// WPILib `AprilTagFieldLayout` JSON (what [`FieldLayout::from_json_str`], WPILib,
    /// PhotonVision and WPIcal read), quaternions with W ≥ 0.
    pub fn to_json(&self) -> serde_json::Value {
        let tags: Vec<serde_json::Value> = self
            .tags
            .iter()
            .map(|t| {
                let p = &t.field_from_tag;
                let mut q = *p.rotation.quaternion();
                if q.w < 0.0 {
                    q = -q;
                }
                serde_json::json!({
                    "ID": t.id,
                    "pose": {
                        "translation": {"x": p.translation.x, "y": p.translation.y, "z": p.translation.z},
                        "rotation": {"quaternion": {"W": q.w, "X": q.i, "Y": q.j, "Z": q.k}},
                    }
                })
            })
            .collect();
        serde_json::json!({"tags": tags, "field": {"length": self.length_m, "width": self.width_m}})
    }

    /// Reads a layout file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read field layout {}", path.display()))?;
        Self::from_json_str(&text).with_context(|| format!("field layout {}", path.display()))
    }

    /// A built-in layout by name or alias (case-insensitive).
    pub fn preset(name: &str) -> Option<Self> {
        let n = name.to_ascii_lowercase();
        PRESETS
            .iter()
            .find(|(p, aliases, _)| *p == n || aliases.contains(&n.as_str()))
            // The presets are checked by a unit test; an error here would be a build defect.
            .and_then(|(_, _, json)| Self::from_json_str(json).ok())
    }

    /// A preset name, or else a path to a layout file.
    pub fn resolve(name_or_path: &str) -> Result<Self> {
        if let Some(l) = Self::preset(name_or_path) {
            return Ok(l);
        }
        let path = Path::new(name_or_path);
        if path.exists() {
            return Self::load(path);
        }
        Err(anyhow!(
            "{name_or_path:?} is neither a built-in field ({}) nor a file",
            PRESETS.map(|p| p.0).join(", ")
        ))
    }

    pub fn tag(&self, id: u16) -> Option<&FieldTag> {
        self.index
            .get(id as usize)
            .copied()
            .flatten()
            .map(|i| &self.tags[i])
    }

    pub fn contains(&self, id: u16) -> bool {
        self.tag(id).is_some()
    }

    /// The tag's corners in field coordinates, canonical order (see [`tag_corners`]).
    pub fn corners(&self, id: u16, tag_size_m: f64) -> Option<[Point3<f64>; 4]> {
        let t = self.tag(id)?;
        Some(tag_corners(tag_size_m).map(|c| t.field_from_tag * c))
    }

    /// True when a point is on the field (within `margin_m` of it); always true when the layout
    /// has no field size.
    pub fn on_field(&self, x_m: f64, y_m: f64, margin_m: f64) -> bool {
        if self.length_m <= 0.0 || self.width_m <= 0.0 {
            return true;
        }
        (-margin_m..=self.length_m + margin_m).contains(&x_m)
            && (-margin_m..=self.width_m + margin_m).contains(&y_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_parses() {
        for (name, aliases, json) in PRESETS {
            let l = FieldLayout::from_json_str(json).unwrap();
            assert!(l.tags.len() >= 16, "{name}");
            assert!(l.length_m > 16.0, "{name}");
            for a in aliases {
                assert_eq!(FieldLayout::preset(a).unwrap(), l);
            }
        }
        let f = FieldLayout::resolve("2026-welded").unwrap();
        assert_eq!(f.tags.len(), 32);
        // Tag 26 (2026): on the blue hub, facing −x (yaw 180°).
        let t = f.tag(26).unwrap();
        assert!((t.field_from_tag.translation.x - 4.022).abs() < 1e-3);
        let facing = t.field_from_tag.rotation * nalgebra::Vector3::x();
        assert!((facing.x + 1.0).abs() < 1e-9);
        assert!(!f.contains(33));
    }

    #[test]
    fn a_layout_written_as_json_reads_back_the_same() {
        for name in ["2026-welded", "2024"] {
            let a = FieldLayout::preset(name).unwrap();
            let b = FieldLayout::from_json_str(&a.to_json().to_string()).unwrap();
            assert_eq!((a.length_m, a.width_m), (b.length_m, b.width_m));
            assert_eq!(a.tags.len(), b.tags.len());
            for (x, y) in a.tags.iter().zip(&b.tags) {
                assert_eq!(x.id, y.id);
                assert!(
                    (x.field_from_tag.translation.vector - y.field_from_tag.translation.vector)
                        .norm()
                        < 1e-12
                );
                assert!(
                    x.field_from_tag
                        .rotation
                        .angle_to(&y.field_from_tag.rotation)
                        < 1e-9
                );
            }
        }
    }

    #[test]
    fn custom_layouts_and_errors() {
        let text = r#"{"tags":[{"ID":3,"pose":{"translation":{"x":1,"y":2,"z":0.5},
            "rotation":{"quaternion":{"W":1,"X":0,"Y":0,"Z":0}}}}]}"#;
        let l = FieldLayout::from_json_str(text).unwrap();
        assert!(l.contains(3) && l.on_field(100.0, -5.0, 0.0));
        let dup = r#"{"tags":[{"ID":3,"pose":{"translation":{"x":1,"y":2,"z":0.5},"rotation":{"quaternion":{"W":1,"X":0,"Y":0,"Z":0}}}},
                     {"ID":3,"pose":{"translation":{"x":1,"y":2,"z":0.5},"rotation":{"quaternion":{"W":1,"X":0,"Y":0,"Z":0}}}}]}"#;
        assert!(format!("{:#}", FieldLayout::from_json_str(dup).unwrap_err()).contains("twice"));
        let bad_q = text.replace("\"W\":1", "\"W\":2");
        assert!(format!("{:#}", FieldLayout::from_json_str(&bad_q).unwrap_err()).contains("norm"));
        let bad_id = text.replace("\"ID\":3", "\"ID\":900");
        assert!(FieldLayout::from_json_str(&bad_id).is_err());
        assert!(FieldLayout::resolve("no-such-field").is_err());
    }
}
