//! The Experiments tab: run experiments/*.toml (or its smoke profile) with its stage list and
//! progress; when done, the results table and the curves the run drew.
use std::path::{Path, PathBuf};

use egui::{RichText, Ui};
use kisgmm_session::{ExperimentSpec, JobId, JobOutcome, JobSpec, StageStatus, Workspace, files_with_extension};

use crate::app::Ctx;
use crate::widgets::{Palette, Picture};

pub struct ExperimentsPanel {
    files: Vec<PathBuf>,
    pub(crate) selected: Option<PathBuf>,
    pub quick: bool,
    pub workers: usize,
    pub(crate) job: Option<JobId>,
    figures: Vec<(String, Picture)>,
    figures_of: Option<PathBuf>,
}

impl ExperimentsPanel {
    pub fn new(project: &Path, ws: &Workspace) -> ExperimentsPanel {
        let mut files = files_with_extension(&project.join("experiments"), "toml");
        files.extend(files_with_extension(&ws.root().join("experiments"), "toml"));
        ExperimentsPanel {
            files,
            selected: None,
            quick: true,
            workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
            job: None,
            figures: Vec::new(),
            figures_of: None,
        }
    }

    pub fn controls(&mut self, ui: &mut Ui, c: &mut Ctx) {
        ui.label(RichText::new("Experiment").strong());
        for f in &self.files {
            let name = f.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
            if ui
                .selectable_label(self.selected.as_ref() == Some(f), name)
                .on_hover_text(f.display().to_string())
                .clicked()
            {
                self.selected = Some(f.clone());
            }
        }
        ui.checkbox(&mut self.quick, "quick (smoke profile)")
            .on_hover_text("Fewer seeds, trials and episodes: minutes instead of an hour");
        ui.add(egui::Slider::new(&mut self.workers, 1..=8).text("stages at once"))
            .on_hover_text("Stages run side by side, each once what it needs is done");
        let running = self.job.and_then(|id| c.session.job(id)).is_some_and(|j| !j.is_over());
        if ui
            .add_enabled(!running && self.selected.is_some(), egui::Button::new("run"))
            .on_hover_text("Run (or resume) the experiment into <workspace>/results/")
            .clicked()
        {
            self.run(c);
        }
    }

    /// Runs (or resumes) the selected experiment into the workspace's results.
    pub fn run(&mut self, c: &mut Ctx) {
        if let Some(file) = self.selected.clone() {
            let stem = file
                .file_stem()
                .map_or("experiment".into(), |s| s.to_string_lossy().to_string());
            let name = if self.quick { format!("{stem}-quick") } else { stem };
            self.job = c.start(JobSpec::Experiment(ExperimentSpec {
                file,
                quick: self.quick,
                out: Some(c.ws.results_dir(&name)),
                work: None,
                workers: self.workers,
                max_stages: None,
                rerun: None,
                rerun_trials: 0,
            }));
            self.figures.clear();
            self.figures_of = None;
        }
    }

    pub fn central(&mut self, ui: &mut Ui, c: &mut Ctx) {
        let Some(j) = self.job.and_then(|id| c.session.job(id)) else {
            ui.label("choose an experiment and run it");
            return;
        };
        let v = j.view();
        ui.label(format!("{}: {}", v.title, v.phase));
        if let Some(JobOutcome::Experiment { out, table, .. }) = &v.outcome {
            if self.figures_of.as_deref() != Some(out.as_path()) {
                self.load_figures(ui.ctx(), out);
            }
            egui::ScrollArea::vertical().id_salt("results").show(ui, |ui| {
                ui.label(RichText::new(table).monospace());
                for (name, pic) in &self.figures {
                    ui.label(name);
                    pic.show(ui, egui::Vec2::new(ui.available_width().min(800.0), 400.0), name);
                }
            });
            return;
        }
        let count = |st: StageStatus| v.stages.iter().filter(|s| s.status == st).count();
        ui.label(format!(
            "{} stages: {} done, {} on disk, {} running, {} waiting",
            v.stages.len(),
            count(StageStatus::Done),
            count(StageStatus::Skipped),
            count(StageStatus::Running),
            count(StageStatus::Waiting)
        ));
        for c in v.cells.iter().rev().take(3) {
            ui.label(
                RichText::new(format!(
                    "{} seed {} {} in {} ({}): {:.0}% of {}",
                    c.skill,
                    c.seed,
                    c.model.label(),
                    c.scene,
                    c.displacement,
                    c.success_rate * 100.0,
                    c.trials
                ))
                .weak(),
            );
        }
        ui.separator();
        // Running stages first, then the rest in plan order.
        let mut order: Vec<&kisgmm_session::StageView> =
            v.stages.iter().filter(|s| s.status == StageStatus::Running).collect();
        order.extend(v.stages.iter().filter(|s| s.status != StageStatus::Running));
        egui::ScrollArea::vertical().id_salt("stages").show(ui, |ui| {
            for s in order {
                let (mark, color) = match s.status {
                    StageStatus::Waiting => ("waiting", egui::Color32::GRAY),
                    StageStatus::Running => ("running", Palette::KEY),
                    StageStatus::Done => ("done", Palette::TRUTH),
                    StageStatus::Skipped => ("on disk", Palette::DEMO),
                };
                ui.horizontal(|ui| {
                    ui.label(RichText::new(mark).color(color));
                    ui.label(&s.label);
                    if let Some(secs) = s.secs {
                        ui.label(RichText::new(format!("{secs:.0} s")).weak());
                    }
                    if s.status == StageStatus::Running {
                        ui.label(RichText::new(&s.detail).weak());
                    }
                });
            }
        });
    }

    /// The PNG figures in a results folder, as pictures.
    fn load_figures(&mut self, ctx: &egui::Context, out: &Path) {
        self.figures.clear();
        for p in files_with_extension(out, "png") {
            let Ok(file) = std::fs::File::open(&p) else { continue };
            let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
            decoder.set_transformations(png::Transformations::normalize_to_color8());
            let Ok(mut reader) = decoder.read_info() else { continue };
            let Some(size) = reader.output_buffer_size() else {
                continue;
            };
            let mut buf = vec![0; size];
            let Ok(info) = reader.next_frame(&mut buf) else {
                continue;
            };
            let (w, h) = (info.width as usize, info.height as usize);
            let rgb: Vec<u8> = match info.color_type {
                png::ColorType::Rgb => buf[..w * h * 3].to_vec(),
                png::ColorType::Rgba => buf[..w * h * 4].chunks(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
                _ => continue,
            };
            let mut pic = Picture::default();
            let name = p.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
            pic.set_rgb(ctx, &name, w, h, &rgb);
            self.figures.push((name, pic));
        }
        self.figures_of = Some(out.to_path_buf());
    }
}
