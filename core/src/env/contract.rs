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

impl GripperCommand {
    /// The other command: what a front-end's gripper key does.
    pub fn toggled(self) -> GripperCommand {
        match self {
            GripperCommand::Open => GripperCommand::Close,
            GripperCommand::Close => GripperCommand::Open,
        }
    }
}

/// One control step's command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    /// Commanded TCP velocity, m/s.
    pub ee_vel_in_world: [f64; 3],
    /// Commanded turn of the hand about the world's vertical, rad/s (counter-clockwise seen
    /// from above); 0 holds the orientation the episode started with. A pose-anchored skill
    /// turns the hand with its object.
    pub ee_yaw_rate_rad_s: f64,
    pub gripper: GripperCommand,
}

/// The fastest turn of the hand an action may command (rad/s).
pub const MAX_YAW_RATE_RAD_S: f64 = 2.0;

impl Action {
    pub fn velocity(ee_vel_in_world: [f64; 3]) -> Self {
        Action {
            ee_vel_in_world,
            ee_yaw_rate_rad_s: 0.0,
            gripper: GripperCommand::Open,
        }
    }

    /// Refuses non-finite commands and turns faster than [`MAX_YAW_RATE_RAD_S`] (an error,
    /// never a panic).
    pub fn validate(&self) -> Result<()> {
        if !self.ee_vel_in_world.iter().all(|v| v.is_finite()) {
            return Err(Error::arg(
                "action",
                format!("ee_vel_in_world {:?} is not finite", self.ee_vel_in_world),
            ));
        }
        if !(self.ee_yaw_rate_rad_s.abs() <= MAX_YAW_RATE_RAD_S) {
            return Err(Error::arg(
                "action",
                format!(
                    "ee_yaw_rate_rad_s {}: must lie in [-{MAX_YAW_RATE_RAD_S}, {MAX_YAW_RATE_RAD_S}] rad/s",
                    self.ee_yaw_rate_rad_s
                ),
            ));
        }
        Ok(())
    }
}

/// The rotation an observation's (x, y, z, w) quaternion stands for.
pub fn rotation_from_xyzw(q: [f64; 4]) -> nalgebra::UnitQuaternion<f64> {
    let [x, y, z, w] = q;
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

/// The hand's yaw (rad): the heading of its x axis on the desk plane. For a hand pointing
/// down, turning it about the vertical by `a` changes this by `a`.
pub fn hand_yaw_rad(ee_quat_in_world: [f64; 4]) -> f64 {
    let axis = rotation_from_xyzw(ee_quat_in_world) * nalgebra::Vector3::x();
    axis.y.atan2(axis.x)
}

/// The yaw rate (rad/s) that turns a hand at yaw `now_rad` toward `target_rad` the short way
/// round: proportional, 4/s, capped at 1.5 rad/s (a 30-degree turn takes about half a second,
/// well inside an approach).
pub fn hand_yaw_rate_toward(target_rad: f64, now_rad: f64) -> f64 {
    (4.0 * crate::math::wrap_angle_rad(target_rad - now_rad)).clamp(-1.5, 1.5)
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
    /// Ground truth of the skill's object's turn about the vertical (rad, counter-clockwise
    /// seen from above, 0 as its layout sets it down), where the scene has it and the object
    /// has a heading (a round button has none).
    pub ref_yaw_rad: Option<f64>,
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
/// `min_m..max_m` in a random direction on the desk plane, and a turn of the desk about the
/// vertical through its top's centre drawn in `-yaw_max_rad..=yaw_max_rad`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Displacement {
    pub min_m: f64,
    pub max_m: f64,
    /// The paper's levels move the desk without turning it (0).
    #[serde(default)]
    pub yaw_max_rad: f64,
}

impl Displacement {
    pub const EASY: Displacement = Displacement {
        min_m: 0.0,
        max_m: 0.10,
        yaw_max_rad: 0.0,
    };
    pub const MEDIUM: Displacement = Displacement {
        min_m: 0.10,
        max_m: 0.20,
        yaw_max_rad: 0.0,
    };
    pub const HARD: Displacement = Displacement {
        min_m: 0.20,
        max_m: 0.30,
        yaw_max_rad: 0.0,
    };

    /// No move, only a turn of up to `yaw_max_rad` either way.
    pub fn turn(yaw_max_rad: f64) -> Self {
        Displacement {
            min_m: 0.0,
            max_m: 0.0,
            yaw_max_rad,
        }
    }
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

    /// The level's range with the desk also turned by up to `yaw_max_rad` either way (None:
    /// neither moved nor turned).
    pub fn range_turned(self, yaw_max_rad: f64) -> Option<Displacement> {
        match (self.range(), yaw_max_rad > 0.0) {
            (Some(d), true) => Some(Displacement { yaw_max_rad, ..d }),
            (None, true) => Some(Displacement::turn(yaw_max_rad)),
            (d, false) => d,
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
    /// The desk turned by exactly this much about the vertical through its top's centre (rad,
    /// counter-clockwise seen from above) instead of a random turn: a front-end's slider.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub desk_yaw_rad: Option<f64>,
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
            desk_yaw_rad: None,
            render: false,
        }
    }
}

/// The largest start and reference-point noise and desk displacement a reset takes (m): a
/// metre is beyond any desk the arm can reach; more is a typo, not a study.
pub const MAX_RESET_NOISE_M: f64 = 1.0;

/// The largest turn of the desk a reset takes (rad, either way): 45 degrees; past it the
/// handles face away from an arm that stands in front of the desk.
pub const MAX_DESK_YAW_RAD: f64 = std::f64::consts::FRAC_PI_4;

impl Displacement {
    /// Checks the range: finite, 0 <= min_m <= max_m <= [`MAX_RESET_NOISE_M`], and
    /// 0 <= yaw_max_rad <= [`MAX_DESK_YAW_RAD`].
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
        if !(0.0..=MAX_DESK_YAW_RAD).contains(&self.yaw_max_rad) {
            return Err(Error::setting(
                "displacement.yaw_max_rad",
                format!("{}: must lie in [0, {MAX_DESK_YAW_RAD:.4}] rad", self.yaw_max_rad),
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
        if let Some(yaw) = self.desk_yaw_rad {
            if !(yaw.abs() <= MAX_DESK_YAW_RAD) {
                return Err(Error::setting(
                    "desk_yaw_rad",
                    format!("{yaw}: must lie in [-{MAX_DESK_YAW_RAD:.4}, {MAX_DESK_YAW_RAD:.4}] rad"),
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
