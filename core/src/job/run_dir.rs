//! A training run's folder, and the one place that knows its layout:
//!
//! ```text
//! <run>/config.toml            the job's config as run
//! <run>/run.json               command, commits, seeds (written by the front-end)
//! <run>/demos/                 the demos it recorded
//! <run>/skill.json             the fitted skill
//! <run>/skill-selection.json   the GMM fits tried, with their rollout success
//! <run>/skill-preparation.json episodes and seconds the skill stage spent in the scene
//! <run>/curve.csv|svg|png      the learning curve, rewritten at every evaluation
//! <run>/checkpoints/ep-NNNNNN/ the latest checkpoint; best/ and best-within-NNNNNN/ kept
//! <run>/checkpoints/latest.json, best.json, best-within-NNNNNN.json   pointers
//! ```
use std::path::{Path, PathBuf};

use crate::data::{
    CheckpointPointer, copy_checkpoint, read_checkpoint_state, read_pointer, write_bytes_atomic, write_pointer,
};
use crate::error::{Error, Result};
use crate::job::train::{CurvePoint, JobState};
use crate::report::{Chart, Line, Rgb, Series, write_chart};

/// Which of a run's checkpoints to load.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CheckpointRef {
    /// The one evaluated best (the latest where none was).
    Best,
    /// The last one written.
    Latest,
    /// The best within the run's first this many episodes (an experiment's budget), where
    /// one was kept; else the best.
    BestWithin(usize),
    /// A checkpoint folder of the run by name (`ep-000300`).
    Named(String),
}

impl std::str::FromStr for CheckpointRef {
    type Err = Error;
    /// `best`, `latest`, or a folder name under `checkpoints/` (never a path).
    fn from_str(s: &str) -> Result<Self> {
        match s {
            RunDir::BEST => Ok(CheckpointRef::Best),
            RunDir::LATEST => Ok(CheckpointRef::Latest),
            name if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') => Err(Error::arg(
                "checkpoint",
                format!("`{name}`: best, latest or the name of a folder under checkpoints/ (not a path)"),
            )),
            name => Ok(CheckpointRef::Named(name.to_string())),
        }
    }
}

impl std::fmt::Display for CheckpointRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CheckpointRef::Best => f.write_str(RunDir::BEST),
            CheckpointRef::Latest => f.write_str(RunDir::LATEST),
            CheckpointRef::BestWithin(n) => write!(f, "{}", best_within_name(*n)),
            CheckpointRef::Named(n) => f.write_str(n),
        }
    }
}

/// The pointer (and folder) name of a job's best checkpoint within its first `episodes`.
fn best_within_name(episodes: usize) -> String {
    format!("best-within-{episodes:06}")
}

