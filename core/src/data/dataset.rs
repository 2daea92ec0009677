//! Demonstration datasets on disk: one folder per dataset, a `manifest.toml` and one NumPy
//! `.npz` file per demo, readable with `numpy.load`. The format is documented in
//! `docs/demo-format.md`; [`ARRAYS`] is its table of arrays.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::data::fsio::{write_atomic, write_bytes_atomic};
use crate::data::npy::{NpyArray, NpyData, NpzReader, write_npz};
use crate::env::camera::CameraIntrinsics;
use crate::error::{Error, Result};

pub const MANIFEST_FILE: &str = "manifest.toml";
pub const DATASET_FORMAT: &str = "kisgmm-demos";
pub const DATASET_VERSION: u32 = 1;
/// Shortest demo accepted, in control steps.
pub const MIN_DEMO_STEPS: usize = 10;
/// How far a time step may stray from 1 / control_hz, relatively.
const RATE_TOLERANCE: f64 = 0.05;

/// One array of a demo file: its name in the `.npz`, dtype, shape, frame and units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArraySpec {
    pub dtype: String,
    pub shape: String,
    pub frame: String,
    pub units: String,
    pub required: bool,
    pub description: String,
}

/// (name, dtype, shape, frame, units, required, description) of every array in a demo.
pub const ARRAYS: &[(&str, &str, &str, &str, &str, bool, &str)] = &[
    (
        "t_secs",
        "float64",
        "[n]",
        "-",
        "s",
        true,
        "time of each control step, from 0",
    ),
    (
        "ee_pos_in_world",
        "float64",
        "[n,3]",
        "world",
        "m",
        true,
        "end-effector (grasp point) position",
    ),
    (
        "ee_quat_in_world",
        "float64",
        "[n,4]",
        "world",
        "unit quaternion (x, y, z, w)",
        true,
        "end-effector orientation",
    ),
    (
        "gripper_width_m",
        "float64",
        "[n]",
        "-",
        "m",
        true,
        "opening between the fingers",
    ),
    (
        "joint_pos_rad",
        "float64",
        "[n,J]",
        "joint",
        "rad",
        true,
        "arm joint positions (J = 0 for a point-mass demo)",
    ),
    (
        "ref_point_in_world",
        "float64",
        "[3]",
        "world",
        "m",
        true,
        "the skill's reference point x* in this demo",
    ),
    (
        "rgb",
        "uint8",
        "[n,h,w,3]",
        "wrist camera image",
        "0-255 sRGB",
        false,
        "wrist camera colour image",
    ),
    (
        "depth_m",
        "float32",
        "[n,h,w]",
        "wrist camera image",
        "m along the optical axis",
        false,
        "wrist camera depth image",
    ),
    (
        "world_from_camera",
        "float64",
        "[n,4,4]",
        "world from wrist camera",
        "m",
        false,
        "wrist camera pose (x right, y down, z forward)",
    ),
];

/// What every demo of a dataset shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetInfo {
    pub skill: String,
    pub scene: String,
    pub control_hz: f64,
    /// The robot the demos were recorded with ("panda", or "point-mass" for synthetic ones).
    pub robot: String,
    /// Wrist camera intrinsics; present exactly when the demos carry images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraIntrinsics>,
}

#[derive(Clone, Debug, Serialize)]
struct Manifest {
    format: String,
    version: u32,
    #[serde(flatten)]
    info: DatasetInfo,
    demos: Vec<String>,
    /// For demos recorded from seeded sim episodes: the episode seed recording continues
    /// from, so that appending never repeats an episode. Absent for teleop datasets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    next_episode_seed: Option<u64>,
    /// The reference point an operator marked for the dataset (fitting uses it in place of
    /// each demo's `ref_point_in_world`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    marked_ref_point: Option<MarkedRefPoint>,
    /// Where each teleoperated demo was recorded (its scene's episode seed and desk pose),
    /// by file name; demos recorded otherwise have no entry.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    origins: BTreeMap<String, DemoOrigin>,
    arrays: BTreeMap<String, ArraySpec>,
}

/// The manifest as its file is read: flat, so a parse error's span names the key at fault
/// (serde loses the spans of flattened fields).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    format: String,
    version: u32,
    skill: String,
    scene: String,
    control_hz: f64,
    robot: String,
    #[serde(default)]
    camera: Option<CameraIntrinsics>,
    demos: Vec<String>,
    #[serde(default)]
    next_episode_seed: Option<u64>,
    #[serde(default)]
    marked_ref_point: Option<MarkedRefPoint>,
    #[serde(default)]
    origins: BTreeMap<String, DemoOrigin>,
    arrays: BTreeMap<String, ArraySpec>,
}

