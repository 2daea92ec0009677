//! The environment contract: what a simulated scene and the real robot both offer a skill.
//! Control is by end-effector velocity plus a gripper command at a fixed control rate; the
//! reward is sparse. A real target scene has no ground truth, so the reference point is an
//! `Option`.
use serde::{Deserialize, Serialize};

use crate::env::camera::CameraIntrinsics;
use crate::error::{Error, Result};

/// What the gripper should do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GripperCommand {
    Open,
    Close,
}

/// One control step's command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    /// Commanded TCP velocity, m/s.
    pub ee_vel_in_world: [f64; 3],
    pub gripper: GripperCommand,
}

impl Action {
    pub fn velocity(ee_vel_in_world: [f64; 3]) -> Self {
        Action {
            ee_vel_in_world,
            gripper: GripperCommand::Open,
        }
    }

    /// Refuses non-finite commands (an error, never a panic).
    pub fn validate(&self) -> Result<()> {
        if self.ee_vel_in_world.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(Error::arg(
                "action",
                format!("ee_vel_in_world {:?} is not finite", self.ee_vel_in_world),
            ))
        }
    }
}

/// One rendered camera frame with its camera model.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    pub intrinsics: CameraIntrinsics,
    /// Row-major 4x4; camera axes x right, y down, z forward.
    pub world_from_camera: [f64; 16],
    /// h x w x 3.
    pub rgb: Vec<u8>,
    /// h x w, metres along the optical axis (0 where nothing was hit).
    pub depth_m: Vec<f32>,
}

/// What the agent sees after a reset or a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub ee_pos_in_world: [f64; 3],
    /// (x, y, z, w).
    pub ee_quat_in_world: [f64; 4],
    pub joint_pos_rad: Vec<f64>,
    pub joint_vel_rad_s: Vec<f64>,
    pub gripper_width_m: f64,
    /// The wrist camera frame, when rendering is on.
    pub wrist: Option<CameraFrame>,
    /// Ground truth of the skill's reference point, where the scene has it.
    pub ref_point_in_world: Option<[f64; 3]>,
}

/// The outcome of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    pub observation: Observation,
    /// Sparse: 1 on success, else 0.
    pub reward: f64,
    pub success: bool,
    /// Success or the step limit.
    pub done: bool,
}

/// Random displacement of the scene relative to the robot: a distance drawn in
/// `min_m..max_m` in a random direction on the desk plane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Displacement {
    pub min_m: f64,
    pub max_m: f64,
}

impl Displacement {
    pub const EASY: Displacement = Displacement {
        min_m: 0.0,
        max_m: 0.10,
    };
    pub const MEDIUM: Displacement = Displacement {
        min_m: 0.10,
        max_m: 0.20,
    };
    pub const HARD: Displacement = Displacement {
        min_m: 0.20,
        max_m: 0.30,
    };
}

/// The paper's desk-displacement levels (Table 2), parsed once where they enter (an argument,
/// an experiment file) and written as `none`, `easy`, `medium` or `hard`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisplacementLevel {
    #[default]
    None,
    Easy,
    Medium,
    Hard,
}

impl DisplacementLevel {
    pub const ALL: [DisplacementLevel; 4] = [
        DisplacementLevel::None,
        DisplacementLevel::Easy,
        DisplacementLevel::Medium,
        DisplacementLevel::Hard,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DisplacementLevel::None => "none",
            DisplacementLevel::Easy => "easy",
            DisplacementLevel::Medium => "medium",
            DisplacementLevel::Hard => "hard",
        }
    }

    /// The distance range of the level (None: the desk stays where the layout puts it).
    pub fn range(self) -> Option<Displacement> {
        match self {
            DisplacementLevel::None => None,
            DisplacementLevel::Easy => Some(Displacement::EASY),
            DisplacementLevel::Medium => Some(Displacement::MEDIUM),
            DisplacementLevel::Hard => Some(Displacement::HARD),
        }
    }
}

