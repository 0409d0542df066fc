//! Camera calibration files: OpenCV's YAML (`cv::FileStorage`, and ROS `camera_info` YAML, which
//! has the same keys), OpenCV's FileStorage JSON, and PhotonVision's calibration JSON export.
//!
//! The YAML reader understands the subset those tools write (top-level keys, one level of nested
//! keys, `!!opencv-matrix` tags, `[...]` lists across lines and `{...}` inline maps) rather than
//! pulling a YAML library in: OpenCV's `%YAML:1.0` header is not even valid YAML 1.2.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Map, Value};

use super::model::{CameraModel, Distortion};

/// Keys the camera matrix goes by: PhotonVision, OpenCV samples, ROS, Kalibr-ish tools.
const MATRIX_KEYS: [&str; 5] = [
    "cameraIntrinsics",
    "camera_matrix",
    "cameraMatrix",
    "K",
    "intrinsics",
];
/// Keys the distortion vector goes by (PhotonVision 2023 wrote it as `cameraExtrinsics`).
const DIST_KEYS: [&str; 8] = [
    "distCoeffs",
    "distortion_coefficients",
    "dist_coeffs",
    "distortion_coeffs",
    "distCoeff",
    "D",
    "distortion",
    "cameraExtrinsics",
];

/// Reads a calibration file, deciding the format from its content.
pub fn load(path: impl AsRef<Path>) -> Result<CameraModel> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read calibration file {}", path.display()))?;
    parse(&text).with_context(|| format!("calibration file {}", path.display()))
}

/// Parses calibration text: JSON if it starts with `{`, OpenCV / ROS YAML otherwise.
pub fn parse(text: &str) -> Result<CameraModel> {
    let trimmed = text.trim_start_matches('\u{feff}').trim_start();
    let root = if trimmed.starts_with('{') {
        serde_json::from_str::<Value>(trimmed).context("invalid JSON")?
    } else {
        parse_yaml_subset(trimmed)?
    };
    let obj = root
        .as_object()
        .ok_or_else(|| anyhow!("expected a map of keys at the top level"))?;
    from_tree(obj)
}

fn from_tree(obj: &Map<String, Value>) -> Result<CameraModel> {
    let (mkey, k) = find(obj, &MATRIX_KEYS).ok_or_else(|| {
        anyhow!(
            "no camera matrix (looked for {})",
            MATRIX_KEYS.map(|k| format!("`{k}`")).join(", ")
        )
    })?;
    let k = numbers(k).with_context(|| format!("key `{mkey}`"))?;
    if k.len() != 9 {
        bail!(
            "key `{mkey}`: camera matrix has {} entries, need 9 (3x3)",
            k.len()
        );
    }
    if k[1] != 0.0 && (k[1] / k[0]).abs() > 1e-3 {
        bail!("key `{mkey}`: skewed camera matrices are not supported");
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
        bail!("key `{mkey}`: not a camera matrix (expected [fx 0 cx; 0 fy cy; 0 0 1])");
    }
    let distortion = match find(obj, &DIST_KEYS) {
        Some((dkey, d)) => {
            let d = numbers(d).with_context(|| format!("key `{dkey}`"))?;
            Distortion::from_opencv(&d).with_context(|| format!("key `{dkey}`"))?
        }
        None => bail!(
            "no distortion coefficients (looked for {}); write `[0, 0, 0, 0, 0]` for none",
            DIST_KEYS.map(|k| format!("`{k}`")).join(", ")
        ),
    };
    let (width_px, height_px) = image_size(obj)?;
    let model = CameraModel {
        width_px,
        height_px,
        fx_px: k[0],
        fy_px: k[4],
        cx_px: k[2],
        cy_px: k[5],
        distortion,
    };
    model.validate()?;
    Ok(model)
}

fn find<'a>(
    obj: &'a Map<String, Value>,
    keys: &[&'static str],
) -> Option<(&'static str, &'a Value)> {
    keys.iter().find_map(|&k| obj.get(k).map(|v| (k, v)))
}

