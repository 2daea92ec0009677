//! The simulated environment: a scene from a layout, the Panda under the shared Cartesian
//! controller, 30 Hz control over 240 Hz physics, sparse success.
use std::cell::RefCell;
use std::collections::HashMap;

use kisgmm_core::nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use kisgmm_core::{Action, CameraFrame, CameraIntrinsics, Env, GripperCommand, Observation, ResetOptions, StepResult};
use kisgmm_robots::{ARM_DOF, CartesianVelocityController, ControllerConfig, JointVector, PandaModel, READY_POSE_RAD};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::error::{Error, Result};
use crate::expert::ScriptedExpert;
use crate::layout::Layout;
use crate::render::{CameraKind, CameraModel, RenderState, render};
use crate::scene::{PHYSICS_HZ, Placement, Scene};
use kisgmm_core::SkillKind;

/// Success thresholds.
pub const DRAWER_SUCCESS_M: f64 = 0.12;
pub const DOOR_SUCCESS_RAD: f64 = 0.5;
/// A displaced desk keeps this far from the robot's base (the Panda's base is 0.1 m in radius).
const BASE_CLEARANCE_M: f64 = 0.15;
/// Desk placements tried before a reset gives up.
const MAX_PLACEMENTS: usize = 50;
/// A displaced desk's task path is checked for reach every this far along it, to within these
/// tolerances.
const PATH_STEP_M: f64 = 0.02;
const PATH_TOLERANCE_M: f64 = 0.001;
const PATH_TOLERANCE_RAD: f64 = 0.05;

/// The IK seeds a start pose is solved from, as offsets (rad) of joints 1, 2 and 4 from the
/// ready pose, in order: five first, then a grid over the three. Measured with the five
/// alone: 21 of table 1's 100 drawer starts in scene C, and 5 of 100 at hard displacement in
/// A, were reached only with the hand turned half a turn, its wrist camera facing the floor
/// (KIS-GMM zero-shot in C, seeds 0 / 1 / 2: 77 / 73 / 69% against 94 / 92 / 88% with the
/// grid; the GMM at the ground truth 92 / 86 / 86% against 89 / 84 / 84%).
fn start_ik_seeds() -> impl Iterator<Item = (f64, f64, f64)> {
    const FIRST: [(f64, f64, f64); 5] = [
        (0.0, 0.0, 0.0),
        (0.6, 0.0, 0.0),
        (-0.6, 0.0, 0.0),
        (0.0, 0.0, 0.5),
        (0.0, 0.0, -0.5),
    ];
    let grid = [0.0, 0.3, -0.3, 0.6, -0.6, 1.0, -1.0].into_iter().flat_map(|j1| {
        [0.0, 0.5, -0.5, 0.9]
            .into_iter()
            .flat_map(move |j4| [0.0, 0.4, -0.4].into_iter().map(move |j2| (j1, j2, j4)))
    });
    FIRST.into_iter().chain(grid.filter(|s| !FIRST.contains(s)))
}

/// A start pose: joint positions, the TCP orientation they reach (in the base frame) and
/// whether that is the skill's start orientation turned half a turn about the tool axis.
#[derive(Clone, Copy)]
struct StartPose {
    q: JointVector,
    rot_in_base: UnitQuaternion<f64>,
    half_turn: bool,
}

/// Start poses solved before on this thread, by their target's bits: a start pose is a
/// function of the target and the arm's model alone, so one remembered is the one a new
/// solve would give, to the bit. Only starts whose solve took more than one IK solve are
/// kept. Measured before failed IK solves stopped at a repeated iterate (100 evaluation
/// starts, release, the VM in a slow spell): a reset of the drawer took 12.6-13.1 ms in scene
/// C, where most starts fail from several IK seeds (500 iterations each) before one reaches,
/// the button's 6.1-6.2 ms in B, and 0.18-0.27 ms where the first seed reaches.
#[derive(Default)]
struct StartPoseMemo {
    /// The model the poses were solved for (a memo of another model's is cleared).
    model: Option<PandaModel>,
    poses: HashMap<[u64; 7], std::result::Result<StartPose, (f64, f64)>>,
}

/// Starts a memo holds before it starts over: under 200 bytes each, so 3 MB at most, against
/// the few hundred hard starts of a refinement in scene C (about 60% of its 400 training
/// starts, each new, and its evaluations' 50) and the 100 of a table's cells there.
const MEMO_STARTS: usize = 16_384;

thread_local! {
    static START_POSES: RefCell<StartPoseMemo> = RefCell::new(StartPoseMemo::default());
}

impl StartPoseMemo {
    fn key(target: &Isometry3<f64>) -> [u64; 7] {
        let (p, r) = (&target.translation.vector, target.rotation.coords);
        [p.x, p.y, p.z, r.x, r.y, r.z, r.w].map(f64::to_bits)
    }

    /// The start remembered for `key`, or the unreachable IK's tolerance and error (m).
    fn get(&self, model: &PandaModel, key: &[u64; 7]) -> Option<std::result::Result<StartPose, (f64, f64)>> {
        (self.model.as_ref() == Some(model))
            .then(|| self.poses.get(key).copied())
            .flatten()
    }

