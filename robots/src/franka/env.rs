//! The Franka robot behind the environment contract: a reset moves the hand to the start,
//! a step passes the safety check, hands the velocity to the 1 kHz loop and waits for the
//! next control tick; success comes from a detector (the operator's key, a reach test).
use std::time::{Duration, Instant};

use kisgmm_core::{Action, CancelToken, Demo, Env, GripperCommand, Observation, ResetOptions, StepResult};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};
use crate::franka::config::RobotConfig;
use crate::franka::link::{ArmState, Command, Hand, Link, Peaks};
use crate::franka::motion::{Safety, norm};

/// The Franka Hand's width when open (m).
const OPEN_WIDTH_M: f64 = 0.08;

/// How an episode on the robot was judged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Success,
    Failure,
    /// Neither: the episode does not count and runs again (a bump, a scene not reset).
    Redo,
}

/// Says when an episode on the robot is decided. Automatic detectors (markers, a force
/// signature) come behind this trait; the operator's key in the terminal workbench is one.
pub trait SuccessDetector: Send {
    /// A new episode starts.
    fn reset(&mut self) {}
    /// After a step: the verdict, once there is one (the episode ends with it).
    fn verdict(&mut self, obs: &Observation) -> Option<Verdict>;
}

/// Success when the hand comes within `tolerance_m` of a point (a reach to a marked point).
#[derive(Clone, Debug, PartialEq)]
pub struct ReachDetector {
    pub target_m: [f64; 3],
    pub tolerance_m: f64,
}

impl SuccessDetector for ReachDetector {
    fn verdict(&mut self, obs: &Observation) -> Option<Verdict> {
        let p = obs.ee_pos_in_world;
        let d = (0..3).map(|i| (p[i] - self.target_m[i]).powi(2)).sum::<f64>().sqrt();
        (d <= self.tolerance_m).then_some(Verdict::Success)
    }
}

/// An operator's verdict, set from another thread (a key in the terminal workbench, a line
/// on the command line); clones share it.
#[derive(Clone, Debug, Default)]
pub struct OperatorVerdict(std::sync::Arc<std::sync::Mutex<Option<Verdict>>>);

impl PartialEq for OperatorVerdict {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl OperatorVerdict {
    /// The verdict on the running episode.
    pub fn set(&self, verdict: Verdict) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(verdict);
    }

    /// The verdict given, if any.
    pub fn get(&self) -> Option<Verdict> {
        *self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl SuccessDetector for OperatorVerdict {
    fn reset(&mut self) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }

    fn verdict(&mut self, _obs: &Observation) -> Option<Verdict> {
        self.get()
    }
}

/// A Franka Panda (or FR3) as an [`Env`].
pub struct FrankaEnv {
    cfg: RobotConfig,
    safety: Safety,
    link: Link,
    hand: Option<Hand>,
    detector: Box<dyn SuccessDetector>,
    period: Duration,
    next_tick: Instant,
    steps: usize,
    verdict: Option<Verdict>,
    /// The joints a reset returns to first: the robot's as it was connected.
    home_q_rad: [f64; 7],
    /// Raised, the reset or step under way stops the hand and fails as cancelled.
    cancel: CancelToken,
}

/// What `kisgmm robot check` prints: the robot's state and the limits in force.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotReport {
    pub state: ArmState,
    pub gripper_width_m: Option<f64>,
    pub config: RobotConfig,
}

/// A demo on the robot being sampled at the control rate: the hand's pose, the gripper and
/// the joints at each tick, anchored at the reference point.
pub struct DemoRecorder {
    demo: Demo,
    control_hz: f64,
}

impl DemoRecorder {
    pub fn new(ref_point_in_world: [f64; 3], control_hz: f64) -> DemoRecorder {
        DemoRecorder {
            demo: Demo {
                t_secs: Vec::new(),
                ee_pos_in_world: Vec::new(),
                ee_quat_in_world: Vec::new(),
                gripper_width_m: Vec::new(),
                n_joints: 7,
                joint_pos_rad: Vec::new(),
                ref_point_in_world,
                wrist: None,
            },
            control_hz,
        }
    }

