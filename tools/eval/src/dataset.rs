//! Reading a `phil-eval-v1` trial directory (see `shared/datasets/README.md`). Every error names
//! the file and, for CSV, the line and column.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;

/// One `imu.csv` row. `None` = the stream does not provide the value (empty field).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuRow {
    /// Trial time base (s): t = 0 at the first truth sample.
    pub t_s: f64,
    pub yaw_rad: Option<f64>,
    /// Sensor axes.
    pub gyro_rad_s: Option<[f64; 3]>,
    /// Sensor axes, specific force.
    pub accel_m_s2: Option<[f64; 3]>,
}

/// One `wheels.csv` row: cumulative wheel travel since the first row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelRow {
    pub t_s: f64,
    pub left_m: f64,
    pub right_m: f64,
}

/// One `tags.csv` row: a single-tag pose in the camera's optical frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagRow {
    /// Image capture time, trial time base (s).
    pub t_s: f64,
    pub camera: u32,
    pub id: u32,
    /// Tag centre in the optical frame (m).
    pub t_cam_tag_m: [f64; 3],
    /// Rodrigues vector of R_cam_tag (marker frame → optical frame).
    pub r_cam_tag: [f64; 3],
    /// 1-based line number in tags.csv (for messages).
    pub line: usize,
}

/// One `truth.csv` row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthRow {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// A camera from meta.json.
#[derive(Clone, Debug)]
pub struct Camera {
    pub id: u32,
    pub name: String,
    pub fx_px: f64,
    pub fy_px: f64,
    /// Pose of the optical frame in the robot frame.
    pub r_robot_optical: Matrix3<f64>,
    pub t_robot_optical_m: Vector3<f64>,
}

/// A tag of field.json, converted to the ArUco marker frame.
#[derive(Clone, Copy, Debug)]
pub struct FieldTag {
    pub r_field_marker: Matrix3<f64>,
    pub t_field_m: Vector3<f64>,
}

/// What meta.json says that the evaluation needs.
#[derive(Clone, Debug)]
pub struct Meta {
    pub name: String,
    pub drive: String,
    pub track_width_m: f64,
    pub imu_name: String,
    pub imu_has_gyro: bool,
    /// Columns = sensor x, y, z axes written in robot coordinates.
    pub r_robot_imu: Matrix3<f64>,
    pub imu_axes_text: String,
    pub cameras: Vec<Camera>,
    pub tag_size_m: Option<f64>,
}

/// A whole trial.
#[derive(Clone, Debug)]
pub struct Trial {
    pub dir: PathBuf,
    pub meta: Meta,
    pub imu: Vec<ImuRow>,
    pub wheels: Vec<WheelRow>,
    pub tags: Vec<TagRow>,
    pub field: BTreeMap<u32, FieldTag>,
    pub truth: Vec<TruthRow>,
    /// Things that are missing but not fatal (no tags.csv, no field.json, ...).
    pub warnings: Vec<String>,
}

/// The text of a trial's files, as [`Trial::load`] reads them from the directory: for
/// [`Trial::parse`], which does no I/O (the fuzz targets and tests call it on generated text).
#[derive(Clone, Copy, Debug, Default)]
pub struct TrialFiles<'a> {
    pub meta: &'a str,
    pub imu: &'a str,
    pub wheels: &'a str,
    pub truth: &'a str,
    /// `None`: no tags.csv.
    pub tags: Option<&'a str>,
    /// `None`: no field.json.
    pub field: Option<&'a str>,
}

impl Trial {
    /// Loads `dir`. Required: meta.json, imu.csv, wheels.csv, truth.csv. Optional: tags.csv and
    /// field.json (without either, there are no camera fixes).
    pub fn load(dir: &Path) -> Result<Trial> {
        if !dir.is_dir() {
            bail!("{}: not a directory", dir.display());
        }
        // Each file is read just before it is parsed, so the first bad file is the one named.
        let meta_path = dir.join("meta.json");
        let meta = parse_meta(&meta_path, &read(&meta_path)?)?;
        let imu_path = dir.join("imu.csv");
        let imu = parse_imu(&imu_path, &read(&imu_path)?)?;
        let wheels_path = dir.join("wheels.csv");
        let wheels = parse_wheels(&wheels_path, &read(&wheels_path)?)?;
        let truth_path = dir.join("truth.csv");
        let truth = parse_truth(&truth_path, &read(&truth_path)?)?;
        let tags_path = dir.join("tags.csv");
        let tags = if tags_path.exists() {
            Some(parse_tags(&tags_path, &read(&tags_path)?)?)
        } else {
            None
        };
        let field_path = dir.join("field.json");
        let field = if field_path.exists() {
            Some(parse_field(&field_path, &read(&field_path)?)?)
        } else {
            None
        };
        Self::assemble(dir, meta, imu, wheels, truth, tags, field)
    }

