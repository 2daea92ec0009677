//! A workspace: a folder holding datasets, skills, training runs and experiment results in
//! the layouts the command line writes, so what one front-end makes the others read.
//!
//! ```text
//! <ws>/datasets/<name>/   demo datasets (manifest.toml + demo_NNNN.npz)
//! <ws>/skills/<name>.json fitted skills
//! <ws>/runs/<name>/       training and refinement runs (see `RunDir`)
//! <ws>/results/<name>/    experiment results (table.md, cells/, work/)
//! <ws>/layouts/*.toml     scenes of the workspace's own (besides the shipped A-D)
//! ```
use std::path::{Path, PathBuf};

use kisgmm_core::{
    CurvePoint, DatasetSummary, DatasetWriter, Demo, DemoDataset, DisplacementLevel, JobConfig, RunDir, Skill,
    TrashedDemo,
};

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

impl DatasetEntry {
    /// The dataset in `dir` as listed under `name` (its manifest read, its demos not).
    pub fn of(name: String, dir: PathBuf) -> DatasetEntry {
        DatasetEntry {
            summary: match DemoDataset::summary(&dir) {
                Ok(Some(s)) => Ok(s),
                Ok(None) => Err(format!("{}: no {}", dir.display(), kisgmm_core::MANIFEST_FILE)),
                Err(e) => Err(e.to_string()),
            },
            name,
            dir,
        }
    }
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

/// A config file as a front-end lists it: the workspace's own or one of the project's
/// examples (two may share a name: the workspace's robot job and the project's example of it).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigFile {
    pub path: PathBuf,
    pub example: bool,
}

impl ConfigFile {
    /// Its file name, marked `(example)` where it is one of the project's.
    pub fn label(&self) -> String {
        let name = self
            .path
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().to_string());
        if self.example {
            format!("{name} (example)")
        } else {
            name
        }
    }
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
    pub const LAYOUTS: &'static str = "layouts";
    pub const RECORDINGS: &'static str = "recordings";
    pub const CONFIGS: &'static str = "configs";
    pub const ROBOTS: &'static str = "robots";
    /// What the front-ends keep of messages meant for a terminal (the TUI's stderr).
    pub const LOGS: &'static str = "logs";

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

    /// The log file `name` in the workspace's `logs/`.
    pub fn log_file(&self, name: &str) -> PathBuf {
        self.root.join(Self::LOGS).join(name)
    }

    pub fn skill_path(&self, name: &str) -> PathBuf {
        self.root.join(Self::SKILLS).join(format!("{name}.json"))
    }

    /// A new rerun recording's file for a job of `kind`: `recordings/<kind>-<unix secs>.rrd`
    /// (a suffix keeps two in the same second apart).
    pub fn recording_file(&self, kind: crate::job::JobKind) -> PathBuf {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let dir = self.root.join(Self::RECORDINGS);
        let mut path = dir.join(format!("{}-{secs}.rrd", kind.name()));
        let mut n = 1;
        // A job still recording has only its `.part` file.
        let taken = |p: &std::path::Path| p.exists() || p.with_extension("rrd.part").exists();
        while taken(&path) {
            n += 1;
            path = dir.join(format!("{}-{secs}-{n}.rrd", kind.name()));
        }
        path
    }

    pub fn run_dir(&self, name: &str) -> RunDir {
        RunDir::new(self.root.join(Self::RUNS).join(name))
    }

    /// The job configs a Train screen offers: the workspace's own `configs/*.toml` first (a
    /// person's configs, and every robot job, whose dataset and robot file live in this
    /// workspace), then the project's examples (`project/configs`), each file once.
    pub fn job_configs(&self, project: &Path) -> Vec<ConfigFile> {
        self.own_then_examples(&self.root.join(Self::CONFIGS), &project.join(Self::CONFIGS))
    }

    /// The robot configs a Robot screen offers: the workspace's `robots/*.toml`, then the
    /// project's examples (`project/robots/configs`), each file once.
    pub fn robot_configs(&self, project: &Path) -> Vec<ConfigFile> {
        self.own_then_examples(&self.root.join(Self::ROBOTS), &project.join("robots/configs"))
    }

    /// The `.toml` files of `own`, then those of `examples` not already listed (a workspace
    /// that is the project lists its files once, as its own).
    fn own_then_examples(&self, own: &Path, examples: &Path) -> Vec<ConfigFile> {
        let mut out: Vec<ConfigFile> = files_with_extension(own, "toml")
            .into_iter()
            .map(|path| ConfigFile { path, example: false })
            .collect();
        let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => a == b,
        };
        for path in files_with_extension(examples, "toml") {
            if !out.iter().any(|c| same(&c.path, &path)) {
                out.push(ConfigFile { path, example: true });
            }
        }
        out
    }

    /// Layout files a person made for this workspace.
    pub fn layouts_dir(&self) -> PathBuf {
        self.root.join(Self::LAYOUTS)
    }

    /// The scenes there are: the shipped ones by name (`A`..`D`), then the workspace's layout
    /// files by path.
    pub fn scenes(&self) -> Vec<String> {
        let mut out: Vec<String> = files_with_extension(&kisgmm_sims::layouts_dir(), "toml")
            .iter()
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().to_string()))
            .collect();
        out.extend(
            files_with_extension(&self.layouts_dir(), "toml")
                .iter()
                .map(|p| p.display().to_string()),
        );
        out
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
            .map(|(name, dir)| DatasetEntry::of(name, dir))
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