    fn insert(&mut self, model: &PandaModel, key: [u64; 7], start: std::result::Result<StartPose, (f64, f64)>) {
        if self.model.as_ref() != Some(model) || self.poses.len() >= MEMO_STARTS {
            self.model = Some(model.clone());
            self.poses.clear();
        }
        self.poses.insert(key, start);
    }
}

fn diverged() -> Error {
    Error::Scene("the episode's physics diverged (non-finite joint positions); reset the env".into())
}

/// Control steps of an episode (about 2.1 s at 30 Hz).
pub const EPISODE_STEPS: usize = 64;

/// Settings of a simulated environment.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub layout: Layout,
    pub skill: SkillKind,
    pub control_hz: f64,
    pub substeps: usize,
    pub max_steps: usize,
    pub controller: ControllerConfig,
}

impl SimConfig {
    /// 30 Hz control over 240 Hz physics (8 substeps), 64-step episodes.
    pub fn new(layout: Layout, skill: SkillKind) -> Self {
        SimConfig {
            layout,
            skill,
            control_hz: PHYSICS_HZ / 8.0,
            substeps: 8,
            max_steps: EPISODE_STEPS,
            controller: ControllerConfig::default(),
        }
    }
}

/// A simulated scene behind the `Env` contract.
pub struct SimEnv {
    cfg: SimConfig,
    model: PandaModel,
    controller: CartesianVelocityController,
    scene: Option<Scene>,
    /// The orientation the TCP holds: pointing down, fingers opening along world x.
    tcp_rot_in_world: UnitQuaternion<f64>,
    render: bool,
    steps: usize,
    led_on: bool,
    prev_button_depth: f64,
    success: bool,
    ref_point: Vector3<f64>,
    gripper: GripperCommand,
    timing: StepTiming,
    /// The physics of this episode diverged: it ended as a failure, the next step errors.
    diverged: bool,
    /// The observation the last step returned (what a diverged step returns again).
    last_obs: Option<Observation>,
    /// Where the desk was moved this episode, and how far it was turned (rad).
    desk_offset: Option<Vector3<f64>>,
    desk_yaw_rad: f64,
    /// This episode started with the hand turned half a turn (its wrist camera looking away).
    start_turned: bool,
}

/// Where the time of the steps so far went (one thread).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepTiming {
    pub physics_substeps: u64,
    pub physics_secs: f64,
    pub renders: u64,
    pub render_secs: f64,
    /// Episodes ended because the physics diverged (counted as failures).
    pub diverged_episodes: u64,
}

impl SimEnv {
    pub fn new(cfg: SimConfig) -> Result<Self> {
        let model = PandaModel::new()?;
        let controller = CartesianVelocityController::new(model.clone(), cfg.controller.clone());
        // Pointing down like the ready pose, turned a quarter about z so the fingers open
        // along world x (parallel to the handles) and the narrow side of the hand faces the desk.
        let ready = model.base_from_tcp(&JointVector::from(READY_POSE_RAD));
        let quarter = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        Ok(SimEnv {
            cfg,
            model,
            controller,
            scene: None,
            tcp_rot_in_world: quarter * ready.rotation,
            render: false,
            steps: 0,
            led_on: false,
            prev_button_depth: 0.0,
            success: false,
            ref_point: Vector3::zeros(),
            gripper: GripperCommand::Open,
            timing: StepTiming::default(),
            diverged: false,
            last_obs: None,
            desk_offset: None,
            desk_yaw_rad: 0.0,
            start_turned: false,
        })
    }

