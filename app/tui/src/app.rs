//! The terminal workbench's state and its update: what each key does on each screen, and
//! what the jobs' events change. Nothing here draws (`ui.rs` does) or touches the terminal.
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use kisgmm_session::types::{
    Anchoring, CheckpointRef, DisplacementLevel, GripperCommand, Method, RefPointSource, ResetOptions, RunDir,
    SkillKind, TrashedDemo,
};
use kisgmm_session::{
    ConfigFile, DatasetEntry, DemoInput, EvaluateSpec, JobId, JobSpec, LiveScene, Operator, OperatorKey, PendingViewer,
    PolicySpec, RenderedView, RerunSink, RerunSpec, RobotEvaluateSpec, RobotRecordSpec, RobotSuccess, RunEntry,
    Session, TeleopCommand, TeleopFrame, TrainSpec, View, ViewerLauncher, Workspace, load_dataset, load_job_config,
    preset_desk_offset, restore_demo, trash_demo,
};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// The screens, in tab order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Screen {
    Dashboard,
    Teleop,
    Keypoint,
    Train,
    Transfer,
    Datasets,
    Robot,
}

impl Screen {
    pub const ALL: [Screen; 7] = [
        Screen::Dashboard,
        Screen::Teleop,
        Screen::Keypoint,
        Screen::Train,
        Screen::Transfer,
        Screen::Datasets,
        Screen::Robot,
    ];

    pub fn title(self) -> &'static str {
        match self {
            Screen::Dashboard => "Jobs",
            Screen::Teleop => "Teleop",
            Screen::Keypoint => "Keypoint",
            Screen::Train => "Train",
            Screen::Transfer => "Transfer",
            Screen::Datasets => "Datasets",
            Screen::Robot => "Robot",
        }
    }

    /// The keys of the screen, for its help line.
    pub fn keys(self) -> &'static str {
        match self {
            Screen::Dashboard => "up/down job  p pause/resume  c cancel",
            Screen::Teleop => "wasd e/c move ,. turn g grip h frame +- speed r rec k keep x drop n new",
            Screen::Keypoint => "arrows cursor (shift: 5 px)  enter mark  backspace clear",
            Screen::Train => "up/down config  t tiny  s start  p pause  u resume  x stop",
            Screen::Transfer => "[] scene 0-3 level arrows desk p policy up/dn run +- trials enter",
            Screen::Datasets => "up/down dataset  v validate  d trash demo  u undo",
            Screen::Robot => "g/k guide/keys t touch b/e demo f fit v eval y/n/r c x recover",
        }
    }
}

/// Where the jobs started here record for the rerun viewer (ctrl-r cycles): over SSH a file
/// in the workspace or a viewer listening at an address (`kisgmm tui --rerun-addr`, say a
/// laptop's viewer through an SSH tunnel); on a machine with a display, a viewer started on
/// it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RerunChoice {
    Off,
    /// `recordings/<job>-<time>.rrd` in the workspace.
    File,
    /// A viewer started when this is chosen, and again by a job where it has been closed
    /// since (`rerun` on the PATH).
    Spawn,
    /// The viewer at the workbench's address.
    Connect,
}

impl RerunChoice {
    pub fn name(self) -> &'static str {
        match self {
            RerunChoice::Off => "off",
            RerunChoice::File => "file",
            RerunChoice::Spawn => "spawn",
            RerunChoice::Connect => "connect",
        }
    }

    fn next(self) -> RerunChoice {
        match self {
            RerunChoice::Off => RerunChoice::File,
            RerunChoice::File => RerunChoice::Spawn,
            RerunChoice::Spawn => RerunChoice::Connect,
            RerunChoice::Connect => RerunChoice::Off,
        }
    }
}

/// Training runs keep the steps of every this many episodes in a recording.
const RERUN_TRAIN_EVERY: usize = 10;

/// What a Transfer evaluation plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyChoice {
    /// The skill fitted to the teleop dataset, at the scene's ground truth.
    GmmTruth,
    /// ... at its demos' reference point (no adaptation).
    GmmDemo,
    /// A trained run's best checkpoint (SAC-GMM at the ground truth, KIS-GMM and KEY-GMM at KEY).
    Run,
}

impl PolicyChoice {
    pub fn label(self) -> &'static str {
        match self {
            PolicyChoice::GmmTruth => "GMM of the teleop dataset, at the ground truth",
            PolicyChoice::GmmDemo => "GMM of the teleop dataset, at its demos' point",
            PolicyChoice::Run => "trained run, best checkpoint",
        }
    }
}

/// An evaluation started from the Transfer screen: a row of its results table.
pub struct EvalRow {
    pub job: JobId,
    pub scene: String,
    pub desk: String,
    pub policy: String,
}

