//! The workbench window: its tabs, the scene view they share, the status bar with the running
//! jobs, and the notices (errors name the file and the field, as the command line does).
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use egui::{Color32, RichText, Ui};
use kisgmm_session::{JobEvent, JobId, Session, Workspace};

use crate::datasets::DatasetsPanel;
use crate::experiments::ExperimentsPanel;
use crate::gamepad::Gamepads;
use crate::rerun::RerunToggle;
use crate::scene::ScenePanel;
use crate::skill::SkillPanel;
use crate::train::TrainPanel;
use crate::transfer::TransferPanel;
use crate::widgets::{JobAction, Palette, job_line};

/// The workbench's tabs, each a step of the work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tab {
    Record,
    Datasets,
    Skill,
    Refine,
    Transfer,
    Experiments,
}

impl Tab {
    pub const ALL: [Tab; 6] = [
        Tab::Record,
        Tab::Datasets,
        Tab::Skill,
        Tab::Refine,
        Tab::Transfer,
        Tab::Experiments,
    ];

    pub fn label(self) -> &'static str {
        match self {
            Tab::Record => "Record & mark",
            Tab::Datasets => "Datasets",
            Tab::Skill => "Skill",
            Tab::Refine => "Refinement",
            Tab::Transfer => "Transfer",
            Tab::Experiments => "Experiments",
        }
    }

    fn tooltip(self) -> &'static str {
        match self {
            Tab::Record => "Drive the hand, record teleop demos and mark the reference point",
            Tab::Datasets => "Browse, validate and replay datasets; trash demos (undoable)",
            Tab::Skill => "Fit a GMM skill to a dataset and roll it out in the scene",
            Tab::Refine => "Train SAC-GMM / KIS-GMM from a config and watch its curves",
            Tab::Transfer => "Move the desk, play a policy in any scene, refine there",
            Tab::Experiments => "Run the paper's experiments and see their tables",
        }
    }

    /// Whether the tab shows the scene view.
    fn shows_scene(self) -> bool {
        matches!(self, Tab::Record | Tab::Datasets | Tab::Skill | Tab::Transfer)
    }
}

/// Messages for the person at the window; errors stay until dismissed.
#[derive(Default)]
pub struct Notices {
    pub items: VecDeque<(bool, String)>,
}

impl Notices {
    pub fn error(&mut self, e: impl std::fmt::Display) {
        self.push(true, e.to_string());
    }

    pub fn info(&mut self, m: impl Into<String>) {
        self.push(false, m.into());
    }

    fn push(&mut self, error: bool, m: String) {
        if self.items.len() == 20 {
            self.items.pop_front();
        }
        self.items.push_back((error, m));
    }

    pub fn errors(&self) -> impl Iterator<Item = &str> {
        self.items.iter().filter(|(e, _)| *e).map(|(_, m)| m.as_str())
    }

    /// Runs `f`, turning its error into a notice.
    pub fn report<T>(&mut self, r: kisgmm_session::Result<T>) -> Option<T> {
        match r {
            Ok(v) => Some(v),
            Err(e) => {
                self.error(e.chain());
                None
            }
        }
    }
}

/// What every panel works with: the session (jobs), the workspace, the project folder (its
/// configs, experiments and layouts) and the notices.
pub struct Ctx<'a> {
    pub session: &'a mut Session,
    pub ws: &'a Workspace,
    pub project: &'a Path,
    pub notices: &'a mut Notices,
    pub rerun: &'a RerunToggle,
}

impl Ctx<'_> {
    /// Starts a job (recording it as the rerun toggle says), or says why not.
    pub fn start(&mut self, spec: kisgmm_session::JobSpec) -> Option<JobId> {
        let (spec, sink) = self.rerun.apply(spec, self.ws);
        let r = self.session.start(spec);
        let id = self.notices.report(r)?;
        if let Some(sink) = sink {
            self.notices.info(format!("job {id} records to {sink}"));
        }
        Some(id)
    }
}

