//! The Datasets tab: the workspace's datasets listed, validated (a bad one names the file and
//! the field), summarised and replayed in the scene view with a time scrubber; demos deleted
//! only into the dataset's trash, with undo.
use std::path::PathBuf;

use egui::{RichText, Ui};
use kisgmm_session::types::{Demo, OperatorInput, TrashedDemo};
use kisgmm_session::{DatasetEntry, JobEvent, JobId, Workspace, load_dataset, load_demo, restore_demo, trash_demo};

use crate::app::Ctx;
use crate::scene::ScenePanel;
use crate::widgets::Palette;

pub struct DatasetsPanel {
    entries: Vec<DatasetEntry>,
    pub(crate) selected: Option<usize>,
    /// The selected dataset's check: the demos' count, or the loader's error.
    check: Option<Result<String, String>>,
    demo: Option<(String, Demo)>,
    pub(crate) scrub: usize,
    trashed: Vec<(PathBuf, TrashedDemo)>,
    /// An outside path to open (any dataset folder, not only the workspace's).
    pub open_path: String,
}

impl DatasetsPanel {
    pub fn new(ws: &Workspace) -> DatasetsPanel {
        let mut p = DatasetsPanel {
            entries: Vec::new(),
            selected: None,
            check: None,
            demo: None,
            scrub: 0,
            trashed: Vec::new(),
            open_path: String::new(),
        };
        p.refresh(ws);
        p
    }

    pub fn refresh(&mut self, ws: &Workspace) {
        self.entries = ws.datasets().unwrap_or_default();
    }

    pub fn on_event(&mut self, _id: JobId, _e: &JobEvent) {}

    /// The error the selected dataset gave, if it gave one.
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn check_error(&self) -> Option<&str> {
        match &self.check {
            Some(Err(e)) => Some(e),
            _ => None,
        }
    }

    /// Selects the workspace dataset `name` and replays its first demo.
    pub fn select_named(&mut self, name: &str, c: &mut Ctx) {
        let Some(i) = self.entries.iter().position(|e| e.name == name) else {
            c.notices.error(format!("no dataset {name}"));
            return;
        };
        self.select(i);
        let e = self.entries[i].clone();
        if let Some(f) = e.summary.as_ref().ok().and_then(|s| s.files.first().cloned()) {
            if let Some(d) = c.notices.report(load_demo(&e.dir, &f)) {
                self.demo = Some((f, d));
            }
        }
    }

    fn select(&mut self, i: usize) {
        self.selected = Some(i);
        self.demo = None;
        self.scrub = 0;
        let e = &self.entries[i];
        self.check = Some(match load_dataset(&e.dir) {
            Ok(d) => Ok(format!(
                "valid: {} demos of `{}` in scene `{}`, {} steps each on average{}",
                d.demos.len(),
                d.info.skill,
                d.info.scene,
                if d.demos.is_empty() {
                    0
                } else {
                    d.demos.iter().map(|x| x.len()).sum::<usize>() / d.demos.len()
                },
                d.marked_ref_point
                    .as_ref()
                    .map_or(String::new(), |m| format!("; marked x* in the {} view", m.camera)),
            )),
            Err(e) => Err(e.chain()),
        });
    }

    /// The demo replayed: its trail, the scrubbed step and the wrist image recorded there.
    pub fn replay(&self) -> Option<(Vec<[f64; 3]>, usize, Option<(usize, usize, Vec<u8>)>)> {
        let (_, d) = self.demo.as_ref()?;
        let step = self.scrub.min(d.len().saturating_sub(1));
        let image = d.wrist.as_ref().map(|w| {
            let n = w.height * w.width * 3;
            (w.width, w.height, w.rgb[step * n..(step + 1) * n].to_vec())
        });
        Some((d.ee_pos_in_world.clone(), step, image))
    }

