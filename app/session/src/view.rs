//! A job's state as its events tell it: status, progress, phase, the learning curve, SAC's
//! and KEY's latest losses, evaluation trials, an experiment's stages and cells, and a log.
//! A front-end draws from it; [`JobView::apply`] is its only way to change but for the pause
//! its handle marks ([`JobView::set_paused`]), so any front-end shows the same state for the
//! same events.
use std::collections::VecDeque;
use std::time::Instant;

use kisgmm_core::{CellResult, CurvePoint, PrepareEvent, ProtocolEvent, SacLosses, StageId, TrainEvent};

use crate::job::{JobEvent, JobId, JobKind, JobOutcome, Unit};
use crate::jobs::RobotEvent;
use kisgmm_robots::franka::EpisodeOutcome;

/// Where a job stands.
#[derive(Clone, Debug, PartialEq)]
pub enum JobStatus {
    Running,
    /// Waiting at its next episode, trial or stage until resumed; nothing is lost.
    Paused,
    Finished,
    Failed(String),
    Cancelled,
}

impl JobStatus {
    pub fn is_over(&self) -> bool {
        !matches!(self, JobStatus::Running | JobStatus::Paused)
    }

    pub fn name(&self) -> &'static str {
        match self {
            JobStatus::Running => "running",
            JobStatus::Paused => "paused",
            JobStatus::Finished => "finished",
            JobStatus::Failed(_) => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }
}

/// Where a stage of an experiment stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageStatus {
    Waiting,
    Running,
    Done,
    /// Its product was on disk already.
    Skipped,
}

/// A stage of an experiment as the view tracks it.
#[derive(Clone, Debug, PartialEq)]
pub struct StageView {
    pub id: StageId,
    pub label: String,
    pub status: StageStatus,
    pub secs: Option<f64>,
    /// What it is doing now (`episode 40`, `trial 7 of 10`).
    pub detail: String,
}

/// Evaluation trials seen in the current evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TrialTally {
    pub done: usize,
    pub successes: usize,
    pub total: usize,
}

/// A job's state built from its events.
#[derive(Clone, Debug)]
pub struct JobView {
    pub id: JobId,
    pub kind: JobKind,
    pub title: String,
    pub status: JobStatus,
    /// The main work: `done` of `total` `unit`.
    pub progress: Option<(usize, usize, Unit)>,
    /// What the job is doing now, in words.
    pub phase: String,
    pub curve: Vec<CurvePoint>,
    pub sac: Option<SacLosses>,
    pub key_loss: Option<f64>,
    /// SAC's losses and temperature and KEY's loss after each training episode that had them.
    pub losses: Vec<(usize, Option<SacLosses>, Option<f64>)>,
    /// Training-episode outcomes since the curve's last point.
    pub recent_training: Vec<bool>,
    pub trials: TrialTally,
    pub stages: Vec<StageView>,
    pub cells: Vec<CellResult>,
    pub outcome: Option<JobOutcome>,
    /// The latest frame of a watched evaluation.
    pub frame: Option<std::sync::Arc<crate::watch::LiveFrame>>,
    /// A robot job under keyboard teleop: where the hand is (m, base frame) and the samples of
    /// the demo being recorded (None: not recording).
    pub robot_hand: Option<([f64; 3], Option<usize>)>,
    /// The last lines of the job's log (at most [`JobView::LOG_LINES`]).
    pub log: VecDeque<String>,
    pub started: Instant,
    /// Seconds from start to the last event, less the time the job waited paused, frozen
    /// once the job is over.
    pub elapsed_secs: f64,
    /// The time the job has waited paused (its cancel token's count), as its handle last
    /// read it.
    waited: std::time::Duration,
    /// Paused, and the job is waiting (not still finishing the episode it was in).
    pub held: bool,
    /// Seconds from start to the first progress event (setup before the timed work).
    first_progress_secs: Option<(f64, usize)>,
}

impl JobView {
    pub const LOG_LINES: usize = 500;