impl From<ManifestFile> for Manifest {
    fn from(f: ManifestFile) -> Manifest {
        Manifest {
            format: f.format,
            version: f.version,
            info: DatasetInfo {
                skill: f.skill,
                scene: f.scene,
                control_hz: f.control_hz,
                robot: f.robot,
                camera: f.camera,
            },
            demos: f.demos,
            next_episode_seed: f.next_episode_seed,
            marked_ref_point: f.marked_ref_point,
            origins: f.origins,
            arrays: f.arrays,
        }
    }
}

/// A reference point an operator marked by clicking a pixel of a camera image: the depth under
/// it, the camera's intrinsics and its pose give the point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkedRefPoint {
    pub pos_in_world: [f64; 3],
    /// The camera clicked (`wrist`, `static`).
    pub camera: String,
    /// The pixel clicked (u right, v down; pixel centres at integers).
    pub pixel: [f64; 2],
}

/// Where a demo recorded by an operator was recorded: the scene's episode seed (which places
/// the objects and the hand's start) and where the desk stood, so that the episode can be set
/// up again to replay or to record more alike.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoOrigin {
    /// How the operator made the demo.
    pub input: OperatorInput,
    /// The episode seed the scene was reset with (None on the robot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_seed: Option<u64>,
    /// The desk's offset in the world's x and y (m).
    #[serde(default)]
    pub desk_offset_m: [f64; 2],
    /// The desk's turn about the vertical (rad).
    #[serde(default)]
    pub desk_yaw_rad: f64,
}

/// How an operator made a demo.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OperatorInput {
    /// Keyboard or gamepad teleop in a front-end.
    Teleop,
    /// The robot moved by hand in its guiding mode.
    HandGuided,
}

impl DemoOrigin {
    /// The field at fault and why, where the desk's pose is not one a scene was set up with.
    fn problem(&self) -> Option<(&'static str, String)> {
        if !self.desk_offset_m.iter().all(|v| v.is_finite()) {
            return Some(("desk_offset_m", format!("{:?} is not finite", self.desk_offset_m)));
        }
        let max = crate::env::MAX_DESK_YAW_RAD;
        (!(self.desk_yaw_rad.is_finite() && self.desk_yaw_rad.abs() <= max)).then(|| {
            (
                "desk_yaw_rad",
                format!("{} is not a turn within +-{max:.3} rad", self.desk_yaw_rad),
            )
        })
    }
}

/// A demo moved out of a dataset into its `.trash/` folder, which [`DatasetWriter::restore`]
/// puts back where it was.
#[derive(Clone, Debug, PartialEq)]
pub struct TrashedDemo {
    pub name: String,
    /// Its place in the manifest's list.
    pub index: usize,
    pub trash_path: PathBuf,
    /// Its origin in the manifest, put back with it.
    pub origin: Option<DemoOrigin>,
}

fn array_specs() -> BTreeMap<String, ArraySpec> {
    ARRAYS
        .iter()
        .map(|&(name, dtype, shape, frame, units, required, description)| {
            (
                name.to_string(),
                ArraySpec {
                    dtype: dtype.into(),
                    shape: shape.into(),
                    frame: frame.into(),
                    units: units.into(),
                    required,
                    description: description.into(),
                },
            )
        })
        .collect()
}

/// Wrist camera frames of a demo, one per control step.
#[derive(Clone, Debug, PartialEq)]
pub struct WristFrames {
    pub height: usize,
    pub width: usize,
    /// n x h x w x 3.
    pub rgb: Vec<u8>,
    /// n x h x w, metres along the optical axis.
    pub depth_m: Vec<f32>,
    /// Row-major 4x4 pose of the camera in the world, per step.
    pub world_from_camera: Vec<[f64; 16]>,
}

/// One demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    pub t_secs: Vec<f64>,
    pub ee_pos_in_world: Vec<[f64; 3]>,
    /// (x, y, z, w).
    pub ee_quat_in_world: Vec<[f64; 4]>,
    pub gripper_width_m: Vec<f64>,
    pub n_joints: usize,
    /// n x n_joints.
    pub joint_pos_rad: Vec<f64>,
    pub ref_point_in_world: [f64; 3],
    pub wrist: Option<WristFrames>,
}