/// The terminal workbench's state.
pub struct App {
    pub screen: Screen,
    pub session: Session,
    pub ws: Workspace,
    pub project: PathBuf,
    pub quit: bool,
    pub notices: VecDeque<(bool, String)>,
    pub job_index: usize,
    // The live scene (Teleop, Keypoint).
    pub live: Option<LiveScene>,
    pub scene: String,
    pub skill: SkillKind,
    pub wrist: Option<RenderedView>,
    pub speed_m_s: f64,
    pub frame: TeleopFrame,
    pub gripper: GripperCommand,
    pub dataset_name: String,
    pub seed: u64,
    pub cursor: [f64; 2],
    // Train.
    pub configs: Vec<ConfigFile>,
    pub config_index: usize,
    pub tiny: bool,
    pub train_job: Option<JobId>,
    // Transfer.
    pub scenes: Vec<String>,
    pub scene_index: usize,
    pub level: DisplacementLevel,
    pub desk_offset_m: [f64; 2],
    pub policy: PolicyChoice,
    pub runs: Vec<RunEntry>,
    pub run_index: usize,
    pub trials: usize,
    pub evals: Vec<EvalRow>,
    // Datasets.
    pub datasets: Vec<DatasetEntry>,
    pub dataset_index: usize,
    pub check: Option<Result<String, String>>,
    pub trashed: Vec<(PathBuf, TrashedDemo)>,
    pub rerun: RerunChoice,
    /// Where `connect` sends recordings (a viewer's gRPC address).
    pub rerun_addr: String,
    /// How `spawn` starts its viewer (`rerun` on the PATH; a test's stand-in).
    pub viewer_launcher: ViewerLauncher,
    /// The viewer `spawn` started when it was chosen, coming up while the screen is drawn
    /// (kept when ctrl-r moves on, so that its answer is still said).
    viewer: Option<PendingViewer>,
    // Robot.
    pub robot_configs: Vec<ConfigFile>,
    pub robot_index: usize,
    pub robot_job: Option<JobId>,
    /// The running robot job records by keyboard teleop (the arrows jog the hand).
    pub robot_teleop: bool,
    /// The gripper under keyboard teleop on the robot (open to start, as a reset leaves it).
    pub robot_gripper: GripperCommand,
    /// The operator's keys reach the running robot job through this.
    pub operator: Operator,
    /// A recovery of the selected robot under way (x): its outcome comes here.
    pub robot_recovery: Option<std::sync::mpsc::Receiver<Result<String, String>>>,
    /// Lines the process wrote to stderr while the workbench ran (shown on the status line,
    /// kept in the workspace's logs/tui-stderr.log).
    pub stderr_lines: usize,
}

/// What the Robot screen starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RobotJob {
    /// Demos by hand-guiding.
    Guided,
    /// Demos by keyboard teleop.
    Keyboard,
    /// The fitted skill evaluated at the touched point.
    Evaluate,
}

/// Control steps one teleop key press moves (a held key's repeats keep it moving).
const STEPS_PER_PRESS: usize = 3;

impl App {
    /// The workbench over the workspace at `root`, with the project's configs and experiments.
    pub fn new(root: &Path, project: &Path) -> kisgmm_session::Result<App> {
        let ws = Workspace::open(root)?;
        let configs = ws.job_configs(project);
        let robot_configs = ws.robot_configs(project);
        let mut app = App {
            screen: Screen::Dashboard,
            session: Session::simulated().with_workspace(ws.clone()),
            scenes: ws.scenes(),
            ws,
            project: project.to_path_buf(),
            quit: false,
            notices: VecDeque::new(),
            job_index: 0,
            live: None,
            scene: "A".into(),
            skill: SkillKind::Drawer,
            wrist: None,
            speed_m_s: TeleopCommand::DEFAULT_SPEED_M_S,
            frame: TeleopFrame::World,
            gripper: GripperCommand::Close,
            dataset_name: "teleop-drawer-A".into(),
            seed: 0,
            cursor: [42.0, 42.0],
            configs,
            config_index: 0,
            tiny: true,
            train_job: None,
            scene_index: 0,
            level: DisplacementLevel::None,
            desk_offset_m: [0.0, 0.0],
            policy: PolicyChoice::GmmTruth,
            runs: Vec::new(),
            run_index: 0,
            trials: 10,
            evals: Vec::new(),
            datasets: Vec::new(),
            dataset_index: 0,
            check: None,
            trashed: Vec::new(),
            rerun: RerunChoice::Off,
            rerun_addr: kisgmm_session::DEFAULT_VIEWER_ADDR.into(),
            viewer_launcher: ViewerLauncher::default(),
            viewer: None,
            robot_configs,
            robot_index: 0,
            robot_job: None,
            robot_teleop: false,
            robot_gripper: GripperCommand::Open,
            operator: Operator::default(),
            robot_recovery: None,
            stderr_lines: 0,
        };
        app.open_scene();
        app.refresh_lists();
        Ok(app)
    }

    /// Keeps a notice for the status line, on one line: a message of several lines (an
    /// error from libfranka, say) would otherwise be written into the terminal as it is, its
    /// newline running over the keys line beneath.
    pub(crate) fn note(&mut self, error: bool, m: impl Into<String>) {
        if self.notices.len() == 50 {
            self.notices.pop_front();
        }
        let m: String = m.into();
        let one_line = m
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ");
        self.notices.push_back((error, one_line));
    }