/// A matrix as OpenCV / PhotonVision / ROS write it (`{rows, cols, data: [...]}`) or a bare list.
fn numbers(v: &Value) -> Result<Vec<f64>> {
    let data = match v {
        Value::Object(m) => m
            .get("data")
            .ok_or_else(|| anyhow!("matrix has no `data` list"))?,
        other => other,
    };
    let list = data
        .as_array()
        .ok_or_else(|| anyhow!("expected a list of numbers"))?;
    let flat: Vec<&Value> = list
        .iter()
        .flat_map(|x| match x {
            Value::Array(row) => row.iter().collect::<Vec<_>>(),
            other => vec![other],
        })
        .collect();
    let out: Option<Vec<f64>> = flat.iter().map(|x| x.as_f64()).collect();
    let out = out.ok_or_else(|| anyhow!("expected a list of numbers"))?;
    if let Value::Object(m) = v
        && let (Some(r), Some(c)) = (
            m.get("rows").and_then(Value::as_f64),
            m.get("cols").and_then(Value::as_f64),
        )
        && r * c != out.len() as f64
    {
        bail!("matrix says {r}x{c} but has {} entries", out.len());
    }
    if out.iter().any(|x| !x.is_finite()) {
        bail!("matrix entries must be finite numbers");
    }
    Ok(out)
}

fn image_size(obj: &Map<String, Value>) -> Result<(u32, u32)> {
    let dim = |v: Option<&Value>| -> Option<u32> {
        let x = v?.as_f64()?;
        ((1.0..=65536.0).contains(&x) && x.fract() == 0.0).then_some(x as u32)
    };
    if let Some(Value::Object(r)) = obj.get("resolution").or_else(|| obj.get("imageSize")) {
        if let (Some(w), Some(h)) = (dim(r.get("width")), dim(r.get("height"))) {
            return Ok((w, h));
        }
        bail!("key `resolution`: expected {{\"width\": W, \"height\": H}}");
    }
    if let Some(Value::Array(a)) = obj.get("image_size").or_else(|| obj.get("resolution"))
        && let (Some(w), Some(h)) = (dim(a.first()), dim(a.get(1)))
    {
        return Ok((w, h));
    }
    for (wk, hk) in [("image_width", "image_height"), ("width", "height")] {
        if let (Some(w), Some(h)) = (dim(obj.get(wk)), dim(obj.get(hk))) {
            return Ok((w, h));
        }
    }
    bail!("no image size (`resolution`, or `image_width` and `image_height`)")
}

/// The YAML subset calibration tools write, as a JSON tree.
fn parse_yaml_subset(text: &str) -> Result<Value> {
    let mut root = Map::new();
    let mut current: Option<String> = None;
    let mut lines = text.lines().enumerate().peekable();
    while let Some((i, raw)) = lines.next() {
        let line = strip_comment(raw);
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" || trimmed == "..." {
            continue;
        }
        let indent = line.len() - line.trim_start().len();
        let (key, rest) = trimmed
            .split_once(':')
            .ok_or_else(|| anyhow!("line {}: expected `key: value`", i + 1))?;
        let key = unquote(key.trim()).to_string();
        let mut rest = rest.trim().to_string();
        if let Some(tagless) = rest.strip_prefix("!!") {
            // `!!opencv-matrix` and friends: the tag carries no data.
            rest = tagless
                .split_once(char::is_whitespace)
                .map(|(_, r)| r.trim().to_string())
                .unwrap_or_default();
        }
        // A flow list or map may continue over several lines.
        while open_brackets(&rest) > 0 {
            let Some((_, next)) = lines.next() else {
                bail!("line {}: unterminated `[` or `{{`", i + 1);
            };
            rest.push(' ');
            rest.push_str(strip_comment(next).trim());
        }
        let value = if rest.is_empty() {
            None
        } else {
            Some(parse_flow(&rest).map_err(|e| anyhow!("line {}: {e}", i + 1))?)
        };
        if indent == 0 {
            match value {
                Some(v) => {
                    root.insert(key.clone(), v);
                    current = None;
                }
                None => {
                    root.insert(key.clone(), Value::Object(Map::new()));
                    current = Some(key);
                }
            }
        } else {
            let Some(parent) = current.as_ref().and_then(|k| root.get_mut(k)) else {
                bail!("line {}: indented key `{key}` has no parent key", i + 1);
            };
            if let Value::Object(m) = parent {
                m.insert(key, value.unwrap_or(Value::Null));
            }
        }
    }
    Ok(Value::Object(root))
}

fn strip_comment(line: &str) -> &str {
    // Calibration files have no `#` inside strings worth keeping.
    line.split_once('#').map(|(a, _)| a).unwrap_or(line)
}

