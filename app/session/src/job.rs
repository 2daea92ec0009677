//! Jobs: what a front-end asks for ([`JobSpec`]), what the job reports while it runs
//! ([`JobEvent`]), what it gives at the end ([`JobOutcome`]), and the handle that starts it
//! on a thread of its own, receives its events, keeps a [`JobView`] of them and cancels it.
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::time::Duration;

use kisgmm_core::{
    CancelToken, CellResult, EvalReport, FitCandidate, Grounding, PrepareEvent, ProtocolEvent, RecordSummary,
    SkillKind, TrainEvent, TrialResult, Workbench,
};

use crate::error::{Error, Result};
use crate::jobs::{
    EvaluateSpec, ExperimentSpec, FitSpec, PrepareSpec, RecordSpec, RefineSpec, RobotEvaluateSpec, RobotEvent,
    RobotRecordSpec, TrainSpec,
};
use crate::view::JobView;

/// A job's number in its session, from 1.
pub type JobId = u64;

/// What a front-end asks a job to do.
#[derive(Clone, Debug, PartialEq)]
pub enum JobSpec {
    /// Record demos into a dataset (scripted in simulation, or synthetic).
    Record(RecordSpec),
    /// Fit a GMM skill to a dataset.
    Fit(FitSpec),
    /// A job config's skill stage: its demos and the best of its GMM fits.
    Prepare(PrepareSpec),
    /// Train in the source scene from a job config: demos, GMM, SAC-GMM (+ KEY).
    Train(TrainSpec),
    /// Refine a trained KIS-GMM run in a target scene from sparse success and KEY
    /// pseudo-labels, without its ground truth.
    Refine(RefineSpec),
    /// Measure a skill's or a run's success in a scene.
    Evaluate(EvaluateSpec),
    /// Run an experiment of the paper's protocol.
    Experiment(ExperimentSpec),
    /// Record demos on the robot by hand-guiding.
    RobotRecord(RobotRecordSpec),
    /// Evaluate a GMM skill on the robot.
    RobotEvaluate(RobotEvaluateSpec),
}

/// The kinds of job, for lists and filters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum JobKind {
    Record,
    Fit,
    Train,
    Refine,
    Evaluate,
    Experiment,
}

impl JobKind {
    pub fn name(self) -> &'static str {
        match self {
            JobKind::Record => "record",
            JobKind::Fit => "fit",
            JobKind::Train => "train",
            JobKind::Refine => "refine",
            JobKind::Evaluate => "evaluate",
            JobKind::Experiment => "experiment",
        }
    }
}

impl JobSpec {
    pub fn kind(&self) -> JobKind {
        match self {
            JobSpec::Record(_) | JobSpec::RobotRecord(_) => JobKind::Record,
            JobSpec::Fit(_) | JobSpec::Prepare(_) => JobKind::Fit,
            JobSpec::Train(_) => JobKind::Train,
            JobSpec::Refine(_) => JobKind::Refine,
            JobSpec::Evaluate(_) | JobSpec::RobotEvaluate(_) => JobKind::Evaluate,
            JobSpec::Experiment(_) => JobKind::Experiment,
        }
    }

    /// Whether the job makes what a rerun recording can hold (record: its dataset; train,
    /// refine, evaluate: their episodes and curves; experiment: its curves and cells, and
    /// its cells' first trials).
    pub fn can_record(&self) -> bool {
        matches!(
            self,
            JobSpec::Record(_) | JobSpec::Train(_) | JobSpec::Refine(_) | JobSpec::Evaluate(_) | JobSpec::Experiment(_)
        )
    }

    /// The job recording for the rerun viewer as `rerun` says (a front-end's toggle); a job
    /// that cannot record is left as it is.
    pub fn recorded(self, rerun: crate::recording::RerunSpec) -> JobSpec {
        match self {
            JobSpec::Record(mut s) => {
                s.rerun = Some(rerun.sink);
                JobSpec::Record(s)
            }
            JobSpec::Train(mut s) => {
                s.rerun = Some(rerun);
                JobSpec::Train(s)
            }
            JobSpec::Refine(mut s) => {
                s.rerun = Some(rerun);
                JobSpec::Refine(s)
            }
            JobSpec::Evaluate(mut s) => {
                s.rerun = Some(rerun);
                JobSpec::Evaluate(s)
            }
            JobSpec::Experiment(mut s) => {
                s.rerun = Some(rerun.sink);
                // A front-end's toggle shows each cell's first trial in 3-D too.
                s.rerun_trials = s.rerun_trials.max(1);
                JobSpec::Experiment(s)
            }
            other => other,
        }
    }

