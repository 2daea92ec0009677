//! Jobs on the real Franka (or a simulated FCI server): demos by hand-guiding into the same
//! dataset format as the scenes', and a GMM skill evaluated over episodes that are each saved
//! however they end. The operator takes part through [`Operator`]: a front-end passes the
//! keys pressed (begin and end a demo, touch the reference point, judge an episode).
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub use kisgmm_core::RobotSuccess;
use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{
    Action, DatasetInfo, DatasetWriter, DemoDataset, EmConfig, Env, GripperCommand, JobConfig, Observation,
    RecordSummary, RefPointSource, ResetOptions, RobotJobConfig, RunDir, Skill, SkillFitConfig, SkillKind, SkillPolicy,
    StepResult,
};
use kisgmm_robots::franka::{
    DemoRecorder, EpisodeOutcome, FrankaEnv, OperatorVerdict, ReachDetector, RobotConfig, SuccessDetector, Verdict,
    run_logged_episode,
};

use crate::error::{Error, Result};
use crate::job::{Emitter, JobCtx, JobEvent, JobOutcome, Unit};
use crate::jobs::{MAX_DEMOS, check_count, check_distance, check_point};
use crate::recording::RerunSpec;

/// A key the operator pressed for a robot job.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatorKey {
    /// Start recording a demo (the arm is already in guiding mode).
    Begin,
    /// End the demo being recorded and save it.
    End,
    /// The hand touches the reference point now: it anchors the demos that follow.
    Touch,
    /// The running episode succeeded.
    Success,
    /// The running episode failed.
    Failure,
    /// The running episode (or the demo being recorded) does not count: again.
    Redo,
}

/// The operator's side of a robot job: a front-end presses keys, the job takes them in
/// order; in keyboard teleop it also jogs the hand. Clones share the queue and the jog.
#[derive(Clone, Debug, Default)]
pub struct Operator {
    keys: Arc<Mutex<VecDeque<OperatorKey>>>,
    verdict: OperatorVerdict,
    jog: Arc<Mutex<Jog>>,
}

impl PartialEq for Operator {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.keys, &other.keys)
    }
}

/// The hand's teleop command as the operator last set it.
#[derive(Clone, Copy, Debug)]
struct Jog {
    v_m_s: [f64; 3],
    /// The velocity holds until then (None: at rest).
    until: Option<Instant>,
    gripper: GripperCommand,
}

impl Default for Jog {
    fn default() -> Jog {
        Jog {
            v_m_s: [0.0; 3],
            until: None,
            gripper: GripperCommand::Open,
        }
    }
}

/// How long one jog (a key press) keeps the hand moving. A terminal reports presses and
/// their repeats, never releases, so a jog ends by itself: a held key's repeats (about 30 a
/// second once they start) keep it going, a tap moves the hand this long (1 cm at 0.05 m/s),
/// and the 1 kHz loop ramps every start and stop within the acceleration and jerk limits.
pub const JOG_HOLD: Duration = Duration::from_millis(200);

impl Operator {
    /// A key pressed. A verdict reaches the running episode at once; the others queue.
    pub fn press(&self, key: OperatorKey) {
        match key {
            OperatorKey::Success => self.verdict.set(Verdict::Success),
            OperatorKey::Failure => self.verdict.set(Verdict::Failure),
            OperatorKey::Redo => {
                self.verdict.set(Verdict::Redo);
                self.queue().push_back(key);
            }
            _ => self.queue().push_back(key),
        }
    }

    /// Keyboard teleop: the hand moves at `v_m_s` (base frame) for [`JOG_HOLD`] from now,
    /// replacing any jog before (the safety layer confines it to the workspace box and the
    /// speed limit).
    pub fn jog(&self, v_m_s: [f64; 3]) {
        let mut j = self.jog_state();
        j.v_m_s = v_m_s;
        j.until = Some(Instant::now() + JOG_HOLD);
    }

    /// Keyboard teleop: the hand stops now.
    pub fn stop_jog(&self) {
        self.jog_state().until = None;
    }

    /// Keyboard teleop: the gripper to open or close.
    pub fn set_gripper(&self, gripper: GripperCommand) {
        self.jog_state().gripper = gripper;
    }