    /// One sample: the arm's state and the gripper's width at this tick.
    pub fn push(&mut self, s: &ArmState, gripper_width_m: f64) {
        let d = &mut self.demo;
        d.t_secs.push(d.t_secs.len() as f64 / self.control_hz);
        d.ee_pos_in_world.push(s.pos_m);
        d.ee_quat_in_world.push(s.quat);
        d.gripper_width_m.push(gripper_width_m);
        d.joint_pos_rad.extend_from_slice(&s.q_rad);
    }

    /// Samples so far.
    pub fn len(&self) -> usize {
        self.demo.t_secs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.demo.t_secs.is_empty()
    }

    pub fn finish(self) -> Demo {
        self.demo
    }
}

fn obs_of(s: &ArmState, gripper_width_m: f64) -> Observation {
    Observation {
        ee_pos_in_world: s.pos_m,
        ee_quat_in_world: s.quat,
        joint_pos_rad: s.q_rad.to_vec(),
        joint_vel_rad_s: s.dq_rad_s.to_vec(),
        gripper_width_m,
        wrist: None,
        // No ground truth on a real robot: a skill is grounded at a marked point.
        ref_point_in_world: None,
        ref_yaw_rad: None,
    }
}

impl FrankaEnv {
    /// Connects to the robot `cfg` names (nothing moves until a reset or a step).
    pub fn connect(cfg: RobotConfig, detector: Box<dyn SuccessDetector>) -> Result<FrankaEnv> {
        cfg.validate().map_err(|(field, problem)| Error::Config {
            path: "robot config".into(),
            field,
            problem,
        })?;
        let link = Link::start(&cfg)?;
        let home_q_rad = link.state()?.q_rad;
        let hand = if cfg.robot.gripper {
            Some(Hand::start(&cfg.robot.address)?)
        } else {
            None
        };
        Ok(FrankaEnv {
            safety: Safety::new(cfg.safety.clone()),
            period: Duration::from_secs_f64(1.0 / cfg.robot.control_hz),
            next_tick: Instant::now(),
            steps: 0,
            verdict: None,
            home_q_rad,
            cancel: CancelToken::new(),
            cfg,
            link,
            hand,
            detector,
        })
    }

    /// The state now and the configuration in force.
    pub fn report(&self) -> Result<RobotReport> {
        Ok(RobotReport {
            state: self.link.state()?,
            gripper_width_m: self.hand.as_ref().map(Hand::width_m),
            config: self.cfg.clone(),
        })
    }

    /// The link's peaks so far: commanded speed and acceleration, the longest gap between
    /// states, how far the hand went outside the box.
    pub fn peaks(&self) -> Peaks {
        self.link.peaks()
    }

    /// Hands the arm to the operator (`true`: the robot's guiding mode, after braking to
    /// rest) or takes it back (`false`: the hand stands where it was left).
    pub fn guide(&mut self, on: bool) -> Result<()> {
        self.link.state()?;
        self.link.command(if on { Command::Guide } else { Command::Hold });
        Ok(())
    }

    /// A demo by hand-guiding: with the arm in guiding mode ([`FrankaEnv::guide`]), the hand's
    /// pose sampled at the control rate from now until `done` says so (asked every step),
    /// anchored at `ref_point_in_world`. A lost link is an error, and the demo being
    /// recorded goes with it.
    pub fn record_guided(&mut self, ref_point_in_world: [f64; 3], done: &dyn Fn() -> bool) -> Result<Demo> {
        let mut demo = DemoRecorder::new(ref_point_in_world, self.cfg.robot.control_hz);
        let mut tick = Instant::now();
        loop {
            let s = self.link.state()?;
            demo.push(&s, self.width());
            if done() {
                return Ok(demo.finish());
            }
            tick += self.period;
            self.wait(tick)?;
        }
    }

    /// One control tick of keyboard teleop: the operator's velocity `v_m_s` confined to
    /// the workspace box and the speed limit ([`Safety::confine`]: a jog into a wall stops at
    /// it), passed through the same safety check as a skill's command, handed to the 1 kHz
    /// loop (a zero velocity holds the hand where it comes to rest), the hand told `gripper`;
    /// then the wait for the next tick. Returns the state after it. A refused command (not
    /// finite) stops the hand and is an error, as in [`Env::step`].
    pub fn teleop_tick(&mut self, v_m_s: [f64; 3], gripper: GripperCommand) -> Result<ArmState> {
        self.check_cancel()?;
        let s = self.link.state()?;
        let dt = self.period.as_secs_f64();
        let v = self.safety.confine(v_m_s, s.pos_m, dt);
        self.checked(v, s.pos_m, dt)?;
        self.link.command(if v == [0.0; 3] {
            Command::Hold
        } else {
            Command::Velocity {
                v_m_s: v,
                at: Instant::now(),
            }
        });
        self.command_hand(gripper)?;
        self.next_control_tick()?;
        self.link.state()
    }

