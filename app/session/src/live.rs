//! A live scene for interactive front-ends: a simulated scene a person drives from a window or
//! a terminal. It steps the arm under teleoperation or a GMM skill, renders the orbit, wrist
//! and static views, projects points into them and picks points out of them, records teleop
//! episodes and keeps them into a dataset through the crash-safe writer, and holds the
//! operator's marked reference point. Each call does one control step or one render, so a
//! front-end calls it from its own frame loop without waiting on anything longer.
use std::path::{Path, PathBuf};

use kisgmm_core::nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use kisgmm_core::{
    Action, Anchoring, CameraFrame, DatasetWriter, Demo, Env, GripperCommand, MIN_DEMO_STEPS, MarkedRefPoint,
    Observation, Policy, RefPointSource, ResetOptions, Skill, SkillKind, SkillPolicy,
};
use kisgmm_sims::{CameraKind, CameraModel, SimEnv, SimWorkbench, dataset_info, demo_from_observations};

use crate::error::{Error, Result};

/// Control steps a live episode may last (two minutes at 30 Hz).
const LIVE_MAX_STEPS: usize = 3600;
/// Points kept in the end-effector trail.
const TRAIL_POINTS: usize = 2000;

/// A viewer's camera orbiting a target point: drag to orbit, scroll to zoom.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target_in_world: [f64; 3],
    /// About the world's z axis, from +x.
    pub yaw_rad: f64,
    /// Above the horizontal.
    pub pitch_rad: f64,
    pub distance_m: f64,
    pub fov_deg: f64,
}

impl OrbitCamera {
    pub const MIN_DISTANCE_M: f64 = 0.2;
    pub const MAX_DISTANCE_M: f64 = 5.0;

    /// The camera at `eye` looking at `target`.
    pub fn looking_at(eye: [f64; 3], target: [f64; 3], fov_deg: f64) -> OrbitCamera {
        let d = Vector3::from(eye) - Vector3::from(target);
        let distance_m = d.norm().clamp(Self::MIN_DISTANCE_M, Self::MAX_DISTANCE_M);
        OrbitCamera {
            target_in_world: target,
            yaw_rad: d.y.atan2(d.x),
            pitch_rad: (d.z / d.norm().max(1e-9)).clamp(-1.0, 1.0).asin(),
            distance_m,
            fov_deg,
        }
    }

    pub fn eye_in_world(&self) -> [f64; 3] {
        let (c, s) = (self.pitch_rad.cos(), self.pitch_rad.sin());
        let t = self.target_in_world;
        [
            t[0] + self.distance_m * c * self.yaw_rad.cos(),
            t[1] + self.distance_m * c * self.yaw_rad.sin(),
            t[2] + self.distance_m * s,
        ]
    }

    /// Turns the camera by `d_yaw` and `d_pitch` (rad) about its target.
    pub fn orbit(&mut self, d_yaw: f64, d_pitch: f64) {
        self.yaw_rad = (self.yaw_rad + d_yaw).rem_euclid(std::f64::consts::TAU);
        self.pitch_rad = (self.pitch_rad + d_pitch).clamp(-1.45, 1.45);
    }

    /// Moves the camera `factor` times its distance from the target (below 1: closer).
    pub fn zoom(&mut self, factor: f64) {
        if factor.is_finite() && factor > 0.0 {
            self.distance_m = (self.distance_m * factor).clamp(Self::MIN_DISTANCE_M, Self::MAX_DISTANCE_M);
        }
    }

    /// Looks at `target` from where the camera is.
    pub fn recentre(&mut self, target: [f64; 3]) {
        let eye = self.eye_in_world();
        *self = OrbitCamera::looking_at(eye, target, self.fov_deg);
    }

    pub(crate) fn model(&self, width: u32, height: u32) -> CameraModel {
        CameraModel::look_at(
            kisgmm_core::CameraIntrinsics::from_fov(width, height, self.fov_deg),
            Vector3::from(self.eye_in_world()),
            Vector3::from(self.target_in_world),
            8.0,
        )
    }
}