    /// [`Trial::load`] on the files' text: parses and checks them exactly as `load` does, and
    /// names the files inside `dir` in its errors, but reads nothing.
    pub fn parse(dir: &Path, files: &TrialFiles<'_>) -> Result<Trial> {
        let meta = parse_meta(&dir.join("meta.json"), files.meta)?;
        let imu = parse_imu(&dir.join("imu.csv"), files.imu)?;
        let wheels = parse_wheels(&dir.join("wheels.csv"), files.wheels)?;
        let truth = parse_truth(&dir.join("truth.csv"), files.truth)?;
        let tags = match files.tags {
            Some(text) => Some(parse_tags(&dir.join("tags.csv"), text)?),
            None => None,
        };
        let field = match files.field {
            Some(text) => Some(parse_field(&dir.join("field.json"), text)?),
            None => None,
        };
        Self::assemble(dir, meta, imu, wheels, truth, tags, field)
    }

    /// The checks across files, and the warnings for what is missing.
    fn assemble(
        dir: &Path,
        meta: Meta,
        imu: Vec<ImuRow>,
        wheels: Vec<WheelRow>,
        truth: Vec<TruthRow>,
        tags: Option<Vec<TagRow>>,
        field: Option<BTreeMap<u32, FieldTag>>,
    ) -> Result<Trial> {
        let mut warnings = Vec::new();
        let tags = tags.unwrap_or_else(|| {
            warnings.push("no tags.csv: running without camera fixes".to_string());
            Vec::new()
        });
        let field = field.unwrap_or_else(|| {
            if !tags.is_empty() {
                warnings.push("no field.json: tag detections cannot be used".to_string());
            }
            BTreeMap::new()
        });
        if wheels.len() < 2 {
            bail!("{}: need at least 2 rows", dir.join("wheels.csv").display());
        }
        if truth.len() < 2 {
            bail!("{}: need at least 2 rows", dir.join("truth.csv").display());
        }
        let tags_path = dir.join("tags.csv");
        for t in &tags {
            if !meta.cameras.iter().any(|c| c.id == t.camera) {
                bail!(
                    "{}: line {}: camera {} is not in meta.json `cameras`",
                    tags_path.display(),
                    t.line,
                    t.camera
                );
            }
        }
        if imu
            .iter()
            .all(|r| r.yaw_rad.is_none() && r.gyro_rad_s.is_none())
            && !imu.is_empty()
        {
            warnings.push("imu.csv has no yaw and no gyro values: heading from the wheels".into());
        }
        Ok(Trial {
            dir: dir.to_path_buf(),
            meta,
            imu,
            wheels,
            tags,
            field,
            truth,
            warnings,
        })
    }
}