impl Demo {
    pub fn len(&self) -> usize {
        self.t_secs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_secs.is_empty()
    }

    fn to_arrays(&self) -> Vec<(&'static str, NpyArray)> {
        let n = self.len();
        let mut out = vec![
            ("t_secs", NpyArray::new(vec![n], NpyData::F64(self.t_secs.clone()))),
            (
                "ee_pos_in_world",
                NpyArray::new(
                    vec![n, 3],
                    NpyData::F64(self.ee_pos_in_world.iter().flatten().copied().collect()),
                ),
            ),
            (
                "ee_quat_in_world",
                NpyArray::new(
                    vec![n, 4],
                    NpyData::F64(self.ee_quat_in_world.iter().flatten().copied().collect()),
                ),
            ),
            (
                "gripper_width_m",
                NpyArray::new(vec![n], NpyData::F64(self.gripper_width_m.clone())),
            ),
            (
                "joint_pos_rad",
                NpyArray::new(vec![n, self.n_joints], NpyData::F64(self.joint_pos_rad.clone())),
            ),
            (
                "ref_point_in_world",
                NpyArray::new(vec![3], NpyData::F64(self.ref_point_in_world.to_vec())),
            ),
        ];
        if let Some(w) = &self.wrist {
            out.push((
                "rgb",
                NpyArray::new(vec![n, w.height, w.width, 3], NpyData::U8(w.rgb.clone())),
            ));
            out.push((
                "depth_m",
                NpyArray::new(vec![n, w.height, w.width], NpyData::F32(w.depth_m.clone())),
            ));
            out.push((
                "world_from_camera",
                NpyArray::new(
                    vec![n, 4, 4],
                    NpyData::F64(w.world_from_camera.iter().flatten().copied().collect()),
                ),
            ));
        }
        out
    }

    /// Checks the demo against the dataset's shared facts. `path` names it in errors.
    pub fn validate(&self, info: &DatasetInfo, path: &Path) -> Result<()> {
        let n = self.len();
        let bad = |field: &str, problem: String| Err(Error::invalid(path, field, problem));
        if n < MIN_DEMO_STEPS {
            return bad(
                "t_secs",
                format!("demo has {n} steps, at least {MIN_DEMO_STEPS} are needed"),
            );
        }
        for (field, len) in [
            ("ee_pos_in_world", self.ee_pos_in_world.len()),
            ("ee_quat_in_world", self.ee_quat_in_world.len()),
            ("gripper_width_m", self.gripper_width_m.len()),
        ] {
            if len != n {
                return bad(field, format!("{len} rows, but t_secs has {n}"));
            }
        }
        if self.joint_pos_rad.len() != n * self.n_joints {
            return bad(
                "joint_pos_rad",
                format!(
                    "{} values, expected {n} steps x {} joints",
                    self.joint_pos_rad.len(),
                    self.n_joints
                ),
            );
        }
        let finite: [(&str, Box<dyn Iterator<Item = f64> + '_>); 6] = [
            ("t_secs", Box::new(self.t_secs.iter().copied())),
            (
                "ee_pos_in_world",
                Box::new(self.ee_pos_in_world.iter().flatten().copied()),
            ),
            (
                "ee_quat_in_world",
                Box::new(self.ee_quat_in_world.iter().flatten().copied()),
            ),
            ("gripper_width_m", Box::new(self.gripper_width_m.iter().copied())),
            ("joint_pos_rad", Box::new(self.joint_pos_rad.iter().copied())),
            ("ref_point_in_world", Box::new(self.ref_point_in_world.iter().copied())),
        ];
        for (field, mut values) in finite {
            if let Some(i) = values.position(|v| !v.is_finite()) {
                return bad(field, format!("value {i} is not finite"));
            }
        }
        if self.t_secs[0].abs() > 1e-9 {
            return bad("t_secs", format!("must start at 0, starts at {}", self.t_secs[0]));
        }
        let dt = 1.0 / info.control_hz;
        for (i, w) in self.t_secs.windows(2).enumerate() {
            let step = w[1] - w[0];
            if (step - dt).abs() > RATE_TOLERANCE * dt {
                return bad(
                    "t_secs",
                    format!(
                        "step {i} lasts {step:.5} s, but the dataset's control rate of {} Hz means {dt:.5} s",
                        info.control_hz
                    ),
                );
            }
        }
        for (i, q) in self.ee_quat_in_world.iter().enumerate() {
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return bad(
                    "ee_quat_in_world",
                    format!("row {i} has norm {norm:.4}, not a unit quaternion"),
                );
            }
        }
        match (&self.wrist, &info.camera) {
            (None, None) => {}
            (Some(_), None) => {
                return bad("rgb", "demo has wrist images but the dataset declares no camera".into());
            }
            (None, Some(_)) => {
                return bad(
                    "rgb",
                    "missing: the dataset declares a wrist camera, so every demo needs images".into(),
                );
            }
            (Some(w), Some(cam)) => {
                if (w.width, w.height) != (cam.width as usize, cam.height as usize) {
                    return bad(
                        "rgb",
                        format!(
                            "images are {}x{}, the dataset's camera is {}x{}",
                            w.width, w.height, cam.width, cam.height
                        ),
                    );
                }
                let px = n * w.height * w.width;
                if w.rgb.len() != px * 3 {
                    return bad("rgb", format!("{} values, expected {}", w.rgb.len(), px * 3));
                }
                if w.depth_m.len() != px {
                    return bad("depth_m", format!("{} values, expected {px}", w.depth_m.len()));
                }
                if let Some(i) = w.depth_m.iter().position(|d| !d.is_finite() || *d < 0.0) {
                    return bad(
                        "depth_m",
                        format!("value {i} is {}, depth must be finite and >= 0", w.depth_m[i]),
                    );
                }
                if w.world_from_camera.len() != n {
                    return bad(
                        "world_from_camera",
                        format!("{} poses for {n} steps", w.world_from_camera.len()),
                    );
                }
                for (i, m) in w.world_from_camera.iter().enumerate() {
                    if let Some(problem) = rigid_transform_problem(m) {
                        return bad("world_from_camera", format!("pose {i}: {problem}"));
                    }
                }
            }
        }
        Ok(())
    }
}

