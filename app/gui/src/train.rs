//! The Refinement tab: a training job from a config (configs/*.toml as an editable, validated
//! form; the edited config is saved beside the run), its live curves (evaluated success with
//! its interval, training success, KEY's error and presence, SAC's losses and temperature),
//! pause and resume (the job waits in memory), stop (the run stays resumable) and resume from
//! the latest checkpoint, the run's checkpoints.
use std::path::{Path, PathBuf};

use egui::{RichText, Ui};
use egui_plot::{FilledArea, Legend, Line, Plot, PlotPoints};
use kisgmm_session::types::{CurvePoint, JobConfig, Method, RunDir, SacLosses, SkillKind};
use kisgmm_session::{
    ConfigFile, JobId, JobSpec, RunEntry, TrainSpec, Workspace, load_job_config, run_checkpoints, validate_job_config,
};

use crate::app::Ctx;
use crate::widgets::Palette;

pub struct TrainPanel {
    configs: Vec<ConfigFile>,
    pub(crate) config_path: Option<PathBuf>,
    pub(crate) form: Option<JobConfig>,
    form_error: Option<String>,
    pub run_name: String,
    pub(crate) job: Option<JobId>,
    runs: Vec<RunEntry>,
    /// The job after whose end the runs were last listed.
    listed_after: Option<JobId>,
    pub(crate) selected_run: Option<usize>,
    checkpoints: Vec<String>,
    /// A checkpoint the person asked to play in the Transfer tab: the run's folder and the
    /// checkpoint's name (the window takes it).
    pub(crate) play_request: Option<(PathBuf, String)>,
}

impl TrainPanel {
    pub fn new(project: &Path, ws: &Workspace) -> TrainPanel {
        TrainPanel {
            configs: ws.job_configs(project),
            config_path: None,
            form: None,
            form_error: None,
            run_name: "run".into(),
            job: None,
            runs: Vec::new(),
            listed_after: None,
            selected_run: None,
            checkpoints: Vec::new(),
            play_request: None,
        }
    }

    /// Loads a config into the form.
    pub fn load(&mut self, path: &Path, c: &mut Ctx) {
        if let Some(cfg) = c.notices.report(load_job_config(path)) {
            self.run_name = format!("{}-{}-seed{}", cfg.skill, cfg.train.method, cfg.train.seed);
            self.form = Some(cfg);
            self.config_path = Some(path.to_path_buf());
            self.form_error = None;
        }
    }

    pub fn form_mut(&mut self) -> Option<&mut JobConfig> {
        self.form.as_mut()
    }

    #[cfg_attr(not(test), allow(dead_code))]
    pub fn form_error(&self) -> Option<&str> {
        self.form_error.as_deref()
    }

    fn run_dir(&self, c: &Ctx) -> PathBuf {
        c.ws.run_dir(&self.run_name).path().to_path_buf()
    }

    /// Starts training the form's config into the run folder.
    pub fn start(&mut self, c: &mut Ctx) {
        let Some(cfg) = self.form.clone() else {
            c.notices.error("load a config first");
            return;
        };
        if let Some(e) = &self.form_error {
            c.notices.error(format!("the config is invalid: {e}"));
            return;
        }
        let out = self.run_dir(c);
        if c.ws.run_dir(&self.run_name).holds_run() {
            c.notices.error(format!(
                "{} already holds a run: resume it, or name a new run",
                out.display()
            ));
            return;
        }
        self.job = c.start(JobSpec::Train(TrainSpec {
            config: Some(cfg),
            out,
            stop_after: None,
            rerun: None,
            // The desktop app takes no operator keys: a robot run it starts tells success by a reach.
            operator: None,
        }));
    }

    /// Lists the workspace's runs and selects the one named `name` (its checkpoints shown).
    pub fn select_run(&mut self, ws: &Workspace, name: &str) {
        self.runs = ws.runs().unwrap_or_default();
        self.selected_run = self.runs.iter().position(|r| r.name == name);
        if let Some(r) = self.selected_run.and_then(|i| self.runs.get(i)) {
            self.checkpoints = run_checkpoints(r.dir.path()).unwrap_or_default();
        }
    }

    /// Holds the running job at its next episode.
    pub fn pause(&mut self, c: &mut Ctx) {
        if let Some(id) = self.job {
            c.session.pause(id);
        }
    }