    /// One line naming the job for lists: `train configs/drawer.toml -> runs/drawer`.
    pub fn title(&self) -> String {
        match self {
            JobSpec::Record(s) => s.title(),
            JobSpec::Fit(s) => format!("fit {} -> {}", s.demos.display(), s.out.display()),
            JobSpec::Prepare(s) => format!(
                "prepare the {} skill in {} -> {}",
                s.config.skill,
                s.config.scene,
                s.out.display()
            ),
            JobSpec::Train(s) => s.title(),
            JobSpec::Refine(s) => format!("refine {} in {} -> {}", s.source.display(), s.scene, s.out.display()),
            JobSpec::Evaluate(s) => s.title(),
            JobSpec::Experiment(s) => format!(
                "experiment {}{}",
                s.file.display(),
                if s.quick { " --quick" } else { "" }
            ),
            JobSpec::RobotRecord(s) => s.title(),
            JobSpec::RobotEvaluate(s) => s.title(),
        }
    }
}

/// A unit a job counts its progress in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unit {
    Demos,
    Fits,
    Episodes,
    Trials,
    Stages,
}

impl Unit {
    pub fn name(self) -> &'static str {
        match self {
            Unit::Demos => "demos",
            Unit::Fits => "fits",
            Unit::Episodes => "episodes",
            Unit::Trials => "trials",
            Unit::Stages => "stages",
        }
    }
}

/// What a job reports while it runs, in order; the last is `Finished`, `Failed` or
/// `Cancelled`.
#[derive(Clone, Debug, PartialEq)]
pub enum JobEvent {
    /// `done` of `total` units of the job's main work.
    Progress {
        done: usize,
        total: usize,
        unit: Unit,
    },
    /// A demo was recorded.
    Recorded(RecordSummary),
    /// EM fitted `components` components (BIC lower is better).
    Fitted {
        components: usize,
        bic: f64,
    },
    /// Inside a training job's skill stage.
    Prepare(PrepareEvent),
    /// Inside a training job.
    Train(TrainEvent),
    /// An evaluation trial finished.
    Trial {
        trial: usize,
        trials: usize,
        result: TrialResult,
    },
    /// Inside an experiment.
    Protocol(ProtocolEvent),
    /// On the robot.
    Robot(RobotEvent),
    /// A control step of a watched evaluation, rendered.
    Frame(crate::watch::FrameRef),
    /// A line for the log.
    Log(String),
    Finished(JobOutcome),
    /// The job failed; the message names the file and the field where one is at fault.
    Failed(String),
    /// The job was cancelled; what it finished is on disk and a new job resumes it.
    Cancelled,
}

/// What a finished job made.
#[derive(Clone, Debug, PartialEq)]
pub enum JobOutcome {
    Recorded {
        dataset: PathBuf,
        summary: RecordSummary,
    },
    Fitted {
        skill_file: PathBuf,
        components: usize,
        bic: f64,
        log_likelihood: f64,
        em_iterations: usize,
        em_converged: bool,
        /// EM's penalised mean log-likelihood per iteration of the kept fit.
        em_history: Vec<f64>,
        /// Rollouts from perturbed starts that reached the target, of how many.
        convergence: (usize, usize),
    },
    Prepared {
        skill_file: PathBuf,
        /// The fits tried (None where the config fits once), and the one kept.
        candidates: Option<Vec<FitCandidate>>,
        kept: Option<usize>,
    },
    Trained {
        run: PathBuf,
        episodes: usize,
        wall_secs: f64,
        /// The best evaluated checkpoint's episode and success.
        best: Option<(usize, f64)>,
    },
    Evaluated {
        skill: SkillKind,
        grounding: Grounding,
        report: EvalReport,
    },
    /// A skill's episodes on the robot (redone ones not counted).
    RobotEvaluated {
        episodes_dir: PathBuf,
        successes: usize,
        failures: usize,
        redone: usize,
    },
    Experiment {
        out: PathBuf,
        secs: f64,
        stages_skipped: usize,
        cells: Vec<CellResult>,
        /// `table.md` as written.
        table: String,
    },
}

/// What a job's code gets: where to send events, the cancel flag, the scenes.
pub(crate) struct JobCtx {
    tx: Sender<JobEvent>,
    pub cancel: CancelToken,
    pub bench: Arc<dyn Workbench>,
}

/// Where a part of a job sends its events from (a watched scene, say).
#[derive(Clone)]
pub(crate) struct Emitter(Sender<JobEvent>);

impl Emitter {
    /// Sends an event; a front-end that stopped listening does not stop the job.
    pub fn send(&self, e: JobEvent) {
        // The receiver is gone only when the handle was dropped, which cancels the job.
        let _ = self.0.send(e);
    }
}

impl JobCtx {
    pub fn emit(&self, e: JobEvent) {
        Emitter(self.tx.clone()).send(e);
    }

    pub fn emitter(&self) -> Emitter {
        Emitter(self.tx.clone())
    }

    pub fn progress(&self, done: usize, total: usize, unit: Unit) {
        self.emit(JobEvent::Progress { done, total, unit });
    }
}

/// A job running on its own thread.
pub struct JobHandle {
    id: JobId,
    spec: JobSpec,
    cancel: CancelToken,
    rx: Receiver<JobEvent>,
    thread: Option<std::thread::JoinHandle<Result<JobOutcome>>>,
    view: JobView,
}