/// Why a row-major 4x4 matrix is not a rigid transform, if it is not.
fn rigid_transform_problem(m: &[f64; 16]) -> Option<String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Some("not finite".into());
    }
    if (m[12], m[13], m[14], m[15]) != (0.0, 0.0, 0.0, 1.0) {
        return Some("last row is not (0, 0, 0, 1)".into());
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[k * 4 + i] * m[k * 4 + j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-4 {
                return Some("rotation part is not orthonormal".into());
            }
        }
    }
    None
}

/// A loaded, validated dataset.
#[derive(Clone, Debug)]
pub struct DemoDataset {
    pub dir: PathBuf,
    pub info: DatasetInfo,
    pub demos: Vec<Demo>,
    /// The file each demo came from.
    pub files: Vec<PathBuf>,
    /// The reference point an operator marked, if any.
    pub marked_ref_point: Option<MarkedRefPoint>,
    /// Where each operator's demo was recorded, by index into `demos` (None: not recorded).
    pub origins: Vec<Option<DemoOrigin>>,
}

impl DemoDataset {
    /// Loads and validates every demo of the dataset in `dir`.
    pub fn load(dir: &Path) -> Result<Self> {
        let manifest = read_manifest(dir)?;
        let mut demos = Vec::with_capacity(manifest.demos.len());
        let mut files = Vec::with_capacity(manifest.demos.len());
        for name in &manifest.demos {
            let path = dir.join(name);
            let demo = read_demo(&path, &manifest.info)?;
            demos.push(demo);
            files.push(path);
        }
        let origins = manifest
            .demos
            .iter()
            .map(|n| manifest.origins.get(n).cloned())
            .collect();
        Ok(DemoDataset {
            dir: dir.to_path_buf(),
            info: manifest.info,
            demos,
            files,
            marked_ref_point: manifest.marked_ref_point,
            origins,
        })
    }
}

impl DemoDataset {
    /// The demos as fitting sees them: anchored at the operator's marked point where there is
    /// one, else at each demo's own reference point.
    pub fn demos_for_fitting(&self) -> Vec<Demo> {
        let mut demos = self.demos.clone();
        if let Some(m) = &self.marked_ref_point {
            for d in &mut demos {
                d.ref_point_in_world = m.pos_in_world;
            }
        }
        demos
    }
}

/// What a dataset's manifest says, without reading its demos.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSummary {
    pub info: DatasetInfo,
    /// Demos listed.
    pub demos: usize,
    /// The episode seed a seeded recorder continues from, where recorded.
    pub next_episode_seed: Option<u64>,
    pub marked_ref_point: Option<MarkedRefPoint>,
    /// The demo files listed, in order.
    pub files: Vec<String>,
    /// Where each operator's demo was recorded, by file name.
    pub origins: BTreeMap<String, DemoOrigin>,
}

