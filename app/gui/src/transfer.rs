//! The Transfer tab: choose a scene, move its desk with sliders (x and y in metres; presets
//! for the paper's easy, medium and hard levels), choose a policy (the GMM at its demos'
//! point, the ground truth or the mark; a trained SAC-GMM or KIS-GMM run, zero-shot or a
//! refined checkpoint) and play episodes live with a running success count and its Wilson
//! interval, KEY's estimate against the ground truth; "Refine here" refines the run in the
//! chosen scene with KEY's pseudo-labels and shows its curve.
use std::sync::Arc;

use egui::{RichText, Ui};
use kisgmm_session::types::{
    Anchoring, CheckpointRef, DisplacementLevel, MAX_DESK_YAW_RAD, Method, RefPointSource, ResetOptions, RunDir,
    wilson_interval,
};
use kisgmm_session::{
    Anchor, EvaluateSpec, JobId, JobSpec, LiveFrame, PolicySpec, RefineSpec, RunEntry, Session, Watch, WatchRequest,
    preset_desk_offset, run_checkpoints,
};

use crate::app::Ctx;
use crate::scene::{Marker, ScenePanel};
use crate::widgets::Palette;

/// What plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyChoice {
    /// The loaded GMM skill, anchored as chosen, in the live scene.
    Gmm(Anchor),
    /// A trained run's checkpoint, evaluated in the background and watched.
    Run,
}

/// Episodes of the GMM played one after another in the live scene.
struct GmmPlay {
    left: usize,
    done: usize,
    successes: usize,
    seed: u64,
    /// An episode was started and has not been counted.
    started: bool,
}

pub struct TransferPanel {
    pub offset: [f64; 2],
    /// The desk's turn about the vertical (degrees, counter-clockwise seen from above).
    pub yaw_deg: f64,
    /// Played and evaluated skills turn with the object (pose-anchored) instead of only
    /// moving with it.
    pub pose_anchored: bool,
    pub preset_seed: u64,
    pub policy: PolicyChoice,
    runs: Vec<RunEntry>,
    pub(crate) run: Option<usize>,
    checkpoints: Vec<String>,
    pub checkpoint: String,
    /// For SAC-GMM: hand it the scene's ground truth (else the demos' point).
    pub sac_at_truth: bool,
    pub trials: usize,
    play: Option<GmmPlay>,
    pub(crate) eval_job: Option<JobId>,
    watch: Watch,
    pub refine_episodes: usize,
    pub(crate) refine_job: Option<JobId>,
}

impl TransferPanel {
    pub fn new() -> TransferPanel {
        TransferPanel {
            offset: [0.0, 0.0],
            yaw_deg: 0.0,
            pose_anchored: false,
            preset_seed: 0,
            policy: PolicyChoice::Gmm(Anchor::GroundTruth),
            runs: Vec::new(),
            run: None,
            checkpoints: Vec::new(),
            checkpoint: "best".into(),
            sac_at_truth: true,
            trials: 10,
            play: None,
            eval_job: None,
            watch: Watch::new(WatchRequest {
                orbit: kisgmm_session::OrbitCamera::looking_at([0.0, -1.25, 1.15], [0.0, -0.1, 0.45], 60.0),
                width: 480,
                height: 360,
                real_time: true,
            }),
            refine_episodes: 200,
            refine_job: None,
        }
    }

    /// The latest frame of the watched evaluation, while it runs or once over.
    pub fn watched_frame(&self, session: &Session) -> Option<Arc<LiveFrame>> {
        self.eval_job
            .and_then(|id| session.job(id))
            .and_then(|j| j.view().frame.clone())
    }

    /// Extra markers: none beyond the frame's own (KEY and the ground truth are drawn there).
    pub fn markers(&self, _session: &Session) -> Vec<Marker> {
        Vec::new()
    }

    fn anchoring(&self) -> Anchoring {
        if self.pose_anchored {
            Anchoring::Pose
        } else {
            Anchoring::Point
        }
    }

    fn selected_run(&self) -> Option<&RunEntry> {
        self.run.and_then(|i| self.runs.get(i))
    }

    /// Chooses the run in `dir` at its `checkpoint` to play (the Refinement tab's checkpoint
    /// browser asks for it).
    pub fn choose_run(&mut self, ws: &kisgmm_session::Workspace, dir: &std::path::Path, checkpoint: String) {
        self.runs = ws.runs().unwrap_or_default();
        self.run = self.runs.iter().position(|r| r.dir.path() == dir);
        if let Some(i) = self.run {
            self.checkpoints = run_checkpoints(self.runs[i].dir.path()).unwrap_or_default();
            self.checkpoint = checkpoint;
            self.policy = PolicyChoice::Run;
        }
    }

