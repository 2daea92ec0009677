//! Recordings for the rerun viewer: the one place kisgmm logs to rerun. A simulated episode
//! goes in step by step (the scene's solids with their poses, the wrist camera's RGB, depth
//! and pinhole inside the 3-D view, the hand's path, the reference points, KEY's view, the
//! skill's components and field, SAC-GMM's decisions), a training run's and an experiment's
//! curves as scalars, a dataset's demos each as its own episode. The engine knows nothing of
//! rerun: what is logged comes from the scene's state, the observations, the watches the
//! jobs already offer (KEY's view, the agent's decisions) and the jobs' events.
//!
//! Timelines: `episode` (an evaluation's trial, a training run's episode, a dataset's demo),
//! `step` and `sim_time` inside it, and `frame`, every logged step of the recording in order
//! (the one to scrub through a whole recording with).
mod cells;
mod curves;
mod dataset;
mod episode;

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub(crate) use cells::CellRecorder;
pub use cells::cell_sink;
pub(crate) use curves::{CurveLog, ProtocolLog};
pub use dataset::export_dataset;
pub(crate) use episode::{Driver, EpisodeClock, Episodes};
pub use episode::{RecordedEnv, SceneView};

use crate::error::{Error, Result};

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RerunSink {
    /// An `.rrd` file (written through a temporary file, so a crash leaves no torn file
    /// under the name).
    Save(PathBuf),
    /// A viewer started for it (the `rerun` executable on the PATH).
    Spawn,
    /// A running viewer at this gRPC address.
    Connect(String),
}

/// The address a viewer started with `rerun` listens on.
pub const DEFAULT_VIEWER_ADDR: &str = "rerun+http://127.0.0.1:9876/proxy";

impl RerunSink {
    /// `FILE.rrd`, `spawn`, `connect` or `connect ADDR` (the words of `--rerun`).
    pub fn parse(words: &[String]) -> Result<RerunSink> {
        match words {
            [w] if w == "spawn" => Ok(RerunSink::Spawn),
            [w] if w == "connect" => Ok(RerunSink::Connect(DEFAULT_VIEWER_ADDR.into())),
            [w, addr] if w == "connect" => Ok(RerunSink::Connect(addr.clone())),
            [file] if file.ends_with(".rrd") => Ok(RerunSink::Save(PathBuf::from(file))),
            other => Err(Error::invalid(
                "--rerun",
                format!("`{}`: give FILE.rrd, spawn, or connect [ADDR]", other.join(" ")),
            )),
        }
    }
}

impl std::fmt::Display for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RerunSink::Save(p) => write!(f, "{}", p.display()),
            RerunSink::Spawn => write!(f, "a rerun viewer"),
            RerunSink::Connect(a) => write!(f, "the rerun viewer at {a}"),
        }
    }
}

/// What a job records.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RerunSpec {
    pub sink: RerunSink,
    /// The steps of every how many episodes go in (1: all of them). A training run's curves
    /// go in at every episode whatever this is.
    pub every: usize,
}

impl RerunSpec {
    pub fn new(sink: RerunSink) -> RerunSpec {
        RerunSpec { sink, every: 1 }
    }

    pub fn validate(&self) -> Result<()> {
        crate::jobs::check_count("rerun every", self.every, 1_000_000)
    }
}

/// What a recording holds, which decides the layout the viewer opens it with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordingKind {
    /// Episodes only: an evaluation's trials, a dataset's demos.
    Episodes,
    /// A training run or refinement: its kept episodes and its curves.
    Training,
    /// An experiment: every stage's curves, the cells, the log and the table.
    Experiment,
}

