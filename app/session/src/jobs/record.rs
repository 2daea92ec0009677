//! Recording demos into a dataset: scripted demonstrations in a scene of the workbench, or
//! synthetic point-mass demos; appended through the crash-safe dataset writer.
use std::path::PathBuf;

use kisgmm_core::{
    DatasetWriter, DemoDataset, DemoRequest, LinearDemoConfig, RecordSummary, SkillKind, linear_system_demos,
};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobEvent, JobOutcome, Unit};
use crate::jobs::{MAX_DEMOS, check_count, check_distance};

/// Where the demos come from.
#[derive(Clone, Debug, PartialEq)]
pub enum DemoSource {
    /// The workbench's demonstrator (the scripted expert in simulation) in `scene`.
    Scripted {
        scene: String,
        skill: SkillKind,
        /// The first episode seed of a new dataset; appending goes on after the dataset's
        /// last recorded episode (or from this seed if higher), so none is recorded twice.
        seed: u64,
        /// Standard deviation (m, per axis) of the starts around the skill's start.
        start_noise_m: f64,
        /// Record the wrist RGB-D frames.
        images: bool,
    },
    /// A noisy stable linear system driving a point mass to its reference point (its
    /// `count` is the spec's).
    Synthetic(LinearDemoConfig),
}

/// Append `count` demos to the dataset in `out` (created if needed).
#[derive(Clone, Debug, PartialEq)]
pub struct RecordSpec {
    pub source: DemoSource,
    pub count: usize,
    pub out: PathBuf,
    /// Where the dataset goes for the rerun viewer once recorded (every demo with its camera
    /// frames; None: nowhere).
    pub rerun: Option<crate::recording::RerunSink>,
}

impl RecordSpec {
    pub(crate) fn title(&self) -> String {
        match &self.source {
            DemoSource::Scripted { scene, skill, .. } => {
                format!(
                    "record {} {skill} demos in {scene} -> {}",
                    self.count,
                    self.out.display()
                )
            }
            DemoSource::Synthetic(_) => format!("synthesise {} demos -> {}", self.count, self.out.display()),
        }
    }

    pub fn validate(&self) -> Result<()> {
        check_count("count", self.count, MAX_DEMOS)?;
        if let DemoSource::Synthetic(c) = &self.source {
            c.validate()?;
        }
        if let DemoSource::Scripted { start_noise_m, .. } = &self.source {
            check_distance("start_noise_m", *start_noise_m)?;
        }
        Ok(())
    }
}

pub(crate) fn run(spec: &RecordSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let before = DemoDataset::summary(&spec.out)?.map_or(0, |s| s.demos);
    ctx.progress(0, spec.count, Unit::Demos);
    let summary = match &spec.source {
        DemoSource::Scripted {
            scene,
            skill,
            seed,
            start_noise_m,
            images,
        } => {
            let request = DemoRequest {
                count: before + spec.count,
                seed: *seed,
                start_noise_m: *start_noise_m,
                images: *images,
            };
            ctx.bench
                .record_demos(scene, *skill, &request, &spec.out, &ctx.cancel, &mut |r| {
                    ctx.emit(JobEvent::Recorded(*r));
                    ctx.progress(r.recorded, spec.count, Unit::Demos);
                })?
        }
        DemoSource::Synthetic(cfg) => {
            let cfg = LinearDemoConfig {
                count: spec.count,
                ..cfg.clone()
            };
            let mut writer = DatasetWriter::open_or_create(&spec.out, cfg.dataset_info())?;
            let mut summary = RecordSummary {
                recorded: 0,
                failures: 0,
                first_seed: cfg.seed,
                next_seed: cfg.seed,
                in_dataset: writer.len(),
            };
            for demo in linear_system_demos(&cfg) {
                ctx.cancel.check()?;
                writer.append(&demo)?;
                summary.recorded += 1;
                summary.in_dataset = writer.len();
                ctx.emit(JobEvent::Recorded(summary));
                ctx.progress(summary.recorded, spec.count, Unit::Demos);
            }
            summary
        }
    };
    if let Some(sink) = &spec.rerun {
        // The demos are on disk whatever happens here: a failed recording says so.
        let n = crate::recording::export_dataset(&spec.out, sink).map_err(|e| {
            Error::invalid(
                format!("recording {} for rerun", spec.out.display()),
                format!(
                    "{} ({} demos are in the dataset; `kisgmm demos view` records it again)",
                    e.chain(),
                    summary.in_dataset
                ),
            )
        })?;
        ctx.emit(JobEvent::Log(format!("{}: {n} demos to {sink}", spec.out.display())));
    }
    Ok(JobOutcome::Recorded {
        dataset: spec.out.clone(),
        summary,
    })
}