    /// The teleop command at `now`: the jog's velocity while it holds, else rest.
    fn jog_at(&self, now: Instant) -> ([f64; 3], GripperCommand) {
        let j = *self.jog_state();
        let v = match j.until {
            Some(until) if now < until => j.v_m_s,
            _ => [0.0; 3],
        };
        (v, j.gripper)
    }

    fn jog_state(&self) -> std::sync::MutexGuard<'_, Jog> {
        self.jog.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn queue(&self) -> std::sync::MutexGuard<'_, VecDeque<OperatorKey>> {
        self.keys.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn next(&self) -> Option<OperatorKey> {
        self.queue().pop_front()
    }
}

/// How the operator moves the hand while recording demos on the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DemoInput {
    /// Hand-guiding: the robot's guiding mode, the operator moves the hand.
    #[default]
    Guiding,
    /// Keyboard teleop: the operator's jogs ([`Operator::jog`]) drive the hand through the
    /// safety layer at the control rate.
    Keyboard,
}

/// Demos on the robot by hand-guiding or keyboard teleop, each begun and ended by the
/// operator's keys and sampled at the control rate, appended to the dataset `out`.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotRecordSpec {
    /// The robot's TOML file.
    pub config: PathBuf,
    /// The skill the demos show (a task's name, `drawer`, or any other, `reach`).
    pub skill: String,
    pub count: usize,
    pub out: PathBuf,
    /// The reference point, marked or measured beforehand (base frame, m); None: the
    /// operator touches it with the hand (key `Touch`) before the first demo.
    pub ref_point_in_world: Option<[f64; 3]>,
    pub input: DemoInput,
    pub operator: Operator,
}

impl RobotRecordSpec {
    pub(crate) fn title(&self) -> String {
        format!(
            "record {} {} demos on the robot ({}) -> {}",
            self.count,
            self.skill,
            match self.input {
                DemoInput::Guiding => "hand-guided",
                DemoInput::Keyboard => "keyboard teleop",
            },
            self.out.display()
        )
    }

    pub fn validate(&self) -> Result<()> {
        check_count("count", self.count, MAX_DEMOS)?;
        if self.skill.trim().is_empty() {
            return Err(Error::invalid("skill", "give the skill's name"));
        }
        match self.ref_point_in_world {
            Some(p) => check_point("ref_point", p),
            None => Ok(()),
        }
    }
}

/// A GMM skill on the robot anchored at a marked reference point, over `episodes` episodes
/// from seed `seed`; every episode is saved under `out/episodes/` however it ends.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotEvaluateSpec {
    pub config: PathBuf,
    pub skill_file: PathBuf,
    /// The reference point in the robot's base frame (m), marked or measured.
    pub ref_point_in_world: [f64; 3],
    pub episodes: usize,
    pub seed: u64,
    /// Standard deviation of the start per axis (m).
    pub start_noise_m: f64,
    pub success: RobotSuccess,
    pub out: PathBuf,
    pub operator: Operator,
}

impl RobotEvaluateSpec {
    pub(crate) fn title(&self) -> String {
        format!(
            "evaluate {} on the robot over {} episodes -> {}",
            self.skill_file.display(),
            self.episodes,
            self.out.display()
        )
    }

    pub fn validate(&self) -> Result<()> {
        check_count("episodes", self.episodes, MAX_DEMOS)?;
        check_distance("start_noise_m", self.start_noise_m)?;
        if let RobotSuccess::Reach { tolerance_m } = self.success {
            check_distance("reach_tolerance_m", tolerance_m)?;
        }
        check_point("ref_point", self.ref_point_in_world)
    }
}

/// What a robot job reports besides progress.
#[derive(Clone, Debug, PartialEq)]
pub enum RobotEvent {
    /// Connected; the hand is at `pos_m`.
    Connected { address: String, pos_m: [f64; 3] },
    /// What the job waits for from the operator.
    Prompt(String),
    /// The operator touched the reference point.
    Touched { pos_m: [f64; 3] },
    /// Keyboard teleop, a few times a second: where the hand is, and the samples of the demo
    /// being recorded (None: not recording). Shown, not logged.
    Hand {
        pos_m: [f64; 3],
        recording_steps: Option<usize>,
    },
    /// A demo was saved.
    DemoSaved { path: PathBuf, steps: usize },
    /// An episode ended and was saved.
    Episode {
        episode: usize,
        outcome: EpisodeOutcome,
        steps: usize,
        path: PathBuf,
    },
}

