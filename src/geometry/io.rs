//! Calibration files: ROS `camera_info` YAML (camera_calibration_parsers layout), OpenCV
//! FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix`, old and new key names) and JSON with the ROS
//! keys. All three are read through one tolerant interpretation of keys, so a file from any of
//! these tools loads; every error names the file, the key and (for YAML) the line.

use super::yaml::{self, Node, Value};
use super::{CameraModel, Distortion, Intrinsics};
use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::Path;

/// Calibration files are a few kilobytes; anything far larger is not one.
const MAX_FILE_BYTES: u64 = 4 << 20;
/// Largest image side accepted from a file.
const MAX_SIDE: u32 = 1 << 16;

/// Region of interest of the published image within the full sensor (sensor_msgs/CameraInfo).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub x_offset: u32,
    pub y_offset: u32,
    pub width: u32,
    pub height: u32,
    pub do_rectify: bool,
}

/// What the daemon publishes about a camera: the model plus ROS's rectification and projection.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub camera_name: String,
    pub model: CameraModel,
    /// Rotation from the camera frame to the rectified frame (identity for a monocular camera).
    pub rectification: [[f64; 3]; 3],
    /// Camera matrix of the rectified image, with the stereo baseline in the last column.
    pub projection: [[f64; 4]; 3],
    /// ROS binning; 0 and 1 both mean none.
    pub binning: (u32, u32),
    pub roi: Option<Roi>,
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `[k | 0]`.
pub(crate) fn projection_from(k: &Intrinsics) -> [[f64; 4]; 3] {
    let m = k.matrix();
    [
        [m[0][0], m[0][1], m[0][2], 0.0],
        [m[1][0], m[1][1], m[1][2], 0.0],
        [m[2][0], m[2][1], m[2][2], 0.0],
    ]
}

impl CameraInfo {
    /// A monocular camera: identity rectification, projection `[K | 0]`.
    pub fn new(camera_name: impl Into<String>, model: CameraModel) -> Self {
        Self {
            camera_name: camera_name.into(),
            rectification: IDENTITY,
            projection: projection_from(&model.intrinsics),
            model,
            binning: (0, 0),
            roi: None,
        }
    }

    /// Reads ROS camera_info YAML, OpenCV FileStorage YAML or JSON (detected from the content).
    pub fn load(path: &Path) -> Result<CameraInfo> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.len() > MAX_FILE_BYTES {
            return Err(Error::format(
                path,
                format!(
                    "{} bytes is too large for a calibration file (limit {MAX_FILE_BYTES})",
                    meta.len()
                ),
            ));
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses file content; `path` is only used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<CameraInfo> {
        let root = if text.trim_start().starts_with('{') {
            let v: serde_json::Value = serde_json::from_str(text).map_err(|e| {
                Error::format(path, format!("line {}: invalid JSON: {e}", e.line()))
            })?;
            from_json(&v)
        } else {
            yaml::parse(text)
                .map_err(|(line, msg)| Error::format(path, format!("line {line}: {msg}")))?
        };
        Reader { path, root: &root }.camera_info()
    }

    /// ROS camera_info YAML in the camera_calibration_parsers layout.
    pub fn to_ros_yaml(&self) -> String {
        let m = &self.model;
        let mut s = String::new();
        let _ = writeln!(s, "image_width: {}", m.width);
        let _ = writeln!(s, "image_height: {}", m.height);
        let _ = writeln!(s, "camera_name: {}", yaml_string(&self.camera_name));
        let k: Vec<f64> = m.intrinsics.matrix().iter().flatten().copied().collect();
        write_ros_matrix(&mut s, "camera_matrix", 3, 3, &k);
        let _ = writeln!(s, "distortion_model: {}", m.distortion.ros_name());
        let d = m.distortion.coefficients();
        write_ros_matrix(&mut s, "distortion_coefficients", 1, d.len(), &d);
        let r: Vec<f64> = self.rectification.iter().flatten().copied().collect();
        write_ros_matrix(&mut s, "rectification_matrix", 3, 3, &r);
        let p: Vec<f64> = self.projection.iter().flatten().copied().collect();
        write_ros_matrix(&mut s, "projection_matrix", 3, 4, &p);
        if self.binning.0 > 1 || self.binning.1 > 1 {
            let _ = writeln!(s, "binning_x: {}", self.binning.0);
            let _ = writeln!(s, "binning_y: {}", self.binning.1);
        }
        if let Some(r) = self.roi {
            let _ = writeln!(
                s,
                "roi:\n  x_offset: {}\n  y_offset: {}\n  height: {}\n  width: {}\n  do_rectify: {}",
                r.x_offset, r.y_offset, r.height, r.width, r.do_rectify
            );
        }
        s
    }

    pub fn save_ros_yaml(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.to_ros_yaml()).map_err(|e| Error::io(path, e))
    }

