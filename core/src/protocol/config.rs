//! Experiment files (`experiments/*.toml`): the skills, seeds, scenes, displacement levels
//! and models of a protocol run, the target refinement's schedule and the `--quick` profile.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::env::DisplacementLevel;
use crate::error::{Error, Result};
use crate::job::JobConfig;
use crate::skill::SkillKind;

/// The models an experiment compares (the paper's baselines and ours).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// The GMM at the source demos' reference point, no adaptation.
    Gmm,
    /// SAC-GMM trained in the source, given each scene's ground truth.
    SacGmmGt,
    /// SAC-GMM trained in the source, at the source demos' reference point.
    SacGmm,
    /// The GMM with a KEY detector trained in the source on its rollouts, no SAC.
    KeyGmm,
    /// KIS-GMM trained in the source, grounded at KEY in each scene.
    KisGmmZeroShot,
    /// KIS-GMM refined in each target scene from sparse success with KEY pseudo-labels.
    KisGmmRefined,
    /// The whole source procedure run in the scene itself, with its ground truth.
    Scratch,
    /// KIS-GMM trained in the source, grounded at KEY's point and the handle's yaw read
    /// around it in each scene: the skill's frame and the hand turn with the object.
    KisGmmPose,
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Model {
    /// In table order; a model's colour is its place here, so new models go last.
    pub const ALL: [Model; 8] = [
        Model::Gmm,
        Model::SacGmmGt,
        Model::SacGmm,
        Model::KeyGmm,
        Model::KisGmmZeroShot,
        Model::KisGmmRefined,
        Model::Scratch,
        Model::KisGmmPose,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Model::Gmm => "gmm",
            Model::SacGmmGt => "sac-gmm-gt",
            Model::SacGmm => "sac-gmm",
            Model::KeyGmm => "key-gmm",
            Model::KisGmmZeroShot => "kis-gmm-zero-shot",
            Model::KisGmmRefined => "kis-gmm-refined",
            Model::Scratch => "scratch",
            Model::KisGmmPose => "kis-gmm-pose",
        }
    }

    /// The model of this name (`kis-gmm-zero-shot`).
    pub fn from_name(name: &str) -> Option<Model> {
        Model::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The model's colour, the same in every figure.
    pub fn color(self) -> crate::report::Rgb {
        let i = Model::ALL.iter().position(|&m| m == self).unwrap_or(0);
        crate::report::PALETTE[i % crate::report::PALETTE.len()]
    }

    /// The row label in tables.
    pub fn label(self) -> &'static str {
        match self {
            Model::Gmm => "GMM",
            Model::SacGmmGt => "SAC-GMM (ground truth)",
            Model::SacGmm => "SAC-GMM (source reference point)",
            Model::KeyGmm => "KEY-GMM",
            Model::KisGmmZeroShot => "KIS-GMM zero-shot",
            Model::KisGmmRefined => "KIS-GMM refined",
            Model::Scratch => "From scratch",
            Model::KisGmmPose => "KIS-GMM pose-anchored zero-shot",
        }
    }
}

/// Refinement in each target scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TargetRefineConfig {
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    pub checkpoint_every: usize,
    /// Per skill, the only target scenes it is refined in (and the refined model evaluated
    /// in); a skill not named is refined in every target scene, one named with an empty list
    /// in none. A generalisation study's refinement in every random layout is a job per layout,
    /// skill and seed (180 for 20 layouts, three skills and three seeds): this refines where
    /// zero-shot transfer did worst, as `generalisation.md` lists them.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub scenes: BTreeMap<SkillKind, Vec<String>>,
    /// KEY's training steps per episode in the target scene (its source config's
    /// `train.key.steps_per_episode` where not given). KEY's training is most of a
    /// refinement's time on a CPU.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_steps_per_episode: Option<usize>,
}