impl RecordingKind {
    /// The viewer's layout: the 3-D scene beside the wrist camera and the episode's scalars
    /// (and the curves of a training run), scrubbed on the `frame` timeline; an
    /// experiment's curves, cells, log and table on its `stage` timeline.
    fn blueprint(self) -> rerun::blueprint::Blueprint {
        use rerun::blueprint::{
            Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextDocumentView, TextLogView,
            TimePanel, TimeSeriesView, Vertical,
        };
        let scene = || -> ContainerLike {
            Spatial3DView::new("scene")
                .with_origin(format!("/{}", paths::WORLD))
                .into()
        };
        // The RGB image with KEY's heatmap over it; the depth shows in the 3-D view as points.
        let wrist = || -> ContainerLike {
            Spatial2DView::new("wrist camera")
                .with_origin(format!("/{}", paths::WRIST))
                .with_contents(["+ $origin/**".to_string(), format!("- /{}", paths::WRIST_DEPTH)])
                .into()
        };
        let episode = || -> ContainerLike {
            TimeSeriesView::new("episode")
                .with_contents(["/episode/**", "/sac/**", "/key/**"])
                .into()
        };
        let log = || -> ContainerLike { TextLogView::new("log").with_contents(["/log", "/sac/decisions"]).into() };
        let curves = || -> ContainerLike {
            TimeSeriesView::new("curves")
                .with_origin(format!("/{}", paths::CURVES))
                .into()
        };
        let (root, timeline): (ContainerLike, &str) = match self {
            RecordingKind::Episodes => (
                Horizontal::new([scene(), Vertical::new([wrist(), episode(), log()]).into()])
                    .with_column_shares([3.0, 2.0])
                    .into(),
                paths::FRAME,
            ),
            RecordingKind::Training => (
                Horizontal::new([
                    scene(),
                    Vertical::new([wrist(), Tabs::new([curves(), episode()]).into(), log()]).into(),
                ])
                .with_column_shares([3.0, 2.0])
                .into(),
                paths::FRAME,
            ),
            RecordingKind::Experiment => (
                Horizontal::new([
                    Vertical::new([curves(), TimeSeriesView::new("cells").with_origin("/cells").into()]).into(),
                    Vertical::new([log(), TextDocumentView::new("table").with_origin("/table").into()]).into(),
                ])
                .into(),
                curves::STAGE,
            ),
        };
        Blueprint::new(root).with_time_panel(TimePanel::new().with_timeline(timeline))
    }
}

/// Which reference point an entity shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefPointKind {
    /// The scene's (the harness's; a target scene hides it from the agent).
    GroundTruth,
    /// The demos' (a skill's x*).
    Demos,
    /// Marked by a person on a dataset's frame.
    Marked,
    /// KEY's running average, where a KEY-grounded skill is anchored.
    Key,
}

impl RefPointKind {
    pub fn name(self) -> &'static str {
        match self {
            RefPointKind::GroundTruth => "ground_truth",
            RefPointKind::Demos => "demos",
            RefPointKind::Marked => "marked",
            RefPointKind::Key => "key",
        }
    }

    fn color(self) -> rerun::Color {
        match self {
            RefPointKind::GroundTruth => rerun::Color::from_rgb(60, 220, 90),
            RefPointKind::Demos => rerun::Color::from_rgb(80, 160, 255),
            RefPointKind::Marked => rerun::Color::from_rgb(255, 80, 200),
            RefPointKind::Key => rerun::Color::from_rgb(255, 170, 0),
        }
    }
}

/// Entity paths and timelines, one place (a test reads them back by these names).
pub mod paths {
    pub const WORLD: &str = "world";
    pub const SCENE: &str = "world/scene";
    pub const HAND: &str = "world/hand";
    pub const TRAJECTORY: &str = "world/trajectory";
    pub const WRIST: &str = "world/wrist";
    pub const WRIST_RGB: &str = "world/wrist/rgb";
    pub const WRIST_DEPTH: &str = "world/wrist/depth";
    pub const REF_POINT: &str = "world/reference_point";
    pub const SKILL_COMPONENTS: &str = "world/skill/components";
    pub const SKILL_FIELD: &str = "world/skill/field";
    pub const SAC_MEAN_DELTAS: &str = "world/skill/mean_deltas";
    pub const KEY_HEATMAP: &str = "key/heatmap";
    pub const KEY_PRESENCE: &str = "key/presence";
    pub const KEY_ERROR: &str = "key/error_m";
    pub const SAC_REWARD: &str = "sac/reward";
    pub const SAC_DECISIONS: &str = "sac/decisions";
    pub const SAC_DELTA_NORM: &str = "sac/mean_delta_m";
    pub const EPISODE_SUCCESS: &str = "episode/success";
    pub const JOINTS: &str = "joints";
    pub const CURVES: &str = "curves";
    pub const LOG: &str = "log";

    pub const FRAME: &str = "frame";
    pub const EPISODE: &str = "episode";
    pub const STEP: &str = "step";
    pub const SIM_TIME: &str = "sim_time";
}