impl JobHandle {
    /// Starts `spec` on a new thread over the scenes of `bench`.
    pub fn start(id: JobId, spec: JobSpec, bench: Arc<dyn Workbench>) -> Result<JobHandle> {
        let (tx, rx) = std::sync::mpsc::channel();
        let cancel = CancelToken::new();
        let ctx = JobCtx {
            tx,
            cancel: cancel.clone(),
            bench,
        };
        let job = spec.clone();
        let thread = std::thread::Builder::new()
            .name(format!("kisgmm-job-{id}"))
            .spawn(move || {
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| crate::jobs::run(&job, &ctx)));
                let result = run.unwrap_or_else(|panic| {
                    let what = panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_else(|| "a panic".into());
                    Err(Error::Crashed(what))
                });
                ctx.emit(match &result {
                    Ok(outcome) => JobEvent::Finished(outcome.clone()),
                    Err(e) if e.is_cancelled() => JobEvent::Cancelled,
                    Err(e) => JobEvent::Failed(e.chain()),
                });
                result
            })
            .map_err(|e| Error::io("job thread", e))?;
        Ok(JobHandle {
            id,
            view: JobView::new(id, spec.kind(), spec.title()),
            spec,
            cancel,
            rx,
            thread: Some(thread),
        })
    }

    pub fn id(&self) -> JobId {
        self.id
    }

    pub fn spec(&self) -> &JobSpec {
        &self.spec
    }

    /// The job's state as its events so far tell it.
    pub fn view(&self) -> &JobView {
        &self.view
    }

    /// Asks the job to stop at its next episode, trial or demo.
    pub fn cancel(&self) {
        self.cancel.cancel();
    }

    /// Asks the job to wait at its next episode, trial or stage, keeping everything it holds
    /// (a training run's replay buffer and optimisers); [`resume`](Self::resume) lets it go on
    /// as if it had never stopped. A job that is over is left as it is.
    pub fn pause(&mut self) {
        if !self.is_over() {
            self.cancel.pause();
            self.view.set_paused(true);
        }
    }

    /// Lets a paused job go on.
    pub fn resume(&mut self) {
        self.cancel.resume();
        self.view.set_paused(false);
    }

    /// What the job's token says of its pause into the view: the time it waited, whether it
    /// waits now.
    fn read_token(&mut self) {
        self.view.set_waited(self.cancel.waited(), self.cancel.is_waiting());
    }

    /// Whether the job was paused and not resumed (it may still be finishing the episode it
    /// was in).
    pub fn is_paused(&self) -> bool {
        self.view.status == crate::view::JobStatus::Paused
    }

    /// The events that arrived since the last call, never waiting; the view takes them in.
    pub fn poll(&mut self) -> Vec<JobEvent> {
        self.read_token();
        let events: Vec<JobEvent> = self.rx.try_iter().collect();
        for e in &events {
            self.view.apply(e);
        }
        events
    }

    /// The next event, waiting up to `timeout`; None when none came or the job is over.
    pub fn next_event(&mut self, timeout: Duration) -> Option<JobEvent> {
        let received = self.rx.recv_timeout(timeout);
        self.read_token();
        match received {
            Ok(e) => {
                self.view.apply(&e);
                Some(e)
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => None,
        }
    }

    /// Whether the job's last event arrived.
    pub fn is_over(&self) -> bool {
        self.view.status.is_over()
    }

    /// Waits for the job to end and gives its result (the engine's error itself, with its
    /// file and field, on failure). A paused job is let go on first: nothing else could
    /// resume it once its handle waits.
    pub fn wait(mut self) -> Result<JobOutcome> {
        self.resume();
        self.join()
    }

    fn join(&mut self) -> Result<JobOutcome> {
        let Some(thread) = self.thread.take() else {
            return Err(Error::Crashed("the job was already waited for".into()));
        };
        let result = thread
            .join()
            .unwrap_or_else(|_| Err(Error::Crashed("the job's thread panicked".into())));
        self.poll();
        result
    }
}

impl Drop for JobHandle {
    /// A job outlives no handle: dropping it (a window closed) cancels the job and waits
    /// for it to leave its run resumable.
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.cancel.cancel();
            // The outcome is the job's business; a dropped handle has nobody to tell.
            let _ = self.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{RerunSink, RerunSpec};

    #[test]
    fn a_front_ends_rerun_toggle_records_an_experiments_curves_and_each_cells_first_trial() {
        let spec = JobSpec::Experiment(crate::ExperimentSpec {
            file: "experiments/table1.toml".into(),
            quick: true,
            out: None,
            work: None,
            workers: 1,
            max_stages: None,
            rerun: None,
            rerun_trials: 0,
        });
        let sink = RerunSink::Save("recordings/experiment.rrd".into());
        let JobSpec::Experiment(s) = spec.recorded(RerunSpec::new(sink.clone())) else {
            unreachable!()
        };
        s.validate().unwrap();
        assert_eq!((s.rerun, s.rerun_trials), (Some(sink), 1));
    }
}