/// A training run's folder (see the module doc for its layout).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    pub const CONFIG: &'static str = "config.toml";
    pub const RUN_RECORD: &'static str = "run.json";
    pub const SKILL: &'static str = "skill.json";
    pub const DEMOS: &'static str = "demos";
    pub const SKILL_SELECTION: &'static str = "skill-selection.json";
    pub const SKILL_PREPARATION: &'static str = "skill-preparation.json";
    pub const CURVE: &'static str = "curve";
    pub const CHECKPOINTS: &'static str = "checkpoints";
    /// The pointer to (and name of) the newest checkpoint, under `checkpoints/`.
    pub const LATEST: &'static str = "latest";
    /// The pointer to, and the folder of, the checkpoint evaluated best.
    pub const BEST: &'static str = "best";

    pub fn new(root: impl Into<PathBuf>) -> RunDir {
        RunDir { root: root.into() }
    }

    pub fn path(&self) -> &Path {
        &self.root
    }

    pub fn config_path(&self) -> PathBuf {
        self.root.join(Self::CONFIG)
    }

    pub fn run_record_path(&self) -> PathBuf {
        self.root.join(Self::RUN_RECORD)
    }

    pub fn skill_path(&self) -> PathBuf {
        self.root.join(Self::SKILL)
    }

    pub fn demos_dir(&self) -> PathBuf {
        self.root.join(Self::DEMOS)
    }

    pub fn skill_selection_path(&self) -> PathBuf {
        self.root.join(Self::SKILL_SELECTION)
    }

    pub fn skill_preparation_path(&self) -> PathBuf {
        self.root.join(Self::SKILL_PREPARATION)
    }

    pub fn curve_csv_path(&self) -> PathBuf {
        self.root.join(format!("{}.csv", Self::CURVE))
    }

    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join(Self::CHECKPOINTS)
    }

    /// Whether the folder holds a run (its config was saved).
    pub fn holds_run(&self) -> bool {
        self.config_path().exists()
    }

    pub fn create(&self) -> Result<()> {
        std::fs::create_dir_all(&self.root).map_err(|e| Error::io(&self.root, e))
    }

    /// The pointer `which` (`latest`, `best`, `best-within-NNNNNN`), if written.
    pub fn pointer(&self, which: &str) -> Result<Option<CheckpointPointer>> {
        read_pointer(&self.checkpoints_dir(), which)
    }

    pub(crate) fn write_pointer(&self, which: &str, p: &CheckpointPointer) -> Result<()> {
        write_pointer(&self.checkpoints_dir(), which, p)
    }

    /// The latest checkpoint's pointer (None before the first checkpoint).
    pub fn latest(&self) -> Result<Option<CheckpointPointer>> {
        self.pointer(Self::LATEST)
    }

    /// Whether the run's latest checkpoint is at `episodes` or beyond.
    pub fn is_finished(&self, episodes: usize) -> Result<bool> {
        Ok(self.latest()?.is_some_and(|p| p.episode >= episodes))
    }

    /// The folder of checkpoint `which`; an error naming the pointer where there is none.
    pub fn checkpoint(&self, which: &CheckpointRef) -> Result<PathBuf> {
        let root = self.checkpoints_dir();
        let missing = || Error::invalid(&root, "latest.json", "the job has no checkpoint yet");
        let name = match which {
            CheckpointRef::Latest => self.latest()?.ok_or_else(missing)?.checkpoint,
            CheckpointRef::Best => match self.pointer(Self::BEST)? {
                Some(p) => p.checkpoint,
                None => self.latest()?.ok_or_else(missing)?.checkpoint,
            },
            CheckpointRef::BestWithin(n) => match self.pointer(&best_within_name(*n))? {
                Some(p) => p.checkpoint,
                None => return self.checkpoint(&CheckpointRef::Best),
            },
            CheckpointRef::Named(n) => {
                let dir = root.join(n);
                if !dir.is_dir() {
                    return Err(Error::invalid(&root, n.as_str(), "no such checkpoint folder"));
                }
                n.clone()
            }
        };
        Ok(root.join(name))
    }

    /// The checkpoint folders there are, oldest first, with their pointers' names.
    pub fn checkpoints(&self) -> Result<Vec<String>> {
        let root = self.checkpoints_dir();
        let mut names = Vec::new();
        let entries = match std::fs::read_dir(&root) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(names),
            Err(e) => return Err(Error::io(&root, e)),
        };
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&root, e))?;
            let name = entry.file_name().to_string_lossy().to_string();
            if entry.path().is_dir() && !name.starts_with('.') {
                names.push(name);
            }
        }
        names.sort();
        Ok(names)
    }

    /// The learning curve in the latest checkpoint (empty before the first).
    pub fn read_curve(&self) -> Result<Vec<CurvePoint>> {
        let Some(p) = self.latest()? else {
            return Ok(Vec::new());
        };
        let state: JobState = read_checkpoint_state(&self.checkpoints_dir().join(&p.checkpoint))?;
        Ok(state.curve)
    }

    /// Writes `curve.csv`, `curve.svg` and `curve.png`: evaluated and training success
    /// against training episodes, and every figure of each point in the CSV.
    pub fn write_curve(&self, curve: &[CurvePoint]) -> Result<()> {
        let mut csv = String::from(
            "episode,wall_secs,success_rate,ci95_low,ci95_high,train_success_rate,critic_loss,key_loss,key_error_m,key_presence_accuracy,key_anchor_error_m\n",
        );
        self.create()?;
        let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        for p in curve {
            csv.push_str(&format!(
                "{},{:.3},{},{},{},{},{},{},{},{},{}\n",
                p.episode,
                p.wall_secs,
                p.success_rate,
                p.ci95[0],
                p.ci95[1],
                opt(p.train_success_rate),
                opt(p.critic_loss),
                opt(p.key_loss),
                opt(p.key_error_m),
                opt(p.key_presence_accuracy),
                opt(p.key_anchor_error_m),
            ));
        }
        write_bytes_atomic(&self.curve_csv_path(), csv.as_bytes())?;
        if crate::report::font_available() {
            return curve_chart(curve).write(&self.root, Self::CURVE);
        }
        let series = vec![
            Series {
                name: "eval success".into(),
                points: curve.iter().map(|p| (p.episode as f64, p.success_rate)).collect(),
            },
            Series {
                name: "training success".into(),
                points: curve
                    .iter()
                    .filter_map(|p| p.train_success_rate.map(|r| (p.episode as f64, r)))
                    .collect(),
            },
        ];
        write_chart(
            &self.root,
            Self::CURVE,
            "Learning curve",
            "training episodes",
            "success rate",
            &series,
        )
    }

    /// Keeps a copy of the run's best checkpoint as its best within `episodes`, the budget it
    /// just finished, once. An experiment that runs the job further (figure 2 runs table 1's
    /// refinements on from 400 to 600 episodes) moves `best` past the first one's budget:
    /// measured, table 1 evaluated again afterwards scored drawer seed 1's refinement in B at
    /// episode 500's 97% instead of its own best's (episode 350) 95%.
    pub fn keep_best_within(&self, episodes: usize) -> Result<()> {
        let root = self.checkpoints_dir();
        let name = best_within_name(episodes);
        if self.pointer(&name)?.is_some() {
            return Ok(());
        }
        let Some(best) = self.pointer(Self::BEST)? else {
            return Ok(());
        };
        if best.episode > episodes {
            // Run further before a copy was kept: there is nothing to keep for this budget.
            return Ok(());
        }
        copy_checkpoint(&root, &best.checkpoint, &name)?;
        self.write_pointer(
            &name,
            &CheckpointPointer {
                checkpoint: name.clone(),
                ..best
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_run_past_an_experiments_budget_keeps_that_experiments_best() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let root = run.checkpoints_dir();
        // A new best replaces the folder, as `write_checkpoint` does (a new folder renamed
        // over the old), never its files in place.
        let best_at = |episode: usize, rate: f64| {
            let tmp = root.join(".best.tmp");
            std::fs::create_dir_all(&tmp).unwrap();
            std::fs::write(tmp.join("state.json"), format!("{episode}")).unwrap();
            let _ = std::fs::remove_dir_all(root.join("best"));
            std::fs::rename(&tmp, root.join("best")).unwrap();
            let p = CheckpointPointer {
                checkpoint: "best".into(),
                episode,
                success_rate: Some(rate),
            };
            run.write_pointer("best", &p).unwrap();
        };
        let within = |n| run.checkpoint(&CheckpointRef::BestWithin(n)).unwrap();
        // Nothing kept yet: the best itself.
        best_at(350, 0.96);
        assert_eq!(within(400), root.join("best"));
        // The job finishes its 400 episodes; another experiment runs it on to 600, where a
        // later evaluation is best.
        run.keep_best_within(400).unwrap();
        best_at(500, 0.98);
        run.keep_best_within(600).unwrap();
        assert_eq!(std::fs::read_to_string(within(400).join("state.json")).unwrap(), "350");
        assert_eq!(run.pointer(&best_within_name(400)).unwrap().unwrap().episode, 350);
        assert_eq!(std::fs::read_to_string(within(600).join("state.json")).unwrap(), "500");
        // Kept once: finishing 400 again (a resumed run) does not replace it with a later best.
        run.keep_best_within(400).unwrap();
        assert_eq!(run.pointer(&best_within_name(400)).unwrap().unwrap().episode, 350);
        // A best already past the budget (a folder run further before this was kept) is not
        // passed off as the best within it.
        run.keep_best_within(450).unwrap();
        assert!(run.pointer(&best_within_name(450)).unwrap().is_none());
        assert_eq!(
            run.checkpoints().unwrap(),
            vec!["best", "best-within-000400", "best-within-000600"]
        );
    }

    #[test]
    fn a_checkpoint_is_named_by_pointer_or_folder_never_by_a_path() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        assert_eq!("best".parse::<CheckpointRef>().unwrap(), CheckpointRef::Best);
        assert_eq!("latest".parse::<CheckpointRef>().unwrap(), CheckpointRef::Latest);
        assert_eq!(
            "ep-000100".parse::<CheckpointRef>().unwrap(),
            CheckpointRef::Named("ep-000100".into())
        );
        for bad in ["../../other-run/checkpoints/best", "a/b", "..", ".hidden", ""] {
            let e = bad.parse::<CheckpointRef>().unwrap_err().to_string();
            assert!(e.contains("not a path"), "{bad}: {e}");
        }
        let e = run.checkpoint(&CheckpointRef::Best).unwrap_err().to_string();
        assert!(e.contains("latest.json") && e.contains("no checkpoint yet"), "{e}");
        let e = run
            .checkpoint(&CheckpointRef::Named("ep-000007".into()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("ep-000007") && e.contains("no such checkpoint"), "{e}");
    }
}

/// A curve's evaluated success in % against episodes, with its 95% Wilson interval as the
/// band.
pub(crate) fn evaluated_line(name: impl Into<String>, color: Rgb, width: u32, curve: &[CurvePoint]) -> Line {
    let mut line = Line::new(
        name,
        color,
        width,
        curve
            .iter()
            .map(|p| (p.episode as f64, p.success_rate * 100.0))
            .collect(),
    );
    line.band = Some(
        curve
            .iter()
            .map(|p| (p.episode as f64, p.ci95[0] * 100.0, p.ci95[1] * 100.0))
            .collect(),
    );
    line
}

/// A run's own curve: its evaluated success (and band), and its training success.
const RUN_COLOUR: Rgb = [40, 40, 40];
const RUN_TRAINING_COLOUR: Rgb = [170, 170, 170];

/// A run's learning curve as a figure: the evaluated success with its 95% Wilson interval as
/// a band, and the training episodes' success as a thin line, on the fixed 0-100% axis.
pub fn curve_chart(curve: &[CurvePoint]) -> Chart {
    // One run, not a comparison of models: dark and light grey, so that no model's colour
    // (`PALETTE`, the same model in every figure) stands for something else here.
    let eval = evaluated_line("evaluated success (95% interval)", RUN_COLOUR, 3, curve);
    let train = Line::new(
        "training episodes' success",
        RUN_TRAINING_COLOUR,
        1,
        curve
            .iter()
            .filter_map(|p| p.train_success_rate.map(|r| (p.episode as f64, r * 100.0)))
            .collect(),
    );
    Chart::success_lines("Learning curve", "training episodes", vec![eval, train], Vec::new())
}

#[cfg(test)]
mod chart_tests {
    use super::*;
    use crate::report::{ChartKind, PALETTE};

    /// The run's curve: evaluated success with its Wilson band and training success, in %, on
    /// the fixed 0-100% axis (a dip from 100 to 96 is drawn as the 4 points it is).
    #[test]
    fn the_learning_curve_chart_has_the_band_and_the_full_axis() {
        let point = |episode, rate: f64, ci95, train| CurvePoint {
            episode,
            wall_secs: 0.0,
            success_rate: rate,
            ci95,
            train_success_rate: train,
            critic_loss: None,
            key_loss: None,
            key_error_m: None,
            key_presence_accuracy: None,
            key_anchor_error_m: None,
            key_ready: true,
        };
        let curve = vec![
            point(0, 1.0, [0.9, 1.0], None),
            point(100, 0.96, [0.86, 0.99], Some(0.9)),
        ];
        let c = curve_chart(&curve);
        assert_eq!(c.y_range, (0.0, 100.0));
        let ChartKind::Lines { lines, .. } = &c.kind else {
            panic!("a line chart")
        };
        assert_eq!(lines[0].points, vec![(0.0, 100.0), (100.0, 96.0)]);
        assert_eq!(lines[0].band.as_ref().unwrap()[1], (100.0, 86.0, 99.0));
        assert!(lines[1].width < lines[0].width);
        // Not a model's colour: the palette keeps those for models.
        assert!(lines.iter().all(|l| !PALETTE.contains(&l.color)));
        assert_eq!(lines[1].points, vec![(100.0, 90.0)]);
    }
}