    pub fn new(id: JobId, kind: JobKind, title: String) -> JobView {
        JobView {
            id,
            kind,
            title,
            status: JobStatus::Running,
            progress: None,
            phase: "starting".into(),
            curve: Vec::new(),
            sac: None,
            key_loss: None,
            losses: Vec::new(),
            recent_training: Vec::new(),
            trials: TrialTally::default(),
            stages: Vec::new(),
            cells: Vec::new(),
            outcome: None,
            frame: None,
            robot_hand: None,
            log: VecDeque::new(),
            started: Instant::now(),
            elapsed_secs: 0.0,
            waited: std::time::Duration::ZERO,
            held: false,
            first_progress_secs: None,
        }
    }

    /// The share of the main work done, in [0, 1] (None before the job says how much).
    pub fn fraction(&self) -> Option<f64> {
        self.progress.map(|(done, total, _)| {
            if total == 0 {
                1.0
            } else {
                (done as f64 / total as f64).min(1.0)
            }
        })
    }

    /// Seconds left at the pace since the first progress report (None until two reports).
    pub fn remaining_secs(&self) -> Option<f64> {
        let (done, total, _) = self.progress?;
        let (t0, done0) = self.first_progress_secs?;
        let (secs, units) = (self.elapsed_secs - t0, done.checked_sub(done0)?);
        (units > 0 && secs > 0.0 && !self.status.is_over())
            .then(|| secs / units as f64 * total.saturating_sub(done) as f64)
    }

    /// The latest evaluated success.
    pub fn last_success(&self) -> Option<f64> {
        self.curve
            .last()
            .map(|p| p.success_rate)
            .or_else(|| self.cells.last().map(|c| c.success_rate))
    }

    fn log(&mut self, line: String) {
        if self.log.len() == Self::LOG_LINES {
            self.log.pop_front();
        }
        self.log.push_back(line);
    }

    fn stage(&mut self, index: usize) -> Option<&mut StageView> {
        self.stages.get_mut(index)
    }

    /// Marks the job paused (its handle asked it to wait) or running again; a job that is
    /// over stays as it ended.
    pub fn set_paused(&mut self, paused: bool) {
        match (&self.status, paused) {
            (JobStatus::Running, true) => {
                self.status = JobStatus::Paused;
                self.log("paused".into());
            }
            (JobStatus::Paused, false) => {
                self.status = JobStatus::Running;
                self.held = false;
                self.log("resumed".into());
            }
            _ => {}
        }
    }

    /// What the job's handle read of its token: the time it has waited paused, and whether it
    /// waits now.
    pub fn set_waited(&mut self, waited: std::time::Duration, waiting: bool) {
        self.waited = waited;
        self.held = waiting && self.status == JobStatus::Paused;
    }