impl std::fmt::Display for RobotEvent {
    /// The line a front-end logs for the event.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p3 = |p: &[f64; 3]| format!("({:.4}, {:.4}, {:.4}) m", p[0], p[1], p[2]);
        match self {
            RobotEvent::Connected { address, pos_m } => write!(f, "connected to {address}; the hand at {}", p3(pos_m)),
            RobotEvent::Prompt(p) => write!(f, "> {p}"),
            RobotEvent::Touched { pos_m } => write!(f, "reference point touched at {}", p3(pos_m)),
            RobotEvent::Hand { pos_m, recording_steps } => match recording_steps {
                Some(n) => write!(f, "the hand at {}, recording ({n} steps)", p3(pos_m)),
                None => write!(f, "the hand at {}", p3(pos_m)),
            },
            RobotEvent::DemoSaved { path, steps } => write!(f, "saved {} ({steps} steps)", path.display()),
            RobotEvent::Episode {
                episode,
                outcome,
                steps,
                path,
            } => write!(
                f,
                "episode {episode}: {outcome:?} after {steps} steps ({})",
                path.display()
            ),
        }
    }
}

fn connect(config: &std::path::Path, detector: Box<dyn SuccessDetector>, ctx: &JobCtx) -> Result<FrankaEnv> {
    let cfg = RobotConfig::load(config)?;
    let address = cfg.robot.address.clone();
    let env = FrankaEnv::connect(cfg, detector)?;
    let pos_m = env.state()?.pos_m;
    ctx.emit(JobEvent::Robot(RobotEvent::Connected { address, pos_m }));
    Ok(env)
}

/// How often keyboard teleop tells the front-end where the hand is.
const HAND_SHOWN_EVERY: Duration = Duration::from_millis(200);

/// How often a waiting job looks at the operator's keys and the cancel flag.
const KEY_POLL: Duration = Duration::from_millis(10);

