//! The Skill tab: fit a GMM skill to a dataset (K chosen, or by BIC with the BIC curve
//! shown), see its components and convergence check, load a skill file, and roll the skill
//! out live in the scene view anchored at its demos' point, the ground truth or the mark.
use egui::{RichText, Ui};
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};
use std::path::PathBuf;

use kisgmm_session::types::{Components, SkillKind};
use kisgmm_session::{
    Anchor, DatasetEntry, DemoSource, FitSpec, JobEvent, JobId, JobOutcome, JobSpec, RecordSpec, SkillEntry, Workspace,
    load_skill,
};

use crate::app::{Ctx, Notices};
use crate::scene::ScenePanel;

pub struct SkillPanel {
    pub(crate) dataset: String,
    pub(crate) auto: bool,
    pub(crate) k: usize,
    pub(crate) k_range: (usize, usize),
    pub(crate) seed: u64,
    pub(crate) out_name: String,
    /// Scripted demos to record.
    pub(crate) scripted: usize,
    pub(crate) job: Option<JobId>,
    bic: Vec<(usize, f64)>,
    /// The last fit's convergence check: rollouts that reached the target, of how many.
    convergence: Option<(usize, usize)>,
    skills: Vec<SkillEntry>,
    /// The workspace's datasets as last listed, and when: listing reads every manifest, so
    /// it is done every couple of seconds, not every frame.
    datasets: Vec<DatasetEntry>,
    listed_at: Option<std::time::Instant>,
}

impl SkillPanel {
    /// How long a listing of the datasets is shown before it is made again.
    const RELIST: std::time::Duration = std::time::Duration::from_secs(2);

    pub fn new(ws: &Workspace) -> SkillPanel {
        SkillPanel {
            dataset: String::new(),
            auto: true,
            k: 6,
            k_range: (1, 8),
            seed: 0,
            out_name: "skill".into(),
            scripted: 10,
            job: None,
            bic: Vec::new(),
            convergence: None,
            skills: ws.skills().unwrap_or_default(),
            datasets: Vec::new(),
            listed_at: None,
        }
    }

    /// Takes the fit job's events: the BIC curve, and the fitted skill into the scene.
    pub fn on_event(&mut self, id: JobId, e: &JobEvent, scene: &mut ScenePanel, notices: &mut Notices) {
        if self.job != Some(id) {
            return;
        }
        match e {
            JobEvent::Fitted { components, bic } => self.bic.push((*components, *bic)),
            JobEvent::Finished(JobOutcome::Fitted {
                skill_file,
                components,
                convergence,
                ..
            }) => {
                self.convergence = Some(*convergence);
                if let Some(s) = notices.report(load_skill(skill_file)) {
                    notices.info(format!(
                        "fitted {components} components into {}; convergence {}/{}",
                        skill_file.display(),
                        convergence.0,
                        convergence.1
                    ));
                    scene.set_skill(skill_file.display().to_string(), s);
                }
            }
            _ => {}
        }
    }

    /// Starts the fit of the chosen dataset.
    pub fn fit(&mut self, c: &mut Ctx) {
        let components = if self.auto {
            Components::Bic {
                min: self.k_range.0.min(self.k_range.1),
                max: self.k_range.0.max(self.k_range.1),
            }
        } else {
            Components::Fixed(self.k)
        };
        self.bic.clear();
        self.convergence = None;
        self.job = c.start(JobSpec::Fit(FitSpec {
            demos: c.ws.dataset_dir(&self.dataset),
            components,
            restarts: 3,
            seed: self.seed,
            out: c.ws.skill_path(&self.out_name),
        }));
    }

    /// Starts recording `count` scripted demos of `skill` in `scene` into `out`.
    pub fn record_scripted(&mut self, c: &mut Ctx, skill: SkillKind, scene: &str, count: usize, out: PathBuf) {
        self.job = c.start(JobSpec::Record(RecordSpec {
            source: DemoSource::Scripted {
                scene: scene.to_string(),
                skill,
                seed: 0,
                start_noise_m: 0.07,
                images: false,
            },
            count,
            out,
            rerun: None,
        }));
    }

    #[cfg_attr(not(test), allow(dead_code))]
    pub fn bic_curve(&self) -> &[(usize, f64)] {
        &self.bic
    }

