//! Training in the source scene from a job config: the skill stage (demos, the GMM), then
//! SAC-GMM (+ KEY) with evaluations, checkpoints and the curve files; a new run or one
//! resumed from its latest checkpoint.
use std::path::{Path, PathBuf};

use kisgmm_core::{DecisionWatch, Env, JobConfig, KeyWatch, RunDir, Skill, TrainEvent, TrainJob, prepare_skill};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobEvent, JobOutcome, Unit};
use crate::jobs::Operator;
use crate::recording::{
    CurveLog, Driver, EpisodeClock, Episodes, RecordedEnv, Recording, RecordingKind, RerunSpec, SceneView,
};

/// A training run: a new one in `out` from `config`, or `out` resumed.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSpec {
    /// The config of a new run (None: resume the run in `out` with its saved config).
    pub config: Option<JobConfig>,
    pub out: PathBuf,
    /// Stop after this many more training episodes (the run stays resumable).
    pub stop_after: Option<usize>,
    /// Record the run for the rerun viewer: its curves, and the steps of every
    /// `every`-th training episode.
    pub rerun: Option<RerunSpec>,
    /// Where the operator's keys come from, for a run on the robot whose episodes the
    /// operator judges (None: such a run is refused).
    pub operator: Option<Operator>,
}

impl TrainSpec {
    /// A new run of the config file `config` in `out`; refuses a folder that holds a run.
    pub fn new_run(config: &std::path::Path, out: PathBuf) -> Result<TrainSpec> {
        let run = RunDir::new(&out);
        if run.holds_run() {
            return Err(Error::invalid(
                "out",
                format!(
                    "{} already holds a run; resume it or pick another folder",
                    out.display()
                ),
            ));
        }
        Ok(TrainSpec {
            config: Some(JobConfig::load(config)?),
            out,
            stop_after: None,
            rerun: None,
            operator: None,
        })
    }

    /// The run in `out` continued from its latest checkpoint.
    pub fn resume(out: PathBuf) -> Result<TrainSpec> {
        let run = RunDir::new(&out);
        if !run.holds_run() {
            return Err(Error::invalid(
                "resume",
                format!("{} holds no run (no {})", out.display(), RunDir::CONFIG),
            ));
        }
        Ok(TrainSpec {
            config: None,
            out,
            stop_after: None,
            rerun: None,
            operator: None,
        })
    }

    pub(crate) fn title(&self) -> String {
        match &self.config {
            Some(c) => format!(
                "train {} {} in {} -> {}",
                c.train.method,
                c.skill,
                c.scene,
                self.out.display()
            ),
            None => format!("resume {}", self.out.display()),
        }
    }
}

pub(crate) fn run(spec: &TrainSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    let run = RunDir::new(&spec.out);
    let cfg = match &spec.config {
        Some(cfg) => cfg.clone(),
        None => JobConfig::load(&run.config_path())?,
    };
    // What a run on the robot cannot do is refused before its folder is made.
    if let Some(robot) = &cfg.robot {
        crate::jobs::robot::check_robot_run(&cfg, robot, spec.operator.as_ref())?;
        if let Some(r) = &spec.rerun {
            r.validate()?;
            // Said before the robot is connected and the skill fitted.
            r.sink.check_reachable()?;
        }
    }
    if spec.config.is_some() {
        run.create()?;
        cfg.save(&run.config_path())?;
        crate::provenance::write_run_record(run.path(), &cfg, &serde_json::json!({ "seed": cfg.train.seed }))?;
    }
    if let Some(robot) = &cfg.robot {
        let title = spec.title();
        let rerun = spec.rerun.as_ref().map(|r| (r, title.as_str()));
        return crate::jobs::robot::train(&cfg, robot, &run, spec.stop_after, spec.operator.as_ref(), rerun, ctx);
    }
    train_run(
        &cfg,
        &run,
        spec.stop_after,
        None,
        spec.rerun.as_ref(),
        &spec.title(),
        ctx,
    )
}

/// Prepares the skill and runs (or continues) the job in `run`; with `target`, a
/// refinement from that source checkpoint in a scene that withholds its ground truth; with
/// `rerun`, recorded under the name `title`.
pub(crate) fn train_run(
    cfg: &JobConfig,
    run: &RunDir,
    stop_after: Option<usize>,
    target: Option<(&kisgmm_core::Skill, &std::path::Path)>,
    rerun: Option<&RerunSpec>,
    title: &str,
    ctx: &JobCtx,
) -> Result<JobOutcome> {
    let Some(rerun) = rerun else {
        let env = ctx.bench.env(&cfg.scene, cfg.skill)?;
        let start = start_of(cfg, run, target, ctx)?;
        return train_in(cfg, run, stop_after, start, env, None, ctx);
    };
    let env = kisgmm_sims::SimWorkbench::default().sim_env(&cfg.scene, cfg.skill)?;
    train_recorded(
        cfg,
        run,
        stop_after,
        || start_of(cfg, run, target, ctx),
        env,
        rerun,
        title,
        ctx,
    )
}