impl RerunSink {
    /// A viewer to connect to is there (other sinks: nothing to check before they open). For
    /// a job that has slow work to do before its recording opens (a robot run connects and
    /// fits first).
    pub(crate) fn check_reachable(&self) -> Result<()> {
        match self {
            RerunSink::Connect(addr) => check_viewer(addr),
            RerunSink::Save(_) | RerunSink::Spawn => Ok(()),
        }
    }
}

/// Whether a viewer listens at `addr` (`rerun+http://HOST:PORT/proxy`): rerun's gRPC sink
/// would otherwise buffer a whole job's recording for a viewer that never comes.
fn check_viewer(addr: &str) -> Result<()> {
    use std::net::ToSocketAddrs;
    let bad = |why: &str| Error::invalid("--rerun connect", format!("`{addr}`: {why}"));
    let rest = addr.split_once("://").map_or(addr, |(_, r)| r);
    let host_port = rest.split('/').next().unwrap_or(rest);
    let sockets: Vec<_> = host_port
        .to_socket_addrs()
        .map_err(|e| bad(&format!("not a HOST:PORT ({e})")))?
        .collect();
    let timeout = std::time::Duration::from_secs(2);
    if sockets
        .iter()
        .any(|s| std::net::TcpStream::connect_timeout(s, timeout).is_ok())
    {
        Ok(())
    } else {
        Err(Error::Recording(format!(
            "no rerun viewer listens at {addr} (start one with `rerun`, or record to a file with --rerun FILE.rrd)"
        )))
    }
}

/// The port [`DEFAULT_VIEWER_ADDR`] names.
const DEFAULT_VIEWER_PORT: u16 = 9876;

/// Starts the `rerun` viewer on the PATH where [`DEFAULT_VIEWER_ADDR`] reaches it, its
/// output appended to `log`, and gives the address to connect to; a viewer listening there
/// already is used as it is. For a front-end that owns the terminal (the terminal
/// workbench): [`RerunSink::Spawn`] leaves the viewer's output on the process's stderr,
/// where it would draw over the screen, and a viewer holding that stderr after the
/// workbench has gone would write into a closed pipe.
pub fn spawn_viewer(log: &std::path::Path) -> Result<String> {
    ViewerLauncher::default().start(log)
}

/// How a front-end starts a rerun viewer of its own: the program, the port it listens on
/// and how long it may take to listen. [`ViewerLauncher::default`] is `rerun` on the PATH
/// at [`DEFAULT_VIEWER_ADDR`]'s port.
#[derive(Clone, Debug)]
pub struct ViewerLauncher {
    pub program: std::ffi::OsString,
    pub port: u16,
    /// How long the viewer may take to listen before its start is an error.
    pub bind_timeout: Duration,
}

impl Default for ViewerLauncher {
    fn default() -> Self {
        ViewerLauncher {
            program: "rerun".into(),
            port: DEFAULT_VIEWER_PORT,
            bind_timeout: Duration::from_secs(20),
        }
    }
}

impl ViewerLauncher {
    /// The address a recording connects to for this launcher's viewer.
    pub fn addr(&self) -> String {
        format!("rerun+http://127.0.0.1:{}/proxy", self.port)
    }

    /// [`spawn_viewer`] with this program and port: waits until the viewer listens (at once
    /// where one listens already) and gives its address.
    pub fn start(&self, log: &std::path::Path) -> Result<String> {
        if let Some(mut child) = spawn_viewer_with(&self.program, self.port, log, self.bind_timeout)? {
            // Reaped when the operator closes it, so that no zombie stays until the
            // front-end quits; how the viewer ended is its own business (its log says).
            std::thread::spawn(move || {
                let _ = child.wait();
            });
        }
        Ok(self.addr())
    }

    /// [`ViewerLauncher::start`] on a thread of its own, so that a front-end goes on drawing
    /// while the viewer comes up (the real one takes a second or two to listen).
    pub fn start_in_background(&self, log: &std::path::Path) -> PendingViewer {
        let (tx, rx) = std::sync::mpsc::channel();
        let (launcher, log) = (self.clone(), log.to_path_buf());
        std::thread::spawn(move || {
            // The receiver may be gone (the operator chose another sink): nothing to tell.
            let _ = tx.send(launcher.start(&log));
        });
        PendingViewer {
            rx,
            answer: None,
            said: false,
        }
    }
}