    /// Lets the paused job go on; with none paused, continues the named run from its latest
    /// checkpoint in a new job.
    pub fn resume(&mut self, c: &mut Ctx) {
        if let Some(id) = self.job.filter(|&id| c.session.job(id).is_some_and(|j| j.is_paused())) {
            c.session.resume(id);
            return;
        }
        let out = self.run_dir(c);
        if let Some(spec) = c.notices.report(TrainSpec::resume(out)) {
            self.job = c.start(JobSpec::Train(spec));
        }
    }

    pub fn controls(&mut self, ui: &mut Ui, c: &mut Ctx) {
        ui.label(RichText::new("Config").strong());
        let mut load = None;
        for file in &self.configs {
            if ui
                .selectable_label(self.config_path.as_deref() == Some(file.path.as_path()), file.label())
                .on_hover_text(format!("Load {} into the form", file.path.display()))
                .clicked()
            {
                load = Some(file.path.clone());
            }
        }
        if let Some(p) = load {
            self.load(&p, c);
        }
        if let Some(cfg) = &mut self.form {
            let before = cfg.clone();
            form(ui, cfg);
            if *cfg != before || self.form_error.is_none() {
                let path = self.config_path.clone().unwrap_or_default();
                self.form_error = validate_job_config(cfg, &path).err().map(|e| e.chain());
            }
            if let Some(e) = &self.form_error {
                ui.label(RichText::new(e).color(Palette::ERROR));
            }
        }
        ui.separator();
        ui.label(RichText::new("Run").strong());
        ui.horizontal(|ui| {
            ui.label("name");
            ui.text_edit_singleline(&mut self.run_name)
                .on_hover_text("The run goes to <workspace>/runs/<name>, its config saved there");
        });
        let job = self.job.and_then(|id| c.session.job(id));
        let running = job.is_some_and(|j| !j.is_over());
        let paused = job.is_some_and(|j| j.is_paused());
        // Space pauses and resumes the running job, unless a text field takes the keys.
        let space =
            running && ui.ctx().input(|i| i.key_pressed(egui::Key::Space)) && !ui.ctx().egui_wants_keyboard_input();
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!running && self.form.is_some(), egui::Button::new("start"))
                .on_hover_text("Train the form's config in the background")
                .clicked()
            {
                self.start(c);
            }
            if ui
                .add_enabled(running && !paused, egui::Button::new("pause (Space)"))
                .on_hover_text(
                    "Hold the job at its next episode, keeping its replay buffer and optimisers in memory; \
                     resume goes on as if it had never stopped",
                )
                .clicked()
                || (space && !paused)
            {
                self.pause(c);
            }
            if ui
                .add_enabled(!running || paused, egui::Button::new("resume"))
                .on_hover_text("Let the paused job go on (Space), or continue the named run from its latest checkpoint")
                .clicked()
                || (space && paused)
            {
                self.resume(c);
            }
            if ui
                .add_enabled(running, egui::Button::new("stop"))
                .on_hover_text("Stop the job at its next episode; the run stays resumable from its latest checkpoint")
                .clicked()
            {
                if let Some(id) = self.job {
                    c.session.cancel(id);
                }
            }
        });
        ui.separator();
        ui.label(RichText::new("Runs").strong());
        if ui
            .small_button("refresh")
            .on_hover_text("List the workspace's runs again")
            .clicked()
            || self.runs.is_empty()
        {
            self.runs = c.ws.runs().unwrap_or_default();
        }
        let mut pick = None;
        for (i, r) in self.runs.iter().enumerate() {
            let text = match &r.config {
                Ok(cfg) => format!(
                    "{}: {} {} in {}, {} episodes",
                    r.name,
                    cfg.train.method,
                    cfg.skill,
                    cfg.scene,
                    r.episodes.unwrap_or(0)
                ),
                Err(_) => format!("{} (no config)", r.name),
            };
            if ui
                .selectable_label(self.selected_run == Some(i), text)
                .on_hover_text(format!(
                    "Show {}'s checkpoints; resume continues it",
                    r.dir.path().display()
                ))
                .clicked()
            {
                pick = Some(i);
            }
        }
        if let Some(i) = pick {
            self.selected_run = Some(i);
            self.run_name = self.runs[i].name.clone();
            self.checkpoints = run_checkpoints(self.runs[i].dir.path()).unwrap_or_default();
        }
        if let Some(r) = self.selected_run.and_then(|i| self.runs.get(i)) {
            if !self.checkpoints.is_empty() {
                ui.label(RichText::new("Checkpoints").strong());
            }
            // The pointers the run has written first, then the saved checkpoints.
            let pointers = [RunDir::BEST, RunDir::LATEST]
                .into_iter()
                .filter(|p| r.dir.pointer(p).ok().flatten().is_some())
                .map(String::from);
            let names = pointers.chain(self.checkpoints.iter().cloned());
            for name in names {
                ui.horizontal(|ui| {
                    ui.label(checkpoint_line(&name, &r.curve));
                    if ui
                        .small_button("play")
                        .on_hover_text("Play this checkpoint in the Transfer tab (any scene, the desk moved)")
                        .clicked()
                    {
                        self.play_request = Some((r.dir.path().to_path_buf(), name.clone()));
                    }
                });
            }
        }
    }

    /// The curves: the running job's, else the selected run's.
    pub fn central(&mut self, ui: &mut Ui, c: &mut Ctx) {
        let live = self.job.and_then(|id| c.session.job(id)).map(|j| j.view());
        // The runs list catches up once the job is over.
        let over = live.is_some_and(|v| v.status.is_over());
        if over && self.listed_after != self.job {
            self.runs = c.ws.runs().unwrap_or_default();
            self.listed_after = self.job;
        }
        let (curve, losses): (Vec<CurvePoint>, Vec<(usize, Option<SacLosses>, Option<f64>)>) = match live {
            Some(v) => (v.curve.clone(), v.losses.clone()),
            None => match self.selected_run.and_then(|i| self.runs.get(i)) {
                Some(r) => (r.curve.clone(), Vec::new()),
                None => (Vec::new(), Vec::new()),
            },
        };
        if let Some(v) = live {
            ui.label(format!("{}: {}", v.title, v.phase));
        }
        curves(ui, &curve, &losses);
    }
}