    /// A line the process wrote to stderr (a library's warning, say): on the status line,
    /// not over the screen. A line that a recent notice already says (franka-rs prints the
    /// error it then returns, so a failed connection's reason comes both ways) is only
    /// counted: it would otherwise push the error off the status line.
    pub fn stderr_line(&mut self, line: &str) {
        let line = line.trim();
        if line.is_empty() {
            return;
        }
        self.stderr_lines += 1;
        if self.notices.iter().rev().take(5).any(|(_, m)| m.contains(line)) {
            return;
        }
        self.note(false, format!("stderr: {line}"));
    }

    /// Stderr stays on the terminal (its log could not be opened): said once, on the status
    /// line, since a library's message may then draw over the screen.
    pub fn stderr_not_captured(&mut self, why: &str) {
        self.note(true, format!("stderr goes to the terminal, not the log ({why})"));
    }

    /// Starts a job, recording it as the rerun choice says.
    fn start_job(&mut self, spec: JobSpec) -> kisgmm_session::Result<JobId> {
        let sink = match self.rerun {
            _ if !spec.can_record() => None,
            RerunChoice::Off => None,
            RerunChoice::File => Some(RerunSink::Save(self.ws.recording_file(spec.kind()))),
            // Started here rather than by the recording (`RerunSink::Spawn`), so that its
            // output goes to the workspace's log and not over the screen.
            RerunChoice::Spawn => Some(RerunSink::Connect(self.spawned_viewer()?)),
            RerunChoice::Connect => Some(RerunSink::Connect(self.rerun_addr.clone())),
        };
        let Some(sink) = sink else {
            return self.session.start(spec);
        };
        let every = match spec {
            JobSpec::Train(_) | JobSpec::Refine(_) => RERUN_TRAIN_EVERY,
            _ => 1,
        };
        let id = self.session.start(spec.recorded(RerunSpec {
            sink: sink.clone(),
            every,
        }))?;
        self.note(false, format!("job {id} records to {sink}"));
        Ok(id)
    }

    /// The address of the viewer `spawn` records to. The one started when `spawn` was chosen
    /// is waited for (it has usually come up by the time a job starts), and a start that
    /// failed is the job's error, not tried again; a viewer the operator has closed since is
    /// started again here.
    fn spawned_viewer(&mut self) -> kisgmm_session::Result<String> {
        if let Some(mut pending) = self.viewer.take() {
            if let Err(e) = pending.wait() {
                return Err(kisgmm_session::Error::Recording(e));
            }
        }
        self.viewer_launcher.start(&self.ws.log_file("rerun-viewer.log"))
    }

    /// Fits the workspace's dataset `name` to the skill of the same name (the number of
    /// components by BIC), as a job.
    fn start_fit(&mut self, name: &str) -> Option<JobId> {
        let r = self.session.start(JobSpec::Fit(kisgmm_session::FitSpec {
            demos: self.ws.dataset_dir(name),
            components: kisgmm_session::types::Components::Bic { min: 1, max: 6 },
            restarts: 3,
            seed: 0,
            out: self.ws.skill_path(name),
        }));
        self.report(r)
    }

    fn report<T>(&mut self, r: kisgmm_session::Result<T>) -> Option<T> {
        match r {
            Ok(v) => Some(v),
            Err(e) => {
                self.note(true, e.chain());
                None
            }
        }
    }

    pub fn errors(&self) -> impl Iterator<Item = &str> {
        self.notices.iter().filter(|(e, _)| *e).map(|(_, m)| m.as_str())
    }

    pub fn open_scene(&mut self) {
        let r = LiveScene::open(&self.scene, self.skill);
        self.live = self.report(r);
        self.refresh_wrist();
        if let Some(w) = &self.wrist {
            self.cursor = [w.width() as f64 / 2.0, w.height() as f64 / 2.0];
        }
    }

    fn refresh_wrist(&mut self) {
        let Some(l) = &self.live else { return };
        let orbit = l.default_orbit();
        let r = l.render(View::Wrist, &orbit, 0, 0);
        self.wrist = self.report(r);
    }

    pub fn refresh_lists(&mut self) {
        self.datasets = self.ws.datasets().unwrap_or_default();
        self.runs = self.ws.runs().unwrap_or_default();
    }

    /// Takes the jobs' events in; true when something a screen shows changed.
    pub fn tick(&mut self) -> bool {
        let recovered = match self.robot_recovery.as_ref().map(|rx| rx.try_recv()) {
            Some(Ok(r)) => Some(r),
            // Its thread ended without an answer (a panic): not under way any more.
            Some(Err(std::sync::mpsc::TryRecvError::Disconnected)) => {
                Some(Err("the robot's recovery ended without an answer".to_string()))
            }
            Some(Err(std::sync::mpsc::TryRecvError::Empty)) | None => None,
        };
        let answered = recovered.is_some();
        if let Some(r) = recovered {
            self.robot_recovery = None;
            match r {
                Ok(m) => self.note(false, m),
                Err(m) => self.note(true, m),
            }
        }
        let viewer = self.viewer.as_mut().and_then(PendingViewer::poll);
        let viewer_answered = viewer.is_some();
        match viewer {
            Some(Ok(addr)) => self.note(false, format!("rerun viewer listening at {addr}")),
            Some(Err(e)) => self.note(true, format!("rerun viewer: {e}")),
            None => {}
        }
        let events = self.session.poll();
        for (id, e) in &events {
            match e {
                kisgmm_session::JobEvent::Failed(m) => self.note(true, format!("job {id}: {m}")),
                kisgmm_session::JobEvent::Finished(_) => {
                    self.note(false, format!("job {id} finished"));
                    self.refresh_lists();
                }
                // A cancelled job leaves its run resumable: list it too.
                kisgmm_session::JobEvent::Cancelled => {
                    self.note(false, format!("job {id} cancelled (resumable)"));
                    self.refresh_lists();
                }
                _ => {}
            }
        }
        answered || viewer_answered || !events.is_empty()
    }

