//! What a protocol run reports to whatever drives it: the plan before it runs, each stage
//! starting, finishing or found done, the training and evaluation inside a stage, each cell.
use std::path::PathBuf;

use crate::agent::TrialResult;
use crate::job::{PrepareEvent, TrainEvent};
use crate::protocol::plan::{PlannedStage, StageId};
use crate::protocol::report::CellResult;

/// Progress of a protocol run. Stages are named by their index in the plan and their
/// [`StageId`], which stays the same from run to run.
#[derive(Clone, Debug, PartialEq)]
pub enum ProtocolEvent {
    /// The plan, before any stage runs: every stage in order with what it needs and whether
    /// its product is already on disk.
    Planned(Vec<PlannedStage>),
    /// A stage starts (a skill fit, a training job, a cell).
    StageStarted { index: usize, id: StageId },
    /// A stage finished after `secs` seconds.
    StageFinished { index: usize, id: StageId, secs: f64 },
    /// A stage's product was already on disk.
    StageSkipped { index: usize, id: StageId },
    /// Inside a skill stage.
    Prepare {
        index: usize,
        id: StageId,
        event: PrepareEvent,
    },
    /// Inside a training job.
    Train {
        index: usize,
        id: StageId,
        event: TrainEvent,
    },
    /// A cell's evaluation trial finished (of the experiment's trials per cell).
    Trial {
        index: usize,
        id: StageId,
        trial: usize,
        result: TrialResult,
    },
    /// A cell was evaluated and written.
    Cell {
        index: usize,
        id: StageId,
        cell: CellResult,
    },
    /// Every stage is done and the tables, curves and manifest are written.
    Finished { out: PathBuf, secs: f64 },
}