    /// Time spent in physics substeps and wrist renders since the env was made.
    pub fn timing(&self) -> StepTiming {
        self.timing
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    fn scene(&self) -> Result<&Scene> {
        self.scene
            .as_ref()
            .ok_or_else(|| Error::Scene("step before reset".into()))
    }

    /// The skill's reference point now (ground truth), with the object as placed at reset.
    pub fn ground_truth_ref_point(&self) -> Vector3<f64> {
        self.ref_point
    }

    /// How far the skill's object is turned about the vertical this episode (rad; the desk's
    /// turn, ground truth).
    pub fn ground_truth_yaw_rad(&self) -> f64 {
        self.desk_yaw_rad
    }

    /// Drawer opening (m), door angle (rad), button depth (m), LED state.
    pub fn object_state(&self) -> Option<(f64, f64, f64, bool)> {
        self.scene.as_ref().map(|s| {
            (
                s.drawer_opening_m(),
                s.door_angle_rad(),
                s.button_depth_m(),
                self.led_on,
            )
        })
    }

    fn world_from_base(&self) -> Isometry3<f64> {
        self.scene
            .as_ref()
            .map_or_else(Isometry3::identity, |s| s.robot.world_from_base)
    }

    /// The TCP pose in the world.
    pub fn tcp_in_world(&self) -> Result<Isometry3<f64>> {
        let s = self.scene()?;
        let (q, _, _) = s.joint_state();
        Ok(s.robot.world_from_base * self.model.base_from_tcp(&q))
    }

    /// The wrist camera model for the current arm pose.
    pub fn wrist_camera(&self) -> Result<CameraModel> {
        Ok(self.wrist_camera_at(&self.tcp_in_world()?))
    }

    /// The wrist camera model for the TCP at `tcp` (world frame).
    fn wrist_camera_at(&self, tcp: &Isometry3<f64>) -> CameraModel {
        let w = &self.cfg.layout.cameras.wrist;
        // The hand frame: the TCP frame moved back up to the flange.
        let hand = tcp * Translation3::new(0.0, 0.0, -kisgmm_robots::TCP_FROM_FLANGE_M);
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), w.tilt_deg.to_radians());
        let world_from_camera = hand * Translation3::new(w.pos_in_hand[0], w.pos_in_hand[1], w.pos_in_hand[2]) * tilt;
        CameraModel {
            intrinsics: CameraIntrinsics::from_fov(w.width, w.height, w.fov_deg),
            world_from_camera,
            near_m: w.near_m,
            far_m: w.far_m,
        }
    }

    /// The static scene camera (fixed in the world: a displaced desk moves in its view).
    pub fn static_camera(&self) -> CameraModel {
        let s = &self.cfg.layout.cameras.static_cam;
        CameraModel::look_at(
            CameraIntrinsics::from_fov(s.width, s.height, s.fov_deg),
            Vector3::from(s.pos_in_world),
            Vector3::from(s.look_at_in_world),
            s.far_m,
        )
    }

    /// Each arm joint's (lower, upper) limit in rad, from the URDF.
    pub fn joint_limits_rad(&self) -> Vec<(f64, f64)> {
        self.model
            .lower_rad
            .iter()
            .copied()
            .zip(self.model.upper_rad.iter().copied())
            .collect()
    }

    /// The desk's offset from the layout's place this episode (x, y in the world, m).
    pub fn desk_offset_m(&self) -> [f64; 2] {
        self.desk_offset.map_or([0.0, 0.0], |o| [o.x, o.y])
    }

    /// The desk's turn this episode (rad, counter-clockwise seen from above).
    pub fn desk_yaw_rad(&self) -> f64 {
        self.desk_yaw_rad
    }

    /// Whether this episode started with the hand turned half a turn about the tool axis (the
    /// hand is symmetric, but its wrist camera then looks away from the object).
    pub fn start_turned(&self) -> bool {
        self.start_turned
    }

    /// The observation the last reset or step returned.
    pub fn last_observation(&self) -> Option<&Observation> {
        self.last_obs.as_ref()
    }

    /// The point of the part a camera ray hits (see the renderer's `part_point`): the ray
    /// from `origin_in_world` along `dir_in_world`, up to `max_m`, passing the arm's links
    /// with `through_arm` (as the wrist camera, which does not see them).
    pub fn part_point(
        &self,
        origin_in_world: [f64; 3],
        dir_in_world: [f64; 3],
        max_m: f64,
        through_arm: bool,
    ) -> Result<Option<[f64; 3]>> {
        Ok(crate::render::part_point(
            self.scene()?,
            &Vector3::from(origin_in_world),
            &Vector3::from(dir_in_world),
            max_m,
            through_arm,
        )
        .map(|p| [p.x, p.y, p.z]))
    }

    /// The scene's solids, their shapes, colours and poses now (empty before the first reset).
    pub fn scene_parts(&self) -> Vec<crate::geometry::ScenePart> {
        self.scene.as_ref().map_or_else(Vec::new, crate::geometry::scene_parts)
    }

    /// The simulated time of this episode.
    pub fn time_secs(&self) -> f64 {
        self.steps as f64 / self.cfg.control_hz
    }

    /// The model of camera `kind` now.
    pub fn camera(&self, kind: CameraKind) -> Result<CameraModel> {
        match kind {
            CameraKind::Wrist => self.wrist_camera(),
            CameraKind::Static => Ok(self.static_camera()),
        }
    }

    /// Renders camera `kind` now (the wrist camera without the arm it rides on).
    pub fn render_view(&self, kind: CameraKind) -> Result<CameraFrame> {
        match kind {
            CameraKind::Wrist => self.render_wrist(),
            CameraKind::Static => self.render_camera(&self.static_camera()),
        }
    }

    /// Renders any camera in the world (a viewer's), arm included, with shadows or without
    /// (about half the time at 640x480).
    pub fn render_view_from(&self, cam: &CameraModel, shadows: bool) -> Result<CameraFrame> {
        self.render_with(cam, shadows, false)
    }

    /// Renders the static camera (everything, with the layout's shadows).
    pub fn render_camera(&self, cam: &CameraModel) -> Result<CameraFrame> {
        self.render_with(cam, self.cfg.layout.lighting.shadows, false)
    }

    /// Renders the wrist camera (without the arm it rides on; shadows as its layout says).
    pub fn render_wrist(&self) -> Result<CameraFrame> {
        self.render_wrist_at(&self.tcp_in_world()?)
    }

    fn render_wrist_at(&self, tcp: &Isometry3<f64>) -> Result<CameraFrame> {
        self.render_with(&self.wrist_camera_at(tcp), self.cfg.layout.cameras.wrist.shadows, true)
    }

    fn render_with(&self, cam: &CameraModel, shadows: bool, hide_arm: bool) -> Result<CameraFrame> {
        Ok(render(
            self.scene()?,
            cam,
            &RenderState {
                led_on: self.led_on,
                shadows,
                hide_arm,
            },
        ))
    }

    fn observe(&mut self) -> Result<Observation> {
        let s = self.scene()?;
        let (q, qd, width) = s.joint_state();
        let tcp = s.robot.world_from_base * self.model.base_from_tcp(&q);
        let quat = tcp.rotation.quaternion();
        let wrist = if self.render {
            let t = std::time::Instant::now();
            let frame = self.render_wrist_at(&tcp)?;
            self.timing.renders += 1;
            self.timing.render_secs += t.elapsed().as_secs_f64();
            Some(frame)
        } else {
            None
        };
        Ok(Observation {
            ee_pos_in_world: [tcp.translation.x, tcp.translation.y, tcp.translation.z],
            ee_quat_in_world: [quat.i, quat.j, quat.k, quat.w],
            joint_pos_rad: q.iter().copied().collect(),
            joint_vel_rad_s: qd.iter().copied().collect(),
            gripper_width_m: width,
            wrist,
            ref_point_in_world: Some([self.ref_point.x, self.ref_point.y, self.ref_point.z]),
            // A round button has no heading: its pose is its point.
            ref_yaw_rad: self.cfg.skill.has_heading().then_some(self.desk_yaw_rad),
        })
    }

    fn finger_target(&self, g: GripperCommand) -> f64 {
        match g {
            GripperCommand::Open => self.model.finger_max_m,
            GripperCommand::Close => 0.0,
        }
    }

    fn anchor(parts: &crate::scene::Parts, skill: SkillKind) -> Vector3<f64> {
        match skill {
            SkillKind::Drawer => parts.drawer_handle,
            SkillKind::Button => parts.button_top,
            SkillKind::Door => parts.door_handle,
        }
    }

    /// Joint positions for a start pose, the TCP orientation they reach and whether that is
    /// the target's turned half a turn about the tool axis: IK from the ready pose turned like
    /// the target, then from [`start_ik_seeds`] (other shoulder, elbow and base angles), and
    /// only then for the target turned half a turn (the hand is symmetric, but its wrist
    /// camera then looks away from the object).
    ///
    /// A start whose solve took more than one IK solve is remembered on this thread (see
    /// [`StartPoseMemo`]): an evaluation resets to the same starts at every point of a
    /// learning curve, and every model's cell in a scene to the same 100.
    fn start_joints(&self, target: &Isometry3<f64>) -> Result<StartPose> {
        let key = StartPoseMemo::key(target);
        if let Some(known) = START_POSES.with(|m| m.borrow().get(&self.model, &key)) {
            return known.map_err(|(tolerance_m, error_m)| {
                Error::from(kisgmm_robots::Error::Unreachable { tolerance_m, error_m })
            });
        }
        let (solved, failed_solves) = self.solve_start_joints(target);
        let entry = match &solved {
            Ok(start) => Some(Ok(*start)),
            Err(Error::Robot(kisgmm_robots::Error::Unreachable { tolerance_m, error_m })) => {
                Some(Err((*tolerance_m, *error_m)))
            }
            Err(_) => None,
        };
        if let Some(entry) = entry.filter(|_| failed_solves > 0) {
            START_POSES.with(|m| m.borrow_mut().insert(&self.model, key, entry));
        }
        solved
    }

    /// [`SimEnv::start_joints`] solved, and how many IK solves failed on the way.
    fn solve_start_joints(&self, target: &Isometry3<f64>) -> (Result<StartPose>, usize) {
        let mut failed_solves = 0;
        let mut last = None;
        for half_turn in [false, true] {
            let mut t = *target;
            let mut seed = JointVector::from(READY_POSE_RAD);
            seed[6] += std::f64::consts::FRAC_PI_2;
            if half_turn {
                t.rotation *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
                seed[6] -= std::f64::consts::PI;
            }
            for (j1, j2, j4) in start_ik_seeds() {
                let mut s = seed;
                s[0] += j1;
                s[1] += j2;
                s[3] += j4;
                match self.model.inverse_kinematics(&t, &s, 1e-3, 0.01) {
                    Ok(q) => {
                        let start = StartPose {
                            q,
                            rot_in_base: t.rotation,
                            half_turn,
                        };
                        return (Ok(start), failed_solves);
                    }
                    Err(e) => {
                        failed_solves += 1;
                        last = Some(e);
                    }
                }
            }
        }
        let err = last.map_or_else(|| Error::Scene("no start pose".into()), Error::from);
        (Err(err), failed_solves)
    }

    /// Whether the TCP, held at `rot_in_base`, can follow the scripted expert's waypoints for
    /// a reference point at `ref_point` from the joint positions `q0` at the start, each
    /// `PATH_STEP_M` of the way solved from the last without a change of arm configuration
    /// (the velocity controller cannot make one either) and clear of the joint limits by the
    /// controller's margin.
    fn task_path_reachable(
        &self,
        world_from_base: &Isometry3<f64>,
        ref_point: Vector3<f64>,
        yaw_rad: f64,
        q0: &JointVector,
        rot_in_base: &UnitQuaternion<f64>,
    ) -> bool {
        // Within the limits less the controller's margin, which it never steps into.
        let mut arm = self.model.clone();
        let margin = self.cfg.controller.limit_margin_rad;
        for i in 0..ARM_DOF {
            arm.lower_rad[i] += margin;
            arm.upper_rad[i] -= margin;
        }
        let base_from_world = world_from_base.inverse();
        let expert = ScriptedExpert::turned(self.cfg.skill, &self.cfg.layout, ref_point, yaw_rad);
        let mut q = *q0;
        let mut from = self.model.base_from_tcp(q0).translation.vector;
        // The expert turns the hand with a turned object (the base stands upright).
        let rot_in_base = &if yaw_rad == 0.0 {
            *rot_in_base
        } else {
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad) * rot_in_base
        };
        for w in expert.waypoints() {
            let to = base_from_world * Point3::from(*w);
            let n = ((to.coords - from).norm() / PATH_STEP_M).ceil().max(1.0) as usize;
            for k in 1..=n {
                let p = from + (to.coords - from) * (k as f64 / n as f64);
                let target = Isometry3::from_parts(Translation3::from(p), *rot_in_base);
                match arm.inverse_kinematics(&target, &q, PATH_TOLERANCE_M, PATH_TOLERANCE_RAD) {
                    Ok(next) => q = next,
                    Err(_) => return false,
                }
            }
            from = to.coords;
        }
        true
    }

    /// Whether the desk, moved by `offset` and turned by `yaw_rad` about its top's centre,
    /// keeps `BASE_CLEARANCE_M` between its footprint and the robot's base.
    fn desk_clears_base(&self, offset: &Vector3<f64>, yaw_rad: f64) -> bool {
        let desk = &self.cfg.layout.desk;
        let base = self.cfg.layout.robot.base_pos_in_world;
        // The base in the desk's frame (its axes turned with it).
        let rel = Vector3::new(
            base[0] - (desk.top_center_in_world[0] + offset[0]),
            base[1] - (desk.top_center_in_world[1] + offset[1]),
            0.0,
        );
        let rel = Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw_rad) * rel;
        let gap = |axis: usize| (rel[axis].abs() - desk.size_m[axis] / 2.0).max(0.0);
        gap(0).hypot(gap(1)) >= BASE_CLEARANCE_M
    }

    fn reset_impl(&mut self, seed: u64, options: &ResetOptions) -> Result<Observation> {
        options.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sk = self.cfg.layout.skill(self.cfg.skill);
        let ready = JointVector::from(READY_POSE_RAD);
        // A displaced desk can put the skill's start out of the arm's reach (a hard level
        // moving it 30 cm away, say): then the desk is displaced again, by a new distance
        // in the level's range and a new direction.
        let mut placement_attempt = 0;
        // Only a random displacement is drawn again; an exact offset is taken as asked.
        let random = options.desk_offset_m.is_none() && options.displacement.is_some();
        let (placement, ref_point, q0, start_rot_in_base, start_turned) = loop {
            let desk_offset = match (options.desk_offset_m, options.displacement) {
                (Some([x, y]), _) => {
                    if !(x.is_finite() && y.is_finite()) {
                        return Err(Error::Scene(format!("desk offset ({x}, {y}) m is not finite")));
                    }
                    Vector3::new(x, y, 0.0)
                }
                (None, Some(d)) => {
                    let dist = rng.gen_range(d.min_m..=d.max_m);
                    let angle = rng.gen_range(0.0..std::f64::consts::TAU);
                    Vector3::new(dist * angle.cos(), dist * angle.sin(), 0.0)
                }
                (None, None) => Vector3::zeros(),
            };
            // The turn: as asked, else drawn from the displacement's range (none unless it
            // has one: the paper's levels only move the desk, and draw no number for it).
            let (desk_yaw_rad, yaw_drawn) = match (options.desk_yaw_rad, options.displacement) {
                (Some(yaw), _) => (yaw, false),
                (None, Some(d)) if d.yaw_max_rad > 0.0 => (rng.gen_range(-d.yaw_max_rad..=d.yaw_max_rad), true),
                _ => (0.0, false),
            };
            // A desk pushed into the robot's base would make the physics blow up: displace
            // (or turn) it again (the base stands clear of the unmoved, unturned desk in every
            // layout); a placement asked for exactly is an error.
            if !self.desk_clears_base(&desk_offset, desk_yaw_rad) {
                if (random || yaw_drawn) && placement_attempt < MAX_PLACEMENTS {
                    placement_attempt += 1;
                    continue;
                }
                if !random {
                    let (x, y) = (desk_offset.x, desk_offset.y);
                    let turned = if desk_yaw_rad == 0.0 {
                        String::new()
                    } else {
                        format!(" and turned by {:.0} degrees", desk_yaw_rad.to_degrees())
                    };
                    return Err(Error::Scene(format!(
                        "a desk moved by ({x:.2}, {y:.2}) m{turned} comes within {BASE_CLEARANCE_M} m of the robot's base"
                    )));
                }
            }
            let n = options.ref_point_noise_m;
            let object_offset = if n > 0.0 {
                Vector3::new(rng.gen_range(-n..=n), rng.gen_range(-n..=n), 0.0)
            } else {
                Vector3::zeros()
            };
            let placement = Placement {
                desk_offset,
                desk_yaw_rad,
                object_offset,
                object: Some(self.cfg.skill),
            };
            // Where the skill's reference point will be, from a scene built with the arm at rest.
            let probe = Scene::build(&self.cfg.layout, &placement, &ready, self.model.finger_max_m * 2.0)?;
            // The offset is the object's own: it turns with the desk (unturned, the identity,
            // which leaves it as it is to the bit).
            let ref_point =
                Self::anchor(&probe.parts, self.cfg.skill) + placement.turn() * Vector3::from(sk.ref_point_offset_m);
            // A start the arm cannot reach (rare, at the noise's tails) is drawn again.
            let mut attempt = 0;
            let found = loop {
                let noise = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal) * options.start_noise_m);
                let start = ref_point + Vector3::from(sk.start_offset_m) + noise;
                let target = probe.robot.world_from_base.inverse()
                    * Isometry3::from_parts(Translation3::from(start), self.tcp_rot_in_world);
                match self.start_joints(&target) {
                    Ok(found) => break Ok(found),
                    Err(e) if attempt >= 20 => break Err(e),
                    Err(_) => attempt += 1,
                }
            };
            match found {
                // A desk displaced so far that the arm, from its start posture, cannot follow
                // the task's path (the expert's waypoints: the button's top out of reach with
                // the gripper pointing down, a door handle beyond the arm's reach), or can
                // start only with its hand turned half a turn (the wrist camera facing away),
                // is displaced again: the study measures how a skill finds the displaced
                // object, not where the arm ends.
                Ok(start)
                    if random
                        && placement_attempt < MAX_PLACEMENTS
                        && (start.half_turn
                            || !self.task_path_reachable(
                                &probe.robot.world_from_base,
                                ref_point,
                                desk_yaw_rad,
                                &start.q,
                                &start.rot_in_base,
                            )) =>
                {
                    placement_attempt += 1
                }
                Ok(start) => break (placement, ref_point, start.q, start.rot_in_base, start.half_turn),
                Err(_) if random && placement_attempt < MAX_PLACEMENTS => placement_attempt += 1,
                Err(e) => {
                    let skill = self.cfg.skill;
                    let object = match skill {
                        SkillKind::Drawer => "drawer.front_center_in_world",
                        SkillKind::Button => "button.top_center_in_world",
                        SkillKind::Door => "door.cabinet_bottom_center_in_world",
                    };
                    return Err(Error::Scene(format!(
                        "scene `{}`: the {skill} skill's start near ({:.3}, {:.3}, {:.3}) m is out of the arm's reach ({e}); check the layout's `{object}`, `skills.{skill}.start_offset_m` and `robot.base_pos_in_world`",
                        self.cfg.layout.name,
                        ref_point.x + sk.start_offset_m[0],
                        ref_point.y + sk.start_offset_m[1],
                        ref_point.z + sk.start_offset_m[2],
                    )));
                }
            }
        };
        self.gripper = self.cfg.skill.gripper();
        let width = self.finger_target(self.gripper) * 2.0;
        let mut scene = Scene::build(&self.cfg.layout, &placement, &q0, width)?;
        // One settling step so the query pipeline sees every collider.
        scene.drive(&self.model, &JointVector::zeros(), width / 2.0);
        scene.world.step();
        self.scene = Some(scene);
        self.controller.reset_with_orientation(&q0, start_rot_in_base);
        self.render = options.render;
        self.steps = 0;
        self.led_on = false;
        self.prev_button_depth = 0.0;
        self.success = false;
        self.ref_point = ref_point;
        self.desk_offset = Some(placement.desk_offset);
        self.desk_yaw_rad = placement.desk_yaw_rad;
        self.start_turned = start_turned;
        self.diverged = false;
        let obs = self.observe()?;
        self.last_obs = Some(obs.clone());
        Ok(obs)
    }

    fn step_impl(&mut self, action: &Action) -> Result<StepResult> {
        action.validate()?;
        if self.scene.is_none() {
            return Err(Error::Scene("step before reset".into()));
        }
        if self.diverged {
            return Err(diverged());
        }
        let base_from_world = self.world_from_base().inverse();
        let v_base = base_from_world.rotation * Vector3::from(action.ee_vel_in_world);
        let dt = 1.0 / (self.cfg.control_hz * self.cfg.substeps as f64);
        let finger = self.finger_target(action.gripper);
        for _ in 0..self.cfg.substeps {
            let scene = self.scene.as_mut().ok_or_else(|| Error::Scene("no scene".into()))?;
            let (q, _, _) = scene.joint_state();
            if action.ee_yaw_rate_rad_s != 0.0 {
                // The base stands upright: its vertical is the world's.
                self.controller.turn_target(&q, action.ee_yaw_rate_rad_s * dt);
            }
            let qd = self.controller.command(&q, &v_base, dt)?;
            scene.drive(&self.model, &qd, finger);
            let t = std::time::Instant::now();
            scene.world.step();
            self.timing.physics_secs += t.elapsed().as_secs_f64();
            self.timing.physics_substeps += 1;
            if !scene.joint_state().0.iter().all(|q| q.is_finite()) {
                // The arm was driven into something hard enough to blow the solver up: the
                // episode ends as a failure (stepping it again would panic inside rapier).
                self.diverged = true;
                self.timing.diverged_episodes += 1;
                let observation = self.last_obs.clone().ok_or_else(diverged)?;
                return Ok(StepResult {
                    observation,
                    reward: 0.0,
                    success: false,
                    done: true,
                });
            }
            let depth = scene.button_depth_m();
            let switch = self.cfg.layout.button.switch_depth_m;
            if self.prev_button_depth < switch && depth >= switch {
                self.led_on = true;
            }
            self.prev_button_depth = depth;
        }
        self.steps += 1;
        let scene = self.scene()?;
        let success = match self.cfg.skill {
            SkillKind::Drawer => scene.drawer_opening_m() > DRAWER_SUCCESS_M,
            SkillKind::Door => scene.door_angle_rad() > DOOR_SUCCESS_RAD,
            SkillKind::Button => self.led_on,
        };
        self.success |= success;
        let observation = self.observe()?;
        self.last_obs = Some(observation.clone());
        Ok(StepResult {
            observation,
            reward: if success { 1.0 } else { 0.0 },
            success,
            done: success || self.steps >= self.cfg.max_steps,
        })
    }
}