impl DemoDataset {
    /// The manifest of the dataset in `dir` (None where there is none yet), its demos unread.
    pub fn summary(dir: &Path) -> Result<Option<DatasetSummary>> {
        if !dir.join(MANIFEST_FILE).exists() {
            return Ok(None);
        }
        let m = read_manifest(dir)?;
        Ok(Some(DatasetSummary {
            demos: m.demos.len(),
            next_episode_seed: m.next_episode_seed,
            marked_ref_point: m.marked_ref_point,
            files: m.demos,
            origins: m.origins,
            info: m.info,
        }))
    }
}

fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST_FILE);
    let text = fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let manifest: Manifest = toml::from_str::<ManifestFile>(&text)
        .map_err(|e| Error::invalid(&path, crate::data::toml_error_key(&text, &e), e.message()))?
        .into();
    if manifest.format != DATASET_FORMAT {
        return Err(Error::invalid(
            &path,
            "format",
            format!("`{}`, expected `{DATASET_FORMAT}`", manifest.format),
        ));
    }
    if manifest.version == 0 || manifest.version > DATASET_VERSION {
        return Err(Error::invalid(
            &path,
            "version",
            format!(
                "version {} is not supported (this kisgmm reads version {DATASET_VERSION})",
                manifest.version
            ),
        ));
    }
    if !(manifest.info.control_hz.is_finite() && manifest.info.control_hz > 0.0) {
        return Err(Error::invalid(
            &path,
            "control_hz",
            format!("{} is not a positive rate", manifest.info.control_hz),
        ));
    }
    if let Some(cam) = &manifest.info.camera {
        cam.validate()
            .map_err(|e| Error::invalid(&path, "camera", e.to_string()))?;
    }
    for (name, spec) in array_specs() {
        match manifest.arrays.get(&name) {
            Some(s) if s.units != spec.units || s.dtype != spec.dtype || s.frame != spec.frame => {
                return Err(Error::invalid(
                    &path,
                    format!("arrays.{name}"),
                    format!(
                        "declares {} in {} ({}), this format stores {} in {} ({})",
                        s.dtype, s.units, s.frame, spec.dtype, spec.units, spec.frame
                    ),
                ));
            }
            None if spec.required => {
                return Err(Error::invalid(
                    &path,
                    format!("arrays.{name}"),
                    "missing from the manifest",
                ));
            }
            _ => {}
        }
    }
    let mut seen = std::collections::HashSet::new();
    for name in &manifest.demos {
        if name.contains('/') || name.contains('\\') || name.starts_with('.') {
            return Err(Error::invalid(
                &path,
                "demos",
                format!("`{name}` is not a file name in the dataset folder"),
            ));
        }
        if !seen.insert(name) {
            return Err(Error::invalid(
                &path,
                "demos",
                format!("`{name}` is listed twice (each demo is one entry)"),
            ));
        }
    }
    for (name, o) in &manifest.origins {
        let key = format!("origins.\"{name}\"");
        if !seen.contains(name) {
            return Err(Error::invalid(&path, key, "names a demo the manifest does not list"));
        }
        if let Some((field, problem)) = o.problem() {
            return Err(Error::invalid(&path, format!("{key}.{field}"), problem));
        }
    }
    Ok(manifest)
}

/// The array `name` of the extents `shape` (None: any), checked on its header before its data
/// is inflated; None where the file has no such array.
fn take(npz: &mut NpzReader<fs::File>, path: &Path, name: &str, shape: &[Option<usize>]) -> Result<Option<NpyArray>> {
    npz.array(name, shape).map_err(|p| Error::invalid(path, name, p))
}

fn require(npz: &mut NpzReader<fs::File>, path: &Path, name: &str, shape: &[Option<usize>]) -> Result<NpyArray> {
    take(npz, path, name, shape)?.ok_or_else(|| Error::invalid(path, name, "missing from the demo file"))
}

/// The most samples one demo may hold (about nine hours at 30 Hz): a longer `t_secs` is a
/// corrupt or hostile file, refused before the other arrays are inflated to its length.
pub const MAX_DEMO_SAMPLES: usize = 1_000_000;