/// The config's form: the settings one changes between runs.
fn form(ui: &mut Ui, cfg: &mut JobConfig) {
    egui::Grid::new("config form").num_columns(2).show(ui, |ui| {
        ui.label("scene");
        ui.text_edit_singleline(&mut cfg.scene)
            .on_hover_text("A-D or a layout file: where the job trains");
        ui.end_row();
        ui.label("skill");
        egui::ComboBox::from_id_salt("form skill")
            .selected_text(cfg.skill.name())
            .show_ui(ui, |ui| {
                for k in SkillKind::ALL {
                    ui.selectable_value(&mut cfg.skill, k, k.name());
                }
            })
            .response
            .on_hover_text("The skill the job learns: drawer, button or door");
        ui.end_row();
        ui.label("method");
        egui::ComboBox::from_id_salt("form method")
            .selected_text(cfg.train.method.name())
            .show_ui(ui, |ui| {
                for m in Method::ALL {
                    ui.selectable_value(&mut cfg.train.method, m, m.name());
                }
            })
            .response
            .on_hover_text("sac-gmm: at the ground truth; kis-gmm: with KEY; key-gmm: KEY, no SAC");
        ui.end_row();
        let num = |ui: &mut Ui, label: &str, v: &mut usize, tip: &str| {
            ui.label(label);
            ui.add(egui::DragValue::new(v)).on_hover_text(tip);
            ui.end_row();
        };
        num(ui, "demos", &mut cfg.demos.count, "Scripted demos recorded for the GMM");
        num(
            ui,
            "GMM fits tried",
            &mut cfg.demos.fit_candidates,
            "EM seeds tried; the best in rollouts is kept",
        );
        num(
            ui,
            "selection rollouts",
            &mut cfg.demos.select_trials,
            "Rollouts that rank each fit",
        );
        num(ui, "episodes", &mut cfg.train.episodes, "Training episodes in all");
        num(
            ui,
            "evaluate every",
            &mut cfg.train.eval_every,
            "Episodes between points of the curve",
        );
        num(
            ui,
            "evaluation trials",
            &mut cfg.train.eval_trials,
            "Trials per point of the curve",
        );
        num(
            ui,
            "checkpoint every",
            &mut cfg.train.checkpoint_every,
            "Episodes between checkpoints",
        );
        num(
            ui,
            "encoder episodes",
            &mut cfg.train.encoder_episodes,
            "Rollouts whose frames train the image encoder",
        );
        ui.label("seed");
        ui.add(egui::DragValue::new(&mut cfg.train.seed))
            .on_hover_text("Seeds the training episodes and every network");
        ui.end_row();
        ui.label("image features");
        ui.checkbox(&mut cfg.train.image_features, "")
            .on_hover_text("The image encoder's features in SAC's observation");
        ui.end_row();
    });
}