/// Which view of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum View {
    /// The viewer's orbit camera, arm included.
    Orbit,
    /// The wrist camera the agents see through.
    Wrist,
    /// The scene's fixed camera.
    Static,
}

impl View {
    pub fn name(self) -> &'static str {
        match self {
            View::Orbit => "orbit",
            View::Wrist => "wrist",
            View::Static => "static",
        }
    }
}

/// One rendered view: the RGB-D frame and the camera that took it.
#[derive(Clone, Debug)]
pub struct RenderedView {
    pub view: View,
    pub frame: CameraFrame,
    pub far_m: f64,
}

impl RenderedView {
    pub fn width(&self) -> u32 {
        self.frame.intrinsics.width
    }

    pub fn height(&self) -> u32 {
        self.frame.intrinsics.height
    }

    fn world_from_camera(&self) -> Isometry3<f64> {
        let m = &self.frame.world_from_camera;
        let rot = kisgmm_core::nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        Isometry3::from_parts(
            kisgmm_core::nalgebra::Translation3::new(m[3], m[7], m[11]),
            UnitQuaternion::from_matrix(&rot),
        )
    }

    /// The pixel (u right, v down) where `p_in_world` appears, if in front of the camera.
    pub fn project(&self, p_in_world: [f64; 3]) -> Option<[f64; 2]> {
        let p = self.world_from_camera().inverse() * Point3::from(Vector3::from(p_in_world));
        self.frame.intrinsics.project([p.x, p.y, p.z]).map(|(uv, _)| uv)
    }

    /// The point the depth under `pixel` puts in the world (None where nothing was hit).
    pub fn back_project(&self, pixel: [f64; 2]) -> Option<[f64; 3]> {
        let (u, v) = (pixel[0].round(), pixel[1].round());
        let k = self.frame.intrinsics;
        if u < 0.0 || v < 0.0 || u >= k.width as f64 || v >= k.height as f64 {
            return None;
        }
        let z = self.frame.depth_m[v as usize * k.width as usize + u as usize] as f64;
        if !(z > 0.0 && z < self.far_m) {
            return None;
        }
        let p = k.back_project(pixel, z);
        let w = self.world_from_camera() * Point3::new(p[0], p[1], p[2]);
        Some([w.x, w.y, w.z])
    }

    /// The camera's centre and the direction of the ray through `pixel`, in the world.
    pub fn ray(&self, pixel: [f64; 2]) -> ([f64; 3], [f64; 3]) {
        let k = self.frame.intrinsics;
        let d_cam = Vector3::new((pixel[0] - k.cx) / k.fx, (pixel[1] - k.cy) / k.fy, 1.0);
        let pose = self.world_from_camera();
        let d = pose.rotation * d_cam;
        let o = pose.translation.vector;
        ([o.x, o.y, o.z], [d.x, d.y, d.z])
    }

    /// The depth image as colours (near light, far dark).
    pub fn depth_rgb(&self) -> Vec<u8> {
        kisgmm_sims::depth_to_rgb(&self.frame.depth_m, self.far_m as f32)
    }
}

/// In which frame a teleop velocity is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeleopFrame {
    World,
    /// The hand's: x and y across the fingers' plane, z along the fingers.
    Hand,
}

/// One control step's teleop command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeleopCommand {
    /// Direction of motion, each axis in [-1, 1].
    pub direction: [f64; 3],
    pub frame: TeleopFrame,
    /// The speed a full command moves at (m/s).
    pub speed_m_s: f64,
    /// Turn of the hand about the world's vertical, in [-1, 1] of [`TeleopCommand::TURN_RATE_RAD_S`]
    /// (positive counter-clockwise seen from above), scaled like the speed.
    pub turn: f64,
    pub gripper: GripperCommand,
}