impl Trial {
    /// Replaces the trial's tag map (field.json) with another WPILib layout file, e.g. one
    /// phil-map built; the same checks as field.json.
    pub fn replace_field(&mut self, path: &Path) -> Result<()> {
        self.field = parse_field(path, &read(path)?)?;
        self.warnings.retain(|w| !w.starts_with("no field.json"));
        Ok(())
    }
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

// ---------------------------------------------------------------------------- CSV

/// A parsed CSV: header names and rows of optional numbers.
struct Csv {
    path: PathBuf,
    header: Vec<String>,
    /// (line number, fields)
    rows: Vec<(usize, Vec<Option<f64>>)>,
}

impl Csv {
    /// `path` only names the file in errors.
    fn parse(path: &Path, text: &str) -> Result<Csv> {
        let mut lines = text.lines().enumerate();
        let header: Vec<String> = loop {
            match lines.next() {
                Some((_, l)) if l.trim().is_empty() => continue,
                Some((_, l)) => {
                    break l
                        .trim_end_matches('\r')
                        .split(',')
                        .map(|s| s.trim().to_string())
                        .collect();
                }
                None => bail!("{}: empty file (no header row)", path.display()),
            }
        };
        let mut rows = Vec::new();
        for (i, line) in lines {
            let line = line.trim_end_matches('\r');
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != header.len() {
                bail!(
                    "{}: line {}: {} fields, the header has {}",
                    path.display(),
                    i + 1,
                    fields.len(),
                    header.len()
                );
            }
            let mut vals = Vec::with_capacity(fields.len());
            for (k, f) in fields.iter().enumerate() {
                let f = f.trim();
                if f.is_empty() {
                    vals.push(None);
                } else {
                    let v: f64 = f.parse().map_err(|_| {
                        anyhow!(
                            "{}: line {}: column `{}`: {:?} is not a number",
                            path.display(),
                            i + 1,
                            header[k],
                            f
                        )
                    })?;
                    if !v.is_finite() {
                        bail!(
                            "{}: line {}: column `{}`: {f} is not finite",
                            path.display(),
                            i + 1,
                            header[k]
                        );
                    }
                    vals.push(Some(v));
                }
            }
            rows.push((i + 1, vals));
        }
        Ok(Csv {
            path: path.to_path_buf(),
            header,
            rows,
        })
    }

    fn col(&self, name: &str) -> Result<usize> {
        self.header.iter().position(|h| h == name).ok_or_else(|| {
            anyhow!(
                "{}: missing column `{name}` (header: {})",
                self.path.display(),
                self.header.join(",")
            )
        })
    }

    fn required(&self, line: usize, vals: &[Option<f64>], col: usize) -> Result<f64> {
        vals[col].ok_or_else(|| {
            anyhow!(
                "{}: line {line}: column `{}` is empty but required",
                self.path.display(),
                self.header[col]
            )
        })
    }

    /// All three or none; a partial triple is an error.
    fn triple(
        &self,
        line: usize,
        vals: &[Option<f64>],
        cols: [usize; 3],
    ) -> Result<Option<[f64; 3]>> {
        match (vals[cols[0]], vals[cols[1]], vals[cols[2]]) {
            (Some(a), Some(b), Some(c)) => Ok(Some([a, b, c])),
            (None, None, None) => Ok(None),
            _ => bail!(
                "{}: line {line}: columns `{}`, `{}`, `{}` must be all present or all empty",
                self.path.display(),
                self.header[cols[0]],
                self.header[cols[1]],
                self.header[cols[2]]
            ),
        }
    }

