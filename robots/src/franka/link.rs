//! The FCI link: a thread of its own runs franka-rs's 1 kHz Cartesian velocity loop (the
//! client raises the thread that connects to real-time priority, so it is never a caller's)
//! and shares the latest command and state with the env through a mutex.
use std::sync::{Arc, Mutex, MutexGuard, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::franka::config::{Realtime, RobotConfig};
use crate::franka::motion::{Interpolator, Safety, norm};

/// What the loop follows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Command {
    /// Stand still: brake to rest, then keep the hand where it came to rest (an arm that
    /// sags or creeps under a zero velocity, as a simulated one does, is brought back).
    Hold,
    /// A skill's velocity, received at `at` (stale after the configured time: then a stop).
    Velocity { v_m_s: [f64; 3], at: Instant },
    /// Move to a position at up to `speed_m_s` (a reset's move to the start).
    GoTo { pos_m: [f64; 3], speed_m_s: f64 },
    /// Back to a joint configuration, in joint space (the loop brakes to rest, moves every
    /// joint on one smooth profile at up to `max_speed_rad_s`, then holds): what a reset
    /// starts with, so that the drift a Cartesian velocity leaves in the arm's redundant
    /// degree of freedom never adds up over episodes.
    Home { q_rad: [f64; 7], max_speed_rad_s: f64 },
    /// Hand-guiding: the loop brakes to rest, hands the arm to the operator (the robot's
    /// guiding mode, translation free) and only reads its state until another command.
    Guide,
}

/// The robot as the loop last saw it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState {
    /// The FCI's end-effector position and orientation (x, y, z, w) in the base frame.
    pub pos_m: [f64; 3],
    pub quat: [f64; 4],
    pub q_rad: [f64; 7],
    pub dq_rad_s: [f64; 7],
    /// The robot's estimate of the external force on the hand (N; the length of
    /// `O_F_ext_hat_K`'s force part).
    pub ext_force_n: f64,
    /// The velocity the loop commanded at its last tick and its acceleration.
    pub commanded_v_m_s: [f64; 3],
    pub commanded_a_m_s2: [f64; 3],
    /// When the loop last ran.
    pub at: Instant,
}

/// Peaks over the link's life, for tests and the operator's check.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Peaks {
    pub speed_m_s: f64,
    pub accel_m_s2: f64,
    /// The longest time between two states from the robot (ms).
    pub state_gap_ms: f64,
    /// How far outside the workspace box the measured hand went (m): 0 on an arm that
    /// tracks its command (a Panda, to about a millimetre); a simulated arm that lags and
    /// sags adds its tracking error.
    pub outside_m: f64,
}

struct Shared {
    command: Command,
    state: Option<ArmState>,
    /// Why the loop stopped (a reflex, a lost link, the contact force limit); it waits for
    /// the operator's recovery then.
    error: Option<String>,
    /// The operator asked to recover from `error` (cleared by the loop once it tried).
    recover: bool,
    /// The loop is asking the robot for its recovery now: a request can no longer be
    /// withdrawn, its answer is waited for.
    recovering: bool,
    finish: bool,
    peaks: Peaks,
}

fn lock(s: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// The arm as `state` shows it now, with nothing commanded yet.
fn arm_state(state: &::franka::RobotState) -> ArmState {
    ArmState {
        pos_m: [state.O_T_EE[12], state.O_T_EE[13], state.O_T_EE[14]],
        quat: quat_from_cols(&state.O_T_EE),
        q_rad: state.q,
        dq_rad_s: state.dq,
        ext_force_n: norm([state.O_F_ext_hat_K[0], state.O_F_ext_hat_K[1], state.O_F_ext_hat_K[2]]),
        commanded_v_m_s: [0.0; 3],
        commanded_a_m_s2: [0.0; 3],
        at: Instant::now(),
    }
}

/// Stores `arm` as the latest state and the longest gap between two states; `last` is when
/// the previous one came.
fn publish(s: &mut Shared, arm: ArmState, last: &mut Option<Instant>) {
    if let Some(l) = last.replace(arm.at) {
        s.peaks.state_gap_ms = s.peaks.state_gap_ms.max((arm.at - l).as_secs_f64() * 1e3);
    }
    s.state = Some(arm);
}

/// The running loop.
pub(crate) struct Link {
    shared: Arc<Mutex<Shared>>,
    thread: Option<JoinHandle<()>>,
    lost_after: Duration,
    /// The robot's address, for the errors.
    address: String,
}

fn quat_from_cols(m: &[f64; 16]) -> [f64; 4] {
    // Column-major rotation: r(i, j) = m[j * 4 + i].
    let r = |i: usize, j: usize| m[j * 4 + i];
    let rot = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        r(0, 0),
        r(0, 1),
        r(0, 2),
        r(1, 0),
        r(1, 1),
        r(1, 2),
        r(2, 0),
        r(2, 1),
        r(2, 2),
    ));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    [q.i, q.j, q.k, q.w]
}