pub(crate) fn record(spec: &RobotRecordSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let mut env = connect(&spec.config, Box::new(spec.operator.verdict.clone()), ctx)?;
    let info = DatasetInfo {
        skill: spec.skill.clone(),
        scene: "robot".into(),
        control_hz: kisgmm_core::Env::control_hz(&env),
        robot: "panda".into(),
        camera: None,
    };
    let mut writer = DatasetWriter::open_or_create(&spec.out, info)?;
    let mut summary = RecordSummary {
        recorded: 0,
        failures: 0,
        first_seed: 0,
        next_seed: 0,
        in_dataset: writer.len(),
    };
    let mut ref_point = spec.ref_point_in_world;
    let keyboard = spec.input == DemoInput::Keyboard;
    if keyboard {
        env.hold();
    } else {
        env.guide(true)?;
    }
    ctx.progress(0, spec.count, Unit::Demos);
    let moves = if keyboard { "drive" } else { "guide" };
    let prompt = |ref_point: Option<[f64; 3]>| {
        ctx.emit(JobEvent::Robot(RobotEvent::Prompt(match ref_point {
            None => format!("{moves} the hand onto the reference point and press touch"),
            Some(_) => format!("{moves} the hand to the start, press begin, demonstrate, press end"),
        })));
    };
    prompt(ref_point);
    // Keyboard teleop: the demo being recorded, sampled at each control tick.
    let mut teleop_demo: Option<DemoRecorder> = None;
    let mut last_shown = Instant::now();
    let save = |demo: kisgmm_core::Demo, summary: &mut RecordSummary, writer: &mut DatasetWriter| -> Result<()> {
        if demo.len() < 2 {
            summary.failures += 1;
            ctx.emit(JobEvent::Log("demo dropped (under two samples)".into()));
            return Ok(());
        }
        let input = if keyboard {
            kisgmm_core::OperatorInput::Teleop
        } else {
            kisgmm_core::OperatorInput::HandGuided
        };
        let origin = kisgmm_core::DemoOrigin {
            input,
            episode_seed: None,
            desk_offset_m: [0.0; 2],
            desk_yaw_rad: 0.0,
        };
        let path = writer.append_with_origin(&demo, origin)?;
        summary.recorded += 1;
        summary.in_dataset = writer.len();
        ctx.emit(JobEvent::Robot(RobotEvent::DemoSaved {
            path,
            steps: demo.len(),
        }));
        ctx.progress(summary.recorded, spec.count, Unit::Demos);
        Ok(())
    };
    let result = (|| -> Result<()> {
        while summary.recorded < spec.count {
            ctx.cancel.check()?;
            env.state()?;
            match spec.operator.next() {
                Some(OperatorKey::Touch) => {
                    let p = env.state()?.pos_m;
                    ref_point = Some(p);
                    // Kept in the dataset at once: a cancel later does not lose it.
                    writer.set_marked_ref_point(Some(kisgmm_core::MarkedRefPoint {
                        pos_in_world: p,
                        camera: "touch".into(),
                        pixel: [0.0, 0.0],
                    }))?;
                    ctx.emit(JobEvent::Robot(RobotEvent::Touched { pos_m: p }));
                    prompt(ref_point);
                }
                Some(OperatorKey::Begin) if keyboard => match ref_point {
                    None => prompt(ref_point),
                    Some(x_star) => {
                        ctx.emit(JobEvent::Log("recording".into()));
                        teleop_demo = Some(DemoRecorder::new(x_star, kisgmm_core::Env::control_hz(&env)));
                    }
                },
                Some(OperatorKey::End) if keyboard => {
                    if let Some(demo) = teleop_demo.take() {
                        save(demo.finish(), &mut summary, &mut writer)?;
                        prompt(ref_point);
                    }
                }
                Some(OperatorKey::Redo) if keyboard => {
                    if teleop_demo.take().is_some() {
                        summary.failures += 1;
                        ctx.emit(JobEvent::Log("demo dropped".into()));
                        prompt(ref_point);
                    }
                }
                Some(OperatorKey::Begin) => {
                    let Some(x_star) = ref_point else {
                        prompt(ref_point);
                        continue;
                    };
                    ctx.emit(JobEvent::Log("recording".into()));
                    // Until End (saved), Redo (dropped) or a cancel (dropped, then stopped).
                    let ended = std::cell::Cell::new(None);
                    let demo = env.record_guided(x_star, &|| {
                        if ctx.cancel.is_cancelled() {
                            ended.set(Some(OperatorKey::Redo));
                        } else if let Some(k @ (OperatorKey::End | OperatorKey::Redo)) = spec.operator.next() {
                            ended.set(Some(k));
                        }
                        ended.get().is_some()
                    })?;
                    ctx.cancel.check()?;
                    if ended.get() == Some(OperatorKey::End) {
                        save(demo, &mut summary, &mut writer)?;
                    } else {
                        summary.failures += 1;
                        ctx.emit(JobEvent::Log("demo dropped".into()));
                    }
                    prompt(ref_point);
                }
                // Keys meant for an episode, or an End with nothing begun.
                Some(_) => {}
                None if !keyboard => std::thread::sleep(KEY_POLL),
                None => {}
            }
            if keyboard {
                // One control tick of the operator's jog; the tick paces the loop.
                let (v_m_s, gripper) = spec.operator.jog_at(Instant::now());
                let s = env.teleop_tick(v_m_s, gripper)?;
                if let Some(demo) = teleop_demo.as_mut() {
                    demo.push(&s, env.gripper_width_m());
                }
                if last_shown.elapsed() >= HAND_SHOWN_EVERY {
                    last_shown = Instant::now();
                    ctx.emit(JobEvent::Robot(RobotEvent::Hand {
                        pos_m: s.pos_m,
                        recording_steps: teleop_demo.as_ref().map(DemoRecorder::len),
                    }));
                }
            }
        }
        Ok(())
    })();
    // The arm is taken back from the operator whatever happened (a dead link ignores it).
    if keyboard {
        env.hold();
    } else {
        let _ = env.guide(false);
    }
    result?;
    Ok(JobOutcome::Recorded {
        dataset: spec.out.clone(),
        summary,
    })
}