/// The learning curves of a run.
pub fn curves(ui: &mut Ui, curve: &[CurvePoint], losses: &[(usize, Option<SacLosses>, Option<f64>)]) {
    if curve.is_empty() {
        ui.label("no curve yet: start a run or select one");
        return;
    }
    let h = (ui.available_height() / 3.0 - 24.0).max(120.0);
    let xs: Vec<f64> = curve.iter().map(|p| p.episode as f64).collect();
    let lo: Vec<f64> = curve.iter().map(|p| p.ci95[0] * 100.0).collect();
    let hi: Vec<f64> = curve.iter().map(|p| p.ci95[1] * 100.0).collect();
    ui.label(RichText::new("success (%)").strong());
    Plot::new("success")
        .height(h)
        .include_y(0.0)
        .include_y(100.0)
        .x_axis_label("training episodes")
        .legend(Legend::default())
        .show(ui, |p| {
            p.add(
                FilledArea::new("95% interval", &xs, &lo, &hi)
                    .fill_color(egui::Color32::from_rgba_unmultiplied(230, 90, 90, 50)),
            );
            p.line(Line::new(
                "evaluated",
                curve
                    .iter()
                    .map(|q| [q.episode as f64, q.success_rate * 100.0])
                    .collect::<PlotPoints>(),
            ));
            p.line(
                Line::new(
                    "training episodes",
                    curve
                        .iter()
                        .filter_map(|q| q.train_success_rate.map(|r| [q.episode as f64, r * 100.0]))
                        .collect::<PlotPoints>(),
                )
                .width(1.0),
            );
        });
    ui.label(RichText::new("KEY").strong());
    Plot::new("key")
        .height(h)
        .x_axis_label("training episodes")
        .legend(Legend::default())
        .show(ui, |p| {
            p.line(Line::new(
                "error (cm)",
                curve
                    .iter()
                    .filter_map(|q| q.key_error_m.map(|e| [q.episode as f64, e * 100.0]))
                    .collect::<PlotPoints>(),
            ));
            p.line(Line::new(
                "anchor error (cm)",
                curve
                    .iter()
                    .filter_map(|q| q.key_anchor_error_m.map(|e| [q.episode as f64, e * 100.0]))
                    .collect::<PlotPoints>(),
            ));
            p.line(Line::new(
                "presence accuracy (%)",
                curve
                    .iter()
                    .filter_map(|q| q.key_presence_accuracy.map(|a| [q.episode as f64, a * 100.0]))
                    .collect::<PlotPoints>(),
            ));
        });
    ui.label(RichText::new("SAC").strong());
    Plot::new("sac")
        .height(h)
        .x_axis_label("training episodes")
        .legend(Legend::default())
        .show(ui, |p| {
            let series = |f: &dyn Fn(&SacLosses) -> f64| -> PlotPoints {
                losses
                    .iter()
                    .filter_map(|(e, l, _)| l.map(|l| [*e as f64, f(&l)]))
                    .collect()
            };
            p.line(Line::new("critic loss", series(&|l| l.critic)));
            p.line(Line::new("actor loss", series(&|l| l.actor)));
            p.line(Line::new("alpha", series(&|l| l.alpha)));
            p.line(Line::new(
                "KEY loss",
                losses
                    .iter()
                    .filter_map(|(e, _, k)| k.map(|k| [*e as f64, k]))
                    .collect::<PlotPoints>(),
            ));
        });
}

/// A checkpoint as its browser lists it: its name, and for one saved at an episode the
/// evaluated success there (from the run's curve).
fn checkpoint_line(name: &str, curve: &[CurvePoint]) -> String {
    // `ep-000060` is episode 60; the pointers' names hold no digits.
    let digits: String = name.chars().filter(|c| c.is_ascii_digit()).collect();
    let at = digits.parse::<usize>().ok();
    match at.and_then(|ep| curve.iter().find(|p| p.episode == ep)) {
        Some(p) => format!(
            "{name}: episode {}, {:.0}% evaluated ({:.0}-{:.0}%)",
            p.episode,
            p.success_rate * 100.0,
            p.ci95[0] * 100.0,
            p.ci95[1] * 100.0
        ),
        None => match name {
            "best" => "best: the best evaluated checkpoint".into(),
            "latest" => "latest: the last one saved".into(),
            _ => name.to_string(),
        },
    }
}