/// A viewer being started by [`ViewerLauncher::start_in_background`].
pub struct PendingViewer {
    rx: std::sync::mpsc::Receiver<Result<String>>,
    answer: Option<std::result::Result<String, String>>,
    said: bool,
}

impl PendingViewer {
    /// The start's answer the first time it is known, for a front-end to say (None before
    /// and after): the viewer's address, or why it did not start.
    pub fn poll(&mut self) -> Option<std::result::Result<String, String>> {
        if self.answer.is_none() {
            self.answer = Some(match self.rx.try_recv() {
                Ok(r) => answer_of(Some(r)),
                Err(std::sync::mpsc::TryRecvError::Empty) => return None,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => answer_of(None),
            });
        }
        if self.said {
            return None;
        }
        self.said = true;
        self.answer.clone()
    }

    /// Whether the start has answered (said or not).
    pub fn answered(&self) -> bool {
        self.answer.is_some()
    }

    /// Waits for the start's answer (at once when it is known).
    pub fn wait(&mut self) -> std::result::Result<String, String> {
        self.said = true;
        let rx = &self.rx;
        self.answer.get_or_insert_with(|| answer_of(rx.recv().ok())).clone()
    }
}

/// What a background start sent, as a front-end says it; nothing sent means its thread ended
/// without sending (a panic inside the start).
fn answer_of(sent: Option<Result<String>>) -> std::result::Result<String, String> {
    match sent {
        Some(r) => r.map_err(|e| e.to_string()),
        None => Err("the rerun viewer's start ended without an answer".into()),
    }
}