/// The dataset in `dir` loaded and validated: every demo, or the error naming the file and
/// the field at fault.
pub fn load_dataset(dir: &Path) -> Result<DemoDataset> {
    Ok(DemoDataset::load(dir)?)
}

/// One demo of the dataset in `dir` (its file name as the manifest lists it).
pub fn load_demo(dir: &Path, name: &str) -> Result<Demo> {
    let d = DemoDataset::load(dir)?;
    let i = d
        .files
        .iter()
        .position(|f| f.file_name().is_some_and(|n| n == name))
        .ok_or_else(|| Error::invalid(format!("{}", dir.display()), format!("lists no demo {name}")))?;
    Ok(d.demos[i].clone())
}

/// Moves demo `name` of the dataset in `dir` into its `.trash/` folder (undone by
/// [`restore_demo`]).
pub fn trash_demo(dir: &Path, name: &str) -> Result<TrashedDemo> {
    Ok(DatasetWriter::open_existing(dir)?.trash(name)?)
}

pub fn restore_demo(dir: &Path, trashed: &TrashedDemo) -> Result<()> {
    Ok(DatasetWriter::open_existing(dir)?.restore(trashed)?)
}

pub fn load_skill(path: &Path) -> Result<Skill> {
    Ok(Skill::load(path)?)
}

pub fn load_job_config(path: &Path) -> Result<JobConfig> {
    Ok(JobConfig::load(path)?)
}

/// Checks an edited config as loading it would (`path` names it in the errors).
pub fn validate_job_config(cfg: &JobConfig, path: &Path) -> Result<()> {
    Ok(cfg.validate(path)?)
}

/// The checkpoint folders of the run in `dir`, oldest first, without the ones named like the
/// `best` and `latest` pointers (a run keeps a copy named best), which front-ends offer by
/// those names.
pub fn run_checkpoints(dir: &Path) -> Result<Vec<String>> {
    let mut names = RunDir::new(dir).checkpoints()?;
    names.retain(|n| n != RunDir::BEST && n != RunDir::LATEST);
    Ok(names)
}

/// The files ending in `.<ext>` in `dir`, sorted (none where the folder is missing).
pub fn files_with_extension(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    out.sort();
    out
}

/// A desk placement of displacement `level` for the sliders' presets: a distance in the
/// level's range and a direction, both varying with `seed`.
pub fn preset_desk_offset(level: DisplacementLevel, seed: u64) -> [f64; 2] {
    let Some(range) = level.range() else {
        return [0.0, 0.0];
    };
    // Golden-ratio sequences: evenly spread, reproducible, no generator needed.
    let frac = |x: f64| x - x.floor();
    let s = seed as f64 + 1.0;
    let dist = range.min_m + (range.max_m - range.min_m) * frac(s * 0.618_033_988_75);
    let angle = std::f64::consts::TAU * frac(s * 0.754_877_666_25);
    [dist * angle.cos(), dist * angle.sin()]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A robot job's config lives in the workspace (its paths point at the workspace's dataset
    /// and robot file); the Train screens listed only the project's `configs/`, so the TUI
    /// started the project's example of the same name, whose dataset does not exist.
    #[test]
    fn train_screens_list_the_workspaces_own_configs_before_the_projects_examples() {
        let project = tempfile::tempdir().unwrap();
        let root = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(project.path().join("configs")).unwrap();
        for name in ["drawer.toml", "robot-drawer.toml"] {
            std::fs::write(project.path().join("configs").join(name), "").unwrap();
        }
        std::fs::create_dir_all(root.path().join("configs")).unwrap();
        std::fs::write(root.path().join("configs/robot-drawer.toml"), "").unwrap();
        std::fs::write(root.path().join("configs/notes.txt"), "").unwrap();
        let ws = Workspace::open(root.path()).unwrap();
        let listed = ws.job_configs(project.path());
        assert_eq!(
            listed.iter().map(|c| c.path.clone()).collect::<Vec<_>>(),
            vec![
                root.path().join("configs/robot-drawer.toml"),
                project.path().join("configs/drawer.toml"),
                project.path().join("configs/robot-drawer.toml"),
            ]
        );
        let labels: Vec<String> = listed.iter().map(ConfigFile::label).collect();
        assert_eq!(
            labels,
            [
                "robot-drawer.toml",
                "drawer.toml (example)",
                "robot-drawer.toml (example)"
            ]
        );
        // A workspace that is the project lists each file once, as its own.
        let same = Workspace::open(project.path()).unwrap();
        let listed = same.job_configs(project.path());
        assert_eq!(listed.len(), 2);
        assert!(listed.iter().all(|c| !c.label().contains("example")));
        // A workspace holding the project's checkout still marks the project's examples.
        let checkout = root.path().join("kisgmm");
        std::fs::create_dir_all(checkout.join("configs")).unwrap();
        std::fs::write(checkout.join("configs/door.toml"), "").unwrap();
        let listed = ws.job_configs(&checkout);
        assert_eq!(listed[1].label(), "door.toml (example)");
        // The Robot screen's list: the workspace's robots/ are its own, the project's are not.
        std::fs::create_dir_all(root.path().join("robots")).unwrap();
        std::fs::write(root.path().join("robots/sim.toml"), "").unwrap();
        std::fs::create_dir_all(checkout.join("robots/configs")).unwrap();
        std::fs::write(checkout.join("robots/configs/panda.toml"), "").unwrap();
        let robots: Vec<String> = ws.robot_configs(&checkout).iter().map(ConfigFile::label).collect();
        assert_eq!(robots, ["sim.toml", "panda.toml (example)"]);
    }
}