/// The desktop workbench.
pub struct Workbench {
    pub(crate) session: Session,
    pub(crate) ws: Workspace,
    pub(crate) project: PathBuf,
    pub tab: Tab,
    pub(crate) scene: ScenePanel,
    pub(crate) datasets: DatasetsPanel,
    pub(crate) skill: SkillPanel,
    pub(crate) train: TrainPanel,
    pub(crate) transfer: TransferPanel,
    pub(crate) experiments: ExperimentsPanel,
    pub notices: Notices,
    pub rerun: RerunToggle,
    gamepads: Gamepads,
}

impl Workbench {
    /// The workbench over the workspace at `root` (created if needed); configs, experiments
    /// and layouts come from `project` (the kisgmm checkout) and the workspace.
    pub fn new(root: &Path, project: &Path) -> kisgmm_session::Result<Workbench> {
        let ws = Workspace::open(root)?;
        let mut notices = Notices::default();
        let scene = ScenePanel::new(&mut notices);
        Ok(Workbench {
            session: Session::simulated().with_workspace(ws.clone()),
            datasets: DatasetsPanel::new(&ws),
            skill: SkillPanel::new(&ws),
            train: TrainPanel::new(project, &ws),
            transfer: TransferPanel::new(),
            experiments: ExperimentsPanel::new(project, &ws),
            ws,
            project: project.to_path_buf(),
            tab: Tab::Record,
            scene,
            notices,
            rerun: RerunToggle::default(),
            gamepads: Gamepads::none(),
        })
    }