/// [`spawn_viewer`] of `program` on `port`, waiting up to `bind` for it to listen; the
/// child, where one was started.
fn spawn_viewer_with(
    program: &std::ffi::OsStr,
    port: u16,
    log: &std::path::Path,
    bind: Duration,
) -> Result<Option<std::process::Child>> {
    let at = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let listens = || std::net::TcpStream::connect_timeout(&at, Duration::from_millis(200)).is_ok();
    if listens() {
        return Ok(None);
    }
    if let Some(dir) = log.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| Error::io(log, e))?;
    let err = out.try_clone().map_err(|e| Error::io(log, e))?;
    let mut command = std::process::Command::new(program);
    command
        .arg(format!("--port={port}"))
        .arg("--expect-data-soon")
        .stdin(std::process::Stdio::null())
        .stdout(out)
        .stderr(err);
    // Its own process group: a signal to the workbench's group does not end it, and it stays
    // open after the workbench quits, as a viewer `--rerun spawn` started does.
    #[cfg(unix)]
    std::os::unix::process::CommandExt::process_group(&mut command, 0);
    let mut child = command.spawn().map_err(|e| {
        Error::Recording(format!(
            "could not start the rerun viewer `{}`: {e} (install it with `pip install rerun-sdk==0.36.3`)",
            program.to_string_lossy()
        ))
    })?;
    let started = std::time::Instant::now();
    while started.elapsed() < bind {
        if listens() {
            return Ok(Some(child));
        }
        if let Ok(Some(status)) = child.try_wait() {
            return Err(Error::Recording(format!(
                "the rerun viewer `{}` ended ({status}) before it listened on port {port}: see {}",
                program.to_string_lossy(),
                log.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // Best effort: it is not the viewer asked for, whatever it is doing.
    let _ = child.kill();
    let _ = child.wait();
    Err(Error::Recording(format!(
        "the rerun viewer `{}` started but does not listen on port {port} after {} s: see {}",
        program.to_string_lossy(),
        bind.as_secs(),
        log.display()
    )))
}

/// An open recording: cheap to clone, every clone logs into the same stream. Logging never
/// fails the caller: the first error is kept (with a count of the later ones) and
/// [`Recording::finish`] returns it.
#[derive(Clone)]
pub struct Recording {
    rec: rerun::RecordingStream,
    failed: Arc<Mutex<(Option<String>, usize)>>,
    /// The steps logged so far, by every env recording into it (the `frame` timeline).
    frames: Arc<std::sync::atomic::AtomicUsize>,
    /// The `.rrd` being written, and its final name.
    file: Option<(PathBuf, PathBuf)>,
}

pub(crate) fn f3(p: [f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

impl Recording {
    /// Opens a recording named `name` into `sink`, laid out in the viewer for `kind` (the
    /// default layout: a person's own layout in the viewer stays).
    pub fn open(sink: &RerunSink, name: &str, kind: RecordingKind) -> Result<Recording> {
        let builder = rerun::RecordingStreamBuilder::new("kisgmm")
            .recording_name(name)
            .with_default_blueprint(kind.blueprint());
        let fail = |e: rerun::RecordingStreamError| Error::Recording(format!("{sink}: {e}"));
        let mut file = None;
        let rec = match sink {
            RerunSink::Save(path) => {
                if let Some(p) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))?;
                }
                let mut tmp = path.clone().into_os_string();
                tmp.push(".part");
                let tmp = PathBuf::from(tmp);
                let rec = builder.save(&tmp).map_err(fail)?;
                file = Some((tmp, path.clone()));
                rec
            }
            RerunSink::Spawn => builder.spawn().map_err(fail)?,
            RerunSink::Connect(addr) => {
                check_viewer(addr)?;
                builder.connect_grpc_opts(addr.clone()).map_err(fail)?
            }
        };
        let r = Recording {
            rec,
            failed: Arc::new(Mutex::new((None, 0))),
            frames: Arc::default(),
            file,
        };
        r.log_static(paths::WORLD, &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
        // Outcomes are events, not a signal: points, not a line between episodes.
        for path in [paths::EPISODE_SUCCESS, paths::SAC_REWARD] {
            r.log_static(path, &rerun::SeriesPoints::new().with_marker_sizes([4.0]));
        }
        Ok(r)
    }

    fn keep(&self, r: std::result::Result<(), rerun::RecordingStreamError>) {
        if let Err(e) = r {
            let mut f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
            match f.0 {
                None => f.0 = Some(e.to_string()),
                Some(_) => f.1 += 1,
            }
        }
    }

    pub(crate) fn log(&self, path: impl Into<rerun::EntityPath>, what: &impl rerun::AsComponents) {
        self.keep(self.rec.log(path, what));
    }

    pub(crate) fn log_static(&self, path: impl Into<rerun::EntityPath>, what: &impl rerun::AsComponents) {
        self.keep(self.rec.log_static(path, what));
    }

    /// Where what is logged next sits: the recording's next `frame`, the episode, its step
    /// and simulated time.
    pub(crate) fn at_step(&self, episode: usize, step: usize, sim_time_secs: f64) {
        let frame = self.frames.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.rec.set_time_sequence(paths::FRAME, frame as i64);
        self.rec.set_time_sequence(paths::EPISODE, episode as i64);
        self.rec.set_time_sequence(paths::STEP, step as i64);
        self.rec.set_duration_secs(paths::SIM_TIME, sim_time_secs);
    }

    /// A curve's point: on the `episode` timeline, and on `frame` at the last step logged
    /// (so the curves scrub with the scene).
    pub(crate) fn at_episode(&self, episode: usize) {
        self.rec.reset_time();
        self.rec.set_time_sequence(paths::EPISODE, episode as i64);
        let frames = self.frames.load(std::sync::atomic::Ordering::Relaxed);
        self.rec
            .set_time_sequence(paths::FRAME, frames.saturating_sub(1) as i64);
    }

    /// Only on timeline `name` (an experiment's stages).
    pub(crate) fn at_sequence(&self, name: &'static str, value: usize) {
        self.rec.reset_time();
        self.rec.set_time_sequence(name, value as i64);
    }

    /// Also on timeline `name`, keeping the others.
    pub(crate) fn also_at(&self, name: &'static str, value: usize) {
        self.rec.set_time_sequence(name, value as i64);
    }

    pub(crate) fn scalar(&self, path: impl Into<rerun::EntityPath>, value: f64) {
        if value.is_finite() {
            self.log(path, &rerun::Scalars::single(value));
        }
    }

    pub(crate) fn text(&self, line: &str) {
        self.log(paths::LOG, &rerun::TextLog::new(line));
    }

    pub(crate) fn ref_point(&self, kind: RefPointKind, p: [f64; 3]) {
        self.log(
            format!("{}/{}", paths::REF_POINT, kind.name()),
            &rerun::Points3D::new([f3(p)])
                .with_radii([0.012])
                .with_colors([kind.color()])
                .with_labels([kind.name()]),
        );
    }

    /// Writes out everything logged (the file gets its name) and returns the first error
    /// logging met.
    pub fn finish(&self) -> Result<()> {
        match &self.file {
            Some(_) => self.rec.flush_blocking(),
            // A viewer that went away must not hold the job forever.
            None => self.rec.flush_with_timeout(std::time::Duration::from_secs(20)),
        }
        .map_err(|e| Error::Recording(format!("flushing: {e}")))?;
        if let Some((tmp, path)) = &self.file {
            // The file sink writes on its own thread: its end arrives with the disconnect.
            self.rec.disconnect();
            std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
        }
        let f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
        match &f.0 {
            None => Ok(()),
            Some(first) if f.1 == 0 => Err(Error::Recording(first.clone())),
            Some(first) => Err(Error::Recording(format!("{first} (and {} more errors)", f.1))),
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;

    /// A stand-in for `rerun`: says something on stderr, then listens on `--port` a while.
    fn fake_viewer(dir: &std::path::Path) -> PathBuf {
        let script = dir.join("fake-rerun");
        std::fs::write(
            &script,
            "#!/usr/bin/env python3\n\
             import socket, sys, time\n\
             port = int([a for a in sys.argv if a.startswith('--port=')][0].split('=')[1])\n\
             print('viewer says hello', file=sys.stderr, flush=True)\n\
             s = socket.socket(); s.bind(('127.0.0.1', port)); s.listen()\n\
             time.sleep(30)\n",
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
        script
    }

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    }

    #[test]
    fn a_spawned_viewer_writes_into_its_log_and_one_listening_already_is_used() {
        let dir = tempfile::tempdir().unwrap();
        let program = fake_viewer(dir.path());
        let log = dir.path().join("logs/rerun-viewer.log");
        let port = free_port();
        let bind = Duration::from_secs(20);
        let mut child = spawn_viewer_with(program.as_os_str(), port, &log, bind)
            .unwrap()
            .expect("a viewer was started");
        assert!(
            std::fs::read_to_string(&log).unwrap().contains("viewer says hello"),
            "its output is in the log, not on the terminal"
        );
        assert!(
            spawn_viewer_with(program.as_os_str(), port, &log, bind)
                .unwrap()
                .is_none(),
            "the one listening is used"
        );
        child.kill().unwrap();
        child.wait().unwrap();
    }

    #[test]
    fn a_viewer_started_in_the_background_answers_once_and_a_missing_one_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("logs/rerun-viewer.log");
        let launcher = ViewerLauncher {
            program: fake_viewer(dir.path()).into(),
            port: free_port(),
            bind_timeout: Duration::from_secs(20),
        };
        let mut pending = launcher.start_in_background(&log);
        let t = std::time::Instant::now();
        let answer = loop {
            if let Some(a) = pending.poll() {
                break a;
            }
            assert!(t.elapsed() < Duration::from_secs(20), "no answer from the start");
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(answer, Ok(launcher.addr()));
        assert_eq!(ViewerLauncher::default().addr(), DEFAULT_VIEWER_ADDR);
        assert!(
            launcher.addr().contains(&format!(":{}/", launcher.port)),
            "{}",
            launcher.addr()
        );
        assert_eq!(pending.poll(), None, "said once");
        assert_eq!(pending.wait(), Ok(launcher.addr()), "and kept for the jobs");
        assert!(std::fs::read_to_string(&log).unwrap().contains("viewer says hello"));

        let missing = ViewerLauncher {
            program: dir.path().join("no-such-rerun").into(),
            // Not the port the stand-in listens on: a viewer listening there would be used.
            port: free_port(),
            ..launcher
        };
        let e = missing.start_in_background(&log).wait().unwrap_err();
        assert!(e.contains("could not start the rerun viewer"), "{e}");
    }

    #[test]
    fn a_viewer_that_cannot_start_or_ends_at_once_is_an_error_saying_so() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("viewer.log");
        let bind = Duration::from_secs(20);
        let missing = dir.path().join("no-such-rerun");
        let e = spawn_viewer_with(missing.as_os_str(), free_port(), &log, bind).unwrap_err();
        assert!(e.to_string().contains("could not start the rerun viewer"), "{e}");
        assert!(e.to_string().contains("pip install rerun-sdk"), "{e}");
        let e = spawn_viewer_with(std::ffi::OsStr::new("false"), free_port(), &log, bind).unwrap_err();
        assert!(e.to_string().contains("ended"), "{e}");
        assert!(e.to_string().contains(&log.display().to_string()), "{e}");
    }
}