impl TeleopCommand {
    /// The fastest a teleop command may move the hand.
    pub const MAX_SPEED_M_S: f64 = 0.4;
    /// The slowest teleop speed a front-end offers.
    pub const MIN_SPEED_M_S: f64 = 0.01;
    /// The speed a front-end starts at; a full turn command at this speed turns at
    /// [`TeleopCommand::TURN_RATE_RAD_S`], slower and faster speeds scale it alike.
    pub const DEFAULT_SPEED_M_S: f64 = 0.1;
    /// How fast a full turn command turns the hand at the default speed (rad/s): about 29
    /// degrees a second, a handle's turn of 30 degrees in a second.
    pub const TURN_RATE_RAD_S: f64 = 0.5;

    /// The commanded turn rate (rad/s), within what an action may command.
    pub fn yaw_rate_rad_s(&self) -> f64 {
        let turn = if self.turn.is_finite() {
            self.turn.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        let speed = if self.speed_m_s.is_finite() {
            self.speed_m_s.clamp(0.0, TeleopCommand::MAX_SPEED_M_S)
        } else {
            0.0
        };
        (turn * TeleopCommand::TURN_RATE_RAD_S * speed / TeleopCommand::DEFAULT_SPEED_M_S)
            .clamp(-kisgmm_core::MAX_YAW_RATE_RAD_S, kisgmm_core::MAX_YAW_RATE_RAD_S)
    }

    /// A teleop speed one step (a quarter) faster or slower, within the offered range: what
    /// a front-end's + and - keys do.
    pub fn stepped_speed(speed_m_s: f64, faster: bool) -> f64 {
        if faster {
            (speed_m_s * 1.25).min(TeleopCommand::MAX_SPEED_M_S)
        } else {
            (speed_m_s / 1.25).max(TeleopCommand::MIN_SPEED_M_S)
        }
    }
}

/// The drawer, door and button.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ObjectState {
    pub drawer_opening_m: f64,
    pub door_angle_rad: f64,
    pub button_depth_m: f64,
    pub led_on: bool,
}

/// What a front-end shows of the live scene.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveState {
    pub scene: String,
    pub skill: SkillKind,
    pub seed: u64,
    pub desk_offset_m: [f64; 2],
    /// The desk's turn about the vertical (rad, counter-clockwise seen from above).
    pub desk_yaw_rad: f64,
    /// Whether a played skill turns with the object (pose-anchored) or only moves with it.
    pub anchoring: Anchoring,
    /// Control steps since the reset.
    pub step: usize,
    pub success: bool,
    pub ee_pos_in_world: [f64; 3],
    pub ee_quat_in_world: [f64; 4],
    pub joint_pos_rad: Vec<f64>,
    pub joint_limits_rad: Vec<(f64, f64)>,
    pub gripper_width_m: f64,
    pub object: ObjectState,
    /// The skill's reference point (the simulation knows it).
    pub ground_truth_in_world: [f64; 3],
    pub marked: Option<MarkedRefPoint>,
    /// Steps recorded so far, while recording.
    pub recording_steps: Option<usize>,
    /// Steps of the episode waiting to be kept or discarded.
    pub pending_steps: Option<usize>,
    /// Whether a skill is playing.
    pub playing: bool,
}

/// Where a played skill is anchored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anchor {
    /// The reference point stored with the skill (its demos').
    Demo,
    /// The scene's ground truth.
    GroundTruth,
    /// The operator's marked point.
    Marked,
}

/// An interactive simulated scene.
pub struct LiveScene {
    scene: String,
    skill: SkillKind,
    env: SimEnv,
    seed: u64,
    desk_offset_m: [f64; 2],
    desk_yaw_rad: f64,
    anchoring: Anchoring,
    obs: Observation,
    step: usize,
    success: bool,
    trail: Vec<[f64; 3]>,
    recording: Option<Vec<Observation>>,
    pending: Option<Vec<Observation>>,
    marked: Option<MarkedRefPoint>,
    player: Option<SkillPolicy>,
}