/// Where episode `episode` is saved: `ep-NNNN.json`, or beside it `ep-NNNN-tryK.json` for a
/// redone one (`tries` redos so far) and for one that an earlier evaluation into the same
/// folder left; `tries` counts the names taken. Nothing is written over.
fn free_episode_path(dir: &std::path::Path, episode: usize, tries: &mut u64) -> PathBuf {
    loop {
        let path = dir.join(match *tries {
            0 => format!("ep-{episode:04}.json"),
            n => format!("ep-{episode:04}-try{n}.json"),
        });
        if !path.exists() {
            return path;
        }
        *tries += 1;
    }
}

pub(crate) fn evaluate(spec: &RobotEvaluateSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let skill = Skill::load(&spec.skill_file)?;
    // A task's skill holds its gripper as in the scenes; any other (a reach) keeps it open.
    let gripper = skill
        .name()
        .parse::<SkillKind>()
        .map_or(GripperCommand::Open, SkillKind::gripper);
    let x_star = spec.ref_point_in_world;
    let skill = skill.with_ref_point_in_world(Vector3::from(x_star));
    let detector: Box<dyn SuccessDetector> = match spec.success {
        RobotSuccess::Operator => Box::new(spec.operator.verdict.clone()),
        RobotSuccess::Reach { tolerance_m } => Box::new(ReachDetector {
            target_m: x_star,
            tolerance_m,
        }),
    };
    let mut env = connect(&spec.config, detector, ctx)?;
    env.set_cancel(ctx.cancel.clone());
    let mut policy = SkillPolicy::new(skill, RefPointSource::Demo, gripper);
    // Under the safety layer's limit, so no command of the skill is refused for its speed.
    policy.max_speed_m_s = policy
        .max_speed_m_s
        .min(env.report()?.config.safety.max_speed_m_s * 0.95);
    let dir = spec.out.join("episodes");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let options = ResetOptions {
        start_noise_m: spec.start_noise_m,
        ..ResetOptions::default()
    };
    let (mut successes, mut failures, mut redone) = (0, 0, 0);
    let mut episode = 0;
    let mut tries = 0u64;
    ctx.progress(0, spec.episodes, Unit::Episodes);
    while episode < spec.episodes {
        let path = free_episode_path(&dir, episode, &mut tries);
        let log = run_logged_episode(
            &mut env,
            &mut policy,
            episode,
            spec.seed + episode as u64,
            &options,
            &path,
            &|| {
                let prompt = match spec.success {
                    RobotSuccess::Operator => format!("episode {episode} runs: judge it with success, failure or redo"),
                    RobotSuccess::Reach { .. } => format!("episode {episode} runs"),
                };
                ctx.emit(JobEvent::Robot(RobotEvent::Prompt(prompt)));
            },
        )?;
        // Drop the Redo key that came with the verdict.
        while spec.operator.next().is_some() {}
        ctx.emit(JobEvent::Robot(RobotEvent::Episode {
            episode,
            outcome: log.outcome.clone(),
            steps: log.steps.len(),
            path: path.clone(),
        }));
        ctx.cancel.check()?;
        match &log.outcome {
            EpisodeOutcome::Success => successes += 1,
            EpisodeOutcome::Failure => failures += 1,
            EpisodeOutcome::Redo => {
                redone += 1;
                tries += 1;
                continue;
            }
            EpisodeOutcome::Aborted(why) => {
                return Err(Error::invalid(
                    "robot",
                    format!(
                        "episode {episode} aborted after {} steps (saved to {}): {why}; recover the robot (`kisgmm robot recover --config {}`, or Desk) and run again",
                        log.steps.len(),
                        path.display(),
                        spec.config.display()
                    ),
                ));
            }
        }
        tries = 0;
        episode += 1;
        ctx.progress(episode, spec.episodes, Unit::Episodes);
    }
    Ok(JobOutcome::RobotEvaluated {
        episodes_dir: dir,
        successes,
        failures,
        redone,
    })
}

