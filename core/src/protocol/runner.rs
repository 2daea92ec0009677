//! The paper's evaluation protocol as a library job. An experiment file names skills, seeds,
//! scenes, desk-displacement levels and models; the runner prepares every skill, trains and
//! refines the jobs the models need, evaluates every cell, and writes `table.md`,
//! `table.csv`, the refine-vs-scratch curves and a manifest. Every product is kept on disk
//! (skills, checkpoints, one JSON file per cell), so a second run skips what is done and an
//! interrupted or cancelled one resumes. A front-end drives it and listens to its events;
//! scenes come from a [`Workbench`].
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::agent::RefPointSource;
use crate::env::{CancelToken, Env, ResetOptions, Workbench};
use crate::error::{Error, Result};
use crate::job::{
    CheckpointRef, Evaluee, Grounding, JobConfig, Method, RunDir, TrainJob, evaluate_in_scene, prepare_skill,
};
use crate::protocol::config::{ExperimentConfig, Model};
use crate::protocol::events::ProtocolEvent;
use crate::protocol::plan::{self, Cell, JobKind, PlannedStage, Stage, StageId};
use crate::protocol::report::{CellResult, Manifest};
use crate::protocol::scheduler::{StageState, next_stage};
use crate::skill::{Skill, SkillKind};