    pub fn controls(&mut self, ui: &mut Ui, c: &mut Ctx, scene: &mut ScenePanel) {
        ui.horizontal(|ui| {
            if ui
                .button("refresh")
                .on_hover_text("List the workspace's datasets again")
                .clicked()
            {
                self.refresh(c.ws);
            }
            ui.label(format!("{} datasets", self.entries.len()));
        });
        ui.horizontal(|ui| {
            ui.text_edit_singleline(&mut self.open_path)
                .on_hover_text("A dataset folder anywhere, to check and replay");
            if ui
                .button("open")
                .on_hover_text("Check the dataset in this folder")
                .clicked()
            {
                let dir = PathBuf::from(self.open_path.trim());
                self.entries.push(DatasetEntry::of(dir.display().to_string(), dir));
                let i = self.entries.len() - 1;
                self.select(i);
            }
        });
        let mut pick = None;
        for (i, e) in self.entries.iter().enumerate() {
            let text = match &e.summary {
                Ok(s) => format!("{} ({} demos, {} in {})", e.name, s.demos, s.info.skill, s.info.scene),
                Err(_) => format!("{} (unreadable)", e.name),
            };
            if ui
                .selectable_label(self.selected == Some(i), text)
                .on_hover_text(e.dir.display().to_string())
                .clicked()
            {
                pick = Some(i);
            }
        }
        if let Some(i) = pick {
            self.select(i);
        }
        ui.separator();
        match &self.check {
            Some(Ok(m)) => {
                ui.label(RichText::new(m).color(Palette::TRUTH));
            }
            Some(Err(e)) => {
                ui.label(RichText::new(format!("invalid: {e}")).color(Palette::ERROR));
            }
            None => {
                ui.label("select a dataset to check it");
            }
        }
        let Some(e) = self.selected.and_then(|i| self.entries.get(i)).cloned() else {
            return;
        };
        let files = e.summary.as_ref().map(|s| s.files.clone()).unwrap_or_default();
        let mut load = None;
        let mut trash = None;
        egui::ScrollArea::vertical().max_height(220.0).show(ui, |ui| {
            for f in &files {
                ui.horizontal(|ui| {
                    let current = self.demo.as_ref().is_some_and(|(n, _)| n == f);
                    if ui
                        .selectable_label(current, f)
                        .on_hover_text("Replay this demo in the scene view")
                        .clicked()
                    {
                        load = Some(f.clone());
                    }
                    if ui
                        .small_button("trash")
                        .on_hover_text("Move the demo into the dataset's .trash/ folder (undo below)")
                        .clicked()
                    {
                        trash = Some(f.clone());
                    }
                });
            }
        });
        if let Some(f) = load {
            if let Some(d) = c.notices.report(load_demo(&e.dir, &f)) {
                self.demo = Some((f, d));
                self.scrub = 0;
                scene.mark_dirty();
            }
        }
        if let Some(f) = trash {
            if let Some(t) = c.notices.report(trash_demo(&e.dir, &f)) {
                c.notices.info(format!("{f} moved to the trash"));
                self.trashed.push((e.dir.clone(), t));
                self.demo = None;
                self.refresh_keep_selection(c.ws, &e.dir);
            }
        }
        if let Some((dir, t)) = self.trashed.last().cloned() {
            if ui
                .button(format!("undo: restore {}", t.name))
                .on_hover_text("Put the last trashed demo back where it was")
                .clicked()
                && c.notices.report(restore_demo(&dir, &t)).is_some()
            {
                self.trashed.pop();
                self.refresh_keep_selection(c.ws, &dir);
            }
        }
        if let Some((name, d)) = &self.demo {
            ui.separator();
            ui.label(format!(
                "{name}: {} steps, {:.1} s{}",
                d.len(),
                d.t_secs.last().copied().unwrap_or(0.0),
                if d.wrist.is_some() { ", with wrist frames" } else { "" }
            ));
            // Where an operator's demo was recorded, as its manifest says.
            let origin = self
                .selected
                .and_then(|i| self.entries.get(i))
                .and_then(|e| e.summary.as_ref().ok())
                .and_then(|s| s.origins.get(name));
            if let Some(o) = origin {
                ui.label(
                    RichText::new(format!(
                        "recorded by {}{}, desk at ({:+.2}, {:+.2}) m turned {:.0} deg",
                        match o.input {
                            OperatorInput::Teleop => "teleop",
                            OperatorInput::HandGuided => "hand-guiding",
                        },
                        o.episode_seed
                            .map_or(String::new(), |s| format!(" in episode seed {s}")),
                        o.desk_offset_m[0],
                        o.desk_offset_m[1],
                        o.desk_yaw_rad.to_degrees()
                    ))
                    .weak(),
                );
            }
            let max = d.len().saturating_sub(1);
            ui.add(egui::Slider::new(&mut self.scrub, 0..=max).text("step"))
                .on_hover_text("Scrub through the demo: its hand position and the wrist image recorded there");
        }
    }

    fn refresh_keep_selection(&mut self, ws: &Workspace, dir: &std::path::Path) {
        self.refresh(ws);
        if let Some(i) = self.entries.iter().position(|e| e.dir == dir) {
            self.select(i);
        }
    }
}
