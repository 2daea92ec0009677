//! A training run's and an experiment's curves, from their events: scalars on the `episode`
//! timeline (evaluated and training success, KEY's error, SAC's losses and temperature), an
//! experiment's cells on its `stage` timeline and its table at the end.
use kisgmm_core::{ProtocolEvent, TrainEvent};

use crate::recording::episode::EpisodeClock;
use crate::recording::{Recording, paths};

/// The timeline of an experiment's stages.
pub const STAGE: &str = "stage";

/// A training run's events into a recording; it also tells the recorded env which training
/// episodes to keep.
pub(crate) struct CurveLog {
    pub rec: Recording,
    pub clock: EpisodeClock,
    /// The steps of every how many training episodes are kept.
    pub every: usize,
}

impl CurveLog {
    pub fn on_train(&self, e: &TrainEvent) {
        match e {
            TrainEvent::EpisodeStarted { episode } => {
                self.clock.set((episode % self.every.max(1) == 0).then_some(*episode));
            }
            TrainEvent::EvaluationStarted { .. } => self.clock.set(None),
            other => log_train(&self.rec, paths::CURVES, other, None),
        }
    }
}

/// The curve points of `e` under `prefix` (an experiment's also at their `stage`).
fn log_train(rec: &Recording, prefix: &str, e: &TrainEvent, stage: Option<usize>) {
    let at_episode = |episode: usize| {
        rec.at_episode(episode);
        if let Some(s) = stage {
            rec.also_at(STAGE, s);
        }
    };
    match e {
        TrainEvent::Episode {
            episode,
            success,
            sac,
            key_loss,
        } => {
            at_episode(*episode);
            rec.scalar(format!("{prefix}/train/success"), if *success { 1.0 } else { 0.0 });
            if let Some(l) = sac {
                rec.scalar(format!("{prefix}/sac/critic_loss"), l.critic);
                rec.scalar(format!("{prefix}/sac/actor_loss"), l.actor);
                rec.scalar(format!("{prefix}/sac/alpha"), l.alpha);
                rec.scalar(format!("{prefix}/sac/entropy"), l.entropy);
            }
            if let Some(l) = key_loss {
                rec.scalar(format!("{prefix}/key/loss"), *l);
            }
        }
        TrainEvent::Evaluated(p) => {
            at_episode(p.episode);
            rec.scalar(format!("{prefix}/eval/success_rate"), p.success_rate);
            rec.scalar(format!("{prefix}/eval/ci95_low"), p.ci95[0]);
            rec.scalar(format!("{prefix}/eval/ci95_high"), p.ci95[1]);
            if let Some(r) = p.train_success_rate {
                rec.scalar(format!("{prefix}/train/success_rate"), r);
            }
            if let Some(e) = p.key_error_m {
                rec.scalar(format!("{prefix}/key/error_m"), e);
            }
            if let Some(a) = p.key_presence_accuracy {
                rec.scalar(format!("{prefix}/key/presence_accuracy"), a);
            }
            if let Some(e) = p.key_anchor_error_m {
                rec.scalar(format!("{prefix}/key/anchor_error_m"), e);
            }
        }
        TrainEvent::EncoderTrained {
            frames,
            loss_first,
            loss_last,
        } => rec.text(&format!(
            "{prefix}: image encoder trained on {frames} frames, reconstruction loss {loss_first:.4} -> {loss_last:.4}"
        )),
        TrainEvent::Checkpoint { episode } => rec.text(&format!("{prefix}: checkpoint at episode {episode}")),
        TrainEvent::EpisodeStarted { .. } | TrainEvent::EvaluationStarted { .. } | TrainEvent::Trial { .. } => {}
    }
}

/// An experiment's events into a recording: each training stage's curves under
/// `curves/<stage>`, each cell's success under `cells/<stage>`, the plan and the stages in
/// the log, the table at the end.
pub(crate) struct ProtocolLog {
    pub rec: Recording,
    labels: Vec<String>,
}

impl ProtocolLog {
    pub fn new(rec: Recording) -> ProtocolLog {
        ProtocolLog {
            rec,
            labels: Vec::new(),
        }
    }

    fn label(&self, index: usize) -> &str {
        self.labels.get(index).map_or("", String::as_str)
    }

    pub fn on_protocol(&mut self, e: &ProtocolEvent) {
        let rec = &self.rec;
        match e {
            ProtocolEvent::Planned(stages) => {
                self.labels = stages.iter().map(|s| s.label.clone()).collect();
                rec.at_sequence(STAGE, 0);
                let pending = stages.iter().filter(|s| !s.done).count();
                rec.text(&format!("planned {} stages, {pending} to run", stages.len()));
            }
            ProtocolEvent::StageStarted { index, .. } => {
                rec.at_sequence(STAGE, *index);
                rec.text(&format!("started: {}", self.label(*index)));
            }
            ProtocolEvent::StageFinished { index, secs, .. } => {
                rec.at_sequence(STAGE, *index);
                rec.text(&format!("finished in {secs:.0} s: {}", self.label(*index)));
            }
            ProtocolEvent::StageSkipped { index, .. } => {
                rec.at_sequence(STAGE, *index);
                rec.text(&format!("on disk already: {}", self.label(*index)));
            }
            ProtocolEvent::Train { index, id, event } => {
                log_train(rec, &format!("{}/{}", paths::CURVES, id), event, Some(*index));
            }
            ProtocolEvent::Cell { index, id, cell } => {
                rec.at_sequence(STAGE, *index);
                rec.scalar(format!("cells/{id}/success_rate"), cell.success_rate);
                if let Some(e) = cell.key_error_m {
                    rec.scalar(format!("cells/{id}/key_error_m"), e);
                }
                rec.text(&format!(
                    "{}: {:.0}% (95% CI {:.0}-{:.0}%) over {} trials",
                    self.label(*index),
                    cell.success_rate * 100.0,
                    cell.ci95[0] * 100.0,
                    cell.ci95[1] * 100.0,
                    cell.trials
                ));
            }
            ProtocolEvent::Finished { out, secs } => {
                rec.at_sequence(STAGE, self.labels.len());
                rec.text(&format!("experiment finished in {secs:.0} s: {}", out.display()));
                let table = out.join("table.md");
                match std::fs::read_to_string(&table) {
                    Ok(md) => rec.log_static("table", &rerun::TextDocument::from_markdown(md)),
                    Err(e) => rec.text(&format!("no table to show: {}: {e}", table.display())),
                }
            }
            ProtocolEvent::Prepare { .. } | ProtocolEvent::Trial { .. } => {}
        }
    }
}
