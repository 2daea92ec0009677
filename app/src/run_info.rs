//! What makes a run reproducible from its folder: the command, seeds, config and git commit.
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

/// The git commit the binary was built from (uncommitted changes at build time not seen).
pub const BUILD_COMMIT: &str = env!("KISGMM_BUILD_COMMIT");

/// The git commit of the checkout the binary runs in, with `-dirty` if it has changes.
pub fn git_commit() -> String {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]) {
        Some(c) if !c.is_empty() => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty { format!("{c}-dirty") } else { c }
        }
        _ => "unknown".into(),
    }
}

#[derive(Serialize)]
struct RunRecord<'a, C: Serialize, S: Serialize> {
    command: Vec<String>,
    git_commit: String,
    binary_commit: &'static str,
    kisgmm_version: &'static str,
    started_unix_secs: u64,
    config: &'a C,
    summary: &'a S,
}

/// Writes `run.json` beside a run's outputs: the command line, commit, config and summary.
pub fn write_run_record<C: Serialize, S: Serialize>(dir: &Path, config: &C, summary: &S) -> Result<()> {
    let record = RunRecord {
        command: std::env::args().collect(),
        git_commit: git_commit(),
        binary_commit: BUILD_COMMIT,
        kisgmm_version: env!("CARGO_PKG_VERSION"),
        started_unix_secs: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        config,
        summary,
    };
    let text = serde_json::to_string_pretty(&record)?;
    kisgmm_core::write_bytes_atomic(&dir.join("run.json"), text.as_bytes()).context("writing run.json")?;
    Ok(())
}