impl LiveScene {
    /// The scene `scene` (a layout name or file) set up for `skill`, reset with seed 0.
    pub fn open(scene: &str, skill: SkillKind) -> Result<LiveScene> {
        let mut env = SimWorkbench::default().live_env(scene, skill, LIVE_MAX_STEPS)?;
        let obs = env.reset(0, &Self::options([0.0, 0.0], 0.0))?;
        Ok(LiveScene {
            scene: scene.to_string(),
            skill,
            trail: vec![obs.ee_pos_in_world],
            env,
            seed: 0,
            desk_offset_m: [0.0, 0.0],
            desk_yaw_rad: 0.0,
            anchoring: Anchoring::Point,
            obs,
            step: 0,
            success: false,
            recording: None,
            pending: None,
            marked: None,
            player: None,
        })
    }

    fn options(desk_offset_m: [f64; 2], desk_yaw_rad: f64) -> ResetOptions {
        ResetOptions {
            desk_offset_m: Some(desk_offset_m),
            desk_yaw_rad: Some(desk_yaw_rad),
            render: true,
            ..ResetOptions::default()
        }
    }

    pub fn scene(&self) -> &str {
        &self.scene
    }

    pub fn skill(&self) -> SkillKind {
        self.skill
    }

    /// Starts a new episode (seed `seed`, the desk where it is); a recording stops unkept.
    pub fn reset(&mut self, seed: u64) -> Result<()> {
        self.reset_with(seed, self.desk_offset_m, self.desk_yaw_rad)
    }

    fn reset_with(&mut self, seed: u64, desk_offset_m: [f64; 2], desk_yaw_rad: f64) -> Result<()> {
        let obs = self.env.reset(seed, &Self::options(desk_offset_m, desk_yaw_rad))?;
        self.seed = seed;
        self.desk_offset_m = desk_offset_m;
        self.desk_yaw_rad = desk_yaw_rad;
        self.trail = vec![obs.ee_pos_in_world];
        self.obs = obs;
        self.step = 0;
        self.success = false;
        self.recording = None;
        self.player = None;
        Ok(())
    }

    /// Moves the desk to `offset_m` (x, y from the layout's place) and starts a new episode
    /// there; a placement the arm cannot work in is an error and the desk stays.
    pub fn set_desk_offset(&mut self, offset_m: [f64; 2]) -> Result<()> {
        self.set_desk_pose(offset_m, self.desk_yaw_rad)
    }