impl Default for TargetRefineConfig {
    fn default() -> Self {
        TargetRefineConfig {
            episodes: 200,
            eval_every: 50,
            eval_trials: 50,
            checkpoint_every: 50,
            scenes: BTreeMap::new(),
            key_steps_per_episode: None,
        }
    }
}

/// Random layouts an experiment evaluates in, beside its named scenes: `count` per layout
/// seed, drawn and checked by the workbench (the simulation's `kisgmm layouts random`) and
/// named [`random_layout_name`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomLayouts {
    pub seeds: Vec<u64>,
    pub count: usize,
}

/// The most random layouts per seed an experiment may ask for.
pub const MAX_RANDOM_LAYOUTS: usize = 500;

/// The scene name of random layout `index` of layout seed `seed` (`R100-07`).
pub fn random_layout_name(seed: u64, index: usize) -> String {
    format!("R{seed}-{index:02}")
}

impl RandomLayouts {
    /// Every random layout's scene name, seed by seed.
    pub fn scene_names(&self) -> Vec<String> {
        self.seeds
            .iter()
            .flat_map(|&s| (0..self.count).map(move |i| random_layout_name(s, i)))
            .collect()
    }
}

/// What `--quick` changes: a smoke run of the same protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuickProfile {
    pub seeds: Vec<u64>,
    /// Skills kept (all if empty).
    pub skills: Vec<SkillKind>,
    pub trials: usize,
    pub demos: usize,
    pub source_episodes: usize,
    pub encoder_episodes: usize,
    pub encoder_train_steps: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    pub target_episodes: usize,
    /// Random layouts per layout seed (of the experiment's `random_layouts`).
    pub random_layouts: usize,
}

impl Default for QuickProfile {
    fn default() -> Self {
        QuickProfile {
            seeds: vec![0],
            skills: Vec::new(),
            trials: 10,
            demos: 10,
            source_episodes: 12,
            encoder_episodes: 3,
            encoder_train_steps: 40,
            eval_every: 6,
            eval_trials: 5,
            target_episodes: 6,
            random_layouts: 2,
        }
    }
}

/// An experiment file (`experiments/*.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub skills: Vec<SkillKind>,
    pub seeds: Vec<u64>,
    /// Evaluation trials per cell.
    pub trials: usize,
    /// Cells evaluate on seeds eval_seed, eval_seed + 1, ... (the same for every model).
    #[serde(default = "default_eval_seed")]
    pub eval_seed: u64,
    pub source_scene: String,
    /// The scenes evaluated (table columns).
    pub scenes: Vec<String>,
    /// Desk displacement levels evaluated in every scene: none, easy, medium, hard.
    #[serde(default = "default_displacements")]
    pub displacements: Vec<DisplacementLevel>,
    /// Every cell's desk also turns by a random angle in [-D, D] degrees about the vertical
    /// through its top's centre (0: the paper's unturned desks).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub desk_yaw_max_deg: f64,
    pub models: Vec<Model>,
    /// The source job config of each skill: `<source_configs>/<skill>.toml`, relative to
    /// the experiment file.
    #[serde(default = "default_source_configs")]
    pub source_configs: PathBuf,
    #[serde(default)]
    pub target: TargetRefineConfig,
    /// Random layouts evaluated after `scenes` (a generalisation study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random_layouts: Option<RandomLayouts>,
    /// Also draw the refine-vs-scratch curves (Figure 2) for these scenes.
    #[serde(default)]
    pub curves: Vec<String>,
    #[serde(default)]
    pub quick: QuickProfile,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn default_eval_seed() -> u64 {
    2_000_000
}

fn default_displacements() -> Vec<DisplacementLevel> {
    vec![DisplacementLevel::None]
}

fn default_source_configs() -> PathBuf {
    PathBuf::from("../configs")
}