    pub fn controls(&mut self, ui: &mut Ui, c: &mut Ctx, scene: &mut ScenePanel) {
        scene.scene_picker(ui, c);
        ui.separator();
        ui.label(RichText::new("Desk").strong());
        let before = (self.offset, self.yaw_deg);
        ui.add(egui::Slider::new(&mut self.offset[0], -0.3..=0.3).text("x offset (m)"))
            .on_hover_text("Move the desk and everything on it along the world's x");
        ui.add(egui::Slider::new(&mut self.offset[1], -0.3..=0.3).text("y offset (m)"))
            .on_hover_text("Move the desk along the world's y (toward the robot: negative)");
        let max_deg = MAX_DESK_YAW_RAD.to_degrees().floor();
        ui.add(egui::Slider::new(&mut self.yaw_deg, -max_deg..=max_deg).text("turn (deg)"))
            .on_hover_text("Turn the desk and everything on it about the vertical through the desk top's centre (counter-clockwise seen from above: positive)");
        ui.horizontal(|ui| {
            if ui.button("centre").on_hover_text("The desk where the layout puts it").clicked() {
                self.offset = [0.0, 0.0];
                self.yaw_deg = 0.0;
            }
            for level in [DisplacementLevel::Easy, DisplacementLevel::Medium, DisplacementLevel::Hard] {
                let r = level.range().map_or((0.0, 0.0), |r| (r.min_m, r.max_m));
                if ui
                    .button(level.name())
                    .on_hover_text(format!(
                        "A placement {:.0}-{:.0} cm away in some direction (the paper's {} level); press again for another",
                        r.0 * 100.0,
                        r.1 * 100.0,
                        level.name()
                    ))
                    .clicked()
                {
                    self.preset_seed += 1;
                    self.offset = preset_desk_offset(level, self.preset_seed);
                }
            }
        });
        if (self.offset, self.yaw_deg) != before {
            scene.set_desk_pose(self.offset, self.yaw_deg.to_radians(), c.notices);
            if let Some(live) = scene.live() {
                // A placement the arm cannot work in stays where it was: show where it is.
                let s = live.state();
                self.offset = s.desk_offset_m;
                self.yaw_deg = s.desk_yaw_rad.to_degrees();
            }
        }
        if ui
            .checkbox(&mut self.pose_anchored, "turn the skill with the object (pose-anchored)")
            .on_hover_text(
                "Point-anchored (the paper): the motion moves with the reference point but keeps the demos' directions. \
                 Pose-anchored: it also turns with the object, by the ground truth's yaw, or where grounded at KEY or a mark by the handle's yaw read from the wrist depth around the point",
            )
            .changed()
        {
            if let Some(l) = scene.live.as_mut() {
                l.set_anchoring(self.anchoring());
            }
        }
        ui.separator();
        ui.label(RichText::new("Policy").strong());
        ui.horizontal_wrapped(|ui| {
            ui.radio_value(&mut self.policy, PolicyChoice::Gmm(Anchor::Demo), "GMM at demos' x*")
                .on_hover_text("The loaded skill at its demos' reference point (no adaptation)");
            ui.radio_value(&mut self.policy, PolicyChoice::Gmm(Anchor::GroundTruth), "GMM at truth")
                .on_hover_text("The loaded skill at the scene's ground truth");
            ui.radio_value(&mut self.policy, PolicyChoice::Gmm(Anchor::Marked), "GMM at mark")
                .on_hover_text("The loaded skill at the point marked in the Record tab");
            ui.radio_value(&mut self.policy, PolicyChoice::Run, "trained run")
                .on_hover_text("A SAC-GMM / KIS-GMM / KEY-GMM run: zero-shot, or a refined checkpoint");
        });
        if self.policy == PolicyChoice::Run {
            let refresh = ui
                .small_button("refresh runs")
                .on_hover_text("List the workspace's trained runs again")
                .clicked();
            if self.runs.is_empty() || refresh {
                self.runs = c.ws.runs().unwrap_or_default();
            }
            let mut pick = None;
            for (i, r) in self.runs.iter().enumerate() {
                let label = match &r.config {
                    Ok(cfg) => format!("{} ({} {})", r.name, cfg.train.method, cfg.skill),
                    Err(_) => continue,
                };
                if ui
                    .selectable_label(self.run == Some(i), label)
                    .on_hover_text(format!("Play {} (choose its checkpoint below)", r.dir.path().display()))
                    .clicked()
                {
                    pick = Some(i);
                }
            }
            if let Some(i) = pick {
                self.run = Some(i);
                self.checkpoints = run_checkpoints(self.runs[i].dir.path()).unwrap_or_default();
                self.checkpoint = "best".into();
            }
            egui::ComboBox::from_id_salt("checkpoint")
                .selected_text(&self.checkpoint)
                .show_ui(ui, |ui| {
                    let pointers = [RunDir::BEST, RunDir::LATEST].into_iter().map(String::from);
                    for name in pointers.chain(self.checkpoints.iter().cloned()) {
                        ui.selectable_value(&mut self.checkpoint, name.clone(), name);
                    }
                })
                .response
                .on_hover_text("Which of the run's checkpoints plays");
            if self
                .selected_run()
                .and_then(|r| r.config.as_ref().ok())
                .is_some_and(|c| c.train.method == Method::SacGmm)
            {
                ui.checkbox(&mut self.sac_at_truth, "give SAC-GMM the ground truth")
                    .on_hover_text("Off: at its demos' reference point, as a target scene allows");
            }
        }
        ui.add(egui::Slider::new(&mut self.trials, 1..=100).text("episodes"))
            .on_hover_text("How many seeded episodes to play");
        // Space plays and stops, unless a text field takes the keys.
        let space = ui.ctx().input(|i| i.key_pressed(egui::Key::Space)) && !ui.ctx().egui_wants_keyboard_input();
        ui.horizontal(|ui| {
            let busy = self.play.is_some()
                || self
                    .eval_job
                    .and_then(|id| c.session.job(id))
                    .is_some_and(|j| !j.is_over());
            if ui
                .add_enabled(!busy, egui::Button::new("play (Space)"))
                .on_hover_text("Play the episodes live in the scene view")
                .clicked()
                || (space && !busy)
            {
                self.start(c, scene);
            }
            if ui
                .add_enabled(busy, egui::Button::new("stop (Space)"))
                .on_hover_text("Stop playing")
                .clicked()
                || (space && busy)
            {
                self.play = None;
                if let Some(id) = self.eval_job {
                    c.session.cancel(id);
                }
                if let Some(l) = scene.live.as_mut() {
                    l.stop_player();
                }
            }
        });
        self.step_gmm(c, scene);
        scene.draw_skill = self.policy != PolicyChoice::Run;
        self.tally(ui, c);
        ui.separator();
        ui.label(RichText::new("Refine here").strong());
        ui.add(egui::Slider::new(&mut self.refine_episodes, 10..=600).text("episodes"))
            .on_hover_text("Target episodes: SAC from sparse success, KEY from its own pseudo-labels");
        let can = self.policy == PolicyChoice::Run
            && self
                .selected_run()
                .and_then(|r| r.config.as_ref().ok())
                .is_some_and(|c| c.train.method == Method::KisGmm);
        if ui
            .add_enabled(can, egui::Button::new("refine in this scene"))
            .on_hover_text("Needs a kis-gmm run: refines it here without the scene's ground truth")
            .clicked()
        {
            self.refine(c, scene);
        }
    }