fn f64s(a: NpyArray, path: &Path, name: &str, shape: &[Option<usize>]) -> Result<(Vec<usize>, Vec<f64>)> {
    check_shape(&a, path, name, shape)?;
    match a.data {
        NpyData::F64(v) => Ok((a.shape, v)),
        d => Err(Error::invalid(
            path,
            name,
            format!("dtype is {}, expected float64", d.dtype().name()),
        )),
    }
}

/// `shape` holds the expected extent per axis, None where any extent goes.
fn check_shape(a: &NpyArray, path: &Path, name: &str, shape: &[Option<usize>]) -> Result<()> {
    crate::data::npy::check_extents(&a.shape, shape).map_err(|p| Error::invalid(path, name, p))
}

fn read_demo(path: &Path, info: &DatasetInfo) -> Result<Demo> {
    let file = fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut npz = NpzReader::new(file).map_err(|p| Error::invalid(path, "file", p))?;
    // The demo's length, from t_secs's header alone: every other array is checked against
    // it before it is inflated.
    if let Some(h) = npz.header("t_secs").map_err(|p| Error::invalid(path, "t_secs", p))? {
        if h.shape.first().is_some_and(|&n| n > MAX_DEMO_SAMPLES) {
            return Err(Error::invalid(
                path,
                "t_secs",
                format!("{} samples, above the limit of {MAX_DEMO_SAMPLES}", h.shape[0]),
            ));
        }
    }
    let (_, t_secs) = f64s(require(&mut npz, path, "t_secs", &[None])?, path, "t_secs", &[None])?;
    let n = Some(t_secs.len());
    let mut array = |name: &str, shape: &[Option<usize>]| -> Result<(Vec<usize>, Vec<f64>)> {
        f64s(require(&mut npz, path, name, shape)?, path, name, shape)
    };
    let (_, pos) = array("ee_pos_in_world", &[n, Some(3)])?;
    let (_, quat) = array("ee_quat_in_world", &[n, Some(4)])?;
    let (_, gripper) = array("gripper_width_m", &[n])?;
    let (jshape, joints) = array("joint_pos_rad", &[n, None])?;
    if jshape[1] > 64 {
        return Err(Error::invalid(
            path,
            "joint_pos_rad",
            format!("{} joints, at most 64", jshape[1]),
        ));
    }
    let (_, refp) = array("ref_point_in_world", &[Some(3)])?;
    // The images' size is the dataset's camera's where the manifest has one, so a wrong rgb
    // shape is blamed on rgb, not on the depth that then disagrees with it.
    let (cam_h, cam_w) = info
        .camera
        .map_or((None, None), |c| (Some(c.height as usize), Some(c.width as usize)));
    let rgb = take(&mut npz, path, "rgb", &[n, cam_h, cam_w, Some(3)])?;
    let (h, w) = rgb
        .as_ref()
        .map_or((cam_h, cam_w), |a| (Some(a.shape[1]), Some(a.shape[2])));
    let depth = take(&mut npz, path, "depth_m", &[n, h, w])?;
    let poses = take(&mut npz, path, "world_from_camera", &[n, Some(4), Some(4)])?;
    let wrist = match (rgb, depth, poses) {
        (None, None, None) => None,
        (Some(rgb), Some(depth), Some(poses)) => {
            let (h, w) = (rgb.shape[1], rgb.shape[2]);
            let rgb = match rgb.data {
                NpyData::U8(v) => v,
                d => {
                    return Err(Error::invalid(
                        path,
                        "rgb",
                        format!("dtype is {}, expected uint8", d.dtype().name()),
                    ));
                }
            };
            let depth_m = match depth.data {
                NpyData::F32(v) => v,
                d => {
                    return Err(Error::invalid(
                        path,
                        "depth_m",
                        format!("dtype is {}, expected float32", d.dtype().name()),
                    ));
                }
            };
            let (_, poses) = f64s(poses, path, "world_from_camera", &[n, Some(4), Some(4)])?;
            Some(WristFrames {
                height: h,
                width: w,
                rgb,
                depth_m,
                world_from_camera: poses
                    .chunks_exact(16)
                    .map(|c| c.try_into().unwrap_or([0.0; 16]))
                    .collect(),
            })
        }
        (rgb, depth, _) => {
            let missing = if rgb.is_none() {
                "rgb"
            } else if depth.is_none() {
                "depth_m"
            } else {
                "world_from_camera"
            };
            return Err(Error::invalid(
                path,
                missing,
                "missing: rgb, depth_m and world_from_camera come together",
            ));
        }
    };
    let demo = Demo {
        ee_pos_in_world: pos.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        ee_quat_in_world: quat.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
        gripper_width_m: gripper,
        n_joints: jshape[1],
        joint_pos_rad: joints,
        ref_point_in_world: [refp[0], refp[1], refp[2]],
        wrist,
        t_secs,
    };
    demo.validate(info, path)?;
    Ok(demo)
}