fn unquote(s: &str) -> &str {
    s.trim_matches(|c| c == '"' || c == '\'')
}

fn open_brackets(s: &str) -> i32 {
    s.chars().fold(0, |n, c| match c {
        '[' | '{' => n + 1,
        ']' | '}' => n - 1,
        _ => n,
    })
}

/// How deep `[...]` and `{...}` may nest in a flow value. Calibration files nest two levels (a
/// list of rows); the parser recurses per level, so without a limit a long enough line of `[`
/// overflows the stack instead of being an error.
const MAX_FLOW_DEPTH: usize = 16;

/// A YAML flow value: number, string, `[a, b]` or `{k: v}`.
fn parse_flow(s: &str) -> Result<Value, String> {
    let mut p = Flow {
        s: s.as_bytes(),
        i: 0,
        depth: 0,
    };
    let v = p.value()?;
    p.ws();
    if p.i != p.s.len() {
        return Err(format!("unexpected text after value: {:?}", &s[p.i..]));
    }
    Ok(v)
}

struct Flow<'a> {
    s: &'a [u8],
    i: usize,
    /// `[` and `{` open around the current position.
    depth: usize,
}

impl Flow<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn value(&mut self) -> Result<Value, String> {
        self.ws();
        match self.s.get(self.i) {
            Some(b'[') => self.nested(Self::list),
            Some(b'{') => self.nested(Self::map),
            Some(_) => self.scalar(),
            None => Err("missing value".into()),
        }
    }
    /// One level deeper: a list or map, within [`MAX_FLOW_DEPTH`].
    fn nested(&mut self, inner: fn(&mut Self) -> Result<Value, String>) -> Result<Value, String> {
        if self.depth >= MAX_FLOW_DEPTH {
            return Err(format!(
                "`[` and `{{` nested deeper than {MAX_FLOW_DEPTH} levels"
            ));
        }
        self.depth += 1;
        let v = inner(self);
        self.depth -= 1;
        v
    }
    /// `[a, b, ...]`, at its `[`.
    fn list(&mut self) -> Result<Value, String> {
        self.i += 1;
        let mut items = Vec::new();
        loop {
            self.ws();
            if self.s.get(self.i) == Some(&b']') {
                self.i += 1;
                return Ok(Value::Array(items));
            }
            items.push(self.value()?);
            self.ws();
            match self.s.get(self.i) {
                Some(b',') => self.i += 1,
                Some(b']') => {}
                _ => return Err("expected `,` or `]`".into()),
            }
        }
    }
    /// `{k: v, ...}`, at its `{`.
    fn map(&mut self) -> Result<Value, String> {
        self.i += 1;
        let mut m = Map::new();
        loop {
            self.ws();
            if self.s.get(self.i) == Some(&b'}') {
                self.i += 1;
                return Ok(Value::Object(m));
            }
            let key = self.scalar_text(b':')?;
            self.i += 1; // ':'
            let v = self.value()?;
            m.insert(unquote(key.trim()).to_string(), v);
            self.ws();
            match self.s.get(self.i) {
                Some(b',') => self.i += 1,
                Some(b'}') => {}
                _ => return Err("expected `,` or `}`".into()),
            }
        }
    }
    /// A number, or else a string: the text up to `,`, `]` or `}`.
    fn scalar(&mut self) -> Result<Value, String> {
        let text = self.scalar_text(0)?;
        let t = unquote(text.trim());
        Ok(match t.parse::<f64>() {
            Ok(x) => serde_json::Number::from_f64(x)
                .map(Value::Number)
                .unwrap_or(Value::Null),
            Err(_) => Value::String(t.to_string()),
        })
    }
    /// Text up to `,`, `]`, `}` or `stop`.
    fn scalar_text(&mut self, stop: u8) -> Result<String, String> {
        let start = self.i;
        while let Some(&c) = self.s.get(self.i) {
            if c == b',' || c == b']' || c == b'}' || (stop != 0 && c == stop) {
                break;
            }
            self.i += 1;
        }
        if stop != 0 && self.s.get(self.i) != Some(&stop) {
            return Err("expected `key: value` inside `{}`".into());
        }
        Ok(String::from_utf8_lossy(&self.s[start..self.i]).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPENCV: &str = "%YAML:1.0\n---\ncalibration_time: \"Mon 01 Jan\"\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 6.0e+02, 0., 3.2e+02, 0., 6.01e+02,\n       2.4e+02, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.28, 0.09, 1.0e-03, -5.0e-04, -0.012 ]\navg_reprojection_error: 0.21 # px\n";

    #[test]
    fn opencv_yaml() {
        let m = parse(OPENCV).unwrap();
        assert_eq!((m.width_px, m.height_px), (640, 480));
        assert_eq!(
            (m.fx_px, m.fy_px, m.cx_px, m.cy_px),
            (600.0, 601.0, 320.0, 240.0)
        );
        assert_eq!(m.distortion.k1, -0.28);
        assert_eq!(m.distortion.k3, -0.012);
    }

    #[test]
    fn ros_yaml() {
        let text = "image_width: 800\nimage_height: 600\ncamera_name: c\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [538.6, 0, 457.7, 0, 539.7, 297.0, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.3, 0.08, 0.0028, -0.00015, 0]\n";
        let m = parse(text).unwrap();
        assert_eq!((m.width_px, m.height_px), (800, 600));
        assert_eq!(m.cx_px, 457.7);
        assert_eq!(m.distortion.p2, -0.00015);
    }

    #[test]
    fn photonvision_json() {
        let text = r#"{"resolution":{"width":1280.0,"height":800.0},
            "cameraIntrinsics":{"rows":3,"cols":3,"type":6,"data":[910.1,0.0,640.2,0.0,909.8,401.3,0.0,0.0,1.0]},
            "distCoeffs":{"rows":1,"cols":8,"type":6,"data":[0.05,-0.08,0.0001,0.0002,0.02,-0.001,0.003,0.01]},
            "observations":[],"calobjectWarp":[0.0,0.0],"lensmodel":"LENSMODEL_OPENCV"}"#;
        let m = parse(text).unwrap();
        assert_eq!((m.width_px, m.height_px), (1280, 800));
        assert_eq!(m.fy_px, 909.8);
        assert_eq!(m.distortion.k6, 0.01);
    }

    #[test]
    fn deeply_nested_flow_is_an_error_not_a_stack_overflow() {
        // Found by the `calibration` fuzz target: one `[` per level of recursion, so a long
        // enough line of them overflowed the stack (an abort, not an error).
        let deep = format!(
            "image_width: 640\ncamera_matrix: {}{}\n",
            "[".repeat(200_000),
            "]".repeat(200_000)
        );
        let e = parse(&deep).unwrap_err();
        assert!(format!("{e:#}").contains("nested deeper than 16"), "{e:#}");
        let maps = format!("K: {}1{}\n", "{a: ".repeat(100_000), "}".repeat(100_000));
        let e = parse(&maps).unwrap_err();
        assert!(format!("{e:#}").contains("nested deeper than 16"), "{e:#}");
        // Balanced, over two lines (a flow list continues until its brackets close).
        let lines = format!("D: {}\n{}\n", "[".repeat(50_000), "]".repeat(50_000));
        let e = format!("{:#}", parse(&lines).unwrap_err());
        assert!(e.contains("line 1") && e.contains("nested deeper"), "{e}");
        // 16 levels are still fine; the 17th is the error.
        let ok = format!("{}1{}", "[".repeat(16), "]".repeat(16));
        assert!(parse_flow(&ok).is_ok());
        let too_deep = format!("{}1{}", "[".repeat(17), "]".repeat(17));
        assert!(parse_flow(&too_deep).unwrap_err().contains("16 levels"));
    }

    #[test]
    fn errors_name_what_is_wrong() {
        let e = parse("image_width: 640\nimage_height: 480\n").unwrap_err();
        assert!(format!("{e:#}").contains("camera matrix"), "{e:#}");
        let bad = OPENCV.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 3");
        let e = parse(&bad).unwrap_err();
        assert!(format!("{e:#}").contains("2x3"), "{e:#}");
        let e = parse(&OPENCV.replace("image_width: 640\n", "")).unwrap_err();
        assert!(format!("{e:#}").contains("image size"), "{e:#}");
        let e = parse("{\"cameraIntrinsics\": [1, 0").unwrap_err();
        assert!(format!("{e:#}").contains("JSON"), "{e:#}");
        let e = parse(&OPENCV.replace("6.0e+02, 0.,", "-6.0e+02, 0.,")).unwrap_err();
        assert!(format!("{e:#}").contains("positive"), "{e:#}");
    }
}