    /// OpenCV FileStorage YAML with the keys OpenCV's calibration sample writes.
    pub fn to_opencv_yaml(&self) -> String {
        let m = &self.model;
        let mut s = String::from("%YAML:1.0\n---\n");
        let _ = writeln!(s, "image_width: {}\nimage_height: {}", m.width, m.height);
        let _ = writeln!(s, "camera_name: {}", yaml_string(&self.camera_name));
        let _ = writeln!(s, "distortion_model: {}", m.distortion.ros_name());
        let k: Vec<f64> = m.intrinsics.matrix().iter().flatten().copied().collect();
        let d = m.distortion.coefficients();
        for (key, rows, cols, data) in [
            ("camera_matrix", 3, 3, k),
            ("distortion_coefficients", d.len(), 1, d.clone()),
        ] {
            let _ = writeln!(
                s,
                "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]",
                join(&data)
            );
        }
        s
    }

    /// JSON with the ROS keys and `{rows, cols, data}` matrices.
    pub fn to_json(&self) -> serde_json::Value {
        let m = &self.model;
        let mat = |rows: usize, cols: usize, data: Vec<f64>| serde_json::json!({ "rows": rows, "cols": cols, "data": data });
        let d = m.distortion.coefficients();
        let mut v = serde_json::json!({
            "image_width": m.width,
            "image_height": m.height,
            "camera_name": self.camera_name,
            "camera_matrix": mat(3, 3, m.intrinsics.matrix().iter().flatten().copied().collect()),
            "distortion_model": m.distortion.ros_name(),
            "distortion_coefficients": mat(1, d.len(), d),
            "rectification_matrix": mat(3, 3, self.rectification.iter().flatten().copied().collect()),
            "projection_matrix": mat(3, 4, self.projection.iter().flatten().copied().collect()),
            "binning_x": self.binning.0,
            "binning_y": self.binning.1,
        });
        if let Some(r) = self.roi {
            v["roi"] = serde_json::json!({
                "x_offset": r.x_offset, "y_offset": r.y_offset, "height": r.height,
                "width": r.width, "do_rectify": r.do_rectify,
            });
        }
        v
    }

    pub fn save_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(&self.to_json())
            .map_err(|e| Error::format(path, format!("cannot serialise: {e}")))?;
        std::fs::write(path, text + "\n").map_err(|e| Error::io(path, e))
    }

    /// A stable, nonzero 64-bit FNV-1a hash of the model (size, intrinsics, distortion model and
    /// coefficients), identical across runs and platforms; frames carry it so a consumer can tell
    /// which calibration rectified them.
    pub fn calibration_id(&self) -> u64 {
        let m = &self.model;
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u64::from(*b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        eat(&m.width.to_le_bytes());
        eat(&m.height.to_le_bytes());
        eat(m.distortion.ros_name().as_bytes());
        let k = m.intrinsics;
        let mut values = vec![k.fx, k.fy, k.cx, k.cy, k.skew];
        values.extend(m.distortion.coefficients());
        for v in values {
            // -0.0 and 0.0 are the same calibration.
            let v = if v == 0.0 { 0.0f64 } else { v };
            eat(&v.to_bits().to_le_bytes());
        }
        if h == 0 {
            1
        } else {
            h
        }
    }
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn write_ros_matrix(s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(
        s,
        "{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{}]",
        join(data)
    );
}

fn yaml_string(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./".contains(c))
        && !s.starts_with(['-', '.']);
    if plain {
        s.to_string()
    } else {
        format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
    }
}

fn from_json(v: &serde_json::Value) -> Node {
    let value = match v {
        serde_json::Value::Null => Value::Null,
        serde_json::Value::Bool(b) => Value::Scalar {
            text: b.to_string(),
            quoted: false,
        },
        serde_json::Value::Number(n) => Value::Scalar {
            text: n.to_string(),
            quoted: false,
        },
        serde_json::Value::String(s) => Value::Scalar {
            text: s.clone(),
            quoted: true,
        },
        serde_json::Value::Array(a) => Value::Seq(a.iter().map(from_json).collect()),
        serde_json::Value::Object(o) => {
            Value::Map(o.iter().map(|(k, v)| (k.clone(), from_json(v))).collect())
        }
    };
    Node {
        value,
        line: 0,
        tag: None,
    }
}

struct Reader<'a> {
    path: &'a Path,
    root: &'a Node,
}