/// [`train_in`] in `env` recorded as `rerun` says under the name `title`: the kept training
/// episodes step by step with the agent's decisions and KEY's view, and the curves. The
/// recording opens before `start` prepares the skill, so that a viewer that cannot be reached
/// is said before the demos and fits.
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_recorded<'a, E: kisgmm_core::Env + SceneView + 'static>(
    cfg: &JobConfig,
    run: &RunDir,
    stop_after: Option<usize>,
    start: impl FnOnce() -> Result<Start<'a>>,
    env: E,
    rerun: &RerunSpec,
    title: &str,
    ctx: &JobCtx,
) -> Result<JobOutcome> {
    rerun.validate()?;
    let rec = Recording::open(&rerun.sink, title, RecordingKind::Training)?;
    let log = CurveLog {
        rec: rec.clone(),
        clock: EpisodeClock::default(),
        every: rerun.every,
    };
    let watches = (DecisionWatch::default(), KeyWatch::default());
    let env = RecordedEnv::with(
        env,
        rec.clone(),
        Episodes::Clock(log.clock.clone()),
        Some(Driver::Agent {
            decisions: watches.0.clone(),
            key: watches.1.clone(),
        }),
    );
    let outcome =
        start().and_then(|start| train_in(cfg, run, stop_after, start, Box::new(env), Some((&log, watches)), ctx));
    // What was recorded is kept whether or not the run finished.
    let finished = rec.finish();
    let outcome = outcome?;
    finished?;
    Ok(outcome)
}

/// How a training job starts: a source-scene job with its skill, or a refinement from a
/// source checkpoint.
pub(crate) enum Start<'a> {
    Source(Skill),
    Target { skill: &'a Skill, source: &'a Path },
}

/// The start of a simulated job: the source skill prepared in the scene (demos, fits), or the
/// target refinement as given.
fn start_of<'a>(
    cfg: &JobConfig,
    run: &RunDir,
    target: Option<(&'a Skill, &'a Path)>,
    ctx: &JobCtx,
) -> Result<Start<'a>> {
    Ok(match target {
        None => Start::Source(prepare_skill(&*ctx.bench, cfg, run, &ctx.cancel, &mut |e| {
            ctx.emit(JobEvent::Prepare(e.clone()))
        })?),
        Some((skill, source)) => Start::Target { skill, source },
    })
}

pub(crate) fn train_in(
    cfg: &JobConfig,
    run: &RunDir,
    stop_after: Option<usize>,
    start: Start<'_>,
    env: Box<dyn Env>,
    recording: Option<(&CurveLog, (DecisionWatch, KeyWatch))>,
    ctx: &JobCtx,
) -> Result<JobOutcome> {
    let gripper = cfg.skill.gripper();
    let target = matches!(start, Start::Target { .. });
    let mut job = match start {
        Start::Source(skill) => TrainJob::resume(cfg.train.clone(), skill, gripper, run.path())?,
        Start::Target { skill, source } => {
            TrainJob::target(cfg.train.clone(), skill.clone(), gripper, source, run.path())?
        }
    };
    let curves = recording.map(|(log, (decisions, key))| {
        job.set_decision_watch(Some(decisions));
        job.set_key_watch(Some(key));
        log
    });
    let total = cfg.train.episodes;
    ctx.progress(job.state().episode, total, Unit::Episodes);
    let mut on_event = |e: &TrainEvent| {
        if let Some(log) = curves {
            log.on_train(e);
        }
        ctx.emit(JobEvent::Train(e.clone()));
        if let TrainEvent::Episode { episode, .. } = e {
            ctx.progress(*episode, total, Unit::Episodes);
        }
    };
    if target {
        // The target scene: no ground truth reaches the job; the probe only measures KEY.
        let (mut env, probe) = kisgmm_core::TargetEnv::new(env);
        job.set_ground_truth_probe(Some(probe));
        job.run(&mut env, stop_after, &ctx.cancel, &mut on_event)?;
    } else {
        let mut env = env;
        job.run(&mut env, stop_after, &ctx.cancel, &mut on_event)?;
    }
    let s = job.state();
    Ok(JobOutcome::Trained {
        run: run.path().to_path_buf(),
        episodes: s.episode,
        wall_secs: s.wall_secs,
        best: s.best,
    })
}