    /// Handles one key press.
    pub fn key(&mut self, k: KeyEvent) {
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        match k.code {
            KeyCode::Char('c') if ctrl => {
                self.quit = true;
                return;
            }
            KeyCode::Char('q') => {
                self.quit = true;
                return;
            }
            KeyCode::Char('r') if ctrl => {
                self.rerun = self.rerun.next();
                let m = match self.rerun {
                    RerunChoice::Off => "rerun recording: off".to_string(),
                    RerunChoice::File => format!("rerun recording: files in {}/recordings", self.ws.root().display()),
                    RerunChoice::Spawn => {
                        let log = self.ws.log_file("rerun-viewer.log");
                        // A start still under way from an earlier choice of `spawn` (ctrl-r
                        // cycled past it quickly) is kept: a second one would race it for the
                        // port. An answered one is replaced, so a closed viewer comes back.
                        if self.viewer.as_ref().is_none_or(PendingViewer::answered) {
                            self.viewer = Some(self.viewer_launcher.start_in_background(&log));
                        }
                        format!(
                            "rerun recording: a viewer started on this machine, starting now (rerun on the PATH; its output in {})",
                            log.display()
                        )
                    }
                    RerunChoice::Connect => format!("rerun recording: the viewer at {}", self.rerun_addr),
                };
                self.note(false, m);
                return;
            }
            KeyCode::Tab => {
                self.screen = Screen::ALL[(self.index() + 1) % Screen::ALL.len()];
                return;
            }
            KeyCode::BackTab => {
                self.screen = Screen::ALL[(self.index() + Screen::ALL.len() - 1) % Screen::ALL.len()];
                return;
            }
            KeyCode::F(n) if (1..=Screen::ALL.len() as u8).contains(&n) => {
                self.screen = Screen::ALL[n as usize - 1];
                return;
            }
            _ => {}
        }
        match self.screen {
            Screen::Dashboard => self.dashboard_key(k),
            Screen::Teleop => self.teleop_key(k),
            Screen::Keypoint => self.keypoint_key(k),
            Screen::Train => self.train_key(k),
            Screen::Transfer => self.transfer_key(k),
            Screen::Datasets => self.datasets_key(k),
            Screen::Robot => self.robot_key(k),
        }
    }

    fn index(&self) -> usize {
        Screen::ALL.iter().position(|s| *s == self.screen).unwrap_or(0)
    }

    fn dashboard_key(&mut self, k: KeyEvent) {
        let n = self.session.jobs().len();
        match k.code {
            KeyCode::Up => self.job_index = self.job_index.saturating_sub(1),
            KeyCode::Down => self.job_index = (self.job_index + 1).min(n.saturating_sub(1)),
            KeyCode::Char('c') => {
                if let Some(j) = self.session.jobs().get(self.job_index) {
                    j.cancel();
                }
            }
            // Any job pauses and resumes here: an experiment waits between its stages.
            KeyCode::Char('p') => {
                if let Some(j) = self.session.jobs().get(self.job_index) {
                    let (id, paused) = (j.id(), j.is_paused());
                    if paused {
                        self.session.resume(id);
                    } else {
                        self.session.pause(id);
                    }
                }
            }
            _ => {}
        }
    }