impl Reader<'_> {
    fn err(&self, node: Option<&Node>, key: &str, msg: impl std::fmt::Display) -> Error {
        let at = match node {
            Some(n) if n.line > 0 => format!("line {}: ", n.line),
            _ => String::new(),
        };
        Error::format(self.path, format!("{at}key `{key}`: {msg}"))
    }

    /// The first of `keys` present (old and new spellings of the same field).
    fn find<'k>(&self, keys: &[&'k str]) -> Option<(&'k str, &Node)> {
        keys.iter()
            .find_map(|k| self.root.get(k).map(|n| (*k, n)))
            .filter(|(_, n)| n.value != Value::Null)
    }

    fn number(&self, node: &Node, key: &str) -> Result<f64> {
        match &node.value {
            Value::Scalar {
                text,
                quoted: false,
            } => match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(self.err(Some(node), key, format!("`{text}` is not a finite number"))),
            },
            other => Err(self.err(
                Some(node),
                key,
                format!("expected a number, found {}", kind(other)),
            )),
        }
    }

    fn unsigned(&self, node: &Node, key: &str, max: u32) -> Result<u32> {
        let v = self.number(node, key)?;
        if v < 0.0 || v.fract() != 0.0 || v > f64::from(max) {
            return Err(self.err(
                Some(node),
                key,
                format!("{v} is not an integer in 0..={max}"),
            ));
        }
        Ok(v as u32)
    }

    fn required_u32(&self, keys: &[&str], max: u32) -> Result<u32> {
        let (key, node) = self
            .find(keys)
            .ok_or_else(|| self.err(None, keys[0], "missing (the image size is required)"))?;
        let v = self.unsigned(node, key, max)?;
        if v == 0 {
            return Err(self.err(Some(node), key, "must be positive"));
        }
        Ok(v)
    }

    /// A `{rows, cols, data}` matrix (ROS, OpenCV and JSON all use this shape) or a flat list.
    /// Returns (rows, cols, data) after checking `data` has rows * cols numbers.
    fn matrix(&self, node: &Node, key: &str) -> Result<(usize, usize, Vec<f64>)> {
        let numbers = |n: &Node| -> Result<Vec<f64>> {
            match &n.value {
                Value::Seq(items) => items.iter().map(|i| self.number(i, key)).collect(),
                other => Err(self.err(
                    Some(n),
                    key,
                    format!("`data` must be a list, found {}", kind(other)),
                )),
            }
        };
        match &node.value {
            Value::Map(_) => {
                let get = |k: &str| {
                    node.get(k).ok_or_else(|| {
                        self.err(
                            Some(node),
                            key,
                            format!("matrix has no `{k}` (needs rows, cols, data)"),
                        )
                    })
                };
                let rows = self.unsigned(get("rows")?, key, 64)? as usize;
                let cols = self.unsigned(get("cols")?, key, 64)? as usize;
                if let Some(dt) = node.get("dt") {
                    if let Value::Scalar { text, .. } = &dt.value {
                        if !matches!(text.as_str(), "d" | "f") {
                            return Err(self.err(
                                Some(dt),
                                key,
                                format!("element type `{text}` is not d or f"),
                            ));
                        }
                    }
                }
                let data_node = get("data")?;
                let data = numbers(data_node)?;
                if data.len() != rows * cols {
                    return Err(self.err(
                        Some(data_node),
                        key,
                        format!("{rows}x{cols} matrix with {} values in `data`", data.len()),
                    ));
                }
                Ok((rows, cols, data))
            }
            Value::Seq(_) => {
                let data = numbers(node)?;
                Ok((1, data.len(), data))
            }
            other => Err(self.err(
                Some(node),
                key,
                format!("expected a matrix, found {}", kind(other)),
            )),
        }
    }

    fn fixed<const R: usize, const C: usize>(
        &self,
        keys: &[&str],
    ) -> Result<Option<[[f64; C]; R]>> {
        let Some((key, node)) = self.find(keys) else {
            return Ok(None);
        };
        let (rows, cols, data) = self.matrix(node, key)?;
        let flat_ok = rows == 1 && cols == R * C;
        if !((rows == R && cols == C) || flat_ok) {
            return Err(self.err(
                Some(node),
                key,
                format!("wrong matrix shape {rows}x{cols}, expected {R}x{C}"),
            ));
        }
        let mut m = [[0.0; C]; R];
        for (i, v) in data.into_iter().enumerate() {
            m[i / C][i % C] = v;
        }
        Ok(Some(m))
    }

    fn camera_info(&self) -> Result<CameraInfo> {
        if !matches!(self.root.value, Value::Map(_)) {
            return Err(Error::format(
                self.path,
                "not a calibration file: the top level is not a mapping of keys",
            ));
        }
        let width = self.required_u32(
            &["image_width", "image_Width", "imageWidth", "width"],
            MAX_SIDE,
        )?;
        let height = self.required_u32(
            &["image_height", "image_Height", "imageHeight", "height"],
            MAX_SIDE,
        )?;
        let camera_name = match self.find(&["camera_name", "cameraName"]) {
            Some((
                _,
                Node {
                    value: Value::Scalar { text, .. },
                    ..
                },
            )) => text.clone(),
            Some((key, node)) => return Err(self.err(Some(node), key, "must be a string")),
            None => "camera".to_string(),
        };
        let k_keys = [
            "camera_matrix",
            "Camera_Matrix",
            "cameraMatrix",
            "K",
            "M",
            "M1",
        ];
        let k = self.fixed::<3, 3>(&k_keys)?.ok_or_else(|| {
            self.err(
                None,
                "camera_matrix",
                "missing (also looked for Camera_Matrix, cameraMatrix, K, M)",
            )
        })?;
        let (kkey, knode) = self.find(&k_keys).expect("found above");
        let intrinsics = Intrinsics::from_matrix(&k).map_err(|e| self.err(Some(knode), kkey, e))?;

        let d_keys = [
            "distortion_coefficients",
            "Distortion_Coefficients",
            "distCoeffs",
            "distortion_coeffs",
            "D",
            "D1",
        ];
        let (coeffs, dnode) = match self.find(&d_keys) {
            Some((key, node)) => {
                let (rows, cols, data) = self.matrix(node, key)?;
                if rows != 1 && cols != 1 {
                    return Err(self.err(
                        Some(node),
                        key,
                        format!("wrong matrix shape {rows}x{cols}, expected 1xN or Nx1"),
                    ));
                }
                (data, Some((key, node)))
            }
            None => (Vec::new(), None),
        };
        let model_name = match self.find(&["distortion_model"]) {
            Some((
                _,
                Node {
                    value: Value::Scalar { text, .. },
                    ..
                },
            )) => text.clone(),
            Some((key, node)) => return Err(self.err(Some(node), key, "must be a string")),
            None => match coeffs.len() {
                // Without a name, OpenCV's coefficient count decides (4 = k1 k2 p1 p2).
                0 | 4 | 5 => "plumb_bob".to_string(),
                8 => "rational_polynomial".to_string(),
                n => {
                    let (key, node) = dnode.expect("nonzero count means the key exists");
                    return Err(self.err(
                        Some(node),
                        key,
                        format!("{n} coefficients (thin-prism / tilted models) are not supported; use 4, 5 or 8"),
                    ));
                }
            },
        };
        let distortion = Distortion::from_ros(&model_name, &coeffs).map_err(|e| {
            let (key, node) = dnode.unwrap_or(("distortion_model", self.root));
            self.err(Some(node), key, e)
        })?;
        let model = CameraModel {
            width,
            height,
            intrinsics,
            distortion,
        };
        let rectification = self
            .fixed::<3, 3>(&["rectification_matrix", "R", "R1"])?
            .unwrap_or(IDENTITY);
        let projection = self
            .fixed::<3, 4>(&["projection_matrix", "P", "P1"])?
            .unwrap_or_else(|| projection_from(&intrinsics));
        let bin = |key: &str| -> Result<u32> {
            match self.find(&[key]) {
                Some((k, n)) => self.unsigned(n, k, 64),
                None => Ok(0),
            }
        };
        let binning = (bin("binning_x")?, bin("binning_y")?);
        let roi = match self.find(&["roi"]) {
            None => None,
            Some((_, node)) => {
                let field = |k: &str| -> Result<u32> {
                    match node.get(k) {
                        Some(n) => self.unsigned(n, &format!("roi.{k}"), MAX_SIDE),
                        None => Ok(0),
                    }
                };
                let do_rectify = match node.get("do_rectify").map(|n| &n.value) {
                    None => false,
                    Some(Value::Scalar { text, .. })
                        if matches!(text.as_str(), "true" | "True" | "1") =>
                    {
                        true
                    }
                    Some(Value::Scalar { text, .. })
                        if matches!(text.as_str(), "false" | "False" | "0") =>
                    {
                        false
                    }
                    Some(_) => {
                        return Err(self.err(
                            node.get("do_rectify"),
                            "roi.do_rectify",
                            "must be true or false",
                        ))
                    }
                };
                let r = Roi {
                    x_offset: field("x_offset")?,
                    y_offset: field("y_offset")?,
                    width: field("width")?,
                    height: field("height")?,
                    do_rectify,
                };
                // ROS: an all-zero ROI means the full image.
                (r.width != 0
                    || r.height != 0
                    || r.x_offset != 0
                    || r.y_offset != 0
                    || r.do_rectify)
                    .then_some(r)
            }
        };
        Ok(CameraInfo {
            camera_name,
            model,
            rectification,
            projection,
            binning,
            roi,
        })
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "nothing",
        Value::Scalar { .. } => "a scalar",
        Value::Seq(_) => "a list",
        Value::Map(_) => "a mapping",
    }
}