/// The robot as a training job sees it. The robot knows no ground truth, so the reference
/// point the operator marked (or touched) stands in for it: a source-scene job grounds its
/// skill there. Commands are slowed to just under the safety layer's speed limit, as a
/// robot evaluation's skill is, so that a refined mixture's faster command is slowed rather
/// than refused (the safety layer still checks every one). An operator-judged episode is
/// announced as it starts.
struct MarkedRobot {
    env: FrankaEnv,
    ref_point_in_world: [f64; 3],
    max_speed_m_s: f64,
    /// Where the prompt to judge each episode goes (None: success is told by a reach).
    judge: Option<Emitter>,
    /// Steps since the episode's reset (its time in a recording).
    steps: usize,
}

impl MarkedRobot {
    fn marked(&self, mut obs: Observation) -> Observation {
        obs.ref_point_in_world = Some(self.ref_point_in_world);
        obs
    }
}

impl Env for MarkedRobot {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<Observation> {
        let obs = self.env.reset(seed, options)?;
        self.steps = 0;
        if let Some(judge) = &self.judge {
            judge.send(JobEvent::Robot(RobotEvent::Prompt(
                "an episode runs: judge it with success or failure".into(),
            )));
        }
        Ok(self.marked(obs))
    }

    fn step(&mut self, action: &Action) -> kisgmm_core::Result<StepResult> {
        let mut a = *action;
        let v = a.ee_vel_in_world;
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if speed > self.max_speed_m_s {
            a.ee_vel_in_world = v.map(|c| c * self.max_speed_m_s / speed);
        }
        let mut r = self.env.step(&a)?;
        self.steps += 1;
        r.observation = self.marked(r.observation);
        Ok(r)
    }

    fn control_hz(&self) -> f64 {
        self.env.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.env.max_steps()
    }
}

/// A robot run in a recording: the hand, its path, the marked point and the agent's
/// decisions; no solids (nothing models the robot's surroundings) and no camera yet.
impl crate::recording::SceneView for MarkedRobot {
    fn scene_parts(&self) -> Vec<kisgmm_sims::ScenePart> {
        Vec::new()
    }

    fn sim_time_secs(&self) -> f64 {
        self.steps as f64 / self.env.control_hz()
    }

    fn ref_point_kind(&self) -> crate::recording::RefPointKind {
        crate::recording::RefPointKind::Marked
    }
}

/// The skill of a robot training run: the run's own once it has one, else fitted to the
/// first `demos.count` demos of the dataset recorded on the robot and saved in the run.
fn robot_skill(cfg: &JobConfig, robot: &RobotJobConfig, run: &RunDir, ctx: &JobCtx) -> Result<Skill> {
    let path = run.skill_path();
    if path.exists() {
        return Ok(Skill::load(&path)?);
    }
    let data = DemoDataset::load(&robot.demos)?;
    let wanted = cfg.skill.to_string();
    if data.info.skill != wanted {
        return Err(Error::invalid(
            "robot.demos",
            format!(
                "{} holds {} demos, the config trains the {wanted} skill",
                robot.demos.display(),
                data.info.skill
            ),
        ));
    }
    if data.demos.len() < cfg.demos.count {
        return Err(Error::invalid(
            "demos.count",
            format!(
                "{} demos asked for, {} holds {}: record more (kisgmm robot record) or ask for fewer",
                cfg.demos.count,
                robot.demos.display(),
                data.demos.len()
            ),
        ));
    }
    let fit = SkillFitConfig {
        components: cfg.components()?,
        em: EmConfig {
            seed: cfg.demos.fit_seed,
            ..EmConfig::default()
        },
    };
    let (skill, _) = Skill::fit(&wanted, &data.demos[..cfg.demos.count], data.info.control_hz, &fit)?;
    skill.save(&path)?;
    ctx.emit(JobEvent::Log(format!(
        "fitted {} components to {} demos of {}",
        skill.gmm().n_components(),
        cfg.demos.count,
        robot.demos.display()
    )));
    Ok(skill)
}

/// Refuses a robot run that cannot start: its episodes judged by the operator and no operator
/// keys with it, no dataset (or no reference point) where the config says, or episodes the
/// agent would cut short of the robot's.
pub(crate) fn check_robot_run(cfg: &JobConfig, robot: &RobotJobConfig, operator: Option<&Operator>) -> Result<()> {
    if robot.success == RobotSuccess::Operator && operator.is_none() {
        return Err(no_judge());
    }
    check_episode_length(cfg, robot)?;
    robot_ref_point(robot).map(|_| ())
}