    pub fn controls(&mut self, ui: &mut Ui, c: &mut Ctx, scene: &mut ScenePanel) {
        scene.scene_picker(ui, c);
        ui.separator();
        ui.label(RichText::new("Fit a skill").strong());
        if self.listed_at.is_none_or(|t| t.elapsed() > Self::RELIST) {
            self.datasets = c.ws.datasets().unwrap_or_default();
            self.listed_at = Some(std::time::Instant::now());
        }
        let datasets = &self.datasets;
        if self.dataset.is_empty() {
            if let Some(d) = datasets.first() {
                self.dataset = d.name.clone();
            }
        }
        egui::ComboBox::from_id_salt("fit dataset")
            .selected_text(if self.dataset.is_empty() {
                "no dataset"
            } else {
                &self.dataset
            })
            .show_ui(ui, |ui| {
                for d in datasets {
                    ui.selectable_value(&mut self.dataset, d.name.clone(), &d.name);
                }
            })
            .response
            .on_hover_text("The workspace dataset the GMM is fitted to");
        ui.checkbox(&mut self.auto, "choose K by BIC")
            .on_hover_text("Fit every component count in the range and keep the lowest BIC");
        if self.auto {
            ui.horizontal(|ui| {
                ui.add(
                    egui::DragValue::new(&mut self.k_range.0)
                        .range(1..=20)
                        .prefix("K from "),
                )
                .on_hover_text("Fewest components tried");
                ui.add(egui::DragValue::new(&mut self.k_range.1).range(1..=20).prefix("to "))
                    .on_hover_text("Most components tried");
            });
        } else {
            ui.add(egui::Slider::new(&mut self.k, 1..=20).text("components"))
                .on_hover_text("The number of Gaussians");
        }
        ui.add(egui::DragValue::new(&mut self.seed).prefix("EM seed "))
            .on_hover_text("Seeds k-means++ and EM's restarts");
        ui.horizontal(|ui| {
            ui.label("save as");
            ui.text_edit_singleline(&mut self.out_name)
                .on_hover_text("The skill goes to <workspace>/skills/<name>.json");
        });
        let running = self.job.and_then(|id| c.session.job(id)).is_some_and(|j| !j.is_over());
        if ui
            .add_enabled(!running && !self.dataset.is_empty(), egui::Button::new("fit"))
            .on_hover_text("Fit in the background; the BIC curve fills in below")
            .clicked()
        {
            self.fit(c);
        }
        ui.horizontal(|ui| {
            ui.add(
                egui::DragValue::new(&mut self.scripted)
                    .range(1..=100)
                    .prefix("demos: "),
            )
            .on_hover_text("How many demos the scripted expert records");
            if ui
                .add_enabled(!running, egui::Button::new("record scripted demos"))
                .on_hover_text(
                    "The simulation's expert demonstrates the skill in the open scene, into a dataset named after it",
                )
                .clicked()
            {
                let name = format!(
                    "scripted-{}-{}",
                    scene.skill_kind,
                    scene.scene_name.replace(['/', '.'], "_")
                );
                let out = c.ws.dataset_dir(&name);
                self.record_scripted(c, scene.skill_kind, &scene.scene_name.clone(), self.scripted, out);
                self.dataset = name;
            }
        });
        if self.bic.len() > 1 {
            let points: PlotPoints = self.bic.iter().map(|(k, b)| [*k as f64, *b]).collect();
            let marks: PlotPoints = self.bic.iter().map(|(k, b)| [*k as f64, *b]).collect();
            Plot::new("bic")
                .height(140.0)
                .x_axis_label("components K")
                .y_axis_label("BIC")
                .legend(Legend::default())
                .show(ui, |p| {
                    p.line(Line::new("BIC", points));
                    p.points(Points::new("fits", marks).radius(3.0));
                });
        }
        if let Some((reached, of)) = self.convergence {
            ui.label(format!(
                "convergence check: {reached} of {of} perturbed rollouts reach the target"
            ));
        }
        ui.separator();
        ui.label(RichText::new("Skill files").strong());
        if ui
            .small_button("refresh")
            .on_hover_text("List the workspace's skills again")
            .clicked()
        {
            self.skills = c.ws.skills().unwrap_or_default();
        }
        let mut load = None;
        for s in &self.skills {
            let text = match &s.summary {
                Ok((name, k)) => format!("{} ({name}, {k} components)", s.name),
                Err(_) => format!("{} (unreadable)", s.name),
            };
            if ui
                .button(text)
                .on_hover_text("Load: draw it and play it in the scene")
                .clicked()
            {
                load = Some(s.path.clone());
            }
        }
        if let Some(p) = load {
            if let Some(s) = c.notices.report(load_skill(&p)) {
                scene.set_skill(p.display().to_string(), s);
            }
        }
        ui.separator();
        match &scene.skill {
            Some((name, s)) => {
                ui.label(format!(
                    "loaded {name}: `{}`, {} components",
                    s.name(),
                    s.gmm().n_components()
                ));
                egui::Grid::new("components").striped(true).show(ui, |ui| {
                    ui.label("k");
                    ui.label("weight");
                    ui.label("mean x - x* (m)");
                    ui.label("mean xdot (m/s)");
                    ui.end_row();
                    for k in 0..s.gmm().n_components() {
                        let m = s.gmm().mean(k);
                        ui.label(k.to_string());
                        ui.label(format!("{:.3}", s.gmm().weights()[k]));
                        ui.label(format!("{:+.3} {:+.3} {:+.3}", m[0], m[1], m[2]));
                        ui.label(format!("{:+.2} {:+.2} {:+.2}", m[3], m[4], m[5]));
                        ui.end_row();
                    }
                });
            }
            None => {
                ui.label("no skill loaded");
            }
        }
        ui.horizontal(|ui| {
            ui.label("anchor at");
            ui.radio_value(&mut scene.anchor, Anchor::Demo, "demos")
                .on_hover_text("The reference point stored with the skill");
            ui.radio_value(&mut scene.anchor, Anchor::GroundTruth, "truth")
                .on_hover_text("The scene's ground truth");
            ui.radio_value(&mut scene.anchor, Anchor::Marked, "mark")
                .on_hover_text("The point marked in the Record tab");
        });
        if ui
            .button("play (Space)")
            .on_hover_text("Reset and roll the skill out live")
            .clicked()
        {
            scene.play(c.notices);
        }
        scene.toggles(ui);
    }
}