impl std::str::FromStr for DisplacementLevel {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        DisplacementLevel::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| Error::arg("displacement", format!("`{s}`: expected none, easy, medium or hard")))
    }
}

impl std::fmt::Display for DisplacementLevel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Options of a reset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ResetOptions {
    /// Standard deviation of the start position per axis.
    pub start_noise_m: f64,
    /// Half-width of the uniform noise on the reference point (and so on the object) per axis.
    pub ref_point_noise_m: f64,
    pub displacement: Option<Displacement>,
    /// The desk moved by exactly this much (x, y in the world, m) instead of a random
    /// displacement: a front-end's sliders. A placement the arm cannot work in is an error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub desk_offset_m: Option<[f64; 2]>,
    /// Render the wrist camera into each observation.
    pub render: bool,
}

impl Default for ResetOptions {
    fn default() -> Self {
        ResetOptions {
            start_noise_m: 0.03,
            ref_point_noise_m: 0.0,
            displacement: None,
            desk_offset_m: None,
            render: false,
        }
    }
}

/// The largest start and reference-point noise and desk displacement a reset takes (m): a
/// metre is beyond any desk the arm can reach; more is a typo, not a study.
pub const MAX_RESET_NOISE_M: f64 = 1.0;

impl Displacement {
    /// Checks the range: finite, 0 <= min_m <= max_m <= [`MAX_RESET_NOISE_M`].
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64| (0.0..=MAX_RESET_NOISE_M).contains(&v);
        if !(ok(self.min_m) && ok(self.max_m) && self.min_m <= self.max_m) {
            return Err(Error::setting(
                "displacement",
                format!(
                    "{}..{} m: needs 0 <= min_m <= max_m <= {MAX_RESET_NOISE_M}",
                    self.min_m, self.max_m
                ),
            ));
        }
        Ok(())
    }
}

impl ResetOptions {
    /// Checks every option; an error names it (`start_noise_m`). Envs check at reset, the
    /// argument parsers and config loaders when the value comes in.
    pub fn validate(&self) -> Result<()> {
        for (key, v) in [
            ("start_noise_m", self.start_noise_m),
            ("ref_point_noise_m", self.ref_point_noise_m),
        ] {
            if !(0.0..=MAX_RESET_NOISE_M).contains(&v) {
                return Err(Error::setting(
                    key,
                    format!("{v}: must be a distance in [0, {MAX_RESET_NOISE_M}] m"),
                ));
            }
        }
        if let Some(d) = &self.displacement {
            d.validate()?;
        }
        if let Some([x, y]) = self.desk_offset_m {
            if !(x.abs() <= MAX_RESET_NOISE_M && y.abs() <= MAX_RESET_NOISE_M) {
                return Err(Error::setting(
                    "desk_offset_m",
                    format!("({x}, {y}) m: each must lie in [-{MAX_RESET_NOISE_M}, {MAX_RESET_NOISE_M}] m"),
                ));
            }
        }
        Ok(())
    }
}

/// An environment: a simulated scene or the real robot.
pub trait Env {
    /// Starts an episode; the same seed and options give the same episode.
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> Result<Observation>;
    /// Applies one control step.
    fn step(&mut self, action: &Action) -> Result<StepResult>;
    fn control_hz(&self) -> f64;
    /// Control steps after which an episode is done.
    fn max_steps(&self) -> usize;
    /// The wrist camera's frame now, whatever the per-step render option says; None where
    /// the env has no camera.
    fn wrist_frame(&mut self) -> Result<Option<CameraFrame>> {
        Ok(None)
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> Result<Observation> {
        (**self).reset(seed, options)
    }

    fn step(&mut self, action: &Action) -> Result<StepResult> {
        (**self).step(action)
    }

    fn control_hz(&self) -> f64 {
        (**self).control_hz()
    }

    fn max_steps(&self) -> usize {
        (**self).max_steps()
    }

    fn wrist_frame(&mut self) -> Result<Option<CameraFrame>> {
        (**self).wrist_frame()
    }
}