    /// Moves the desk to `offset_m` and turns it by `yaw_rad` about the vertical through its
    /// top's centre, and starts a new episode there; a placement the arm cannot work in (or a
    /// turn past [`kisgmm_core::MAX_DESK_YAW_RAD`]) is an error and the desk stays.
    pub fn set_desk_pose(&mut self, offset_m: [f64; 2], yaw_rad: f64) -> Result<()> {
        let (seed, before, yaw_before) = (self.seed, self.desk_offset_m, self.desk_yaw_rad);
        match self.reset_with(seed, offset_m, yaw_rad) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.reset_with(seed, before, yaw_before)?;
                Err(e)
            }
        }
    }

    /// Whether skills played from now on turn with the object (pose) or only move with it.
    pub fn set_anchoring(&mut self, anchoring: Anchoring) {
        self.anchoring = anchoring;
    }

    fn apply(&mut self, action: &Action) -> Result<()> {
        let r = self.env.step(action)?;
        self.obs = r.observation;
        self.step += 1;
        self.success |= r.success;
        if self.trail.len() == TRAIL_POINTS {
            self.trail.remove(0);
        }
        self.trail.push(self.obs.ee_pos_in_world);
        if let Some(rec) = &mut self.recording {
            rec.push(self.obs.clone());
        }
        Ok(())
    }

    /// One control step driven by a person.
    pub fn teleop(&mut self, cmd: &TeleopCommand) -> Result<()> {
        self.player = None;
        let d = Vector3::from(cmd.direction).map(|v| if v.is_finite() { v.clamp(-1.0, 1.0) } else { 0.0 });
        let d = match cmd.frame {
            TeleopFrame::World => d,
            TeleopFrame::Hand => kisgmm_core::rotation_from_xyzw(self.obs.ee_quat_in_world) * d,
        };
        let speed = if cmd.speed_m_s.is_finite() {
            cmd.speed_m_s.clamp(0.0, TeleopCommand::MAX_SPEED_M_S)
        } else {
            0.0
        };
        let v = if d.norm() > 1.0 { d.normalize() } else { d } * speed;
        self.apply(&Action {
            ee_vel_in_world: [v.x, v.y, v.z],
            ee_yaw_rate_rad_s: cmd.yaw_rate_rad_s(),
            gripper: cmd.gripper,
        })
    }

    /// Resets and lets `skill` drive, anchored at `anchor`; [`LiveScene::step_player`] steps it.
    pub fn play(&mut self, skill: &Skill, anchor: Anchor) -> Result<()> {
        let anchor_at = match anchor {
            Anchor::Demo => None,
            Anchor::GroundTruth => Some(self.ground_truth()),
            Anchor::Marked => Some(
                self.marked
                    .as_ref()
                    .map(|m| m.pos_in_world)
                    .ok_or_else(|| Error::invalid("anchor", "no reference point is marked"))?,
            ),
        };
        self.reset(self.seed)?;
        let mut skill = match anchor_at {
            Some(p) => skill.with_ref_point_in_world(Vector3::from(p)),
            None => skill.clone(),
        };
        if self.anchoring == Anchoring::Pose {
            // The ground truth's turn (none for the round button: its pose is its point); at
            // a marked point, the handle's read from the wrist depth around it (none seen, or
            // the button: unturned); the demos' point keeps the demos' frame.
            let yaw = match (anchor, anchor_at) {
                (Anchor::GroundTruth, _) => self.obs.ref_yaw_rad.unwrap_or(0.0),
                (Anchor::Marked, Some(p)) if self.skill.has_heading() => self
                    .obs
                    .wrist
                    .as_ref()
                    .and_then(|f| kisgmm_core::handle_yaw_rad(f, &Vector3::from(p)))
                    .unwrap_or(0.0),
                _ => 0.0,
            };
            skill.set_ref_yaw_rad(yaw);
        }
        let mut policy =
            SkillPolicy::new(skill, RefPointSource::Demo, self.skill.gripper()).with_anchoring(self.anchoring);
        policy.reset(&self.obs)?;
        self.player = Some(policy);
        Ok(())
    }

    /// One step of the playing skill; false once it succeeded, its episode's steps are spent
    /// or none plays.
    pub fn step_player(&mut self) -> Result<bool> {
        let Some(mut p) = self.player.take() else {
            return Ok(false);
        };
        let action = p.act(&self.obs)?;
        self.apply(&action)?;
        // A played skill gets an episode's steps, as in an evaluation.
        let go_on = !self.success && self.step < kisgmm_sims::EPISODE_STEPS;
        if go_on {
            self.player = Some(p);
        }
        Ok(go_on)
    }

    pub fn stop_player(&mut self) {
        self.player = None;
    }

    fn ground_truth(&self) -> [f64; 3] {
        let g = self.env.ground_truth_ref_point();
        [g.x, g.y, g.z]
    }

    /// Renders `view` (the orbit camera at `width` x `height`; the wrist and static cameras at
    /// their layout's size). The orbit view is drawn without shadows, for speed.
    pub fn render(&self, view: View, orbit: &OrbitCamera, width: u32, height: u32) -> Result<RenderedView> {
        let (frame, far_m) = match view {
            View::Orbit => {
                let cam = orbit.model(width.max(1), height.max(1));
                (self.env.render_view_from(&cam, false)?, cam.far_m)
            }
            View::Wrist => match &self.obs.wrist {
                Some(f) => (f.clone(), self.env.camera(CameraKind::Wrist)?.far_m),
                None => (
                    self.env.render_view(CameraKind::Wrist)?,
                    self.env.camera(CameraKind::Wrist)?.far_m,
                ),
            },
            View::Static => (
                self.env.render_view(CameraKind::Static)?,
                self.env.camera(CameraKind::Static)?.far_m,
            ),
        };
        Ok(RenderedView { view, frame, far_m })
    }

    /// The orbit camera the scene opens with: where its static camera stands.
    pub fn default_orbit(&self) -> OrbitCamera {
        let s = &self.env.config().layout.cameras.static_cam;
        OrbitCamera::looking_at(s.pos_in_world, s.look_at_in_world, s.fov_deg)
    }

    /// The point an operator means by clicking `pixel` of `view` (rendered just before): the
    /// part under the pixel (a handle's axis, a button's top), else the depth's point.
    pub fn pick(&self, view: &RenderedView, pixel: [f64; 2]) -> Result<Option<[f64; 3]>> {
        let (o, d) = view.ray(pixel);
        let part = self.env.part_point(o, d, view.far_m, view.view == View::Wrist)?;
        Ok(part.or_else(|| view.back_project(pixel)))
    }

    /// Marks the reference point at the part under `pixel` of `view`; returns the point.
    pub fn mark(&mut self, view: &RenderedView, pixel: [f64; 2]) -> Result<[f64; 3]> {
        let p = self.pick(view, pixel)?.ok_or_else(|| {
            Error::invalid(
                "mark",
                format!(
                    "nothing under pixel ({:.0}, {:.0}) of the {} view",
                    pixel[0],
                    pixel[1],
                    view.view.name()
                ),
            )
        })?;
        self.marked = Some(MarkedRefPoint {
            pos_in_world: p,
            camera: view.view.name().into(),
            pixel,
        });
        Ok(p)
    }

    /// Sets (dragging it) or forgets the marked point.
    pub fn set_marked(&mut self, marked: Option<MarkedRefPoint>) {
        self.marked = marked;
    }

    pub fn marked(&self) -> Option<&MarkedRefPoint> {
        self.marked.as_ref()
    }

    /// The end effector's positions since the reset (the latest last).
    pub fn trail(&self) -> &[[f64; 3]] {
        &self.trail
    }

    pub fn state(&self) -> LiveState {
        let (drawer, door, button, led) = self.env.object_state().unwrap_or_default();
        LiveState {
            scene: self.scene.clone(),
            skill: self.skill,
            seed: self.seed,
            desk_offset_m: self.desk_offset_m,
            desk_yaw_rad: self.desk_yaw_rad,
            anchoring: self.anchoring,
            step: self.step,
            success: self.success,
            ee_pos_in_world: self.obs.ee_pos_in_world,
            ee_quat_in_world: self.obs.ee_quat_in_world,
            joint_pos_rad: self.obs.joint_pos_rad.clone(),
            joint_limits_rad: self.env.joint_limits_rad(),
            gripper_width_m: self.obs.gripper_width_m,
            object: ObjectState {
                drawer_opening_m: drawer,
                door_angle_rad: door,
                button_depth_m: button,
                led_on: led,
            },
            ground_truth_in_world: self.ground_truth(),
            marked: self.marked.clone(),
            recording_steps: self.recording.as_ref().map(|r| r.len()),
            pending_steps: self.pending.as_ref().map(|r| r.len()),
            playing: self.player.is_some(),
        }
    }

    /// Starts recording from the current step (a pending episode is dropped).
    pub fn start_recording(&mut self) {
        self.pending = None;
        self.recording = Some(vec![self.obs.clone()]);
    }

    /// Whether the episode waiting to be kept may be: a demo stores its reference point but
    /// no yaw, so one recorded on a turned desk would be fitted in the wrong frame.
    fn check_keepable(&self) -> Result<()> {
        if self.desk_yaw_rad != 0.0 {
            return Err(Error::invalid(
                "keep",
                format!(
                    "the desk is turned by {:.0} degrees and a demo stores no yaw: record demos on an unturned desk",
                    self.desk_yaw_rad.to_degrees()
                ),
            ));
        }
        Ok(())
    }

    /// Stops recording; the episode waits to be kept or discarded. Returns its steps.
    pub fn stop_recording(&mut self) -> Result<usize> {
        let rec = self
            .recording
            .take()
            .ok_or_else(|| Error::invalid("recording", "nothing is being recorded"))?;
        if rec.len() < MIN_DEMO_STEPS {
            return Err(Error::invalid(
                "recording",
                format!("{} steps recorded; a demo needs at least {MIN_DEMO_STEPS}", rec.len()),
            ));
        }
        let n = rec.len();
        self.pending = Some(rec);
        Ok(n)
    }

    /// The pending episode as a demo, anchored at the marked point or else the ground truth.
    fn pending_demo(&self) -> Result<Demo> {
        let rec = self
            .pending
            .as_ref()
            .ok_or_else(|| Error::invalid("keep", "no recorded episode waits to be kept"))?;
        let anchor = self
            .marked
            .as_ref()
            .map_or_else(|| self.ground_truth(), |m| m.pos_in_world);
        Ok(demo_from_observations(rec, 1.0 / self.env.control_hz(), anchor))
    }

    /// Appends the pending episode to the dataset in `dir` (created if needed), with the
    /// operator's marked point recorded in its manifest; returns the demo's file.
    pub fn keep(&mut self, dir: &Path) -> Result<PathBuf> {
        self.check_keepable()?;
        let demo = self.pending_demo()?;
        let mut writer = DatasetWriter::open_or_create(dir, dataset_info(&self.env, demo.wrist.is_some()))?;
        let origin = kisgmm_core::DemoOrigin {
            input: kisgmm_core::OperatorInput::Teleop,
            episode_seed: Some(self.seed),
            desk_offset_m: self.desk_offset_m,
            desk_yaw_rad: self.desk_yaw_rad,
        };
        let path = writer.append_with_origin(&demo, origin)?;
        if let Some(m) = &self.marked {
            if writer.marked_ref_point() != Some(m) {
                writer.set_marked_ref_point(Some(m.clone()))?;
            }
        }
        self.pending = None;
        Ok(path)
    }

    /// Drops the pending episode.
    pub fn discard(&mut self) {
        self.pending = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn teleop_speed_steps_stay_in_the_offered_range_and_the_gripper_key_toggles() {
        let mut v = 0.05;
        v = TeleopCommand::stepped_speed(v, true);
        assert!((v - 0.0625).abs() < 1e-12);
        for _ in 0..50 {
            v = TeleopCommand::stepped_speed(v, true);
        }
        assert_eq!(v, TeleopCommand::MAX_SPEED_M_S);
        for _ in 0..50 {
            v = TeleopCommand::stepped_speed(v, false);
        }
        assert_eq!(v, TeleopCommand::MIN_SPEED_M_S);
        assert_eq!(GripperCommand::Open.toggled(), GripperCommand::Close);
        assert_eq!(GripperCommand::Close.toggled().toggled(), GripperCommand::Close);
    }

    #[test]
    fn an_orbit_camera_turns_zooms_and_recentres_about_its_target() {
        let mut c = OrbitCamera::looking_at([0.0, -1.0, 1.0], [0.0, 0.0, 0.0], 60.0);
        let d = |c: &OrbitCamera| (Vector3::from(c.eye_in_world()) - Vector3::from(c.target_in_world)).norm();
        assert!((d(&c) - 2f64.sqrt()).abs() < 1e-9);
        let e = c.eye_in_world();
        assert!((e[1] + 1.0).abs() < 1e-9 && (e[2] - 1.0).abs() < 1e-9, "{e:?}");
        c.orbit(std::f64::consts::FRAC_PI_2, 0.0);
        assert!((c.eye_in_world()[0] - 1.0).abs() < 1e-9);
        c.zoom(0.5);
        assert!((d(&c) - 2f64.sqrt() / 2.0).abs() < 1e-9);
        c.zoom(100.0);
        assert_eq!(c.distance_m, OrbitCamera::MAX_DISTANCE_M);
        c.orbit(0.0, 10.0);
        assert!(c.pitch_rad <= 1.45);
        let eye = c.eye_in_world();
        c.recentre([0.3, 0.2, 0.1]);
        let moved = c.eye_in_world();
        assert!(
            (0..3).all(|i| (moved[i] - eye[i]).abs() < 1e-9),
            "the camera stays where it is"
        );
    }
}