    /// The safety check on a velocity about to be commanded: a refused one never reaches the
    /// link, and the hand stops smoothly instead.
    fn checked(&self, v_m_s: [f64; 3], pos_m: [f64; 3], dt_secs: f64) -> Result<()> {
        self.safety
            .check(v_m_s, pos_m, dt_secs)
            .inspect_err(|_| self.link.command(Command::Hold))
    }

    /// The Franka Hand told to open or close (nothing without a hand); an error where the
    /// hand failed since the last command.
    fn command_hand(&self, gripper: GripperCommand) -> Result<()> {
        match &self.hand {
            Some(h) => h.command(match gripper {
                GripperCommand::Open => OPEN_WIDTH_M,
                GripperCommand::Close => 0.0,
            }),
            None => Ok(()),
        }
    }

    /// Waits for the next control tick. Behind by more than a tick, the clock starts again
    /// from now.
    fn next_control_tick(&mut self) -> Result<()> {
        let now = Instant::now();
        if self.next_tick + self.period < now {
            self.next_tick = now;
        }
        self.wait(self.next_tick)?;
        self.next_tick += self.period;
        Ok(())
    }

    /// The Franka Hand's width now (m; 0 without a hand).
    pub fn gripper_width_m(&self) -> f64 {
        self.width()
    }

    /// The flag that cancels a reset or a step of this env (a job's cancel).
    pub fn set_cancel(&mut self, cancel: CancelToken) {
        self.cancel = cancel;
    }

    /// Refuses to go on once cancelled, leaving the hand to a smooth stop.
    fn check_cancel(&self) -> Result<()> {
        if self.cancel.is_cancelled() {
            self.link.command(Command::Hold);
            return Err(Error::Engine(kisgmm_core::Error::Cancelled));
        }
        Ok(())
    }

    /// Recovers from what stopped the robot (a reflex, the contact limit), as the operator
    /// asks: nothing recovers by itself, and until this every step and reset is refused with
    /// the reason. The hand is held where it stands after; an episode starts with a reset.
    pub fn recover(&mut self) -> Result<()> {
        self.link.recover()?;
        self.verdict = None;
        Ok(())
    }

    /// Brings the hand to a smooth stop where it is.
    pub fn hold(&self) {
        self.link.command(Command::Hold);
    }

    /// The verdict on the episode so far (none while it runs undecided).
    pub fn verdict(&self) -> Option<Verdict> {
        self.verdict
    }

    /// The latest state of the arm.
    pub fn state(&self) -> Result<ArmState> {
        self.link.state()
    }

    fn width(&self) -> f64 {
        self.hand.as_ref().map_or(0.0, Hand::width_m)
    }

    /// Polls the state every 10 ms until `done` holds for it (`None`) or `timeout` has gone
    /// by (the last state; the hand is then told to hold). A lost link or a cancel is an
    /// error at once.
    fn poll_until(&self, timeout: Duration, mut done: impl FnMut(&ArmState) -> bool) -> Result<Option<ArmState>> {
        let deadline = Instant::now() + timeout;
        loop {
            self.check_cancel()?;
            let s = self.link.state()?;
            if done(&s) {
                return Ok(None);
            }
            if Instant::now() > deadline {
                self.link.command(Command::Hold);
                return Ok(Some(s));
            }
            self.wait(Instant::now() + Duration::from_millis(10))?;
        }
    }

    /// Waits until `until`, watching the link: a lost link is an error at once.
    fn wait(&self, until: Instant) -> Result<()> {
        loop {
            self.link.state()?;
            let now = Instant::now();
            if now >= until {
                return Ok(());
            }
            std::thread::sleep((until - now).min(Duration::from_millis(5)));
        }
    }

