//! Running an experiment of the paper's protocol: its plan, stages on several workers, the
//! tables and curves.
use std::path::{Path, PathBuf};
use std::sync::Arc;

use kisgmm_core::{ExperimentConfig, Manifest, Protocol, ProtocolEvent, RandomLayouts, random_layout_name};
use kisgmm_sims::{Layout, SimWorkbench};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobEvent, JobOutcome};
use crate::recording::{CellRecorder, ProtocolLog, Recording, RecordingKind, RerunSink};

/// Run the experiment file `file`.
#[derive(Clone, Debug, PartialEq)]
pub struct ExperimentSpec {
    pub file: PathBuf,
    /// The smoke profile (the experiment's `[quick]`).
    pub quick: bool,
    /// The results folder (None: `results/<name>`, `results/<name>-quick` with `quick`).
    pub out: Option<PathBuf>,
    /// Where skills and training jobs live (None: `<out>/work`).
    pub work: Option<PathBuf>,
    /// Stages run at once; above one, libtorch runs one thread per operation.
    pub workers: usize,
    /// Stop after this many stages (the run stays resumable).
    pub max_stages: Option<usize>,
    /// Record the experiment for the rerun viewer: every training stage's curves, every
    /// cell's success, the table.
    pub rerun: Option<RerunSink>,
    /// With `rerun`: also record the first this many trials of every cell the run evaluates
    /// in 3-D, each cell its own recording (`FILE-cells/<cell>.rrd` beside a saved `FILE.rrd`;
    /// another recording in a viewer). 0: none. About 9 kB a step with the wrist camera
    /// (measured on a quick drawer run: 0.7-1.1 MB a cell of two trials).
    pub rerun_trials: usize,
}

impl ExperimentSpec {
    pub fn validate(&self) -> Result<()> {
        if self.rerun_trials > 0 && self.rerun.is_none() {
            return Err(Error::invalid(
                "rerun_trials",
                "recording the cells' trials (--rerun-trials) needs a rerun recording (--rerun)",
            ));
        }
        if self.rerun_trials > kisgmm_core::MAX_TRIALS {
            return Err(Error::invalid(
                "rerun_trials",
                format!("{}: at most {}", self.rerun_trials, kisgmm_core::MAX_TRIALS),
            ));
        }
        Ok(())
    }

    /// The results folder the run writes.
    pub fn out_dir(&self, cfg: &ExperimentConfig) -> PathBuf {
        self.out.clone().unwrap_or_else(|| {
            let name = if self.quick { cfg.quick().name } else { cfg.name.clone() };
            PathBuf::from("results").join(name)
        })
    }
}

pub(crate) fn run(spec: &ExperimentSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let cfg = ExperimentConfig::load(&spec.file)?;
    let out = spec.out_dir(&cfg);
    let profile = if spec.quick { cfg.quick() } else { cfg.clone() };
    // The scenes the cells are recorded in are the run's: its random layouts' too.
    let (bench, sims) = match &profile.random_layouts {
        Some(random) => {
            let sims = random_layouts_bench(&cfg, random, &out.join("layouts"), ctx)?;
            (Arc::new(sims.clone()) as _, sims)
        }
        None => (ctx.bench.clone(), SimWorkbench::default()),
    };
    let mut protocol = Protocol::new(cfg, spec.quick, bench, &out).with_workers(spec.workers);
    if let Some(sink) = spec.rerun.as_ref().filter(|_| spec.rerun_trials > 0) {
        let trials = spec.rerun_trials.min(profile.trials);
        protocol = protocol.with_cell_observer(Arc::new(CellRecorder::new(sink.clone(), trials, sims, ctx.emitter())));
    }
    if let Some(w) = &spec.work {
        protocol = protocol.with_work_dir(w);
    }
    if spec.workers > 1 {
        // One libtorch thread per worker: the workers fill the cores, not libtorch's pool.
        kisgmm_core::tch::set_num_threads(1);
    }
    protocol.git_commit = crate::provenance::git_commit();
    protocol.binary_commit = crate::provenance::BUILD_COMMIT.into();
    protocol.machine = crate::provenance::machine();
    let mut log = match &spec.rerun {
        Some(sink) => Some(ProtocolLog::new(Recording::open(
            sink,
            &format!("experiment {}", spec.file.display()),
            RecordingKind::Experiment,
        )?)),
        None => None,
    };
    let mut skipped = 0;
    let mut finished_secs = 0.0;
    let ran = protocol
        .run(spec.max_stages, &ctx.cancel, &mut |e| {
            if let Some(log) = &mut log {
                log.on_protocol(e);
            }
            match e {
                ProtocolEvent::StageSkipped { .. } => skipped += 1,
                ProtocolEvent::Finished { secs, .. } => finished_secs = *secs,
                _ => {}
            }
            ctx.emit(JobEvent::Protocol(e.clone()));
        })
        .map_err(|e| match e {
            kisgmm_core::Error::Cancelled => Error::Engine(e),
            e => Error::invalid(format!("running {}", spec.file.display()), e.to_string()),
        });
    // What was recorded is kept whether or not the experiment finished.
    let finished = log.as_ref().map_or(Ok(()), |l| l.rec.finish());
    ran?;
    finished?;
    let table_path = out.join("table.md");
    let table = std::fs::read_to_string(&table_path).map_err(|e| Error::io(&table_path, e))?;
    Ok(JobOutcome::Experiment {
        cells: protocol.cells()?,
        out,
        secs: finished_secs,
        stages_skipped: skipped,
        table,
    })
}