    fn teleop_key(&mut self, k: KeyEvent) {
        // (direction, turn): < and > turn the hand counter-clockwise and clockwise seen from above.
        let motion = match k.code {
            KeyCode::Char('w') => Some(([0.0, 1.0, 0.0], 0.0)),
            KeyCode::Char('s') => Some(([0.0, -1.0, 0.0], 0.0)),
            KeyCode::Char('a') => Some(([-1.0, 0.0, 0.0], 0.0)),
            KeyCode::Char('d') => Some(([1.0, 0.0, 0.0], 0.0)),
            KeyCode::Char('e') => Some(([0.0, 0.0, 1.0], 0.0)),
            KeyCode::Char('c') => Some(([0.0, 0.0, -1.0], 0.0)),
            KeyCode::Char(',') | KeyCode::Char('<') => Some(([0.0; 3], 1.0)),
            KeyCode::Char('.') | KeyCode::Char('>') => Some(([0.0; 3], -1.0)),
            _ => None,
        };
        if let Some((direction, turn)) = motion {
            let cmd = TeleopCommand {
                direction,
                frame: self.frame,
                speed_m_s: self.speed_m_s,
                turn,
                gripper: self.gripper,
            };
            if let Some(l) = self.live.as_mut() {
                let mut err = None;
                for _ in 0..STEPS_PER_PRESS {
                    if let Err(e) = l.teleop(&cmd) {
                        err = Some(e);
                        break;
                    }
                }
                if let Some(e) = err {
                    self.note(true, e.chain());
                }
            }
            self.refresh_wrist();
            return;
        }
        let Some(l) = self.live.as_mut() else { return };
        let r: Option<kisgmm_session::Result<String>> = match k.code {
            KeyCode::Char('r') => Some(if l.state().recording_steps.is_some() {
                l.stop_recording()
                    .map(|n| format!("recorded {n} steps: k keeps, x drops"))
            } else {
                l.start_recording();
                Ok("recording".into())
            }),
            KeyCode::Char('k') => {
                let dir = self.ws.dataset_dir(&self.dataset_name);
                Some(l.keep(&dir).map(|p| format!("kept {}", p.display())))
            }
            KeyCode::Char('x') => {
                l.discard();
                Some(Ok("discarded".into()))
            }
            KeyCode::Char('n') => {
                self.seed += 1;
                Some(l.reset(self.seed).map(|()| "new episode".into()))
            }
            KeyCode::Char('g') => {
                self.gripper = self.gripper.toggled();
                None
            }
            KeyCode::Char('h') => {
                self.frame = match self.frame {
                    TeleopFrame::World => TeleopFrame::Hand,
                    TeleopFrame::Hand => TeleopFrame::World,
                };
                None
            }
            KeyCode::Char('+') | KeyCode::Char('=') => {
                self.step_speed(true);
                None
            }
            KeyCode::Char('-') => {
                self.step_speed(false);
                None
            }
            _ => None,
        };
        match r {
            Some(Ok(m)) => self.note(false, m),
            Some(Err(e)) => self.note(true, e.chain()),
            None => {}
        }
        if k.code == KeyCode::Char('n') {
            self.refresh_wrist();
        }
        if k.code == KeyCode::Char('k') {
            self.refresh_lists();
        }
    }

    fn keypoint_key(&mut self, k: KeyEvent) {
        let step = if k.modifiers.contains(KeyModifiers::SHIFT) {
            5.0
        } else {
            1.0
        };
        let (w, h) = self
            .wrist
            .as_ref()
            .map_or((84.0, 84.0), |v| (v.width() as f64, v.height() as f64));
        match k.code {
            KeyCode::Left => self.cursor[0] = (self.cursor[0] - step).max(0.0),
            KeyCode::Right => self.cursor[0] = (self.cursor[0] + step).min(w - 1.0),
            KeyCode::Up => self.cursor[1] = (self.cursor[1] - step).max(0.0),
            KeyCode::Down => self.cursor[1] = (self.cursor[1] + step).min(h - 1.0),
            KeyCode::Enter => {
                let (Some(l), Some(v)) = (self.live.as_mut(), &self.wrist) else {
                    return;
                };
                let r = l.mark(v, self.cursor);
                if let Some(p) = self.report(r) {
                    self.note(false, format!("marked ({:.3}, {:.3}, {:.3}) m", p[0], p[1], p[2]));
                }
            }
            KeyCode::Backspace => {
                if let Some(l) = self.live.as_mut() {
                    l.set_marked(None);
                }
            }
            _ => {}
        }
    }

    fn train_key(&mut self, k: KeyEvent) {
        match k.code {
            KeyCode::Up => self.config_index = self.config_index.saturating_sub(1),
            KeyCode::Down => self.config_index = (self.config_index + 1).min(self.configs.len().saturating_sub(1)),
            KeyCode::Char('t') => self.tiny = !self.tiny,
            KeyCode::Char('s') => self.start_training(),
            // Pause holds the job in memory at its next episode; stop ends it there, its run
            // resumable from the latest checkpoint.
            KeyCode::Char('p') => {
                if let Some(id) = self.train_job {
                    self.session.pause(id);
                }
            }
            KeyCode::Char('x') => {
                if let Some(id) = self.train_job {
                    self.session.cancel(id);
                }
            }
            KeyCode::Char('u') => {
                if let Some(id) = self
                    .train_job
                    .filter(|&id| self.session.job(id).is_some_and(|j| j.is_paused()))
                {
                    self.session.resume(id);
                    return;
                }
                let out = self.run_dir();
                let on_robot = load_job_config(&RunDir::new(&out).config_path()).is_ok_and(|c| c.robot.is_some());
                let r = TrainSpec::resume(out);
                if let Some(spec) = self.report(r) {
                    self.start_train(spec, on_robot);
                }
            }
            _ => {}
        }
    }

    /// The run folder of the chosen config.
    pub fn run_dir(&self) -> PathBuf {
        let stem = self
            .configs
            .get(self.config_index)
            .and_then(|c| c.path.file_stem())
            .map_or("run".to_string(), |s| s.to_string_lossy().to_string());
        let name = if self.tiny { format!("{stem}-tiny") } else { stem };
        self.ws.run_dir(&name).path().to_path_buf()
    }