    /// The status in a word: `pausing` while a paused job still finishes its episode.
    pub fn status_label(&self) -> &'static str {
        match self.status {
            JobStatus::Paused if !self.held => "pausing",
            ref s => s.name(),
        }
    }

    /// Seconds the job has been working: since its start, less the time it waited paused.
    pub fn working_secs(&self) -> f64 {
        self.started.elapsed().saturating_sub(self.waited).as_secs_f64()
    }

    /// Takes in one event.
    pub fn apply(&mut self, e: &JobEvent) {
        if !self.status.is_over() {
            self.elapsed_secs = self.working_secs();
        }
        match e {
            JobEvent::Progress { done, total, unit } => {
                if self.first_progress_secs.is_none() {
                    self.first_progress_secs = Some((self.elapsed_secs, *done));
                }
                self.progress = Some((*done, *total, *unit));
            }
            JobEvent::Recorded(r) => {
                self.phase = format!("recording: {} demos in the dataset", r.in_dataset);
                self.log(format!(
                    "demo recorded from episode seed {} ({} in the dataset, {} failed episodes skipped)",
                    r.next_seed.saturating_sub(1),
                    r.in_dataset,
                    r.failures
                ));
            }
            JobEvent::Fitted { components, bic } => {
                self.phase = format!("fitting: K={components}");
                self.log(format!("EM with {components} components: BIC {bic:.1}"));
            }
            JobEvent::Prepare(p) => self.apply_prepare(p, None),
            JobEvent::Train(t) => self.apply_train(t, None),
            JobEvent::Trial { trial, trials, result } => {
                self.count_trial(*trial, *trials, result.success);
                self.phase = format!("evaluating: trial {trial} of {trials}");
            }
            JobEvent::Protocol(p) => self.apply_protocol(p),
            JobEvent::Robot(r) => self.apply_robot(r),
            JobEvent::Frame(f) => self.frame = Some(f.0.clone()),
            JobEvent::Log(line) => self.log(line.clone()),
            JobEvent::Finished(outcome) => {
                self.status = JobStatus::Finished;
                self.phase = "finished".into();
                // An experiment counts its stages itself (one stopped by `max_stages` ends
                // with some left); any other job's work is all done.
                match (self.progress, outcome) {
                    (_, JobOutcome::Experiment { .. }) | (None, _) => {}
                    (Some((_, total, unit)), _) => self.progress = Some((total, total, unit)),
                }
                self.outcome = Some(outcome.clone());
                self.log("finished".into());
            }
            JobEvent::Failed(msg) => {
                self.status = JobStatus::Failed(msg.clone());
                self.phase = "failed".into();
                self.log(format!("error: {msg}"));
            }
            JobEvent::Cancelled => {
                self.status = JobStatus::Cancelled;
                self.phase = "cancelled (resumable)".into();
                self.log("cancelled: what was finished is on disk; run it again to resume".into());
            }
        }
    }

    fn apply_robot(&mut self, r: &RobotEvent) {
        match r {
            // Several a second: shown, not logged.
            RobotEvent::Hand { pos_m, recording_steps } => {
                self.robot_hand = Some((*pos_m, *recording_steps));
                return;
            }
            RobotEvent::Prompt(p) => self.phase = p.clone(),
            // Judged episodes count; a redone or aborted one does not.
            RobotEvent::Episode { outcome, .. }
                if matches!(outcome, EpisodeOutcome::Success | EpisodeOutcome::Failure) =>
            {
                self.trials.done += 1;
                self.trials.total = self.progress.map_or(0, |(_, total, _)| total);
                self.trials.successes += (*outcome == EpisodeOutcome::Success) as usize;
            }
            _ => {}
        }
        self.log(r.to_string());
    }

    fn count_trial(&mut self, trial: usize, trials: usize, success: bool) {
        if trial == 1 {
            self.trials = TrialTally::default();
        }
        self.trials.done = trial;
        self.trials.total = trials;
        self.trials.successes += success as usize;
    }

    fn apply_prepare(&mut self, p: &PrepareEvent, stage: Option<usize>) {
        let detail = match p {
            PrepareEvent::Demo(r) => format!("demos: {} recorded", r.in_dataset),
            PrepareEvent::Fit { index, of, candidate } => {
                let line = format!(
                    "fit {} of {of} (EM seed {}): {:.0}% in the selection rollouts",
                    index + 1,
                    candidate.fit_seed,
                    candidate.success_rate * 100.0
                );
                self.log(line);
                format!("choosing the GMM: fit {} of {of}", index + 1)
            }
        };
        match stage.and_then(|i| self.stage(i)) {
            Some(s) => s.detail = detail,
            None => self.phase = detail,
        }
    }

    fn apply_train(&mut self, t: &TrainEvent, stage: Option<usize>) {
        let detail = match t {
            TrainEvent::EncoderTrained {
                frames,
                loss_first,
                loss_last,
            } => {
                self.log(format!(
                    "image encoder trained on {frames} frames: reconstruction loss {loss_first:.4} -> {loss_last:.4}"
                ));
                "encoder trained".to_string()
            }
            TrainEvent::EpisodeStarted { episode } => format!("training: episode {}", episode + 1),
            TrainEvent::EvaluationStarted { episode, trials } => {
                format!("evaluating after episode {episode}: {trials} trials")
            }
            TrainEvent::Episode {
                episode,
                success,
                sac,
                key_loss,
            } => {
                if stage.is_none() {
                    self.sac = *sac;
                    self.key_loss = *key_loss;
                    self.recent_training.push(*success);
                    if sac.is_some() || key_loss.is_some() {
                        self.losses.push((*episode, *sac, *key_loss));
                    }
                }
                format!("training: episode {episode}")
            }
            TrainEvent::Trial { trial, trials, success } => {
                if stage.is_none() {
                    self.count_trial(*trial, *trials, *success);
                }
                format!("evaluating: trial {trial} of {trials}")
            }
            TrainEvent::Evaluated(p) => {
                let line = format!(
                    "episode {}: success {:.0}% (95% CI {:.0}-{:.0}%){}",
                    p.episode,
                    p.success_rate * 100.0,
                    p.ci95[0] * 100.0,
                    p.ci95[1] * 100.0,
                    match (p.key_error_m, p.key_presence_accuracy) {
                        (Some(e), Some(a)) => format!(", KEY error {:.1} cm, presence {:.0}%", e * 100.0, a * 100.0),
                        _ => String::new(),
                    }
                );
                self.log(line);
                if stage.is_none() {
                    self.curve.push(p.clone());
                    self.recent_training.clear();
                }
                format!("evaluated at episode {}: {:.0}%", p.episode, p.success_rate * 100.0)
            }
            TrainEvent::Checkpoint { episode } => format!("checkpoint at episode {episode}"),
        };
        match stage.and_then(|i| self.stage(i)) {
            Some(s) => s.detail = detail,
            None => self.phase = detail,
        }
    }

    fn apply_protocol(&mut self, p: &ProtocolEvent) {
        let total = self.stages.len();
        let finished = |v: &JobView| {
            v.stages
                .iter()
                .filter(|s| matches!(s.status, StageStatus::Done | StageStatus::Skipped))
                .count()
        };
        match p {
            ProtocolEvent::Planned(stages) => {
                self.stages = stages
                    .iter()
                    .map(|s| StageView {
                        id: s.id.clone(),
                        label: s.label.clone(),
                        status: StageStatus::Waiting,
                        secs: None,
                        detail: String::new(),
                    })
                    .collect();
                let done = stages.iter().filter(|s| s.done).count();
                self.log(format!("{} stages planned, {done} already done", stages.len()));
                self.progress = Some((0, stages.len(), Unit::Stages));
            }
            ProtocolEvent::StageStarted { index, .. } => {
                if let Some(s) = self.stage(*index) {
                    s.status = StageStatus::Running;
                    let line = format!("started {}", s.label);
                    self.phase = line.clone();
                    self.log(line);
                }
            }
            ProtocolEvent::StageFinished { index, secs, .. } => {
                if let Some(s) = self.stage(*index) {
                    s.status = StageStatus::Done;
                    s.secs = Some(*secs);
                    s.detail.clear();
                    let line = format!("finished {} in {secs:.0} s", s.label);
                    self.log(line);
                }
                self.progress = Some((finished(self), total, Unit::Stages));
            }
            ProtocolEvent::StageSkipped { index, .. } => {
                if let Some(s) = self.stage(*index) {
                    s.status = StageStatus::Skipped;
                }
                self.progress = Some((finished(self), total, Unit::Stages));
            }
            ProtocolEvent::Prepare { index, event, .. } => self.apply_prepare(event, Some(*index)),
            ProtocolEvent::Train { index, event, .. } => self.apply_train(event, Some(*index)),
            ProtocolEvent::Trial {
                index, trial, result, ..
            } => {
                if let Some(s) = self.stage(*index) {
                    s.detail = format!("trial {trial}{}", if result.success { " ok" } else { "" });
                }
            }
            ProtocolEvent::Cell { cell, .. } => {
                let line = format!(
                    "{} seed {} {} in {} ({}): {:.0}% of {}{}",
                    cell.skill,
                    cell.seed,
                    cell.model,
                    cell.scene,
                    cell.displacement,
                    cell.success_rate * 100.0,
                    cell.trials,
                    cell.key_error_m
                        .map_or(String::new(), |e| format!(", KEY error {:.1} cm", e * 100.0))
                );
                self.log(line);
                self.cells.push(cell.clone());
            }
            ProtocolEvent::Finished { secs, .. } => {
                self.log(format!("experiment finished in {secs:.0} s"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use kisgmm_core::{CurvePoint, TrainEvent};

    use super::*;

    #[test]
    fn a_paused_job_says_pausing_until_it_waits_and_its_waiting_is_left_out_of_its_time() {
        let mut v = JobView::new(1, JobKind::Train, "train".into());
        std::thread::sleep(std::time::Duration::from_millis(30));
        v.set_paused(true);
        assert_eq!(v.status, JobStatus::Paused);
        assert!(!v.status.is_over());
        v.set_waited(std::time::Duration::ZERO, false);
        assert_eq!(v.status_label(), "pausing", "still finishing its episode");
        let before = v.working_secs();
        v.set_waited(std::time::Duration::from_millis(20), true);
        assert_eq!(v.status_label(), "paused");
        let after = v.working_secs();
        assert!(
            after < before,
            "{after} s working after 20 ms waited, {before} s before"
        );
        v.set_paused(false);
        assert_eq!(v.status_label(), "running");
        assert!(!v.held);
        // A job that ended stays ended.
        v.apply(&JobEvent::Cancelled);
        v.set_paused(true);
        assert_eq!(v.status, JobStatus::Cancelled);
    }

    fn point(episode: usize, success_rate: f64) -> CurvePoint {
        CurvePoint {
            episode,
            success_rate,
            ci95: [0.0, 1.0],
            key_ready: true,
            ..CurvePoint::default()
        }
    }

    #[test]
    fn a_training_view_follows_progress_curve_trials_and_its_end() {
        let mut v = JobView::new(1, JobKind::Train, "train".into());
        assert_eq!(v.fraction(), None);
        let events = [
            JobEvent::Progress {
                done: 0,
                total: 4,
                unit: Unit::Episodes,
            },
            JobEvent::Train(TrainEvent::Evaluated(point(0, 0.5))),
            JobEvent::Train(TrainEvent::Episode {
                episode: 1,
                success: true,
                sac: None,
                key_loss: Some(0.1),
            }),
            JobEvent::Progress {
                done: 1,
                total: 4,
                unit: Unit::Episodes,
            },
            JobEvent::Train(TrainEvent::Trial {
                trial: 1,
                trials: 2,
                success: true,
            }),
            JobEvent::Train(TrainEvent::Trial {
                trial: 2,
                trials: 2,
                success: false,
            }),
            JobEvent::Train(TrainEvent::Evaluated(point(2, 1.0))),
        ];
        for e in &events {
            v.apply(e);
        }
        assert_eq!(v.fraction(), Some(0.25));
        assert_eq!(v.curve.len(), 2);
        assert_eq!(v.last_success(), Some(1.0));
        assert_eq!(v.key_loss, Some(0.1));
        assert_eq!(
            v.trials,
            TrialTally {
                done: 2,
                successes: 1,
                total: 2
            }
        );
        assert!(v.recent_training.is_empty(), "cleared at the evaluation");
        assert_eq!(v.status, JobStatus::Running);
        v.apply(&JobEvent::Cancelled);
        assert_eq!(v.status, JobStatus::Cancelled);
        assert_eq!(v.remaining_secs(), None, "nothing is left once a job is over");
        assert!(v.log.back().is_some_and(|l| l.contains("resume")));
    }

    #[test]
    fn the_log_keeps_its_last_lines() {
        let mut v = JobView::new(1, JobKind::Record, "record".into());
        for i in 0..JobView::LOG_LINES + 10 {
            v.apply(&JobEvent::Log(format!("line {i}")));
        }
        assert_eq!(v.log.len(), JobView::LOG_LINES);
        assert_eq!(v.log.front().map(String::as_str), Some("line 10"));
    }
}