/// The simulated scenes with the experiment's random layouts in `dir`: those not there yet are
/// drawn (from the source scene's structure) and written, so that the results folder holds
/// every layout its cells were evaluated in, and a resumed run finds the same ones.
fn random_layouts_bench(
    cfg: &ExperimentConfig,
    random: &RandomLayouts,
    dir: &Path,
    ctx: &JobCtx,
) -> Result<SimWorkbench> {
    let bench = SimWorkbench::default().with_scene_dir(dir);
    let have =
        |seed: u64| (0..random.count).all(|i| dir.join(format!("{}.toml", random_layout_name(seed, i))).exists());
    for &seed in &random.seeds {
        if have(seed) {
            continue;
        }
        cancel_check(ctx)?;
        let base: Layout = SimWorkbench::default().layout(&cfg.source_scene)?;
        ctx.emit(JobEvent::Log(format!(
            "drawing {} random layouts of seed {seed} into {}",
            random.count,
            dir.display()
        )));
        let (layouts, rejected) = kisgmm_sims::random_layouts(&base, seed, random.count, &mut |i, l| {
            ctx.emit(JobEvent::Log(format!(
                "random layout {} ({} of {})",
                l.name,
                i + 1,
                random.count
            )));
        })?;
        ctx.emit(JobEvent::Log(format!(
            "layout seed {seed}: candidates thrown away for overlaps {}, for the drawer / button / door out of the expert's reach {:?}",
            rejected.overlap, rejected.unreachable
        )));
        let header = format!(
            "# Random layout drawn by `kisgmm run {}` (layout seed {seed}, from scene {}'s structure).",
            cfg.name, cfg.source_scene
        );
        kisgmm_sims::write_layouts(&layouts, dir, &header)?;
    }
    Ok(bench)
}

fn cancel_check(ctx: &JobCtx) -> Result<()> {
    ctx.cancel.check().map_err(Error::Engine)
}

/// Rebuilds every table and figure of the results folder `results` from its cells and its
/// jobs' curves, without running anything, and writes its `report.md` (returned). The jobs
/// are looked for in `work`, else where the run recorded them, else `<results>/work`.
pub fn write_report(results: &Path, work: Option<&Path>) -> Result<PathBuf> {
    let cfg = ExperimentConfig::load_results(&results.join("experiment.toml"))?;
    let manifest = Manifest::load_or_default(&results.join("manifest.json"))?;
    let work = work
        .map(Path::to_path_buf)
        .or(manifest.work_dir)
        .unwrap_or_else(|| results.join("work"));
    // The experiment as saved is the one that ran (its quick profile already applied).
    let protocol = Protocol::new(cfg, false, Arc::new(SimWorkbench::default()), results).with_work_dir(&work);
    Ok(protocol.write_report()?)
}