    fn start_training(&mut self) {
        let Some(path) = self.configs.get(self.config_index).map(|c| c.path.clone()) else {
            self.note(true, "no config in the workspace's or the project's configs/");
            return;
        };
        let Some(mut cfg) = self.report(load_job_config(&path)) else {
            return;
        };
        if self.tiny {
            // A try of the pipeline in a minute: few demos, one fit, small networks.
            cfg.demos.count = cfg.demos.count.min(5);
            cfg.demos.fit_candidates = 1;
            cfg.train.episodes = 20;
            cfg.train.eval_every = 5;
            cfg.train.eval_trials = 5;
            cfg.train.checkpoint_every = 5;
            cfg.train.encoder_episodes = 2;
            cfg.train.encoder.train_steps = 20;
            cfg.train.key.batch_size = 8;
            cfg.train.sacgmm.warmup_decisions = 8;
            cfg.train.sacgmm.sac.batch_size = 8;
        }
        let out = self.run_dir();
        if self
            .ws
            .run_dir(
                &out.file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().to_string()),
            )
            .holds_run()
        {
            self.note(true, format!("{} holds a run: u resumes it", out.display()));
            return;
        }
        let on_robot = cfg.robot.is_some();
        self.start_train(
            TrainSpec {
                config: Some(cfg),
                out,
                stop_after: None,
                rerun: None,
                operator: None,
            },
            on_robot,
        );
    }

    /// Starts a training job. One on the robot takes the operator's keys from the Robot
    /// screen (y / n judge its episodes, c cancels) and shows its prompts there.
    fn start_train(&mut self, mut spec: TrainSpec, on_robot: bool) {
        if on_robot && self.robot_recovery.is_some() {
            return self.note(true, "a recovery is under way: wait for its answer");
        }
        spec.operator = Some(self.operator.clone());
        let r = self.start_job(JobSpec::Train(spec));
        self.train_job = self.report(r);
        if on_robot && self.train_job.is_some() {
            self.robot_job = self.train_job;
            self.note(
                false,
                "a run on the robot: judge its episodes on the Robot screen (F7), y success, n failure",
            );
        }
    }

    fn transfer_key(&mut self, k: KeyEvent) {
        let n = self.scenes.len().max(1);
        match k.code {
            KeyCode::Char('[') => self.scene_index = (self.scene_index + n - 1) % n,
            KeyCode::Char(']') => self.scene_index = (self.scene_index + 1) % n,
            KeyCode::Char(c @ '0'..='3') => {
                self.level = DisplacementLevel::ALL[(c as u8 - b'0') as usize];
                self.seed += 1;
                self.desk_offset_m = preset_desk_offset(self.level, self.seed);
            }
            KeyCode::Left => self.desk_offset_m[0] -= 0.01,
            KeyCode::Right => self.desk_offset_m[0] += 0.01,
            // Shift with up/down moves the desk along y; without, they pick the run.
            KeyCode::Up if k.modifiers.contains(KeyModifiers::SHIFT) => self.desk_offset_m[1] += 0.01,
            KeyCode::Down if k.modifiers.contains(KeyModifiers::SHIFT) => self.desk_offset_m[1] -= 0.01,
            KeyCode::Up => self.run_index = self.run_index.saturating_sub(1),
            KeyCode::Down => self.run_index = (self.run_index + 1).min(self.runs.len().saturating_sub(1)),
            KeyCode::Char('p') => {
                self.policy = match self.policy {
                    PolicyChoice::GmmTruth => PolicyChoice::GmmDemo,
                    PolicyChoice::GmmDemo => PolicyChoice::Run,
                    PolicyChoice::Run => PolicyChoice::GmmTruth,
                }
            }
            KeyCode::Char('+') | KeyCode::Char('=') => self.trials = (self.trials + 5).min(200),
            KeyCode::Char('-') => self.trials = self.trials.saturating_sub(5).max(1),
            KeyCode::Enter => self.start_eval(),
            _ => {}
        }
    }

    fn start_eval(&mut self) {
        let scene = self.scenes.get(self.scene_index).cloned().unwrap_or_else(|| "A".into());
        let (policy, skill, label) = match self.policy {
            PolicyChoice::GmmTruth | PolicyChoice::GmmDemo => {
                // The skill fitted to the teleop dataset (fitted first where it is not yet).
                let file = self.ws.skill_path(&self.dataset_name);
                if !file.exists() {
                    let name = self.dataset_name.clone();
                    if self.start_fit(&name).is_some() {
                        self.note(
                            false,
                            "fitting the teleop dataset's skill first: enter again once it is done",
                        );
                    }
                    return;
                }
                let (ref_point, label) = match self.policy {
                    PolicyChoice::GmmTruth => (RefPointSource::GroundTruth, "GMM at the truth"),
                    _ => (RefPointSource::Demo, "GMM at its demos' x*"),
                };
                (
                    PolicySpec::Gmm {
                        skill_file: file,
                        ref_point,
                    },
                    None,
                    label.to_string(),
                )
            }
            PolicyChoice::Run => {
                let Some(r) = self.runs.get(self.run_index) else {
                    self.note(true, "no trained run in the workspace");
                    return;
                };
                let Ok(cfg) = &r.config else { return };
                (
                    PolicySpec::Run {
                        run: r.dir.path().to_path_buf(),
                        checkpoint: CheckpointRef::Best,
                        method: cfg.train.method,
                        ref_point: if cfg.train.method == Method::SacGmm {
                            RefPointSource::GroundTruth
                        } else {
                            RefPointSource::Demo
                        },
                    },
                    Some(cfg.skill),
                    format!("{} {}", r.name, cfg.train.method),
                )
            }
        };
        let desk = format!(
            "{} ({:+.2}, {:+.2}) m",
            self.level, self.desk_offset_m[0], self.desk_offset_m[1]
        );
        let r = self.start_job(JobSpec::Evaluate(EvaluateSpec {
            scene: scene.clone(),
            skill,
            policy,
            anchoring: Anchoring::Point,
            trials: self.trials,
            seed: 0,
            options: ResetOptions {
                desk_offset_m: Some(self.desk_offset_m),
                ..ResetOptions::default()
            },
            watch: None,
            rerun: None,
        }));
        if let Some(job) = self.report(r) {
            self.evals.push(EvalRow {
                job,
                scene,
                desk,
                policy: label,
            });
        }
    }

    fn datasets_key(&mut self, k: KeyEvent) {
        match k.code {
            KeyCode::Up => self.dataset_index = self.dataset_index.saturating_sub(1),
            KeyCode::Down => self.dataset_index = (self.dataset_index + 1).min(self.datasets.len().saturating_sub(1)),
            KeyCode::Char('v') => {
                if let Some(e) = self.datasets.get(self.dataset_index) {
                    self.check = Some(match load_dataset(&e.dir) {
                        Ok(d) => Ok(format!(
                            "valid: {} demos of {} in scene {}, {} steps in all{}",
                            d.demos.len(),
                            d.info.skill,
                            d.info.scene,
                            d.demos.iter().map(|x| x.len()).sum::<usize>(),
                            d.marked_ref_point.as_ref().map_or(String::new(), |m| format!(
                                ", marked x* ({:.3}, {:.3}, {:.3})",
                                m.pos_in_world[0], m.pos_in_world[1], m.pos_in_world[2]
                            ))
                        )),
                        Err(e) => Err(e.chain()),
                    });
                }
            }
            KeyCode::Char('d') => {
                let Some(e) = self.datasets.get(self.dataset_index).cloned() else {
                    return;
                };
                let Some(last) = e.summary.as_ref().ok().and_then(|s| s.files.last().cloned()) else {
                    return;
                };
                if let Some(t) = self.report(trash_demo(&e.dir, &last)) {
                    self.note(false, format!("{last} moved to {}/.trash (u undoes)", e.name));
                    self.trashed.push((e.dir.clone(), t));
                    self.refresh_lists();
                }
            }
            KeyCode::Char('u') => {
                if let Some((dir, t)) = self.trashed.pop() {
                    if self.report(restore_demo(&dir, &t)).is_some() {
                        self.note(false, format!("{} restored", t.name));
                        self.refresh_lists();
                    }
                }
            }
            _ => {}
        }
    }

    /// The robot datasets and skills are named after the skill: `robot-drawer`.
    pub fn robot_dataset_name(&self) -> String {
        format!("robot-{}", self.skill)
    }

    /// The robot job running, if any.
    pub fn robot_view(&self) -> Option<&kisgmm_session::JobView> {
        self.robot_job.and_then(|id| self.session.job(id)).map(|j| j.view())
    }

    fn robot_busy(&self) -> bool {
        self.robot_view().is_some_and(|v| !v.status.is_over())
    }

    fn robot_key(&mut self, k: KeyEvent) {
        if self.robot_teleop && self.robot_busy() && self.robot_jog(k.code) {
            return;
        }
        let key = match k.code {
            KeyCode::Up => {
                self.robot_index = self.robot_index.saturating_sub(1);
                None
            }
            KeyCode::Down => {
                self.robot_index = (self.robot_index + 1).min(self.robot_configs.len().saturating_sub(1));
                None
            }
            KeyCode::Char('t') => Some(OperatorKey::Touch),
            KeyCode::Char('b') => Some(OperatorKey::Begin),
            KeyCode::Char('e') => Some(OperatorKey::End),
            KeyCode::Char('y') => Some(OperatorKey::Success),
            KeyCode::Char('n') => Some(OperatorKey::Failure),
            KeyCode::Char('r') => Some(OperatorKey::Redo),
            KeyCode::Char('c') => {
                if let Some(j) = self.robot_job.and_then(|id| self.session.job(id)) {
                    j.cancel();
                }
                None
            }
            KeyCode::Char('g') => {
                self.start_robot(RobotJob::Guided);
                None
            }
            KeyCode::Char('k') => {
                self.start_robot(RobotJob::Keyboard);
                None
            }
            KeyCode::Char('v') => {
                self.start_robot(RobotJob::Evaluate);
                None
            }
            KeyCode::Char('x') => {
                self.recover_robot();
                None
            }
            KeyCode::Char('f') => {
                let name = self.robot_dataset_name();
                if let Some(id) = self.start_fit(&name) {
                    self.note(false, format!("job {id} fits {name}"));
                }
                None
            }
            _ => None,
        };
        if let Some(key) = key {
            if self.robot_busy() {
                self.operator.press(key);
            } else {
                self.note(true, "no robot job is running: g or k records, v evaluates");
            }
        }
    }

    /// The teleop speed (simulated hand and robot jogs alike) a step up or down, within
    /// 0.01 m/s and the teleop limit.
    fn step_speed(&mut self, faster: bool) {
        self.speed_m_s = TeleopCommand::stepped_speed(self.speed_m_s, faster);
    }

    /// Keyboard teleop on the robot: the arrows jog the hand in x and y of the base frame,
    /// PageUp / PageDown in z, space stops it, o opens or closes the gripper, + and - set the
    /// speed. Whether the key was one of these.
    fn robot_jog(&mut self, code: KeyCode) -> bool {
        let dir = match code {
            KeyCode::Right => [1.0, 0.0, 0.0],
            KeyCode::Left => [-1.0, 0.0, 0.0],
            KeyCode::Up => [0.0, 1.0, 0.0],
            KeyCode::Down => [0.0, -1.0, 0.0],
            KeyCode::PageUp => [0.0, 0.0, 1.0],
            KeyCode::PageDown => [0.0, 0.0, -1.0],
            KeyCode::Char(' ') => {
                self.operator.stop_jog();
                return true;
            }
            KeyCode::Char('o') => {
                self.robot_gripper = self.robot_gripper.toggled();
                self.operator.set_gripper(self.robot_gripper);
                self.note(false, format!("gripper {:?}", self.robot_gripper));
                return true;
            }
            KeyCode::Char(c @ ('+' | '=' | '-')) => {
                self.step_speed(c != '-');
                self.note(false, format!("jog speed {:.3} m/s", self.speed_m_s));
                return true;
            }
            _ => return false,
        };
        self.operator.jog(dir.map(|c| c * self.speed_m_s));
        true
    }

    /// The robot config chosen on the Robot screen; none noted as an error.
    fn selected_robot_config(&mut self) -> Option<PathBuf> {
        let path = self.robot_configs.get(self.robot_index).map(|c| c.path.clone());
        if path.is_none() {
            self.note(
                true,
                "no robot config: put one in robots/ of the workspace (see robots/configs/panda.toml)",
            );
        }
        path
    }

    /// The operator's recovery of the selected robot after a reflex (the robot's automatic
    /// error recovery; nothing moves), on a thread of its own: a robot takes a moment to
    /// answer, and the screen goes on drawing meanwhile.
    fn recover_robot(&mut self) {
        if self.robot_busy() {
            return self.note(true, "a robot job is running: c stops it, then x recovers");
        }
        if self.robot_recovery.is_some() {
            return self.note(true, "a recovery is under way");
        }
        let Some(path) = self.selected_robot_config() else {
            return;
        };
        let (tx, rx) = std::sync::mpsc::channel();
        self.note(false, format!("recovering the robot of {} ...", path.display()));
        std::thread::spawn(move || {
            let r = kisgmm_session::recover_robot(&path)
                .map(|r| format!("robot recovered: mode {} before, {} now", r.mode_before, r.mode_after))
                .map_err(|e| format!("recovering the robot of {}: {e}", path.display()));
            // The screen may have closed meanwhile: nobody left to tell.
            let _ = tx.send(r);
        });
        self.robot_recovery = Some(rx);
    }

    /// Starts a recording (hand-guided or by keyboard teleop) or an evaluation of the fitted
    /// skill at the touched reference point on the selected robot.
    fn start_robot(&mut self, what: RobotJob) {
        if self.robot_busy() {
            self.note(true, "a robot job is running: c cancels it");
            return;
        }
        if self.robot_recovery.is_some() {
            // Its connection is the robot's until the answer comes.
            return self.note(true, "a recovery is under way: wait for its answer");
        }
        let Some(config) = self.selected_robot_config() else {
            return;
        };
        let name = self.robot_dataset_name();
        self.operator = Operator::default();
        self.operator.set_gripper(self.robot_gripper);
        let spec = if what != RobotJob::Evaluate {
            JobSpec::RobotRecord(RobotRecordSpec {
                config,
                skill: self.skill.to_string(),
                count: 10,
                out: self.ws.dataset_dir(&name),
                ref_point_in_world: None,
                input: if what == RobotJob::Keyboard {
                    DemoInput::Keyboard
                } else {
                    DemoInput::Guiding
                },
                operator: self.operator.clone(),
            })
        } else {
            let skill_file = self.ws.skill_path(&name);
            if !skill_file.exists() {
                self.note(
                    true,
                    format!("no skill {}: record demos (g), then fit them (f)", skill_file.display()),
                );
                return;
            }
            let marked = kisgmm_session::types::DemoDataset::summary(&self.ws.dataset_dir(&name))
                .ok()
                .flatten()
                .and_then(|s| s.marked_ref_point);
            let Some(marked) = marked else {
                self.note(
                    true,
                    format!("{name} has no touched reference point: record with g and touch it (t)"),
                );
                return;
            };
            JobSpec::RobotEvaluate(RobotEvaluateSpec {
                config,
                skill_file,
                ref_point_in_world: marked.pos_in_world,
                episodes: 10,
                seed: 0,
                start_noise_m: 0.01,
                success: RobotSuccess::Operator,
                out: self.ws.results_dir(&name),
                operator: self.operator.clone(),
            })
        };
        let r = self.session.start(spec);
        if let Some(id) = self.report(r) {
            self.robot_job = Some(id);
            self.robot_teleop = what == RobotJob::Keyboard;
            self.note(false, format!("job {id} on the robot"));
        }
    }
}