/// What an evaluation cell evaluates, as a [`CellObserver`] sees it: a skill (to draw its
/// components), or a trained job (to watch its decisions and KEY through its watches).
pub enum CellPolicy<'a> {
    Skill(&'a Skill),
    Job(&'a mut TrainJob),
}

/// A caller's hook into the evaluation cells: the env a cell's trials run in instead of the
/// workbench's (a scene recording its first trials for a viewer, say), and the end of the
/// cell. The cell's figures do not depend on it: the env it gives must be the cell's scene.
pub trait CellObserver: Send + Sync {
    /// The env for the trials of `cell` (its stage id `id`), or None for the workbench's.
    fn cell_env(&self, cell: &Cell, id: &StageId, policy: CellPolicy<'_>) -> Result<Option<Box<dyn Env>>>;

    /// The trials of `cell` are over: all of them (`finished`), or those before an error or
    /// a cancel.
    fn cell_done(&self, cell: &Cell, id: &StageId, finished: bool) -> Result<()>;
}

/// The state a job is opened in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Opened {
    /// Where it stopped (its latest checkpoint, else its start), to train on.
    ToRun,
    /// Its best checkpoint within its episode budget, which a cell evaluates.
    Best,
}

/// The protocol runner over one results folder.
pub struct Protocol {
    pub(crate) cfg: ExperimentConfig,
    quick: bool,
    bench: Arc<dyn Workbench>,
    pub(crate) out: PathBuf,
    /// Where skills and training jobs live (default `<out>/work`); experiments that need the
    /// same jobs (table 1 and table 2) can share one.
    work: PathBuf,
    /// Stages run at once.
    workers: usize,
    /// The caller's hook into the evaluation cells.
    observer: Option<Arc<dyn CellObserver>>,
    /// The caller's description of the machine and the code, for the manifest.
    pub git_commit: String,
    pub binary_commit: String,
    pub machine: String,
}

impl Protocol {
    /// A run of `cfg` (as `--quick` changes it, with `quick`) writing under `out`.
    pub fn new(cfg: ExperimentConfig, quick: bool, bench: Arc<dyn Workbench>, out: &Path) -> Protocol {
        let cfg = if quick { cfg.quick() } else { cfg };
        Protocol {
            cfg,
            quick,
            bench,
            out: out.to_path_buf(),
            work: out.join("work"),
            workers: 1,
            observer: None,
            git_commit: String::new(),
            binary_commit: String::new(),
            machine: String::new(),
        }
    }

    pub fn config(&self) -> &ExperimentConfig {
        &self.cfg
    }

    /// The results folder.
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// Keeps skills and training jobs under `work` instead of `<out>/work`.
    pub fn with_work_dir(mut self, work: &Path) -> Self {
        self.work = work.to_path_buf();
        self
    }

    /// Runs up to `workers` stages at once, each as soon as the stages it needs are done (the
    /// source jobs of one skill side by side, say). Callers running more than one may want
    /// libtorch held to one thread per operation (`tch::set_num_threads(1)`) so that the
    /// workers do not oversubscribe the cores.
    pub fn with_workers(mut self, workers: usize) -> Self {
        self.workers = workers.max(1);
        self
    }

    /// Hands every evaluation cell's env to `observer` (see [`CellObserver`]).
    pub fn with_cell_observer(mut self, observer: Arc<dyn CellObserver>) -> Self {
        self.observer = Some(observer);
        self
    }

    /// The run folder of a job.
    pub fn job_dir(&self, skill: SkillKind, seed: u64, kind: &JobKind) -> RunDir {
        RunDir::new(
            self.work
                .join(skill.name())
                .join(format!("seed-{seed}"))
                .join(kind.folder()),
        )
    }

    pub(crate) fn cell_path(&self, c: &Cell) -> PathBuf {
        self.out
            .join("cells")
            .join(c.skill.name())
            .join(format!("seed-{}", c.seed))
            .join(c.model.name())
            .join(format!("{}-{}.json", c.scene, c.displacement))
    }

    /// The plan: every stage in order with the stages it needs and whether its product is on
    /// disk already, for a front-end to show before (or while) it runs.
    pub fn plan(&self) -> Result<Vec<PlannedStage>> {
        let stages = plan::plan(&self.cfg);
        let needs = plan::prerequisites(&self.cfg, &stages);
        stages
            .into_iter()
            .zip(needs)
            .enumerate()
            .map(|(index, (stage, needs))| {
                Ok(PlannedStage {
                    index,
                    id: stage.id(),
                    label: stage.label(),
                    done: self.stage_done(&stage)?,
                    stage,
                    needs,
                })
            })
            .collect()
    }

    /// The source job config of a skill for one seed (as `--quick` shortens it).
    fn source_job_config(&self, skill: SkillKind, seed: u64, method: Method, scene: &str) -> Result<JobConfig> {
        let mut cfg = JobConfig::load(&self.cfg.source_config_path(skill))?;
        cfg.scene = scene.to_string();
        cfg.demos.seed += 1000 * seed;
        cfg.train.seed = seed;
        cfg.train.method = method;
        if method == Method::KeyGmm {
            // Nothing to refine: image features would only cost time.
            cfg.train.image_features = false;
        }
        if self.quick {
            let q = &self.cfg.quick;
            cfg.demos.count = cfg.demos.count.min(q.demos);
            cfg.train.episodes = q.source_episodes;
            cfg.train.eval_every = q.eval_every;
            cfg.train.eval_trials = q.eval_trials;
            cfg.train.encoder_episodes = q.encoder_episodes;
            cfg.train.encoder.train_steps = q.encoder_train_steps;
            cfg.train.checkpoint_every = q.eval_every;
        }
        Ok(cfg)
    }

    /// The skill of a skill and seed (fitted once, by its skill stage).
    fn skill(
        &self,
        skill: SkillKind,
        seed: u64,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&crate::job::PrepareEvent),
    ) -> Result<Skill> {
        let cfg = self.source_job_config(skill, seed, Method::KisGmm, &self.cfg.source_scene)?;
        let dir = self.job_dir(skill, seed, &JobKind::Skill);
        dir.create()?;
        cfg.save(&dir.config_path())?;
        prepare_skill(&*self.bench, &cfg, &dir, cancel, on_event)
    }

    /// The config of a training job (None for the skill stage): the source config, in the
    /// job's scene, with the target's schedule for a refinement.
    pub(crate) fn job_config(&self, skill: SkillKind, seed: u64, kind: &JobKind) -> Result<Option<JobConfig>> {
        Ok(Some(match kind {
            JobKind::Skill => return Ok(None),
            JobKind::Source(m) => self.source_job_config(skill, seed, *m, &self.cfg.source_scene)?,
            // Learning from scratch keeps the source's schedule but is evaluated like a
            // refinement, so the two curves share their points.
            JobKind::Scratch(scene) => {
                let mut cfg = self.source_job_config(skill, seed, Method::KisGmm, scene)?;
                self.target_cadence(&mut cfg);
                cfg
            }
            JobKind::Refine(scene) => {
                let mut cfg = self.source_job_config(skill, seed, Method::KisGmm, scene)?;
                cfg.train.episodes = self.cfg.target.episodes;
                if let Some(k) = self.cfg.target.key_steps_per_episode {
                    cfg.train.key.steps_per_episode = k;
                }
                self.target_cadence(&mut cfg);
                cfg
            }
        }))
    }

    /// The target scene's evaluations and checkpoints (`[target]`, as `--quick` shortens it).
    fn target_cadence(&self, cfg: &mut JobConfig) {
        let t = &self.cfg.target;
        cfg.train.eval_every = t.eval_every;
        cfg.train.eval_trials = t.eval_trials;
        cfg.train.checkpoint_every = t.checkpoint_every.min(t.eval_every).max(1);
    }

    /// Builds the job of `kind`: where it stopped, to run on, or at its best checkpoint, for
    /// a cell to evaluate.
    fn open_job(
        &self,
        skill: SkillKind,
        seed: u64,
        kind: &JobKind,
        at: Opened,
        cancel: &CancelToken,
        on_prepare: &mut dyn FnMut(&crate::job::PrepareEvent),
    ) -> Result<(TrainJob, JobConfig)> {
        let cfg = self
            .job_config(skill, seed, kind)?
            .ok_or_else(|| Error::arg("protocol", "the skill stage has no training job"))?;
        let dir = self.job_dir(skill, seed, kind);
        dir.create()?;
        cfg.save(&dir.config_path())?;
        let gripper = skill.gripper();
        let fitted = match kind {
            // Learning from scratch records and fits its own demos in its scene.
            JobKind::Scratch(_) => prepare_skill(&*self.bench, &cfg, &dir, cancel, on_prepare)?,
            _ => self.skill(skill, seed, cancel, on_prepare)?,
        };
        let job = match (at, kind) {
            // Only the checkpoint evaluated is read, not the latest as well: a KEY job's
            // checkpoint holds its 1,000 frames, 58 MB.
            (Opened::Best, _) => {
                let mut job = TrainJob::new(cfg.train.clone(), fitted, gripper, dir.path())?;
                job.load_checkpoint(&dir.checkpoint(&CheckpointRef::BestWithin(cfg.train.episodes))?)?;
                job
            }
            (Opened::ToRun, JobKind::Refine(_)) => {
                let source_budget = self
                    .source_job_config(skill, seed, Method::KisGmm, &self.cfg.source_scene)?
                    .train
                    .episodes;
                let source_dir = self.job_dir(skill, seed, &JobKind::Source(Method::KisGmm));
                let source = source_dir.checkpoint(&CheckpointRef::BestWithin(source_budget))?;
                TrainJob::target(cfg.train.clone(), fitted, gripper, &source, dir.path())?
            }
            (Opened::ToRun, _) => TrainJob::resume(cfg.train.clone(), fitted, gripper, dir.path())?,
        };
        // Each job folder holds its skill, so a front-end opens it as any run folder.
        if !dir.skill_path().exists() {
            job.agent().initial_skill().save(&dir.skill_path())?;
        }
        Ok((job, cfg))
    }

    fn run_job(
        &self,
        index: usize,
        skill: SkillKind,
        seed: u64,
        kind: &JobKind,
        cancel: &CancelToken,
        send: &dyn Fn(ProtocolEvent),
    ) -> Result<()> {
        let id = Stage::Job {
            skill,
            seed,
            kind: kind.clone(),
        }
        .id();
        let mut on_prepare = |e: &crate::job::PrepareEvent| {
            send(ProtocolEvent::Prepare {
                index,
                id: id.clone(),
                event: e.clone(),
            })
        };
        if *kind == JobKind::Skill {
            self.skill(skill, seed, cancel, &mut on_prepare)?;
            return Ok(());
        }
        let (mut job, cfg) = self.open_job(skill, seed, kind, Opened::ToRun, cancel, &mut on_prepare)?;
        let mut env = self.bench.env(&cfg.scene, skill)?;
        let mut forward = |e: &crate::job::TrainEvent| {
            send(ProtocolEvent::Train {
                index,
                id: id.clone(),
                event: e.clone(),
            })
        };
        if let JobKind::Refine(_) = kind {
            // The target scene: no ground truth reaches the job; the probe only measures KEY.
            let (mut target, probe) = crate::env::TargetEnv::new(env);
            job.set_ground_truth_probe(Some(probe));
            job.run(&mut target, None, cancel, &mut forward)?;
        } else {
            job.run(&mut env, None, cancel, &mut forward)?;
        }
        self.job_dir(skill, seed, kind).keep_best_within(cfg.train.episodes)
    }

    fn eval_cell(
        &self,
        c: &Cell,
        cancel: &CancelToken,
        on_trial: &mut dyn FnMut(&crate::agent::TrialResult),
    ) -> Result<CellResult> {
        let started = std::time::Instant::now();
        // The minimum absorbs the rounding of 45 degrees into radians.
        let yaw_max_rad = self.cfg.desk_yaw_max_deg.to_radians().min(crate::env::MAX_DESK_YAW_RAD);
        let options = ResetOptions {
            displacement: c.displacement.range_turned(yaw_max_rad),
            ..ResetOptions::default()
        };
        let trials = self.cfg.trials;
        let id = Stage::Cell(c.clone()).id();
        // The observer's env where it gives one, else the workbench's.
        let env_for = |policy: CellPolicy<'_>| -> Result<Box<dyn Env>> {
            if let Some(o) = &self.observer
                && let Some(env) = o.cell_env(c, &id, policy)?
            {
                return Ok(env);
            }
            self.bench.env(&c.scene, c.skill)
        };
        let mut no_prepare = |_: &crate::job::PrepareEvent| {};
        let report = match plan::cell_job(&self.cfg, c.model, &c.scene) {
            None => {
                let s = self.skill(c.skill, c.seed, cancel, &mut no_prepare)?;
                let env = env_for(CellPolicy::Skill(&s))?;
                let what = Evaluee::Skill {
                    skill: &s,
                    ref_point: RefPointSource::Demo,
                    anchoring: crate::agent::Anchoring::Point,
                    gripper: c.skill.gripper(),
                };
                evaluate_in_scene(env, what, trials, self.cfg.eval_seed, &options, cancel, on_trial)
            }
            Some(kind) => {
                let (mut job, _) = self.open_job(c.skill, c.seed, &kind, Opened::Best, cancel, &mut no_prepare)?;
                if c.model == Model::KisGmmPose {
                    job.set_anchoring(crate::agent::Anchoring::Pose, c.skill);
                }
                let grounding = match c.model {
                    // The baseline that is given the ground truth.
                    Model::SacGmmGt => Grounding::GroundTruth,
                    Model::SacGmm => Grounding::Demo,
                    _ => Grounding::Key,
                };
                let env = env_for(CellPolicy::Job(&mut job))?;
                let what = Evaluee::Job {
                    job: &mut job,
                    grounding,
                };
                evaluate_in_scene(env, what, trials, self.cfg.eval_seed, &options, cancel, on_trial)
            }
        };
        // The observer hears the end of a cell whose trials began, finished or not; the
        // trials' own error comes first.
        let done = self
            .observer
            .as_ref()
            .map_or(Ok(()), |o| o.cell_done(c, &id, report.is_ok()));
        let report = report?;
        done?;
        Ok(CellResult {
            skill: c.skill,
            seed: c.seed,
            model: c.model,
            scene: c.scene.clone(),
            displacement: c.displacement,
            trials,
            success_rate: report.success_rate,
            ci95: report.ci95,
            key_error_m: report.key.error_m,
            key_presence_accuracy: report.key.presence_accuracy,
            key_anchor_error_m: report.key.anchor_error_m,
            eval_secs: started.elapsed().as_secs_f64(),
        })
    }

    /// Whether a stage's product is on disk.
    fn stage_done(&self, stage: &Stage) -> Result<bool> {
        Ok(match stage {
            Stage::Job { skill, seed, kind } => {
                let dir = self.job_dir(*skill, *seed, kind);
                match self.job_config(*skill, *seed, kind)? {
                    None => dir.skill_path().exists(),
                    Some(cfg) => dir.is_finished(cfg.train.episodes)?,
                }
            }
            Stage::Cell(c) => self.cell_path(c).exists(),
        })
    }

    /// Runs the protocol: every stage not yet done, then the tables, curves and manifest.
    /// `max_stages` stops after that many stages were run (the run stays resumable); once
    /// `cancel` is raised no stage starts and the running ones stop at their next episode or
    /// trial with `Error::Cancelled`, leaving what they finished on disk.
    pub fn run(
        &self,
        max_stages: Option<usize>,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&ProtocolEvent),
    ) -> Result<()> {
        let started = std::time::Instant::now();
        // Every scene the plan names exists, before any stage starts (a typo in the
        // experiment file is not found hours in, when a stage first reaches it).
        let mut scenes = vec![self.cfg.source_scene.clone()];
        scenes.extend(self.cfg.all_scenes());
        for scene in &scenes {
            self.bench.check_scene(scene).map_err(|e| Error::Setting {
                key: "scenes".into(),
                problem: format!("`{scene}`: {e}"),
            })?;
        }
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let text = toml::to_string_pretty(&self.cfg).map_err(|e| Error::arg("experiment", e.to_string()))?;
        crate::data::write_bytes_atomic(&self.out.join("experiment.toml"), text.as_bytes())?;
        let manifest_path = self.out.join("manifest.json");
        let mut manifest = Manifest::load_or_default(&manifest_path)?;
        let planned = self.plan()?;
        on_event(&ProtocolEvent::Planned(planned.clone()));
        let stages: Vec<Stage> = planned.iter().map(|p| p.stage.clone()).collect();
        let needs: Vec<Vec<usize>> = planned.into_iter().map(|p| p.needs).collect();
        let total = stages.len();
        let workers = self.workers.min(total).max(1);
        let board = std::sync::Mutex::new(vec![StageState::Waiting; total]);
        let changed = std::sync::Condvar::new();
        let started_stages = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = std::sync::mpsc::channel::<Result<ProtocolEvent>>();
        let mut result = Ok(());
        std::thread::scope(|scope| {
            for _ in 0..workers {
                let tx = tx.clone();
                let (board, changed, started_stages, needs, stages) =
                    (&board, &changed, &started_stages, &needs, &stages);
                scope.spawn(move || {
                    let send = |e: Result<ProtocolEvent>| {
                        // The receiver lives until every worker is done; a send can only fail
                        // once it is gone, and then nobody listens.
                        let _ = tx.send(e);
                    };
                    while let Some(index) = next_stage(board, changed, needs, |i| plan::priority(&stages[i])) {
                        // A paused experiment waits here, between stages.
                        let outcome = cancel.check().and_then(|()| {
                            self.run_stage(index, &stages[index], max_stages, started_stages, cancel, &|e| {
                                send(Ok(e))
                            })
                        });
                        let mut b = board.lock().unwrap_or_else(|e| e.into_inner());
                        b[index] = if outcome.is_ok() {
                            StageState::Done
                        } else {
                            StageState::Failed
                        };
                        drop(b);
                        changed.notify_all();
                        if let Err(e) = outcome {
                            send(Err(e));
                        }
                    }
                });
            }
            drop(tx);
            for msg in rx {
                match msg {
                    Ok(e) => {
                        if let ProtocolEvent::StageFinished { id, secs, .. } = &e {
                            manifest.stage_secs.insert(id.to_string(), *secs);
                        }
                        on_event(&e);
                    }
                    // The first error is the run's; a cancel reported by the other workers
                    // after a failure is not news.
                    Err(e) => {
                        if result.is_ok() {
                            result = Err(e);
                        }
                    }
                }
            }
        });
        let secs = started.elapsed().as_secs_f64();
        manifest.experiment = self.cfg.name.clone();
        manifest.quick = self.quick;
        manifest.git_commit = self.git_commit.clone();
        manifest.binary_commit = self.binary_commit.clone();
        manifest.machine = self.machine.clone();
        manifest.seeds = self.cfg.seeds.clone();
        manifest.eval_seed = self.cfg.eval_seed;
        manifest.last_run_secs = secs;
        manifest.total_secs += secs;
        manifest.runs += 1;
        manifest.work_dir = Some(self.work.clone());
        crate::data::fsio::write_json_atomic(&manifest_path, "manifest", &manifest)?;
        result?;
        self.write_report()?;
        on_event(&ProtocolEvent::Finished {
            out: self.out.clone(),
            secs,
        });
        Ok(())
    }

    /// Runs one stage unless it is done on disk or `max_stages` stages were already started,
    /// sending its events.
    fn run_stage(
        &self,
        index: usize,
        stage: &Stage,
        max_stages: Option<usize>,
        started_stages: &std::sync::atomic::AtomicUsize,
        cancel: &CancelToken,
        send: &dyn Fn(ProtocolEvent),
    ) -> Result<()> {
        let id: StageId = stage.id();
        if self.stage_done(stage)? {
            send(ProtocolEvent::StageSkipped { index, id });
            return Ok(());
        }
        let n = started_stages.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if max_stages.is_some_and(|m| n >= m) {
            return Ok(());
        }
        send(ProtocolEvent::StageStarted { index, id: id.clone() });
        let t = std::time::Instant::now();
        match stage {
            Stage::Job { skill, seed, kind } => self.run_job(index, *skill, *seed, kind, cancel, send)?,
            Stage::Cell(c) => {
                let mut trial = 0;
                let cell = self.eval_cell(c, cancel, &mut |r| {
                    trial += 1;
                    send(ProtocolEvent::Trial {
                        index,
                        id: id.clone(),
                        trial,
                        result: r.clone(),
                    })
                })?;
                let path = self.cell_path(c);
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
                }
                crate::data::fsio::write_json_atomic(&path, "cell", &cell)?;
                send(ProtocolEvent::Cell {
                    index,
                    id: id.clone(),
                    cell,
                });
            }
        }
        send(ProtocolEvent::StageFinished {
            index,
            id,
            secs: t.elapsed().as_secs_f64(),
        });
        Ok(())
    }
}