    /// The workbench reading the gamepads gilrs finds (the window; the headless tests script
    /// their input and read none).
    pub fn with_gamepads(mut self, gamepads: Gamepads) -> Workbench {
        self.gamepads = gamepads;
        self
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn workspace(&self) -> &Workspace {
        &self.ws
    }

    pub fn scene(&self) -> &ScenePanel {
        &self.scene
    }

    pub fn scene_mut(&mut self) -> &mut ScenePanel {
        &mut self.scene
    }

    /// Draws the whole window and handles its input: one frame.
    pub fn ui(&mut self, ui: &mut Ui) {
        let events = self.session.poll();
        self.route(&events);
        let running = self.session.running();
        if running > 0 {
            // Jobs report in the background: look again soon, without spinning.
            ui.ctx().request_repaint_after(std::time::Duration::from_millis(100));
        }
        let pad = self.gamepads.poll();
        let teleop_tab = self.tab == Tab::Record || self.tab == Tab::Skill;
        if self.gamepads.connected() && teleop_tab {
            // A pad's sticks wake no frame of their own: on the tabs it drives the hand in,
            // read them at the control rate.
            ui.ctx().request_repaint_after(std::time::Duration::from_millis(33));
        }
        self.scene.pad_status = self.gamepads.status();
        egui::Panel::top("tabs").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading("kisgmm");
                ui.separator();
                for t in Tab::ALL {
                    ui.selectable_value(&mut self.tab, t, t.label())
                        .on_hover_text(t.tooltip());
                }
                ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                    // Right to left: the last widget of the toggle comes first.
                    ui.horizontal(|ui| self.rerun.ui(ui));
                });
            });
        });
        egui::Panel::bottom("status").show(ui, |ui| self.status_bar(ui));
        egui::Panel::left("controls")
            .default_size(330.0)
            .resizable(true)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.controls(ui));
            });
        egui::CentralPanel::default().show(ui, |ui| self.central(ui));
        let mut ctx = Ctx {
            session: &mut self.session,
            ws: &self.ws,
            project: &self.project,
            notices: &mut self.notices,
            rerun: &self.rerun,
        };
        self.scene.tick(ui.ctx(), teleop_tab, &pad, &mut ctx);
    }

    /// Hands each job's events to the panel that started it.
    fn route(&mut self, events: &[(JobId, JobEvent)]) {
        for (id, e) in events {
            if let JobEvent::Failed(msg) = e {
                self.notices.error(format!("job {id}: {msg}"));
            }
            self.skill.on_event(*id, e, &mut self.scene, &mut self.notices);
            self.datasets.on_event(*id, e);
        }
    }

    fn controls(&mut self, ui: &mut Ui) {
        let mut ctx = Ctx {
            session: &mut self.session,
            ws: &self.ws,
            project: &self.project,
            notices: &mut self.notices,
            rerun: &self.rerun,
        };
        match self.tab {
            Tab::Record => self.scene.record_controls(ui, &mut ctx),
            Tab::Datasets => self.datasets.controls(ui, &mut ctx, &mut self.scene),
            Tab::Skill => self.skill.controls(ui, &mut ctx, &mut self.scene),
            Tab::Refine => {
                self.train.controls(ui, &mut ctx);
                if let Some((dir, checkpoint)) = self.train.play_request.take() {
                    self.transfer.choose_run(&self.ws, &dir, checkpoint);
                    self.tab = Tab::Transfer;
                }
            }
            Tab::Transfer => self.transfer.controls(ui, &mut ctx, &mut self.scene),
            Tab::Experiments => self.experiments.controls(ui, &mut ctx),
        }
    }

    fn central(&mut self, ui: &mut Ui) {
        let mut ctx = Ctx {
            session: &mut self.session,
            ws: &self.ws,
            project: &self.project,
            notices: &mut self.notices,
            rerun: &self.rerun,
        };
        if self.tab.shows_scene() {
            let frame = if self.tab == Tab::Transfer {
                self.transfer.watched_frame(ctx.session)
            } else {
                None
            };
            let markers = match self.tab {
                Tab::Transfer => self.transfer.markers(ctx.session),
                _ => Vec::new(),
            };
            let demo = (self.tab == Tab::Datasets).then(|| self.datasets.replay()).flatten();
            self.scene.view(ui, &mut ctx, frame, &markers, demo);
            if self.tab == Tab::Transfer {
                self.transfer.below_view(ui, &mut ctx);
            }
        } else {
            match self.tab {
                Tab::Refine => self.train.central(ui, &mut ctx),
                Tab::Experiments => self.experiments.central(ui, &mut ctx),
                _ => {}
            }
        }
    }

    fn status_bar(&mut self, ui: &mut Ui) {
        let mut asked = None;
        for j in self.session.jobs() {
            if let Some(a) = job_line(ui, j.view()) {
                asked = Some((j.id(), a));
            }
        }
        match asked {
            Some((id, JobAction::Cancel)) => self.session.cancel(id),
            Some((id, JobAction::Pause)) => self.session.pause(id),
            Some((id, JobAction::Resume)) => self.session.resume(id),
            None => {}
        }
        ui.horizontal(|ui| {
            if self.session.jobs().iter().any(|j| j.is_over())
                && ui
                    .small_button("clear finished")
                    .on_hover_text("Forget the jobs that are over")
                    .clicked()
            {
                self.session.clear_finished();
            }
            ui.label(RichText::new(format!("workspace {}", self.ws.root().display())).weak());
        });
        let mut dismiss = None;
        for (i, (error, m)) in self.notices.items.iter().enumerate().rev().take(3) {
            ui.horizontal(|ui| {
                let color = if *error { Palette::ERROR } else { Color32::GRAY };
                ui.label(RichText::new(if *error { "error:" } else { "note:" }).color(color));
                ui.label(m);
                if ui.small_button("x").on_hover_text("Dismiss").clicked() {
                    dismiss = Some(i);
                }
            });
        }
        if let Some(i) = dismiss {
            self.notices.items.remove(i);
        }
    }
}

impl eframe::App for Workbench {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        self.ui(ui);
    }
}
