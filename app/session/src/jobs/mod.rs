//! The job kinds: each a spec (what a front-end asks for, validated) and the code that runs
//! it on the engine, reporting through its [`JobCtx`](crate::job::JobCtx).
mod evaluate;
mod experiment;
mod fit;
mod record;
mod refine;
mod robot;
mod train;

pub use evaluate::{EvaluateSpec, PolicySpec, key_reading};
pub use experiment::{ExperimentSpec, write_report};
pub use fit::{FitSpec, PrepareSpec};
pub use record::{DemoSource, RecordSpec};
pub use refine::RefineSpec;
pub use robot::{
    DemoInput, JOG_HOLD, Operator, OperatorKey, RobotEvaluateSpec, RobotEvent, RobotRecordSpec, RobotSuccess,
    check_robot, recover_robot,
};
pub use train::TrainSpec;

use crate::error::Result;
use crate::job::{JobCtx, JobOutcome, JobSpec};

pub(crate) fn run(spec: &JobSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    match spec {
        JobSpec::Record(s) => record::run(s, ctx),
        JobSpec::Fit(s) => fit::run(s, ctx),
        JobSpec::Prepare(s) => fit::prepare(s, ctx),
        JobSpec::Train(s) => train::run(s, ctx),
        JobSpec::Refine(s) => refine::run(s, ctx),
        JobSpec::Evaluate(s) => evaluate::run(s, ctx),
        JobSpec::Experiment(s) => experiment::run(s, ctx),
        JobSpec::RobotRecord(s) => robot::record(s, ctx),
        JobSpec::RobotEvaluate(s) => robot::evaluate(s, ctx),
    }
}

/// A distance argument (a noise, a tolerance): finite, not negative, at most
/// [`MAX_RESET_NOISE_M`](kisgmm_core::MAX_RESET_NOISE_M).
pub(crate) fn check_distance(what: &str, v: f64) -> Result<()> {
    if (0.0..=kisgmm_core::MAX_RESET_NOISE_M).contains(&v) {
        Ok(())
    } else {
        Err(crate::error::Error::invalid(
            what,
            format!(
                "{v}: must be a finite distance in [0, {}] m",
                kisgmm_core::MAX_RESET_NOISE_M
            ),
        ))
    }
}

/// A point argument: every coordinate finite.
pub(crate) fn check_point(what: &str, p: [f64; 3]) -> Result<()> {
    if p.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(crate::error::Error::invalid(what, format!("{p:?} is not a point")))
    }
}

/// A count argument: at least one and at most `max` (so that a typo cannot size an
/// allocation: `--trials 1000000000000`).
pub(crate) fn check_count(what: &str, v: usize, max: usize) -> Result<()> {
    if (1..=max).contains(&v) {
        Ok(())
    } else {
        Err(crate::error::Error::invalid(
            what,
            format!("{v}: must lie in 1..={max}"),
        ))
    }
}

/// The most demos one recording job appends, and episodes one robot evaluation runs.
pub(crate) const MAX_DEMOS: usize = 100_000;
