//! What makes a run reproducible from its folder: the command, seeds, config, the commit of
//! the checkout and the one the code was built from, and the machine.
use std::path::Path;

use serde::Serialize;

use crate::error::Result;

/// The git commit the code was built from (uncommitted changes at build time not seen).
pub const BUILD_COMMIT: &str = env!("KISGMM_BUILD_COMMIT");

/// The git commit of the checkout the process runs in, with `-dirty` if it has changes.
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

/// A line about this machine for manifests (with the CPU's model: instances of one machine
/// type differ in it, and with it in speed and in KEY's number format).
pub fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| format!(" ({})", name.trim()))
        })
        .unwrap_or_default();
    let mem = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|k| k.parse::<f64>().ok()))
        })
        .map_or(String::new(), |kb| format!(", {:.0} GiB", kb / 1024.0 / 1024.0));
    format!(
        "{} {}{cpu}, {cores} cores{mem}; {}",
        std::env::consts::OS,
        std::env::consts::ARCH,
        kisgmm_core::torch_summary()
    )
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

/// Writes `run.json` into `dir`: the command line, commits, config and summary.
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
    let text =
        serde_json::to_string_pretty(&record).map_err(|e| crate::error::Error::invalid("run record", e.to_string()))?;
    kisgmm_core::write_bytes_atomic(&dir.join(kisgmm_core::RunDir::RUN_RECORD), text.as_bytes())?;
    Ok(())
}
