//! An experiment's evaluation cells in 3-D: the first trials of every cell the run evaluates,
//! each cell its own recording (a file beside the experiment's recording, or another
//! recording in the same viewer), driven by what the cell evaluates.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

use kisgmm_core::{Cell, CellObserver, CellPolicy, DecisionWatch, Env, KeyWatch, RefPointSource, StageId};
use kisgmm_sims::SimWorkbench;

use crate::job::{Emitter, JobEvent};
use crate::recording::{Driver, Episodes, RecordedEnv, Recording, RecordingKind, RerunSink};

/// Records the first `trials` trials of every evaluation cell. Its scenes are the
/// simulation's, built from the same layouts as the workbench's (as every recorded or
/// watched job of the session runs in them: `eval --rerun`, a live scene).
pub(crate) struct CellRecorder {
    sink: RerunSink,
    trials: usize,
    /// The experiment's scenes (its random layouts' folder included).
    sims: SimWorkbench,
    /// The recordings of the cells under way, by stage id.
    open: Mutex<BTreeMap<StageId, (Recording, RerunSink)>>,
    events: Emitter,
}

/// Where the recording of the cell with stage id `id` goes when the experiment's goes to
/// `sink`: `FILE.rrd` puts it in `FILE-cells/` under the cell's own path
/// (`table1-cells/drawer/seed-0/gmm/B-none.rrd`); a viewer gets it as another recording.
pub fn cell_sink(sink: &RerunSink, id: &StageId) -> RerunSink {
    match sink {
        RerunSink::Save(file) => {
            let stem = file
                .file_stem()
                .map_or_else(|| "experiment".into(), |s| s.to_string_lossy());
            let rel = id.as_str().strip_prefix("cells/").unwrap_or(id.as_str());
            let mut dir: PathBuf = file.with_file_name(format!("{stem}-cells"));
            dir.push(format!("{rel}.rrd"));
            RerunSink::Save(dir)
        }
        viewer => viewer.clone(),
    }
}

impl CellRecorder {
    pub fn new(sink: RerunSink, trials: usize, sims: SimWorkbench, events: Emitter) -> CellRecorder {
        CellRecorder {
            sink,
            trials,
            sims,
            open: Mutex::new(BTreeMap::new()),
            events,
        }
    }
}

impl CellObserver for CellRecorder {
    fn cell_env(&self, cell: &Cell, id: &StageId, policy: CellPolicy<'_>) -> kisgmm_core::Result<Option<Box<dyn Env>>> {
        let sink = cell_sink(&self.sink, id);
        let label = kisgmm_core::Stage::Cell(cell.clone()).label();
        let env = self.sims.sim_env(&cell.scene, cell.skill)?;
        // A recording that cannot be made (a viewer closed, a full disk) leaves the cell to
        // run unrecorded: its figures do not depend on the recording.
        let rec = match Recording::open(&sink, &label, RecordingKind::Episodes) {
            Ok(rec) => rec,
            Err(e) => {
                self.events.send(JobEvent::Log(format!("{label} runs unrecorded: {e}")));
                return Ok(None);
            }
        };
        // What the cell's evaluation drives the scene with (the runner's own choices: a skill
        // at its demos' reference point, or the job's agent).
        let driver = match policy {
            CellPolicy::Skill(s) => Driver::Skill(s.clone(), RefPointSource::Demo),
            CellPolicy::Job(job) => {
                let key = KeyWatch::default();
                job.set_key_watch(Some(key.clone()));
                let decisions = DecisionWatch::default();
                job.set_decision_watch(Some(decisions.clone()));
                Driver::Agent { decisions, key }
            }
        };
        self.open
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.clone(), (rec.clone(), sink));
        let episodes = Episodes::First {
            count: self.trials,
            next: 0,
        };
        Ok(Some(Box::new(RecordedEnv::with(env, rec, episodes, Some(driver)))))
    }

    fn cell_done(&self, cell: &Cell, id: &StageId, finished: bool) -> kisgmm_core::Result<()> {
        let open = self.open.lock().unwrap_or_else(|e| e.into_inner()).remove(id);
        let Some((rec, sink)) = open else { return Ok(()) };
        let label = kisgmm_core::Stage::Cell(cell.clone()).label();
        // As above: the cell's result stands whatever becomes of its recording.
        if let Err(e) = rec.finish() {
            self.events
                .send(JobEvent::Log(format!("the recording of {label} to {sink} failed: {e}")));
            return Ok(());
        }
        self.events.send(JobEvent::Log(if finished {
            format!("recorded the first {} trials of {label} to {sink}", self.trials)
        } else {
            format!("recorded the trials of {label} run before it stopped to {sink}")
        }));
        Ok(())
    }
}