impl Env for SimEnv {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<Observation> {
        Ok(self.reset_impl(seed, options)?)
    }

    fn step(&mut self, action: &Action) -> kisgmm_core::Result<StepResult> {
        Ok(self.step_impl(action)?)
    }

    fn control_hz(&self) -> f64 {
        self.cfg.control_hz
    }

    fn max_steps(&self) -> usize {
        self.cfg.max_steps
    }

    fn wrist_frame(&mut self) -> kisgmm_core::Result<Option<CameraFrame>> {
        let t = std::time::Instant::now();
        let frame = self.render_wrist()?;
        self.timing.renders += 1;
        self.timing.render_secs += t.elapsed().as_secs_f64();
        Ok(Some(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_kinematics_match_the_simulated_bodies() {
        let layout = Layout::load_scene("A").unwrap();
        let mut e = SimEnv::new(SimConfig::new(layout, SkillKind::Drawer)).unwrap();
        e.reset(0, &ResetOptions::default()).unwrap();
        for _ in 0..10 {
            e.step(&Action::velocity([0.05, -0.03, 0.02])).unwrap();
        }
        let model = e.tcp_in_world().unwrap().translation.vector;
        let bodies = e.scene.as_ref().unwrap().tcp_from_bodies().unwrap();
        assert!((model - bodies).norm() < 1e-5, "model {model} vs bodies {bodies}");
    }

    /// The start-pose memo against solving every start afresh: the drawer's starts in scene C
    /// are the hard ones (most fail from several IK seeds before one reaches).
    #[test]
    fn a_remembered_start_is_the_start_solved_afresh() {
        let layout = Layout::load_scene("C").unwrap();
        let mut e = SimEnv::new(SimConfig::new(layout, SkillKind::Drawer)).unwrap();
        let options = ResetOptions::default();
        let forget = || START_POSES.with(|m| *m.borrow_mut() = StartPoseMemo::default());
        let state = |e: &SimEnv| {
            let (q, qd, _) = e.scene.as_ref().unwrap().joint_state();
            (
                q.map(f64::to_bits),
                qd.map(f64::to_bits),
                e.start_turned,
                e.ref_point.map(f64::to_bits),
            )
        };
        forget();
        let mut solved = Vec::new();
        for seed in 0..12 {
            e.reset(seed, &options).unwrap();
            solved.push(state(&e));
        }
        let remembered = START_POSES.with(|m| m.borrow().poses.len());
        assert!(remembered >= 3, "only {remembered} of 12 starts were hard to solve");
        for (seed, want) in solved.iter().enumerate() {
            e.reset(seed as u64, &options).unwrap();
            assert_eq!(&state(&e), want, "seed {seed}");
        }
        // A memo of another model is not used: the arm's joint 1 limit moved makes another.
        let mut other = e.model.clone();
        other.upper_rad[0] -= 0.1;
        let key = StartPoseMemo::key(&Isometry3::identity());
        START_POSES.with(|m| {
            let mut m = m.borrow_mut();
            m.insert(&e.model, key, Err((1e-3, 0.5)));
            assert!(m.get(&e.model, &key).is_some() && m.get(&other, &key).is_none());
            m.insert(&other, key, Err((1e-3, 0.4)));
            assert_eq!(m.poses.len(), 1, "the first model's starts were dropped");
        });
        forget();
    }

    /// Depth per pixel by one ray each through rapier's query pipeline (the renderer's
    /// visibility, done the slow and obvious way).
    fn depth_by_query_pipeline(scene: &Scene, cam: &CameraModel, hide_arm: bool) -> Vec<f32> {
        use crate::convert::vec_to_rapier;
        use rapier3d::prelude::*;
        let qp = scene
            .world
            .query_pipeline_with_filter(crate::render::camera_filter(hide_arm));
        let k = cam.intrinsics;
        let rot = cam.world_from_camera.rotation.to_rotation_matrix();
        let origin = vec_to_rapier(&cam.world_from_camera.translation.vector);
        let mut depth = Vec::new();
        for v in 0..k.height {
            for u in 0..k.width {
                let dir_cam =
                    kisgmm_core::nalgebra::Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let dir = vec_to_rapier(&(rot * dir_cam));
                let ray = Ray::new(origin + dir * cam.near_m as f32, dir);
                let hit = qp.cast_ray(&ray, (cam.far_m - cam.near_m) as f32, true);
                // parry casts rays on cylinders iteratively, a few millimetres off at the rim:
                // no reference there (the closed form is checked against parry in render.rs).
                let exact = hit.is_none_or(|(h, _)| scene.world.colliders[h].shape().as_cylinder().is_none());
                depth.push(match hit {
                    _ if !exact => f32::NAN,
                    Some((_, toi)) => toi + cam.near_m as f32,
                    None => 0.0,
                });
            }
        }
        depth
    }

    /// The renderer's fast paths (the AVX2 build, runs of pixels shaded together on a box face
    /// or off a plain collider's faces, the display pass) against the baseline build and the
    /// per-pixel shading: the same linear values, bytes and depths, in scenes A-D and in scene A
    /// with every texture on every surface, from the wrist (without and with shadow rays) and
    /// the static camera, the LED off and on.
    #[test]
    fn every_way_of_drawing_a_frame_gives_the_same_bits() {
        let mut cases: Vec<(Layout, SkillKind)> = [
            ("A", SkillKind::Drawer),
            ("B", SkillKind::Button),
            ("C", SkillKind::Door),
            ("D", SkillKind::Drawer),
        ]
        .map(|(s, k)| (Layout::load_scene(s).unwrap(), k))
        .into();
        for texture in crate::layout::TEXTURES {
            let mut l = Layout::load_scene("A").unwrap();
            for s in [
                &mut l.desk.surface,
                &mut l.drawer.surface,
                &mut l.drawer.handle_surface,
                &mut l.button.surface,
                &mut l.door.cabinet_surface,
                &mut l.door.surface,
                &mut l.door.handle_surface,
                &mut l.lighting.floor,
            ] {
                s.texture = texture.to_string();
            }
            cases.push((l, SkillKind::Button));
        }
        let mut compared = 0;
        for (case, (layout, skill)) in cases.into_iter().enumerate() {
            let mut e = SimEnv::new(SimConfig::new(layout, skill)).unwrap();
            let opts = ResetOptions {
                displacement: Some(kisgmm_core::Displacement::EASY),
                ..ResetOptions::default()
            };
            e.reset(3, &opts).unwrap();
            for step in 0..24 {
                let t = step as f64 * 0.3;
                e.step(&Action::velocity([0.06 * t.sin(), 0.08 * t.cos(), -0.05]))
                    .unwrap();
                if step % 8 != 7 {
                    continue;
                }
                e.led_on = step % 16 == 15;
                let tcp = e.tcp_in_world().unwrap();
                let wrist = e.wrist_camera_at(&tcp);
                for (cam, shadows, hide_arm) in [
                    (&wrist, false, true),
                    (&wrist, true, true),
                    (&e.static_camera(), true, false),
                ] {
                    let state = crate::render::RenderState {
                        led_on: e.led_on,
                        shadows,
                        hide_arm,
                    };
                    let frames = crate::render::frames_by_every_path(e.scene().unwrap(), cam, &state);
                    let (_, first_lin, first) = &frames[0];
                    for (path, lin, frame) in &frames[1..] {
                        let what = format!("case {case}, step {step}, shadows {shadows}, hide_arm {hide_arm}: {path}");
                        let lin_off = first_lin.iter().zip(lin).position(|(a, b)| a.to_bits() != b.to_bits());
                        assert_eq!(lin_off, None, "{what}: first differing linear value");
                        assert_eq!(first_lin.len(), lin.len());
                        let rgb_off = first.rgb.iter().zip(&frame.rgb).position(|(a, b)| a != b);
                        assert_eq!(rgb_off, None, "{what}: first differing byte");
                        let depth_off =
                            (first.depth_m.iter().zip(&frame.depth_m)).position(|(a, b)| a.to_bits() != b.to_bits());
                        assert_eq!(depth_off, None, "{what}: first differing depth");
                        assert_eq!(
                            (first.rgb.len(), first.depth_m.len()),
                            (frame.rgb.len(), frame.depth_m.len())
                        );
                    }
                    compared += 1;
                }
            }
        }
        assert_eq!(compared, 10 * 3 * 3);
    }

    #[test]
    fn rendered_depth_matches_rays_cast_through_the_query_pipeline() {
        for (scene, skill) in [
            ("A", SkillKind::Drawer),
            ("B", SkillKind::Button),
            ("C", SkillKind::Door),
            ("D", SkillKind::Drawer),
        ] {
            let layout = Layout::load_scene(scene).unwrap();
            let mut e = SimEnv::new(SimConfig::new(layout, skill)).unwrap();
            let opts = ResetOptions {
                displacement: Some(kisgmm_core::Displacement::EASY),
                ..ResetOptions::default()
            };
            e.reset(7, &opts).unwrap();
            let mut checked = 0;
            for step in 0..40 {
                let t = step as f64 * 0.3;
                e.step(&Action::velocity([0.06 * t.sin(), 0.08 * t.cos(), -0.05]))
                    .unwrap();
                if step % 8 != 7 {
                    continue;
                }
                let tcp = e.tcp_in_world().unwrap();
                for (cam, hide_arm) in [(e.wrist_camera_at(&tcp), true), (e.static_camera(), false)] {
                    let frame = e.render_with(&cam, false, hide_arm).unwrap();
                    let reference = depth_by_query_pipeline(e.scene().unwrap(), &cam, hide_arm);
                    let off = frame
                        .depth_m
                        .iter()
                        .zip(&reference)
                        .filter(|(a, b)| !b.is_nan() && (*a - *b).abs() > 1e-3)
                        .count();
                    // Rays grazing an edge may land either side of it.
                    assert!(
                        off * 1000 <= reference.len(),
                        "scene {scene}, step {step}, hide_arm {hide_arm}: {off} of {} pixels differ",
                        reference.len()
                    );
                    assert!(reference.iter().filter(|d| **d > 0.0).count() * 2 > reference.len());
                    checked += 1;
                }
            }
            assert_eq!(checked, 10);
        }
    }
}