/// A training episode ends after the agent's `decisions` of `steps_per_decision` control
/// steps, or at the robot's `max_steps`, whichever comes first. The robot config's length is
/// the one its operator chose, so an agent whose decisions end sooner is refused rather than
/// cutting every episode short. The scenes' 4 x 16 steps are 2.1 s at 30 Hz: too short for an
/// operator to judge, and close to what the unrefined reach on the simulated robot takes
/// under the safety layer's speed limit (36-62 steps, measured).
fn check_episode_length(cfg: &JobConfig, robot: &RobotJobConfig) -> Result<()> {
    let robot_cfg = RobotConfig::load(&robot.config)?;
    let agent = &cfg.train.sacgmm;
    let steps = agent.decisions * agent.steps_per_decision;
    let max_steps = robot_cfg.robot.max_steps;
    if steps >= max_steps {
        return Ok(());
    }
    let hz = robot_cfg.robot.control_hz;
    Err(Error::invalid(
        "train.sacgmm.steps_per_decision",
        format!(
            "{} decisions of {} control steps end each episode after {steps} steps ({:.1} s at {hz} Hz), before the robot's max_steps = {max_steps} ({:.1} s) in {}: set steps_per_decision = {}, or the robot's max_steps = {steps}",
            agent.decisions,
            agent.steps_per_decision,
            steps as f64 / hz,
            max_steps as f64 / hz,
            robot.config.display(),
            max_steps.div_ceil(agent.decisions),
        ),
    ))
}

/// The reference point a robot run is grounded at: the config's, else the one its dataset
/// marks.
fn robot_ref_point(robot: &RobotJobConfig) -> Result<[f64; 3]> {
    let Some(summary) = DemoDataset::summary(&robot.demos)? else {
        return Err(Error::invalid(
            "robot.demos",
            format!(
                "{} holds no dataset: record the demos on the robot first (kisgmm robot record)",
                robot.demos.display()
            ),
        ));
    };
    let p = match robot.ref_point_in_world {
        Some(p) => p,
        None => summary.marked_ref_point.map(|m| m.pos_in_world).ok_or_else(|| {
            Error::invalid(
                "robot.ref_point_in_world",
                format!(
                    "{} marks no reference point: touch it while recording, or give ref_point_in_world",
                    robot.demos.display()
                ),
            )
        })?,
    };
    check_point("robot.ref_point_in_world", p)?;
    Ok(p)
}

fn no_judge() -> Error {
    Error::invalid(
        "robot.success",
        "the operator judges this run's episodes, and this front-end passes no operator keys: run it with `kisgmm train` or the terminal workbench, or tell success by a reach",
    )
}

/// A training run on the robot (`scene = "robot"`): SAC-GMM from the demos recorded on it,
/// grounded at the marked reference point, success told by the operator or by a reach. A
/// lost link or a reflex ends the job with its error; the run keeps its latest checkpoint and
/// resumes once the operator has recovered the robot.
pub(crate) fn train(
    cfg: &JobConfig,
    robot: &RobotJobConfig,
    run: &RunDir,
    stop_after: Option<usize>,
    operator: Option<&Operator>,
    rerun: Option<(&RerunSpec, &str)>,
    ctx: &JobCtx,
) -> Result<JobOutcome> {
    let x_star = robot_ref_point(robot)?;
    let detector: Box<dyn SuccessDetector> = match (&robot.success, operator) {
        (RobotSuccess::Operator, Some(op)) => Box::new(op.verdict.clone()),
        (RobotSuccess::Operator, None) => return Err(no_judge()),
        (RobotSuccess::Reach { tolerance_m }, _) => Box::new(ReachDetector {
            target_m: x_star,
            tolerance_m: *tolerance_m,
        }),
    };
    let skill = robot_skill(cfg, robot, run, ctx)?;
    let mut env = connect(&robot.config, detector, ctx)?;
    env.set_cancel(ctx.cancel.clone());
    let max_speed_m_s = env.report()?.config.safety.max_speed_m_s * 0.95;
    let judge = matches!(robot.success, RobotSuccess::Operator).then(|| ctx.emitter());
    let env = MarkedRobot {
        env,
        ref_point_in_world: x_star,
        max_speed_m_s,
        judge,
        steps: 0,
    };
    let start = crate::jobs::train::Start::Source(skill.with_ref_point_in_world(Vector3::from(x_star)));
    let outcome = match rerun {
        None => crate::jobs::train::train_in(cfg, run, stop_after, start, Box::new(env), None, ctx),
        // Recorded as a simulated run is, through the same env wrapper and curves.
        Some((rerun, title)) => {
            crate::jobs::train::train_recorded(cfg, run, stop_after, || Ok(start), env, rerun, title, ctx)
        }
    };
    if let Err(e) = &outcome {
        // A recording that failed needs no recovery of the robot.
        if !e.is_cancelled() && !matches!(e, Error::Recording(_)) {
            ctx.emit(JobEvent::Robot(RobotEvent::Prompt(format!(
                "the run keeps its latest checkpoint: recover the robot (`kisgmm robot recover --config {}`, or Desk), then resume {}",
                robot.config.display(),
                run.path().display()
            ))));
        }
    }
    outcome
}