/// `v` scaled down to length `max` where it is longer.
fn capped(v: [f64; 3], max: f64) -> [f64; 3] {
    let n = norm(v);
    if n > max { v.map(|x| x * max / n) } else { v }
}

/// The angular velocity that turns `now` back to `hold` (both (x, y, z, w)), gently: the
/// rotation between them per second, at most 0.3 rad/s.
fn hold_orientation(hold: [f64; 4], now: [f64; 4]) -> [f64; 3] {
    let q = |a: [f64; 4]| nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a[3], a[0], a[1], a[2]));
    let w = (q(hold) * q(now).inverse()).scaled_axis();
    capped([w.x, w.y, w.z], 0.3)
}

impl Link {
    /// Connects and starts the loop; returns once the robot's first state is in.
    pub fn start(cfg: &RobotConfig) -> Result<Link> {
        let shared = Arc::new(Mutex::new(Shared {
            command: Command::Hold,
            state: None,
            error: None,
            recover: false,
            recovering: false,
            finish: false,
            peaks: Peaks::default(),
        }));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let thread_shared = shared.clone();
        let cfg2 = cfg.clone();
        let thread = std::thread::Builder::new()
            .name("franka-1khz".into())
            .spawn(move || run(cfg2, thread_shared, ready_tx))
            .map_err(|e| Error::Link(format!("cannot start the control thread: {e}")))?;
        let link = Link {
            shared,
            thread: Some(thread),
            lost_after: Duration::from_millis(cfg.safety.lost_link_ms),
            address: cfg.robot.address.clone(),
        };
        match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(Error::Link(format!(
                    "{}: no robot state within 10 s of connecting",
                    cfg.robot.address
                )));
            }
        }
        // The first state of the loop itself.
        let t = Instant::now();
        loop {
            if let Some(e) = link.error() {
                return Err(e);
            }
            if lock(&link.shared).state.is_some() {
                return Ok(link);
            }
            if t.elapsed() > Duration::from_secs(10) {
                return Err(Error::Link(format!(
                    "{}: the control loop never started",
                    cfg.robot.address
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    pub fn command(&self, c: Command) {
        lock(&self.shared).command = c;
    }

    /// The command the loop follows now (a finished `Home` has become `Hold`).
    pub fn current(&self) -> Command {
        lock(&self.shared).command
    }

    /// The loop's error, if it stopped.
    pub fn error(&self) -> Option<Error> {
        lock(&self.shared).error.clone().map(Error::Link)
    }

    pub fn peaks(&self) -> Peaks {
        lock(&self.shared).peaks
    }

    /// Recovers from the error the loop stopped on, as the operator asks (nothing recovers
    /// by itself): the robot's automatic error recovery, then the loop again, holding the
    /// hand where it stands. Ok at once where nothing failed; the error again where the
    /// recovery failed or no fresh state came within 10 s (a lost link does not recover:
    /// its silence is the error); a recovery the robot has begun is waited for past that.
    pub fn recover(&self) -> Result<()> {
        let mut asked = Instant::now();
        {
            let mut s = lock(&self.shared);
            if s.error.is_none() {
                drop(s);
                return self.state().map(|_| ());
            }
            s.recover = true;
        }
        loop {
            {
                let mut s = lock(&self.shared);
                if s.recovering {
                    // The 10 s for a fresh state count from the recovery's end: a slow one
                    // that succeeds is not reported failed while the loop starts again.
                    asked = Instant::now();
                }
                if !s.recover && !s.recovering {
                    if let Some(e) = &s.error {
                        return Err(Error::Link(e.clone()));
                    }
                    if s.state.is_some_and(|st| st.at > asked) {
                        return Ok(());
                    }
                }
                // Withdrawn while the loop has not taken it: a recovery the caller was told
                // failed must not happen later. One the robot is carrying out is waited for
                // (its own network timeouts end it), since it may still succeed.
                if asked.elapsed() > Duration::from_secs(10) && !s.recovering {
                    s.recover = false;
                    return Err(Error::Link(format!(
                        "{}: no state from the robot within 10 s of asking for its recovery",
                        self.address
                    )));
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The latest state, or the reason there is none fresh: the loop's error, or silence for
    /// longer than the lost-link time.
    pub fn state(&self) -> Result<ArmState> {
        let s = lock(&self.shared);
        if let Some(e) = &s.error {
            return Err(Error::Link(e.clone()));
        }
        match s.state {
            Some(st) if st.at.elapsed() <= self.lost_after => Ok(st),
            Some(st) => Err(Error::Link(format!(
                "no state from the robot for {} ms (the link is lost; the hand stops on the robot's side)",
                st.at.elapsed().as_millis()
            ))),
            None => Err(Error::Link("no state from the robot yet".into())),
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        {
            let mut s = lock(&self.shared);
            s.finish = true;
            s.command = Command::Hold;
        }
        if let Some(t) = self.thread.take() {
            // The loop brakes to rest and finishes; a dead link's thread has ended already.
            let _ = t.join();
        }
    }
}

/// Why a robot in `mode` (with `errors` active) takes no motion: a reflex that waits for a
/// recovery, or the user stop pressed. None: it can move.
pub(crate) fn mode_problem(mode: ::franka::RobotMode, errors: &::franka::Errors) -> Option<String> {
    match mode {
        ::franka::RobotMode::Reflex => Some(format!(
            "the robot stands in a reflex ({errors}): clear what it hit, then recover it (`kisgmm robot recover --config FILE`, or Desk) and connect again"
        )),
        ::franka::RobotMode::UserStopped => {
            Some("the user stop is pressed: release it (Desk shows the robot ready again) and connect again".into())
        }
        _ => None,
    }
}

/// What a recovery found and left: the robot's mode before and after.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovery {
    pub mode_before: String,
    pub mode_after: String,
}

/// A connection to the robot `cfg` names, with its real-time setting.
fn connect(cfg: &RobotConfig) -> std::result::Result<::franka::Robot, ::franka::FrankaError> {
    let realtime = match cfg.robot.realtime {
        Realtime::Enforce => ::franka::RealtimeConfig::Enforce,
        Realtime::Ignore => ::franka::RealtimeConfig::Ignore,
    };
    ::franka::Robot::new(&cfg.robot.address, realtime)
}

/// The operator's recovery on a robot not under control here (`kisgmm robot recover`):
/// connects, runs the robot's automatic error recovery where it stands in a reflex, and
/// reads its mode again. Nothing moves.
pub fn recover(cfg: &RobotConfig) -> Result<Recovery> {
    let at = |what: &str, e: ::franka::FrankaError| Error::Link(format!("{}: {what}: {e}", cfg.robot.address));
    let robot = connect(cfg).map_err(|e| at("connecting", e))?;
    let before = robot.read_once().map_err(|e| at("reading its state", e))?;
    if before.robot_mode == ::franka::RobotMode::Reflex {
        robot
            .automatic_error_recovery()
            .map_err(|e| at("the automatic error recovery", e))?;
    }
    let after = robot.read_once().map_err(|e| at("reading its state", e))?;
    if let Some(why) = mode_problem(after.robot_mode, &after.current_errors) {
        return Err(Error::Link(format!("{}: after the recovery, {why}", cfg.robot.address)));
    }
    Ok(Recovery {
        mode_before: format!("{:?}", before.robot_mode),
        mode_after: format!("{:?}", after.robot_mode),
    })
}

fn run(cfg: RobotConfig, shared: Arc<Mutex<Shared>>, ready: mpsc::Sender<Result<()>>) {
    let robot = match connect(&cfg) {
        Ok(r) => r,
        Err(e) => {
            // The receiver may have given up waiting: nothing more to tell.
            let _ = ready.send(Err(Error::Link(format!("{}: {e}", cfg.robot.address))));
            return;
        }
    };
    // The first state: whether the robot can move, and the orientation the loop holds.
    let hold = match robot.read_once() {
        Ok(s) => match mode_problem(s.robot_mode, &s.current_errors) {
            Some(why) => {
                let _ = ready.send(Err(Error::Link(format!("{}: {why}", cfg.robot.address))));
                return;
            }
            None => quat_from_cols(&s.O_T_EE),
        },
        Err(e) => {
            let _ = ready.send(Err(Error::Link(format!(
                "{}: reading the first state: {e}",
                cfg.robot.address
            ))));
            return;
        }
    };
    let r = &cfg.safety.reflex;
    if let Err(e) = robot.set_collision_behavior(
        r.lower_torque_nm,
        r.upper_torque_nm,
        r.lower_torque_nm,
        r.upper_torque_nm,
        r.lower_force_n,
        r.upper_force_n,
        r.lower_force_n,
        r.upper_force_n,
    ) {
        let _ = ready.send(Err(Error::Link(format!("setting the reflex thresholds: {e}"))));
        return;
    }
    let _ = ready.send(Ok(()));
    let safety = Safety::new(cfg.safety.clone());
    let stale = Duration::from_millis(cfg.safety.stale_command_ms);
    let mut interp = Interpolator::new(cfg.safety.max_accel_m_s2, cfg.safety.max_jerk_m_s3);
    loop {
        interp.reset();
        // Where a Hold keeps the hand, once it has braked to rest.
        let mut hold_at: Option<[f64; 3]> = None;
        // The contact force went over the limit: the hand brakes to rest and the loop stops.
        let mut tripped: Option<String> = None;
        let mut last_state: Option<Instant> = None;
        let result = robot.control_cartesian_velocities(
            |state: &::franka::RobotState, period: ::franka::Duration| {
                let dt = match period.as_secs_f64() {
                    p if p > 0.0 => p,
                    _ => 0.001,
                };
                let mut arm = arm_state(state);
                let pos = arm.pos_m;
                watch_contact(&mut tripped, &safety, &arm, &shared);
                let (command, finish) = {
                    let s = lock(&shared);
                    (s.command, s.finish || tripped.is_some())
                };
                if command != Command::Hold {
                    hold_at = None;
                } else if hold_at.is_none() && interp.velocity().iter().all(|x| x.abs() < 1e-4) {
                    hold_at = Some(pos);
                }
                let target = match command {
                    _ if finish => [0.0; 3],
                    Command::Guide | Command::Home { .. } => [0.0; 3],
                    // Proportional (2/s), at most 2 cm/s.
                    Command::Hold => hold_at.map_or([0.0; 3], |p| capped(toward(p, pos), 0.02)),
                    Command::Velocity { at, .. } if at.elapsed() > stale => [0.0; 3],
                    Command::Velocity { v_m_s, .. } => v_m_s,
                    // Proportional (2/s) and capped, so the arrival is gentle.
                    Command::GoTo { pos_m, speed_m_s } => capped(toward(pos_m, pos), speed_m_s),
                };
                let target = safety.keep_inside(target, pos, interp.velocity());
                let v = interp.step(target, dt);
                let a = interp.acceleration();
                let w = hold_orientation(hold, arm.quat);
                arm.commanded_v_m_s = v;
                arm.commanded_a_m_s2 = a;
                {
                    let mut s = lock(&shared);
                    publish(&mut s, arm, &mut last_state);
                    let p = &mut s.peaks;
                    p.speed_m_s = p.speed_m_s.max(norm(v));
                    p.accel_m_s2 = p.accel_m_s2.max(norm(a));
                    p.outside_m = p.outside_m.max(cfg.safety.outside_m(pos));
                }
                let out = ::franka::CartesianVelocities::new([v[0], v[1], v[2], w[0], w[1], w[2]]);
                let resting = v.iter().all(|x| x.abs() < 1e-5);
                let hand_over = matches!(command, Command::Guide | Command::Home { .. });
                if (finish || hand_over) && resting {
                    ::franka::motion_finished(::franka::CartesianVelocities::new([0.0; 6]))
                } else {
                    out
                }
            },
            ::franka::ControllerMode::CartesianImpedance,
            true,
            ::franka::DEFAULT_CUTOFF_FREQUENCY,
        );
        let (finish, command) = {
            let s = lock(&shared);
            (s.finish, s.command)
        };
        let handed = match (&result, command) {
            (Ok(()), _) if finish => return,
            (Ok(()), _) if tripped.is_some() => Some(Err(tripped.unwrap_or_default())),
            (Ok(()), Command::Home { q_rad, max_speed_rad_s }) => {
                Some(home(&robot, &shared, &safety, q_rad, max_speed_rad_s))
            }
            (Ok(()), Command::Guide) => Some(guide(&robot, &shared)),
            // Finished by the robot's side without being asked: start again.
            (Ok(()), _) => None,
            (Err(e), _) => Some(Err(e.to_string())),
        };
        match handed {
            Some(Err(e)) => {
                lock(&shared).error = Some(e);
                if !wait_for_recovery(&robot, &shared) {
                    return;
                }
            }
            Some(Ok(())) if lock(&shared).finish => return,
            _ => {}
        }
    }
}

/// The contact limit, watched at every tick of a motion: the first force over it sets the
/// link's error (the env hears of it at its next state) and is kept in `tripped` for the
/// loop to brake on.
fn watch_contact(tripped: &mut Option<String>, safety: &Safety, arm: &ArmState, shared: &Mutex<Shared>) {
    if tripped.is_none() {
        *tripped = safety.contact_force_problem(arm.ext_force_n);
        if let Some(why) = tripped {
            lock(shared).error = Some(why.clone());
        }
    }
}

/// What joins a stop's reason and a failed recovery's in the link's error.
const RECOVERY_FAILED: &str = "; the recovery failed: ";

/// After the loop stopped on an error: waits, the hand left as the robot stopped it, until
/// the operator asks for a recovery (true once the robot recovered: the loop starts again,
/// holding) or the link is closed (false). Nothing is commanded meanwhile.
fn wait_for_recovery(robot: &::franka::Robot, shared: &Mutex<Shared>) -> bool {
    loop {
        {
            let mut s = lock(shared);
            if s.finish {
                return false;
            }
            if s.recover {
                // The reason the loop stopped, without an earlier failed recovery's words.
                let before = s
                    .error
                    .as_deref()
                    .map(|e| e.split(RECOVERY_FAILED).next().unwrap_or(e).to_string())
                    .unwrap_or_default();
                s.recovering = true;
                drop(s);
                let recovered = robot.automatic_error_recovery();
                let mut s = lock(shared);
                s.recover = false;
                s.recovering = false;
                match recovered {
                    Ok(()) => {
                        s.error = None;
                        s.state = None;
                        s.command = Command::Hold;
                        return true;
                    }
                    Err(e) => s.error = Some(format!("{before}{RECOVERY_FAILED}{e}")),
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The velocity that closes on `target` from `pos` at 2/s.
fn toward(target: [f64; 3], pos: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| 2.0 * (target[i] - pos[i]))
}

/// A joint-space move to `q_target` on a cosine profile (every joint starts and stops with
/// zero velocity, the slowest at `max_speed_rad_s` at its peak), the state read into `shared`
/// all through; then the command becomes `Hold`. A contact over the limit slows the profile's
/// clock to a stop over 0.2 s and ends the move with the reason.
fn home(
    robot: &::franka::Robot,
    shared: &Mutex<Shared>,
    safety: &Safety,
    q_target: [f64; 7],
    max_speed_rad_s: f64,
) -> std::result::Result<(), String> {
    let mut from: Option<[f64; 7]> = None;
    let mut t = 0.0;
    let mut last_state: Option<Instant> = None;
    let mut tripped: Option<String> = None;
    // How fast the profile's clock runs (1: as planned; braking to 0 after a trip).
    let mut rate = 1.0;
    robot
        .control_joint_positions(
            |state: &::franka::RobotState, period: ::franka::Duration| {
                let q0 = *from.get_or_insert(state.q);
                let arm = arm_state(state);
                watch_contact(&mut tripped, safety, &arm, shared);
                if tripped.is_some() {
                    rate = (rate - period.as_secs_f64() / 0.2).max(0.0);
                }
                t += period.as_secs_f64() * rate;
                let span = (0..7).map(|i| (q_target[i] - q0[i]).abs()).fold(0.0, f64::max);
                // The cosine profile's peak speed is pi/2 * span / duration.
                let duration = (std::f64::consts::FRAC_PI_2 * span / max_speed_rad_s).max(0.5);
                let phase = (t / duration).min(1.0);
                let blend = (1.0 - (std::f64::consts::PI * phase).cos()) / 2.0;
                let q: [f64; 7] = std::array::from_fn(|i| q0[i] + (q_target[i] - q0[i]) * blend);
                let mut s = lock(shared);
                publish(&mut s, arm, &mut last_state);
                if phase >= 1.0 || s.finish || rate == 0.0 {
                    ::franka::motion_finished(::franka::JointPositions::new(q))
                } else {
                    ::franka::JointPositions::new(q)
                }
            },
            ::franka::ControllerMode::JointImpedance,
            true,
            ::franka::DEFAULT_CUTOFF_FREQUENCY,
        )
        .map_err(|e| e.to_string())?;
    if let Some(why) = tripped {
        return Err(why);
    }
    let mut s = lock(shared);
    if matches!(s.command, Command::Home { .. }) {
        s.command = Command::Hold;
    }
    Ok(())
}

/// The robot in guiding mode (translation free, orientation and elbow held), its state read
/// at 1 kHz into `shared` until the command is no longer `Guide`.
fn guide(robot: &::franka::Robot, shared: &Mutex<Shared>) -> std::result::Result<(), String> {
    robot
        .set_guiding_mode([true, true, true, false, false, false], false)
        .map_err(|e| format!("entering guiding mode: {e}"))?;
    let mut last_state: Option<Instant> = None;
    robot
        .read(|state: &::franka::RobotState| {
            let mut s = lock(shared);
            publish(&mut s, arm_state(state), &mut last_state);
            s.command == Command::Guide && !s.finish
        })
        .map_err(|e| format!("reading the guided arm: {e}"))
}

/// A Franka Hand driven from a thread of its own (its commands take up to a second).
pub(crate) struct Hand {
    tx: Option<mpsc::Sender<f64>>,
    width: Arc<Mutex<f64>>,
    /// The Franka Hand's last failure (a move or a read), reported at the next command.
    error: Arc<Mutex<Option<String>>>,
    thread: Option<JoinHandle<()>>,
}

impl Hand {
    pub fn start(address: &str) -> Result<Hand> {
        let host = address.rsplit_once(':').map_or(address, |(h, _)| h).to_string();
        let gripper =
            ::franka::Gripper::new(&host).map_err(|e| Error::Link(format!("{host}: the Franka Hand: {e}")))?;
        let first = gripper
            .read_once()
            .map_err(|e| Error::Link(format!("{host}: reading the Franka Hand: {e}")))?;
        let width = Arc::new(Mutex::new(first.width));
        let error = Arc::new(Mutex::new(None));
        let (tx, rx) = mpsc::channel::<f64>();
        let (w2, e2) = (width.clone(), error.clone());
        let thread = std::thread::Builder::new()
            .name("franka-hand".into())
            .spawn(move || {
                let fail = |what: String| *e2.lock().unwrap_or_else(|e| e.into_inner()) = Some(what);
                while let Ok(mut target) = rx.recv() {
                    // Only the latest command matters.
                    while let Ok(t) = rx.try_recv() {
                        target = t;
                    }
                    // The move's outcome goes to the episode at its next command; the width
                    // stays as last read.
                    if let Err(e) = gripper.move_gripper(target, 0.1) {
                        fail(format!("moving to {target:.3} m: {e}"));
                    }
                    match gripper.read_once() {
                        Ok(s) => *w2.lock().unwrap_or_else(|e| e.into_inner()) = s.width,
                        Err(e) => fail(format!("reading its width: {e}")),
                    }
                }
            })
            .map_err(|e| Error::Link(format!("cannot start the gripper thread: {e}")))?;
        Ok(Hand {
            tx: Some(tx),
            width,
            error,
            thread: Some(thread),
        })
    }

    /// Sends the hand to `width_m`; an error where the hand failed since the last command
    /// (the failure is reported once) or its thread has ended.
    pub fn command(&self, width_m: f64) -> Result<()> {
        if let Some(e) = self.error.lock().unwrap_or_else(|e| e.into_inner()).take() {
            return Err(Error::Link(format!("the Franka Hand: {e}")));
        }
        match &self.tx {
            Some(tx) => tx
                .send(width_m)
                .map_err(|_| Error::Link("the Franka Hand's thread has ended".into())),
            None => Err(Error::Link("the Franka Hand is closed".into())),
        }
    }

    pub fn width_m(&self) -> f64 {
        *self.width.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for Hand {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_in_a_reflex_or_user_stopped_is_refused_naming_what_to_do() {
        let mut errors = ::franka::Errors::default();
        errors.0[::franka::Errors::index_of("joint_velocity_violation").unwrap()] = true;
        let e = mode_problem(::franka::RobotMode::Reflex, &errors).unwrap();
        assert!(
            e.contains("reflex") && e.contains("joint_velocity_violation") && e.contains("kisgmm robot recover"),
            "{e}"
        );
        let e = mode_problem(::franka::RobotMode::UserStopped, &errors).unwrap();
        assert!(e.contains("user stop"), "{e}");
        for ok in [
            ::franka::RobotMode::Idle,
            ::franka::RobotMode::Move,
            ::franka::RobotMode::Guiding,
        ] {
            assert_eq!(mode_problem(ok, &errors), None, "{ok:?}");
        }
    }
}