impl ExperimentConfig {
    /// Loads and validates an experiment file; source configs resolve against its folder.
    pub fn load(path: &Path) -> Result<ExperimentConfig> {
        let mut cfg: ExperimentConfig = crate::data::load_toml(path)?;
        if cfg.source_configs.is_relative() {
            cfg.source_configs = path.parent().unwrap_or(Path::new(".")).join(&cfg.source_configs);
        }
        cfg.validate(path)?;
        for &skill in &cfg.skills {
            let p = cfg.source_config_path(skill);
            JobConfig::load(&p).map_err(|e| Error::invalid(path, "source_configs", e.to_string()))?;
        }
        Ok(cfg)
    }

    /// Loads the copy of an experiment a results folder keeps (`<out>/experiment.toml`, as
    /// run: the quick profile already applied), checked like an experiment file except for
    /// its source configs, which a report does not need.
    pub fn load_results(path: &Path) -> Result<ExperimentConfig> {
        let cfg: ExperimentConfig = crate::data::load_toml(path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, problem: &str| Err(Error::invalid(path, field, problem));
        if self.skills.is_empty() {
            return bad("skills", "names no skill");
        }
        if self.seeds.is_empty() {
            return bad("seeds", "names no seed");
        }
        crate::agent::check_trials("trials", self.trials).map_err(|e| e.in_file(path, ""))?;
        if self.scenes.is_empty() && self.random_layouts.is_none() {
            return bad("scenes", "names no scene");
        }
        if let Some(r) = &self.random_layouts {
            if r.seeds.is_empty() {
                return bad("random_layouts.seeds", "names no seed");
            }
            if r.count == 0 || r.count > MAX_RANDOM_LAYOUTS {
                return bad(
                    "random_layouts.count",
                    &format!("{} must lie in 1..={MAX_RANDOM_LAYOUTS}", r.count),
                );
            }
            if self.quick.random_layouts == 0 || self.quick.random_layouts > r.count {
                return bad("quick.random_layouts", "must lie in 1..=random_layouts.count");
            }
            if let Some(s) = self.scenes.iter().find(|s| r.scene_names().contains(s)) {
                return bad(
                    "scenes",
                    &format!("`{s}` is also the name of one of the random layouts"),
                );
            }
        }
        if self.models.is_empty() {
            return bad("models", "names no model");
        }
        let max_deg = crate::env::MAX_DESK_YAW_RAD.to_degrees();
        if !(0.0..=max_deg + 1e-9).contains(&self.desk_yaw_max_deg) {
            return bad(
                "desk_yaw_max_deg",
                &format!("{}: must lie in [0, {max_deg:.0}] degrees", self.desk_yaw_max_deg),
            );
        }
        let t = &self.target;
        for (key, v) in [
            ("target.episodes", t.episodes),
            ("target.eval_every", t.eval_every),
            ("target.checkpoint_every", t.checkpoint_every),
        ] {
            if v == 0 {
                return bad(key, "0: must be positive");
            }
        }
        crate::agent::check_trials("target.eval_trials", t.eval_trials).map_err(|e| e.in_file(path, ""))?;
        if let Some(k) = t.key_steps_per_episode {
            if k > crate::job::MAX_KEY_STEPS_PER_EPISODE {
                return bad(
                    "target.key_steps_per_episode",
                    &format!("{k}: at most {}", crate::job::MAX_KEY_STEPS_PER_EPISODE),
                );
            }
        }
        let scenes = self.all_scenes();
        for (skill, named) in &t.scenes {
            let key = format!("target.scenes.{skill}");
            if !self.skills.contains(skill) {
                return bad(&key, &format!("`{skill}` is not one of the experiment's skills"));
            }
            for (i, scene) in named.iter().enumerate() {
                if *scene == self.source_scene {
                    return bad(
                        &key,
                        &format!("`{scene}` is the source scene: its refined model is the source job"),
                    );
                }
                if !scenes.contains(scene) {
                    return bad(&key, &format!("`{scene}` is not one of the experiment's scenes"));
                }
                if named[..i].contains(scene) {
                    return bad(&key, &format!("`{scene}` is named twice"));
                }
            }
        }
        if let Some(c) = self.curves.iter().find(|c| !scenes.contains(c)) {
            return bad("curves", &format!("`{c}` is not one of the experiment's scenes"));
        }
        // The quick profile is checked now too, not when `--quick` first reaches a stage.
        let q = &self.quick;
        if q.seeds.is_empty() {
            return bad("quick.seeds", "names no seed");
        }
        if let Some(s) = q.skills.iter().find(|s| !self.skills.contains(s)) {
            return bad("quick.skills", &format!("`{s}` is not one of the experiment's skills"));
        }
        for (key, v) in [
            ("quick.demos", q.demos),
            ("quick.source_episodes", q.source_episodes),
            ("quick.eval_every", q.eval_every),
            ("quick.target_episodes", q.target_episodes),
        ] {
            if v == 0 {
                return bad(key, "0: must be positive");
            }
        }
        for (key, v) in [("quick.trials", q.trials), ("quick.eval_trials", q.eval_trials)] {
            crate::agent::check_trials(key, v).map_err(|e| e.in_file(path, ""))?;
        }
        Ok(())
    }

    /// The source job config of `skill`: `<source_configs>/<skill>.toml`.
    pub fn source_config_path(&self, skill: SkillKind) -> PathBuf {
        self.source_configs.join(format!("{skill}.toml"))
    }

    /// The experiment as `--quick` runs it.
    pub fn quick(&self) -> ExperimentConfig {
        let q = &self.quick;
        let mut c = self.clone();
        c.name = format!("{}-quick", self.name);
        c.seeds = q.seeds.clone();
        if !q.skills.is_empty() {
            c.skills.retain(|s| q.skills.contains(s));
        }
        c.trials = q.trials;
        c.target.episodes = q.target_episodes;
        c.target.eval_every = q.eval_every;
        c.target.eval_trials = q.eval_trials;
        if let Some(r) = &mut c.random_layouts {
            r.count = q.random_layouts;
        }
        // Named target scenes the smoke profile does not draw are left out (a skill's list
        // may become empty: it then refines in none, as named, not in every scene).
        let scenes = c.all_scenes();
        c.target.scenes.retain(|skill, _| c.skills.contains(skill));
        for named in c.target.scenes.values_mut() {
            named.retain(|s| scenes.contains(s));
        }
        c
    }

    /// Whether `skill` is refined in the target scene `scene` (see [`TargetRefineConfig::scenes`]).
    pub fn refines_in(&self, skill: SkillKind, scene: &str) -> bool {
        self.target
            .scenes
            .get(&skill)
            .is_none_or(|named| named.iter().any(|s| s == scene))
    }

    /// Every scene the experiment evaluates: its named scenes, then its random layouts.
    pub fn all_scenes(&self) -> Vec<String> {
        let mut scenes = self.scenes.clone();
        scenes.extend(self.random_layouts.iter().flat_map(RandomLayouts::scene_names));
        scenes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_experiment(dir: &Path, extra: &str) -> PathBuf {
        let configs = dir.join("configs");
        std::fs::create_dir_all(&configs).unwrap();
        for skill in SkillKind::ALL {
            std::fs::write(
                configs.join(format!("{skill}.toml")),
                format!("scene = \"A\"\nskill = \"{skill}\"\n[demos]\ncount = 3\nseed = 0\ncomponents = \"2\"\n[train]\nmethod = \"kis-gmm\"\n"),
            )
            .unwrap();
        }
        let p = dir.join("e.toml");
        std::fs::write(
            &p,
            format!(
                "name = \"e\"\nskills = [\"drawer\"]\nseeds = [0]\ntrials = 5\nsource_scene = \"A\"\nmodels = [\"gmm\"]\nsource_configs = \"configs\"\n{extra}"
            ),
        )
        .unwrap();
        p
    }

    #[test]
    fn random_layouts_follow_the_named_scenes_and_the_quick_profile_keeps_fewer() {
        let dir = tempfile::tempdir().unwrap();
        let p = write_experiment(
            dir.path(),
            "scenes = [\"A\"]\n[random_layouts]\nseeds = [3, 9]\ncount = 3\n[quick]\nrandom_layouts = 1\n",
        );
        let cfg = ExperimentConfig::load(&p).unwrap();
        assert_eq!(
            cfg.all_scenes(),
            ["A", "R3-00", "R3-01", "R3-02", "R9-00", "R9-01", "R9-02"]
        );
        assert_eq!(cfg.quick().all_scenes(), ["A", "R3-00", "R9-00"]);
    }

    #[test]
    fn target_scenes_limit_a_skills_refinement_and_its_refined_cells_to_the_named_layouts() {
        use crate::protocol::plan::{JobKind, Stage, plan};
        let dir = tempfile::tempdir().unwrap();
        // write_experiment's file names the drawer alone: name both skills instead.
        let p = write_experiment(
            dir.path(),
            "scenes = [\"A\", \"B\"]\n\
             [random_layouts]\nseeds = [3]\ncount = 2\n\
             [target.scenes]\ndrawer = [\"R3-01\"]\n\
             [quick]\nrandom_layouts = 1\n",
        );
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replacen("skills = [\"drawer\"]", "skills = [\"drawer\", \"button\"]", 1)
            .replacen(
                "models = [\"gmm\"]",
                "models = [\"kis-gmm-zero-shot\", \"kis-gmm-refined\"]",
                1,
            );
        std::fs::write(&p, text).unwrap();
        let cfg = ExperimentConfig::load(&p).unwrap();
        let refined_in = |cfg: &ExperimentConfig, skill: SkillKind| -> (Vec<String>, Vec<String>) {
            let stages = plan(cfg);
            let jobs = stages
                .iter()
                .filter_map(|s| match s {
                    Stage::Job {
                        skill: k,
                        kind: JobKind::Refine(scene),
                        ..
                    } if *k == skill => Some(scene.clone()),
                    _ => None,
                })
                .collect();
            let cells = stages
                .iter()
                .filter_map(|s| match s {
                    Stage::Cell(c) if c.skill == skill && c.model == Model::KisGmmRefined => Some(c.scene.clone()),
                    _ => None,
                })
                .collect();
            (jobs, cells)
        };
        // The drawer refines in R3-01 alone; its refined model is evaluated there and in the
        // source scene (the source job). The button, not named, refines everywhere.
        assert_eq!(
            refined_in(&cfg, SkillKind::Drawer),
            (vec!["R3-01".to_string()], vec!["A".into(), "R3-01".into()])
        );
        assert_eq!(refined_in(&cfg, SkillKind::Button).0, ["B", "R3-00", "R3-01"]);
        // Zero-shot cells are in every scene for both.
        let zero_shot = plan(&cfg)
            .iter()
            .filter(|s| matches!(s, Stage::Cell(c) if c.model == Model::KisGmmZeroShot))
            .count();
        assert_eq!(zero_shot, 2 * 4);
        // The smoke profile draws R3-00 only: the drawer then refines in none, not in all.
        let quick = cfg.quick();
        assert_eq!(quick.target.scenes[&SkillKind::Drawer], Vec::<String>::new());
        assert_eq!(refined_in(&quick, SkillKind::Drawer), (vec![], vec!["A".to_string()]));
        assert_eq!(refined_in(&quick, SkillKind::Button).0, ["B", "R3-00"]);
    }

    #[test]
    fn bad_target_scenes_are_refused_naming_the_skills_key() {
        let dir = tempfile::tempdir().unwrap();
        for (extra, problem) in [
            (
                "[target.scenes]\ndrawer = [\"Q\"]\n",
                "`Q` is not one of the experiment's scenes",
            ),
            ("[target.scenes]\ndrawer = [\"A\"]\n", "`A` is the source scene"),
            ("[target.scenes]\ndrawer = [\"B\", \"B\"]\n", "`B` is named twice"),
            (
                "[target.scenes]\ndoor = [\"B\"]\n",
                "`door` is not one of the experiment's skills",
            ),
        ] {
            let p = write_experiment(dir.path(), &format!("scenes = [\"A\", \"B\"]\n{extra}"));
            let e = ExperimentConfig::load(&p).unwrap_err().to_string();
            let key = if extra.contains("door") {
                "target.scenes.door"
            } else {
                "target.scenes.drawer"
            };
            assert!(e.contains(key) && e.contains(problem), "{extra}: {e}");
        }
    }

    #[test]
    fn the_targets_key_steps_go_to_the_refinements_only_and_are_bounded() {
        struct NoScenes;
        impl crate::env::Workbench for NoScenes {
            fn env(&self, _: &str, _: SkillKind) -> crate::Result<Box<dyn crate::env::Env>> {
                Err(crate::Error::arg("scene", "none in this test"))
            }
            fn check_scene(&self, _: &str) -> crate::Result<()> {
                Ok(())
            }
            fn record_demos(
                &self,
                _: &str,
                _: SkillKind,
                _: &crate::env::DemoRequest,
                _: &Path,
                _: &crate::env::CancelToken,
                _: &mut dyn FnMut(&crate::env::RecordSummary),
            ) -> crate::Result<crate::env::RecordSummary> {
                Err(crate::Error::arg("demos", "none in this test"))
            }
        }
        use crate::job::Method;
        use crate::protocol::plan::JobKind;
        let dir = tempfile::tempdir().unwrap();
        let p = write_experiment(
            dir.path(),
            "scenes = [\"A\", \"B\"]\n[target]\nkey_steps_per_episode = 1\n",
        );
        let cfg = ExperimentConfig::load(&p).unwrap();
        let source_steps = crate::job::JobConfig::load(&dir.path().join("configs/drawer.toml"))
            .unwrap()
            .train
            .key
            .steps_per_episode;
        assert_ne!(source_steps, 1, "the test needs a source config with another number");
        let protocol = crate::Protocol::new(cfg, false, std::sync::Arc::new(NoScenes), &dir.path().join("out"));
        let steps = |kind: JobKind| {
            protocol
                .job_config(SkillKind::Drawer, 0, &kind)
                .unwrap()
                .unwrap()
                .train
                .key
                .steps_per_episode
        };
        assert_eq!(steps(JobKind::Refine("B".into())), 1);
        assert_eq!(steps(JobKind::Source(Method::KisGmm)), source_steps);
        assert_eq!(steps(JobKind::Scratch("B".into())), source_steps);
        let p = write_experiment(
            dir.path(),
            "scenes = [\"A\", \"B\"]\n[target]\nkey_steps_per_episode = 20000\n",
        );
        let e = ExperimentConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("target.key_steps_per_episode") && e.contains("20000"), "{e}");
    }

    #[test]
    fn bad_random_layouts_are_refused_naming_the_field() {
        let dir = tempfile::tempdir().unwrap();
        for (extra, field) in [
            (
                "scenes = []\n[random_layouts]\nseeds = [3]\ncount = 0\n",
                "random_layouts.count",
            ),
            (
                "scenes = []\n[random_layouts]\nseeds = [3]\ncount = 100000\n",
                "random_layouts.count",
            ),
            (
                "scenes = []\n[random_layouts]\nseeds = []\ncount = 2\n",
                "random_layouts.seeds",
            ),
            (
                "scenes = [\"R3-01\"]\n[random_layouts]\nseeds = [3]\ncount = 2\n",
                "scenes",
            ),
            (
                "scenes = []\n[random_layouts]\nseeds = [3]\ncount = 2\n[quick]\nrandom_layouts = 3\n",
                "quick.random_layouts",
            ),
            ("scenes = []\n", "scenes"),
        ] {
            let p = write_experiment(dir.path(), extra);
            let e = ExperimentConfig::load(&p).unwrap_err().to_string();
            assert!(e.contains(field), "{extra}: {e}");
        }
    }
}
