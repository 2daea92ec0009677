//! A workspace: a folder holding datasets, skills, training runs and experiment results in
//! the layouts the command line writes, so what one front-end makes the others read.
//!
//! ```text
//! <ws>/datasets/<name>/   demo datasets (manifest.toml + demo_NNNN.npz)
//! <ws>/skills/<name>.json fitted skills
//! <ws>/runs/<name>/       training and refinement runs (see `RunDir`)
//! <ws>/results/<name>/    experiment results (table.md, cells/, work/)
//! ```
use std::path::{Path, PathBuf};

use kisgmm_core::{CurvePoint, DatasetSummary, DemoDataset, JobConfig, RunDir, Skill};

use crate::error::{Error, Result};

/// A workspace folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Workspace {
    root: PathBuf,
}

/// A dataset as listed: its summary, or why it cannot be read.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetEntry {
    pub name: String,
    pub dir: PathBuf,
    pub summary: std::result::Result<DatasetSummary, String>,
}

/// A skill file as listed.
#[derive(Clone, Debug, PartialEq)]
pub struct SkillEntry {
    pub name: String,
    pub path: PathBuf,
    /// Skill name and component count, or why it cannot be read.
    pub summary: std::result::Result<(String, usize), String>,
}

/// A run as listed.
#[derive(Clone, Debug, PartialEq)]
pub struct RunEntry {
    pub name: String,
    pub dir: RunDir,
    pub config: std::result::Result<JobConfig, String>,
    /// Episodes done (the latest checkpoint's).
    pub episodes: Option<usize>,
    pub curve: Vec<CurvePoint>,
}

/// An experiment's results folder as listed.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultsEntry {
    pub name: String,
    pub dir: PathBuf,
    pub has_table: bool,
}

impl Workspace {
    pub const DATASETS: &'static str = "datasets";
    pub const SKILLS: &'static str = "skills";
    pub const RUNS: &'static str = "runs";
    pub const RESULTS: &'static str = "results";

    /// Opens (creating its folders) the workspace at `root`.
    pub fn open(root: &Path) -> Result<Workspace> {
        for sub in [Self::DATASETS, Self::SKILLS, Self::RUNS, Self::RESULTS] {
            let d = root.join(sub);
            std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
        }
        Ok(Workspace {
            root: root.to_path_buf(),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn dataset_dir(&self, name: &str) -> PathBuf {
        self.root.join(Self::DATASETS).join(name)
    }

    pub fn skill_path(&self, name: &str) -> PathBuf {
        self.root.join(Self::SKILLS).join(format!("{name}.json"))
    }

    pub fn run_dir(&self, name: &str) -> RunDir {
        RunDir::new(self.root.join(Self::RUNS).join(name))
    }

    pub fn results_dir(&self, name: &str) -> PathBuf {
        self.root.join(Self::RESULTS).join(name)
    }

    /// The entries of a sub-folder, sorted by name.
    fn entries(&self, sub: &str) -> Result<Vec<(String, PathBuf)>> {
        let dir = self.root.join(sub);
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let name = entry.file_name().to_string_lossy().to_string();
            if !name.starts_with('.') {
                out.push((name, entry.path()));
            }
        }
        out.sort();
        Ok(out)
    }

    pub fn datasets(&self) -> Result<Vec<DatasetEntry>> {
        Ok(self
            .entries(Self::DATASETS)?
            .into_iter()
            .filter(|(_, p)| p.is_dir())
            .map(|(name, dir)| DatasetEntry {
                summary: match DemoDataset::summary(&dir) {
                    Ok(Some(s)) => Ok(s),
                    Ok(None) => Err(format!("{}: no {}", dir.display(), kisgmm_core::MANIFEST_FILE)),
                    Err(e) => Err(e.to_string()),
                },
                name,
                dir,
            })
            .collect())
    }

    pub fn skills(&self) -> Result<Vec<SkillEntry>> {
        Ok(self
            .entries(Self::SKILLS)?
            .into_iter()
            .filter(|(_, p)| p.extension().is_some_and(|e| e == "json"))
            .map(|(name, path)| SkillEntry {
                name: name.trim_end_matches(".json").to_string(),
                summary: Skill::load(&path)
                    .map(|s| (s.name().to_string(), s.gmm().n_components()))
                    .map_err(|e| e.to_string()),
                path,
            })
            .collect())
    }

    pub fn runs(&self) -> Result<Vec<RunEntry>> {
        let mut out = Vec::new();
        for (name, path) in self.entries(Self::RUNS)? {
            if !path.is_dir() {
                continue;
            }
            let dir = RunDir::new(path);
            out.push(RunEntry {
                config: JobConfig::load(&dir.config_path()).map_err(|e| e.to_string()),
                episodes: dir.latest().ok().flatten().map(|p| p.episode),
                curve: dir.read_curve().unwrap_or_default(),
                name,
                dir,
            });
        }
        Ok(out)
    }

    pub fn results(&self) -> Result<Vec<ResultsEntry>> {
        Ok(self
            .entries(Self::RESULTS)?
            .into_iter()
            .filter(|(_, p)| p.is_dir())
            .map(|(name, dir)| ResultsEntry {
                has_table: dir.join("table.md").exists(),
                name,
                dir,
            })
            .collect())
    }
}