/// The operator's recovery of the robot of `config` after a reflex (`kisgmm robot recover`,
/// the terminal workbench's x): a connection of its own (a robot job that stopped on the
/// reflex has let the robot go), the robot's automatic error recovery; nothing moves.
pub fn recover_robot(config: &std::path::Path) -> Result<kisgmm_robots::franka::Recovery> {
    let cfg = RobotConfig::load(config)?;
    Ok(kisgmm_robots::franka::recover(&cfg)?)
}

/// Connects to the robot of `config`, reads its state and closes again: what `robot check`
/// shows. Nothing moves.
pub fn check_robot(config: &std::path::Path) -> Result<kisgmm_robots::franka::RobotReport> {
    let cfg = RobotConfig::load(config)?;
    let env = FrankaEnv::connect(
        cfg,
        Box::new(ReachDetector {
            target_m: [0.0; 3],
            tolerance_m: 0.0,
        }),
    )?;
    Ok(env.report()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_evaluation_into_the_same_folder_writes_beside_the_first_never_over_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut tries = 0;
        let first = free_episode_path(dir.path(), 0, &mut tries);
        assert_eq!(first.file_name().unwrap(), "ep-0000.json");
        std::fs::write(&first, "kept").unwrap();
        // A redo of it, then a later run's episode 0 after two files are there.
        let mut tries = 1;
        let redo = free_episode_path(dir.path(), 0, &mut tries);
        assert_eq!(redo.file_name().unwrap(), "ep-0000-try1.json");
        std::fs::write(&redo, "kept").unwrap();
        let mut tries = 0;
        let later = free_episode_path(dir.path(), 0, &mut tries);
        assert_eq!(
            (later.file_name().unwrap().to_str().unwrap(), tries),
            ("ep-0000-try2.json", 2)
        );
        assert_eq!(std::fs::read_to_string(&first).unwrap(), "kept");
        // Another episode number starts at its own plain name.
        let mut tries = 0;
        assert_eq!(
            free_episode_path(dir.path(), 1, &mut tries).file_name().unwrap(),
            "ep-0001.json"
        );
    }

    #[test]
    fn a_jog_holds_for_its_time_then_the_hand_rests_and_a_stop_ends_it_at_once() {
        let op = Operator::default();
        let now = Instant::now();
        assert_eq!(op.jog_at(now), ([0.0; 3], GripperCommand::Open));
        op.jog([0.1, 0.0, 0.0]);
        let t = Instant::now();
        assert_eq!(op.jog_at(t).0, [0.1, 0.0, 0.0]);
        assert_eq!(op.jog_at(t + JOG_HOLD + Duration::from_millis(1)).0, [0.0; 3]);
        // The front-end's clone and the job's share the jog; a new jog replaces the last.
        let job_side = op.clone();
        op.jog([0.0, -0.05, 0.0]);
        assert_eq!(job_side.jog_at(Instant::now()).0, [0.0, -0.05, 0.0]);
        op.stop_jog();
        assert_eq!(job_side.jog_at(Instant::now()).0, [0.0; 3]);
        op.set_gripper(GripperCommand::Close);
        assert_eq!(job_side.jog_at(Instant::now()).1, GripperCommand::Close);
    }
}