    fn reset_impl(&mut self, seed: u64, options: &ResetOptions) -> Result<Observation> {
        if options.displacement.is_some() || options.desk_offset_m.is_some() {
            return Err(Error::Unsupported(
                "displace the desk (move the objects by hand)".into(),
            ));
        }
        self.link.state()?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut start = self.cfg.start.pos_in_world_m;
        if options.start_noise_m > 0.0 {
            let n = Normal::new(0.0, options.start_noise_m)
                .map_err(|e| Error::Unsupported(format!("use start noise {}: {e}", options.start_noise_m)))?;
            let s = &self.cfg.safety;
            for (i, p) in start.iter_mut().enumerate() {
                *p = (*p + n.sample(&mut rng)).clamp(s.workspace_min_m[i] + 0.01, s.workspace_max_m[i] - 0.01);
            }
        }
        // The joints back where they were at connection, then the hand to its start.
        self.link.command(Command::Home {
            q_rad: self.home_q_rad,
            max_speed_rad_s: 0.5,
        });
        let limit = Duration::from_secs(60);
        if self
            .poll_until(limit, |_| !matches!(self.link.current(), Command::Home { .. }))?
            .is_some()
        {
            return Err(Error::Link(
                "the arm did not return to its home joints within 60 s".into(),
            ));
        }
        self.link.command(Command::GoTo {
            pos_m: start,
            speed_m_s: self.cfg.start.approach_speed_m_s,
        });
        let away = |s: &ArmState| norm(std::array::from_fn(|i| s.pos_m[i] - start[i]));
        let arrived = |s: &ArmState| away(s) <= self.cfg.start.tolerance_m && norm(s.commanded_v_m_s) < 0.005;
        if let Some(s) = self.poll_until(limit, arrived)? {
            return Err(Error::Link(format!(
                "the hand did not reach the start {start:?} within 60 s: it stands at {:?}, {:.3} m away, commanded {:?} m/s (a joint at its limit, or the arm held)",
                s.pos_m,
                away(&s),
                s.commanded_v_m_s
            )));
        }
        self.link.command(Command::Hold);
        if let Some(h) = &self.hand {
            h.command(OPEN_WIDTH_M)?;
        }
        // The episode starts now: a verdict given while the hand went to the start is not
        // about it.
        self.detector.reset();
        self.verdict = None;
        self.steps = 0;
        self.next_tick = Instant::now() + self.period;
        let s = self.link.state()?;
        Ok(obs_of(&s, self.width()))
    }

    fn step_impl(&mut self, action: &Action) -> Result<StepResult> {
        self.check_cancel()?;
        let s = self.link.state()?;
        let dt = self.period.as_secs_f64();
        if action.ee_yaw_rate_rad_s != 0.0 {
            // The robot's loop follows translations only (the hand holds its orientation), so
            // a skill that turns the hand is refused before anything moves.
            self.link.command(Command::Hold);
            return Err(Error::Unsupported(
                "turn the hand (a pose-anchored skill): its velocity loop follows translations only; evaluate point-anchored skills on it".into(),
            ));
        }
        self.checked(action.ee_vel_in_world, s.pos_m, dt)?;
        self.link.command(Command::Velocity {
            v_m_s: action.ee_vel_in_world,
            at: Instant::now(),
        });
        self.command_hand(action.gripper)?;
        self.next_control_tick()?;
        self.steps += 1;
        let s = self.link.state()?;
        let observation = obs_of(&s, self.width());
        self.verdict = self.detector.verdict(&observation);
        let success = self.verdict == Some(Verdict::Success);
        if self.verdict.is_some() {
            self.link.command(Command::Hold);
        }
        Ok(StepResult {
            reward: if success { 1.0 } else { 0.0 },
            success,
            done: self.verdict.is_some() || self.steps >= self.cfg.robot.max_steps,
            observation,
        })
    }
}

impl Env for FrankaEnv {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<Observation> {
        options.validate()?;
        Ok(self.reset_impl(seed, options)?)
    }

    fn step(&mut self, action: &Action) -> kisgmm_core::Result<StepResult> {
        Ok(self.step_impl(action)?)
    }

    fn control_hz(&self) -> f64 {
        self.cfg.robot.control_hz
    }

    fn max_steps(&self) -> usize {
        self.cfg.robot.max_steps
    }
}