    /// Selects the workspace run `name`.
    pub fn select_run(&mut self, c: &mut Ctx, name: &str) {
        self.runs = c.ws.runs().unwrap_or_default();
        self.run = self.runs.iter().position(|r| r.name == name);
        if let Some(r) = self.selected_run() {
            self.checkpoints = run_checkpoints(r.dir.path()).unwrap_or_default();
        } else {
            c.notices.error(format!("no run {name}"));
        }
    }

    /// Plays the selected run (watched) in the scene.
    pub fn start_run(&mut self, c: &mut Ctx, scene: &mut ScenePanel) {
        self.policy = PolicyChoice::Run;
        self.start(c, scene);
    }

    fn start(&mut self, c: &mut Ctx, scene: &mut ScenePanel) {
        match self.policy {
            PolicyChoice::Gmm(anchor) => {
                if scene.skill.is_none() {
                    c.notices.error("load a skill in the Skill tab first");
                    return;
                }
                scene.anchor = anchor;
                self.play = Some(GmmPlay {
                    left: self.trials,
                    done: 0,
                    successes: 0,
                    seed: 0,
                    started: false,
                });
            }
            PolicyChoice::Run => {
                let Some(r) = self.selected_run().cloned() else {
                    c.notices.error("choose a trained run");
                    return;
                };
                let Ok(cfg) = &r.config else { return };
                let Some(checkpoint) = c.notices.report(
                    self.checkpoint
                        .parse::<CheckpointRef>()
                        .map_err(kisgmm_session::Error::from),
                ) else {
                    return;
                };
                let mut req = self.watch.request();
                req.orbit = scene.orbit;
                self.watch.set(req);
                self.eval_job = c.start(JobSpec::Evaluate(EvaluateSpec {
                    scene: scene.scene_name.clone(),
                    skill: Some(cfg.skill),
                    policy: PolicySpec::Run {
                        run: r.dir.path().to_path_buf(),
                        checkpoint,
                        method: cfg.train.method,
                        ref_point: if self.sac_at_truth {
                            RefPointSource::GroundTruth
                        } else {
                            RefPointSource::Demo
                        },
                    },
                    anchoring: self.anchoring(),
                    trials: self.trials,
                    seed: 0,
                    options: ResetOptions {
                        desk_offset_m: Some(self.offset),
                        desk_yaw_rad: Some(self.yaw_deg.to_radians()),
                        ..ResetOptions::default()
                    },
                    watch: Some(self.watch.clone()),
                    rerun: None,
                }));
            }
        }
    }