    fn check_sorted(&self, t_col: usize) -> Result<()> {
        let mut last = f64::NEG_INFINITY;
        for (line, vals) in &self.rows {
            let t = self.required(*line, vals, t_col)?;
            if t < last {
                bail!(
                    "{}: line {line}: t = {t} is before the previous row's {last} (rows must be sorted by t)",
                    self.path.display()
                );
            }
            last = t;
        }
        Ok(())
    }
}

fn parse_imu(path: &Path, text: &str) -> Result<Vec<ImuRow>> {
    let csv = Csv::parse(path, text)?;
    let t = csv.col("t")?;
    let yaw = csv.col("yaw")?;
    let g = [csv.col("gyro_x")?, csv.col("gyro_y")?, csv.col("gyro_z")?];
    let a = [
        csv.col("accel_x")?,
        csv.col("accel_y")?,
        csv.col("accel_z")?,
    ];
    csv.check_sorted(t)?;
    csv.rows
        .iter()
        .map(|(line, v)| {
            Ok(ImuRow {
                t_s: csv.required(*line, v, t)?,
                yaw_rad: v[yaw],
                gyro_rad_s: csv.triple(*line, v, g)?,
                accel_m_s2: csv.triple(*line, v, a)?,
            })
        })
        .collect()
}

fn parse_wheels(path: &Path, text: &str) -> Result<Vec<WheelRow>> {
    let csv = Csv::parse(path, text)?;
    let (t, l, r) = (csv.col("t")?, csv.col("left")?, csv.col("right")?);
    csv.check_sorted(t)?;
    csv.rows
        .iter()
        .map(|(line, v)| {
            Ok(WheelRow {
                t_s: csv.required(*line, v, t)?,
                left_m: csv.required(*line, v, l)?,
                right_m: csv.required(*line, v, r)?,
            })
        })
        .collect()
}

fn parse_truth(path: &Path, text: &str) -> Result<Vec<TruthRow>> {
    let csv = Csv::parse(path, text)?;
    let (t, x, y, yaw) = (csv.col("t")?, csv.col("x")?, csv.col("y")?, csv.col("yaw")?);
    csv.check_sorted(t)?;
    csv.rows
        .iter()
        .map(|(line, v)| {
            Ok(TruthRow {
                t_s: csv.required(*line, v, t)?,
                x_m: csv.required(*line, v, x)?,
                y_m: csv.required(*line, v, y)?,
                yaw_rad: csv.required(*line, v, yaw)?,
            })
        })
        .collect()
}

fn parse_tags(path: &Path, text: &str) -> Result<Vec<TagRow>> {
    let csv = Csv::parse(path, text)?;
    let t = csv.col("t")?;
    let cam = csv.col("camera")?;
    let id = csv.col("id")?;
    let tr = [csv.col("tx")?, csv.col("ty")?, csv.col("tz")?];
    let rr = [csv.col("rx")?, csv.col("ry")?, csv.col("rz")?];
    csv.check_sorted(t)?;
    let as_id = |line: usize, v: f64, what: &str| -> Result<u32> {
        if v >= 0.0 && v.fract() == 0.0 && v <= u32::MAX as f64 {
            Ok(v as u32)
        } else {
            bail!(
                "{}: line {line}: `{what}` = {v} is not a non-negative integer",
                path.display()
            )
        }
    };
    csv.rows
        .iter()
        .map(|(line, v)| {
            let need = |c: usize| csv.required(*line, v, c);
            Ok(TagRow {
                t_s: need(t)?,
                camera: as_id(*line, need(cam)?, "camera")?,
                id: as_id(*line, need(id)?, "id")?,
                t_cam_tag_m: [need(tr[0])?, need(tr[1])?, need(tr[2])?],
                r_cam_tag: [need(rr[0])?, need(rr[1])?, need(rr[2])?],
                line: *line,
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------- JSON

fn json_error(path: &Path, e: serde_json::Error) -> anyhow::Error {
    anyhow!(
        "{}: line {} column {}: {}",
        path.display(),
        e.line(),
        e.column(),
        e
    )
}

#[derive(Deserialize)]
struct FieldJson {
    tags: Vec<FieldTagJson>,
}
#[derive(Deserialize)]
struct FieldTagJson {
    #[serde(rename = "ID")]
    id: u32,
    pose: PoseJson,
}
#[derive(Deserialize)]
struct PoseJson {
    translation: XyzJson,
    rotation: RotationJson,
}
#[derive(Deserialize)]
struct XyzJson {
    x: f64,
    y: f64,
    z: f64,
}
#[derive(Deserialize)]
struct RotationJson {
    quaternion: QuatJson,
}
#[derive(Deserialize)]
#[allow(non_snake_case)]
struct QuatJson {
    W: f64,
    X: f64,
    Y: f64,
    Z: f64,
}

/// `R_aruco_wpi`: columns = WPILib tag X, Y, Z axes in marker coordinates.
pub fn m_aruco_wpi() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0)
}

fn parse_field(path: &Path, text: &str) -> Result<BTreeMap<u32, FieldTag>> {
    let f: FieldJson = serde_json::from_str(text).map_err(|e| json_error(path, e))?;
    let mut out = BTreeMap::new();
    for t in f.tags {
        let q = &t.pose.rotation.quaternion;
        let norm = (q.W * q.W + q.X * q.X + q.Y * q.Y + q.Z * q.Z).sqrt();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-3) {
            bail!(
                "{}: tag {}: quaternion norm {norm} is not 1",
                path.display(),
                t.id
            );
        }
        let r_field_wpi = UnitQuaternion::from_quaternion(Quaternion::new(q.W, q.X, q.Y, q.Z));
        let r_field_marker =
            r_field_wpi.to_rotation_matrix().into_inner() * m_aruco_wpi().transpose();
        let tr = &t.pose.translation;
        if out
            .insert(
                t.id,
                FieldTag {
                    r_field_marker,
                    t_field_m: Vector3::new(tr.x, tr.y, tr.z),
                },
            )
            .is_some()
        {
            bail!("{}: tag {} appears twice", path.display(), t.id);
        }
    }
    Ok(out)
}

#[derive(Deserialize)]
struct MetaJson {
    format: String,
    trial: Option<TrialJson>,
    robot: RobotJson,
    imu: ImuJson,
    #[serde(default)]
    cameras: Vec<CameraJson>,
    tags: Option<TagsJson>,
}
#[derive(Deserialize)]
struct TrialJson {
    name: Option<String>,
}
#[derive(Deserialize)]
struct RobotJson {
    drive: String,
    track_width_m: f64,
}
#[derive(Deserialize)]
struct ImuJson {
    name: Option<String>,
    #[serde(default = "yes")]
    has_gyro: bool,
    #[serde(default)]
    axes: String,
}
fn yes() -> bool {
    true
}
#[derive(Deserialize)]
struct CameraJson {
    id: u32,
    #[serde(default)]
    name: String,
    fx: f64,
    fy: f64,
    robot_to_camera: MountJson,
}
#[derive(Deserialize)]
struct MountJson {
    x: f64,
    y: f64,
    z: f64,
    roll: Option<f64>,
    pitch: Option<f64>,
    yaw: Option<f64>,
    #[serde(rename = "R_robot_optical")]
    r_robot_optical: Option<[[f64; 3]; 3]>,
}
#[derive(Deserialize)]
struct TagsJson {
    size_m: Option<f64>,
}

/// `R_body_optical` (columns = optical x, y, z in camera body coordinates).
pub fn r_body_optical() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

fn parse_meta(path: &Path, text: &str) -> Result<Meta> {
    let m: MetaJson = serde_json::from_str(text).map_err(|e| json_error(path, e))?;
    if m.format != "phil-eval-v1" {
        bail!(
            "{}: `format` is {:?}, expected \"phil-eval-v1\"",
            path.display(),
            m.format
        );
    }
    if m.robot.drive != "differential" {
        bail!(
            "{}: `robot.drive` is {:?}: only \"differential\" datasets are supported",
            path.display(),
            m.robot.drive
        );
    }
    if !(m.robot.track_width_m.is_finite() && m.robot.track_width_m > 0.0) {
        bail!(
            "{}: `robot.track_width_m` must be a positive number",
            path.display()
        );
    }
    let r_robot_imu =
        parse_axes(&m.imu.axes).map_err(|e| anyhow!("{}: `imu.axes`: {e}", path.display()))?;
    let mut cameras = Vec::new();
    for c in &m.cameras {
        let mt = &c.robot_to_camera;
        let r = match (&mt.r_robot_optical, mt.roll, mt.pitch, mt.yaw) {
            (Some(r), _, _, _) => Matrix3::from_row_slice(&[
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ]),
            (None, Some(roll), Some(pitch), Some(yaw)) => {
                let body = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
                    * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
                    * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
                body.into_inner() * r_body_optical()
            }
            _ => bail!(
                "{}: camera {}: `robot_to_camera` needs `R_robot_optical` or roll, pitch and yaw",
                path.display(),
                c.id
            ),
        };
        let orth = (r.transpose() * r - Matrix3::identity()).abs().max();
        if orth > 1e-3 || r.determinant() < 0.0 {
            bail!(
                "{}: camera {}: `R_robot_optical` is not a rotation matrix",
                path.display(),
                c.id
            );
        }
        if !(c.fx > 0.0 && c.fy > 0.0) {
            bail!(
                "{}: camera {}: fx and fy must be positive",
                path.display(),
                c.id
            );
        }
        cameras.push(Camera {
            id: c.id,
            name: c.name.clone(),
            fx_px: c.fx,
            fy_px: c.fy,
            r_robot_optical: r,
            t_robot_optical_m: Vector3::new(mt.x, mt.y, mt.z),
        });
    }
    let name = m
        .trial
        .and_then(|t| t.name)
        .or_else(|| {
            path.parent()
                .and_then(|p| p.file_name())
                .map(|s| s.to_string_lossy().into_owned())
        })
        .unwrap_or_default();
    Ok(Meta {
        name,
        drive: m.robot.drive,
        track_width_m: m.robot.track_width_m,
        imu_name: m.imu.name.unwrap_or_default(),
        imu_has_gyro: m.imu.has_gyro,
        r_robot_imu,
        imu_axes_text: m.imu.axes,
        cameras,
        tag_size_m: m.tags.and_then(|t| t.size_m),
    })
}

/// Parses the `imu.axes` text, e.g. `"sensor frame; +x ~ robot left, +y ~ robot backward, +z up
/// (estimated)"`: for each sensor axis named as `±x`/`±y`/`±z`, the first direction word after
/// it (forward, backward, left, right, up, down). Two axes suffice (the third follows from a
/// right-handed frame); no axes at all means the sensor axes are the robot's. Returns the
/// matrix whose columns are the sensor axes in robot coordinates.
pub fn parse_axes(text: &str) -> Result<Matrix3<f64>, String> {
    let lower = text.to_ascii_lowercase();
    let dir = |w: &str| -> Option<Vector3<f64>> {
        Some(match w {
            "forward" | "front" => Vector3::x(),
            "backward" | "back" | "rear" => -Vector3::x(),
            "left" => Vector3::y(),
            "right" => -Vector3::y(),
            "up" => Vector3::z(),
            "down" => -Vector3::z(),
            _ => return None,
        })
    };
    let mut cols: [Option<Vector3<f64>>; 3] = [None, None, None];
    let bytes: Vec<char> = lower.chars().collect();
    let mut i = 0;
    while i + 1 < bytes.len() {
        let (sign, axis) = (bytes[i], bytes[i + 1]);
        let boundary = i + 2 >= bytes.len() || !bytes[i + 2].is_ascii_alphanumeric();
        if (sign == '+' || sign == '-') && matches!(axis, 'x' | 'y' | 'z') && boundary {
            let k = (axis as u8 - b'x') as usize;
            // First direction word after it, before the next axis token.
            let rest: String = bytes[i + 2..].iter().collect();
            let stop = rest.find(['+', '-']).unwrap_or(rest.len());
            let found = rest[..stop]
                .split(|c: char| !c.is_ascii_alphabetic())
                .find_map(dir);
            let Some(v) = found else {
                return Err(format!(
                    "no direction (forward/backward/left/right/up/down) after `{sign}{axis}`"
                ));
            };
            if cols[k].is_some() {
                return Err(format!("axis `{axis}` given twice"));
            }
            cols[k] = Some(if sign == '-' { -v } else { v });
            i += 2;
        } else {
            i += 1;
        }
    }
    let given = cols.iter().filter(|c| c.is_some()).count();
    match given {
        0 => return Ok(Matrix3::identity()),
        1 => return Err("at least two sensor axes must be named".into()),
        _ => {}
    }
    for k in 0..3 {
        if cols[k].is_none() {
            let a = cols[(k + 1) % 3].unwrap_or_else(Vector3::zeros);
            let b = cols[(k + 2) % 3].unwrap_or_else(Vector3::zeros);
            cols[k] = Some(a.cross(&b));
        }
    }
    let m = Matrix3::from_columns(&[
        cols[0].unwrap_or_else(Vector3::zeros),
        cols[1].unwrap_or_else(Vector3::zeros),
        cols[2].unwrap_or_else(Vector3::zeros),
    ]);
    if (m.determinant() - 1.0).abs() > 1e-9 {
        return Err(format!(
            "the named axes do not form a right-handed frame: {text:?}"
        ));
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turtlebot_axes() {
        let m = parse_axes(
            "sensor frame; +x ~ robot left, +y ~ robot backward, +z up (estimated, not surveyed)",
        )
        .unwrap();
        assert_eq!(m.column(0).into_owned(), Vector3::y());
        assert_eq!(m.column(1).into_owned(), -Vector3::x());
        assert_eq!(m.column(2).into_owned(), Vector3::z());
        assert_eq!(parse_axes("").unwrap(), Matrix3::identity());
        assert!(parse_axes("+x ~ left, +y ~ left").is_err());
        // Third axis derived.
        let m = parse_axes("+x forward, +y left").unwrap();
        assert_eq!(m, Matrix3::identity());
    }
}