/// Appends demos to a dataset folder, creating it if needed. Each demo file is written to a
/// temporary file and renamed into place, then the manifest likewise, so a crash leaves the
/// demos already there intact.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
}

impl DatasetWriter {
    /// Opens the dataset in `dir` for appending, or creates it. An existing dataset must
    /// agree with `info` (skill, scene, control rate, robot, camera).
    pub fn open_or_create(dir: &Path, info: DatasetInfo) -> Result<Self> {
        if !(info.control_hz.is_finite() && info.control_hz > 0.0) {
            return Err(Error::arg(
                "control_hz",
                format!("{} is not a positive rate", info.control_hz),
            ));
        }
        if let Some(cam) = &info.camera {
            cam.validate()?;
        }
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let manifest_path = dir.join(MANIFEST_FILE);
        let manifest = if manifest_path.exists() {
            let m = read_manifest(dir)?;
            let mismatch = |field: &str, have: String, want: String| {
                Err(Error::invalid(
                    &manifest_path,
                    field,
                    format!("the dataset has {have}, the new demos have {want}"),
                ))
            };
            if m.info.skill != info.skill {
                return mismatch("skill", m.info.skill, info.skill);
            }
            if m.info.scene != info.scene {
                return mismatch("scene", m.info.scene, info.scene);
            }
            if m.info.robot != info.robot {
                return mismatch("robot", m.info.robot, info.robot);
            }
            if m.info.control_hz != info.control_hz {
                return mismatch(
                    "control_hz",
                    format!("{} Hz", m.info.control_hz),
                    format!("{} Hz", info.control_hz),
                );
            }
            if m.info.camera != info.camera {
                return mismatch("camera", format!("{:?}", m.info.camera), format!("{:?}", info.camera));
            }
            m
        } else {
            Manifest {
                format: DATASET_FORMAT.into(),
                version: DATASET_VERSION,
                info,
                demos: Vec::new(),
                next_episode_seed: None,
                marked_ref_point: None,
                origins: BTreeMap::new(),
                arrays: array_specs(),
            }
        };
        Ok(DatasetWriter {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    pub fn info(&self) -> &DatasetInfo {
        &self.manifest.info
    }

    pub fn len(&self) -> usize {
        self.manifest.demos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.manifest.demos.is_empty()
    }

    /// The episode seed a seeded recorder continues from (one past the last recorded
    /// episode's), if the demos were recorded with [`DatasetWriter::append_episode`].
    pub fn next_episode_seed(&self) -> Option<u64> {
        self.manifest.next_episode_seed
    }

    /// Opens an existing dataset to edit it (trash or restore demos, mark its reference point).
    pub fn open_existing(dir: &Path) -> Result<Self> {
        Ok(DatasetWriter {
            dir: dir.to_path_buf(),
            manifest: read_manifest(dir)?,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn marked_ref_point(&self) -> Option<&MarkedRefPoint> {
        self.manifest.marked_ref_point.as_ref()
    }

    /// Records (or with None forgets) the operator's reference point, in the manifest.
    pub fn set_marked_ref_point(&mut self, point: Option<MarkedRefPoint>) -> Result<()> {
        if let Some(p) = &point {
            if !p.pos_in_world.iter().chain(&p.pixel).all(|v| v.is_finite()) {
                return Err(Error::arg("marked reference point", format!("{p:?} is not finite")));
            }
        }
        self.manifest.marked_ref_point = point;
        self.write_manifest()
    }

    /// Moves demo `name` into the dataset's `.trash/` folder and out of the manifest.
    pub fn trash(&mut self, name: &str) -> Result<TrashedDemo> {
        let index = self
            .manifest
            .demos
            .iter()
            .position(|d| d == name)
            .ok_or_else(|| Error::invalid(&self.dir.join(MANIFEST_FILE), "demos", format!("lists no {name}")))?;
        let trash = self.dir.join(".trash");
        fs::create_dir_all(&trash).map_err(|e| Error::io(&trash, e))?;
        let from = self.dir.join(name);
        let to = trash.join(name);
        fs::rename(&from, &to).map_err(|e| Error::io(&from, e))?;
        self.manifest.demos.remove(index);
        let origin = self.manifest.origins.remove(name);
        if let Err(e) = self.write_manifest() {
            // Put the file back so the dataset stays as its manifest says.
            self.manifest.demos.insert(index, name.to_string());
            if let Some(o) = &origin {
                self.manifest.origins.insert(name.to_string(), o.clone());
            }
            fs::rename(&to, &from).map_err(|e| Error::io(&to, e))?;
            return Err(e);
        }
        Ok(TrashedDemo {
            name: name.to_string(),
            index,
            trash_path: to,
            origin,
        })
    }

    /// Puts a trashed demo back where it was.
    pub fn restore(&mut self, t: &TrashedDemo) -> Result<()> {
        let to = self.dir.join(&t.name);
        if to.exists() {
            return Err(Error::invalid(&to, "(file)", "a demo of this name is back already"));
        }
        fs::rename(&t.trash_path, &to).map_err(|e| Error::io(&t.trash_path, e))?;
        let index = t.index.min(self.manifest.demos.len());
        self.manifest.demos.insert(index, t.name.clone());
        if let Some(o) = &t.origin {
            self.manifest.origins.insert(t.name.clone(), o.clone());
        }
        self.write_manifest()
    }

    fn write_manifest(&self) -> Result<()> {
        let text = toml::to_string_pretty(&self.manifest)
            .map_err(|e| Error::Numerical(format!("cannot serialise the manifest: {e}")))?;
        write_bytes_atomic(&self.dir.join(MANIFEST_FILE), text.as_bytes())
    }

    /// Validates and appends one demo; returns the file it was written to.
    pub fn append(&mut self, demo: &Demo) -> Result<PathBuf> {
        self.write_demo(demo, None, None)
    }

    /// Like [`DatasetWriter::append`], for an operator's demo: the manifest records where it
    /// was recorded, in the same write as the demo's entry.
    pub fn append_with_origin(&mut self, demo: &Demo, origin: DemoOrigin) -> Result<PathBuf> {
        if let Some((field, problem)) = origin.problem() {
            let what = if field == "desk_offset_m" {
                "origin.desk_offset_m"
            } else {
                "origin.desk_yaw_rad"
            };
            return Err(Error::arg(what, problem));
        }
        self.write_demo(demo, None, Some(origin))
    }

    /// Like [`DatasetWriter::append`], for a demo recorded in the sim episode of
    /// `episode_seed`: the manifest then records `episode_seed + 1` as the seed to go on
    /// from, in the same write as the demo's entry.
    pub fn append_episode(&mut self, demo: &Demo, episode_seed: u64) -> Result<PathBuf> {
        self.write_demo(demo, Some(episode_seed), None)
    }

    fn write_demo(&mut self, demo: &Demo, episode_seed: Option<u64>, origin: Option<DemoOrigin>) -> Result<PathBuf> {
        let index = self.next_index()?;
        let name = format!("demo_{index:04}.npz");
        let path = self.dir.join(&name);
        demo.validate(&self.manifest.info, &path)?;
        let arrays = demo.to_arrays();
        let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (*n, a)).collect();
        write_atomic(&path, |w| write_npz(w, &refs))?;
        if let Some(o) = origin {
            self.manifest.origins.insert(name.clone(), o);
        }
        self.manifest.demos.push(name);
        if let Some(seed) = episode_seed {
            let next = seed.saturating_add(1);
            self.manifest.next_episode_seed = Some(self.manifest.next_episode_seed.map_or(next, |n| n.max(next)));
        }
        self.write_manifest()?;
        Ok(path)
    }

    /// One past the highest demo number listed or present, so that no file is overwritten,
    /// not even one a crash left out of the manifest.
    fn next_index(&self) -> Result<usize> {
        let number = |name: &str| -> Option<usize> { name.strip_prefix("demo_")?.strip_suffix(".npz")?.parse().ok() };
        let mut next = self
            .manifest
            .demos
            .iter()
            .filter_map(|n| number(n))
            .map(|i| i + 1)
            .max()
            .unwrap_or(0);
        for entry in fs::read_dir(&self.dir).map_err(|e| Error::io(&self.dir, e))? {
            let entry = entry.map_err(|e| Error::io(&self.dir, e))?;
            if let Some(i) = entry.file_name().to_str().and_then(number) {
                next = next.max(i + 1);
            }
        }
        Ok(next)
    }
}