    /// The GMM's episodes: the next starts when the last ended.
    fn step_gmm(&mut self, c: &mut Ctx, scene: &mut ScenePanel) {
        let anchoring = self.anchoring();
        let Some(p) = &mut self.play else { return };
        if scene.live().is_some_and(|l| l.state().playing) {
            return;
        }
        if p.started {
            p.started = false;
            p.done += 1;
            p.successes += scene.live().is_some_and(|l| l.state().success) as usize;
        }
        if p.left == 0 {
            c.notices
                .info(format!("{} of {} episodes succeeded", p.successes, p.done));
            self.play = None;
            return;
        }
        p.left -= 1;
        p.seed += 1;
        if let (Some(l), Some((_, s))) = (scene.live.as_mut(), &scene.skill) {
            l.set_anchoring(anchoring);
            if c.notices.report(l.reset(p.seed)).is_some() && c.notices.report(l.play(s, scene.anchor)).is_some() {
                p.started = true;
            } else {
                self.play = None;
            }
        }
        scene.mark_dirty();
    }

    fn refine(&mut self, c: &mut Ctx, scene: &ScenePanel) {
        let Some(r) = self.selected_run().cloned() else { return };
        let Some(checkpoint) = c.notices.report(
            self.checkpoint
                .parse::<CheckpointRef>()
                .map_err(kisgmm_session::Error::from),
        ) else {
            return;
        };
        let scene_name = scene.scene_name.replace(['/', '.'], "_");
        let out =
            c.ws.run_dir(&format!("{}-refine-{scene_name}", r.name))
                .path()
                .to_path_buf();
        self.refine_job = c.start(JobSpec::Refine(RefineSpec {
            source: r.dir.path().to_path_buf(),
            checkpoint,
            scene: scene.scene_name.clone(),
            episodes: self.refine_episodes,
            eval_every: (self.refine_episodes / 8).max(5),
            eval_trials: 20,
            checkpoint_every: (self.refine_episodes / 8).max(5),
            out,
            stop_after: None,
            rerun: None,
        }));
    }

    /// The running success count with its interval, and KEY against the ground truth.
    fn tally(&self, ui: &mut Ui, c: &mut Ctx) {
        let (k, n) = match (&self.play, self.eval_job.and_then(|id| c.session.job(id))) {
            (Some(p), _) => (p.successes, p.done),
            (None, Some(j)) => (j.view().trials.successes, j.view().trials.done),
            _ => (0, 0),
        };
        if n > 0 {
            let [lo, hi] = wilson_interval(k, n);
            ui.label(
                RichText::new(format!(
                    "{k} of {n} episodes succeeded: {:.0}% (95% interval {:.0}-{:.0}%)",
                    k as f64 / n as f64 * 100.0,
                    lo * 100.0,
                    hi * 100.0
                ))
                .strong(),
            );
        }
        if let Some(f) = self.watched_frame(c.session) {
            let key = f.key.running_average;
            let text = match (key, f.ground_truth_in_world) {
                (Some(k), Some(g)) => {
                    let e = ((k[0] - g[0]).powi(2) + (k[1] - g[1]).powi(2) + (k[2] - g[2]).powi(2)).sqrt();
                    format!(
                        "KEY's estimate ({:.3}, {:.3}, {:.3}) m, {:.1} cm from the ground truth",
                        k[0],
                        k[1],
                        k[2],
                        e * 100.0
                    )
                }
                (None, _) => "KEY has no confident view yet".into(),
                (Some(_), None) => "no ground truth to measure KEY against".into(),
            };
            ui.label(RichText::new(text).color(Palette::KEY));
        }
    }

    /// The refinement's curve under the scene view.
    pub fn below_view(&mut self, ui: &mut Ui, c: &mut Ctx) {
        if let Some(j) = self.refine_job.and_then(|id| c.session.job(id)) {
            ui.label(format!("refinement: {}", j.view().phase));
            crate::train::curves(ui, &j.view().curve, &j.view().losses);
        }
    }
}

impl Default for TransferPanel {
    fn default() -> Self {
        TransferPanel::new()
    }
}
