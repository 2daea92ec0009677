//! `--rerun FILE.rrd | spawn | connect [ADDR]` and `--rerun-every N`, shared by the verbs that
//! record for the rerun viewer.
use anyhow::Result;
use clap::Args;
use kisgmm_session::{RerunSink, RerunSpec};

/// Where a recording goes.
#[derive(Args, Clone, Debug, Default)]
pub struct RerunSinkArg {
    /// Record for the rerun viewer: FILE.rrd (saved), spawn (starts the `rerun` viewer on
    /// the PATH), or connect [ADDR] (a running viewer; default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, num_args = 1..=2, value_names = ["FILE.rrd|spawn|connect", "ADDR"])]
    pub rerun: Option<Vec<String>>,
}

impl RerunSinkArg {
    pub fn sink(&self) -> Result<Option<RerunSink>> {
        Ok(match &self.rerun {
            Some(words) => Some(RerunSink::parse(words)?),
            None => None,
        })
    }
}

/// Where a recording goes and how many episodes' steps it keeps.
#[derive(Args, Clone, Debug, Default)]
pub struct RerunArgs {
    #[command(flatten)]
    pub sink: RerunSinkArg,
    /// With --rerun: record the steps of every N-th episode (an evaluation's trials from the
    /// first, a training run's episodes from 0); default 1 for eval, 10 for train and refine.
    #[arg(long, value_name = "N")]
    pub rerun_every: Option<usize>,
}

impl RerunArgs {
    pub fn spec(&self, default_every: usize) -> Result<Option<RerunSpec>> {
        let Some(sink) = self.sink.sink()? else {
            if self.rerun_every.is_some() {
                anyhow::bail!("--rerun-every needs --rerun");
            }
            return Ok(None);
        };
        let spec = RerunSpec {
            sink,
            every: self.rerun_every.unwrap_or(default_every),
        };
        spec.validate()?;
        Ok(Some(spec))
    }
}
