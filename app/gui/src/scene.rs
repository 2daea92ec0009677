//! The scene view and the Record & mark tab: the live simulated scene from an orbit camera
//! (drag to orbit, scroll to zoom, double-click to re-centre) beside the wrist RGB and depth
//! images, with the end-effector trail, the reference points (demos', marked, KEY's, ground
//! truth), KEY's heatmap, the skill's components and velocity field drawn over them; keyboard
//! teleop, recording into a dataset, and marking the reference point with a click.
use std::sync::Arc;

use egui::{Color32, Key, RichText, Stroke, Ui, Vec2};
use kisgmm_session::types::{GripperCommand, MarkedRefPoint, Skill, SkillKind};
use kisgmm_session::{
    Anchor, LiveFrame, LiveScene, OrbitCamera, RenderedView, SkillOverlay, TeleopCommand, TeleopFrame, View,
    skill_overlay,
};

use crate::app::{Ctx, Notices};
use crate::gamepad::{self, PadInput, PadPress};
use crate::widgets::{ImageRect, Overlay, Palette, Picture};

/// The control rate the live scene steps at (the simulation's).
const CONTROL_HZ: f64 = 30.0;
/// The largest orbit view rendered (the window scales it up beyond).
const MAX_VIEW: [u32; 2] = [640, 480];

/// A point drawn over the views: where, its colour, its name.
pub type Marker = ([f64; 3], Color32, String);

/// What the overlays show.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Toggles {
    pub trail: bool,
    pub truth: bool,
    pub marked: bool,
    pub demo_point: bool,
    pub components: bool,
    pub field: bool,
    pub heatmap: bool,
}

impl Default for Toggles {
    fn default() -> Self {
        Toggles {
            trail: true,
            truth: true,
            marked: true,
            demo_point: true,
            components: true,
            field: true,
            heatmap: true,
        }
    }
}

/// The scene view and teleop state.
pub struct ScenePanel {
    pub(crate) live: Option<LiveScene>,
    pub(crate) scene_name: String,
    pub(crate) skill_kind: SkillKind,
    pub(crate) orbit: OrbitCamera,
    orbit_view: Option<RenderedView>,
    orbit_pic: Picture,
    wrist_view: Option<RenderedView>,
    wrist_pic: Picture,
    depth_pic: Picture,
    static_view: Option<RenderedView>,
    static_pic: Picture,
    /// The views need rendering again.
    dirty: bool,
    /// The orbit view's last render size.
    rendered_size: [u32; 2],
    pub(crate) frame: TeleopFrame,
    pub(crate) speed_m_s: f64,
    /// The gamepad in use, or why there is none (the window's gamepads say).
    pub(crate) pad_status: String,
    pub(crate) gripper: GripperCommand,
    step_accum_secs: f64,
    pub dataset_name: String,
    /// A click on a view marks the reference point.
    pub mark_mode: bool,
    pub(crate) show: Toggles,
    /// The skill drawn and played (its file's name with it).
    pub(crate) skill: Option<(String, Skill)>,
    pub(crate) anchor: Anchor,
    pub(crate) seed: u64,
    /// Milliseconds the last orbit render took.
    pub last_render_ms: f64,
    /// A watched job's frame as shown, and its pictures.
    watched_shown: Option<Arc<LiveFrame>>,
    watched_pics: (Picture, Picture),
    /// Draw the loaded skill (its point, components, field); off while a trained run plays.
    pub(crate) draw_skill: bool,
}

impl ScenePanel {
    pub fn new(notices: &mut Notices) -> ScenePanel {
        let live = notices.report(LiveScene::open("A", SkillKind::Drawer));
        let orbit = live.as_ref().map_or(
            OrbitCamera::looking_at([0.0, -1.25, 1.15], [0.0, -0.1, 0.45], 60.0),
            |l| l.default_orbit(),
        );
        ScenePanel {
            live,
            scene_name: "A".into(),
            skill_kind: SkillKind::Drawer,
            orbit,
            orbit_view: None,
            orbit_pic: Picture::default(),
            wrist_view: None,
            wrist_pic: Picture::default(),
            depth_pic: Picture::default(),
            static_view: None,
            static_pic: Picture::default(),
            dirty: true,
            rendered_size: [0, 0],
            frame: TeleopFrame::World,
            speed_m_s: TeleopCommand::DEFAULT_SPEED_M_S,
            pad_status: String::new(),
            gripper: GripperCommand::Close,
            step_accum_secs: 0.0,
            dataset_name: "teleop-drawer-A".into(),
            mark_mode: false,
            show: Toggles::default(),
            skill: None,
            anchor: Anchor::Demo,
            seed: 0,
            last_render_ms: 0.0,
            watched_shown: None,
            watched_pics: (Picture::default(), Picture::default()),
            draw_skill: true,
        }
    }

    pub fn live(&self) -> Option<&LiveScene> {
        self.live.as_ref()
    }

    /// Opens `scene` for `skill`: a new live scene (a point marked in another is forgotten:
    /// it was that scene's).
    pub fn open(&mut self, scene: &str, skill: SkillKind, notices: &mut Notices) {
        if let Some(l) = notices.report(LiveScene::open(scene, skill)) {
            self.orbit = l.default_orbit();
            self.live = Some(l);
            self.scene_name = scene.to_string();
            self.skill_kind = skill;
            self.dirty = true;
        }
    }

    /// The orbit view's size as last rendered.
    pub fn rendered_size(&self) -> [u32; 2] {
        self.rendered_size
    }

    pub fn mark_dirty(&mut self) {
        self.dirty = true;
    }

    /// Where the scene's desk is moved (x, y).
    pub fn set_desk_offset(&mut self, offset: [f64; 2], notices: &mut Notices) {
        if let Some(l) = &mut self.live {
            notices.report(l.set_desk_offset(offset));
            self.dirty = true;
        }
    }

    /// Where the scene's desk is moved (x, y) and how far it is turned (rad).
    pub fn set_desk_pose(&mut self, offset: [f64; 2], yaw_rad: f64, notices: &mut Notices) {
        if let Some(l) = &mut self.live {
            notices.report(l.set_desk_pose(offset, yaw_rad));
            self.dirty = true;
        }
    }

    /// The skill drawn over the views and played.
    pub fn set_skill(&mut self, name: String, skill: Skill) {
        self.skill = Some((name, skill));
        self.dirty = true;
    }

    /// Starts the loaded skill in the live scene, anchored as chosen.
    pub fn play(&mut self, notices: &mut Notices) {
        let (Some(l), Some((_, s))) = (&mut self.live, &self.skill) else {
            notices.error("load a skill first (Skill tab)");
            return;
        };
        notices.report(l.play(s, self.anchor));
        self.dirty = true;
    }

    /// Keyboard and gamepad teleop, hotkeys and the playing skill: called once per frame.
    pub fn tick(&mut self, ctx: &egui::Context, keys: bool, pad: &PadInput, c: &mut Ctx) {
        let dt = ctx.input(|i| i.stable_dt as f64).min(0.1);
        // A text field being typed in takes the keys, not the pad.
        let typing = ctx.egui_wants_keyboard_input();
        let Some(live) = &mut self.live else { return };
        let mut moving = false;
        if keys {
            let key = |k: Key| !typing && ctx.input(|i| i.key_pressed(k));
            let pressed = |k: Key, p: PadPress| key(k) || pad.pressed(p);
            if pressed(Key::R, PadPress::Record) {
                if live.state().recording_steps.is_some() {
                    match live.stop_recording() {
                        Ok(n) => c.notices.info(format!("recorded {n} steps: keep (K) or discard (X)")),
                        Err(e) => c.notices.error(e.chain()),
                    }
                } else {
                    live.start_recording();
                }
            }
            if pressed(Key::K, PadPress::Keep) {
                let dir = c.ws.dataset_dir(&self.dataset_name);
                if let Some(p) = c.notices.report(live.keep(&dir)) {
                    c.notices.info(format!("kept {}", p.display()));
                }
            }
            if pressed(Key::X, PadPress::Discard) {
                live.discard();
            }
            if key(Key::N) {
                self.seed += 1;
                c.notices.report(live.reset(self.seed));
                self.dirty = true;
            }
            if pressed(Key::G, PadPress::Gripper) {
                self.gripper = self.gripper.toggled();
            }
            if pressed(Key::F, PadPress::Frame) {
                self.frame = match self.frame {
                    TeleopFrame::World => TeleopFrame::Hand,
                    TeleopFrame::Hand => TeleopFrame::World,
                };
            }
            if pressed(Key::Plus, PadPress::Faster) || key(Key::Equals) {
                self.speed_m_s = TeleopCommand::stepped_speed(self.speed_m_s, true);
            }
            if pressed(Key::Minus, PadPress::Slower) {
                self.speed_m_s = TeleopCommand::stepped_speed(self.speed_m_s, false);
            }
            if pressed(Key::Space, PadPress::Play) {
                if live.state().playing {
                    live.stop_player();
                } else if let Some((_, s)) = &self.skill {
                    c.notices.report(live.play(s, self.anchor));
                }
            }
            let down = |k: Key| (!typing && ctx.input(|i| i.key_down(k))) as i32 as f64;
            let from_keys = (
                [
                    down(Key::D) - down(Key::A),
                    down(Key::W) - down(Key::S),
                    down(Key::Q) - down(Key::E),
                ],
                // Comma and period (< and > on a US keyboard) turn the hand counter-clockwise
                // and clockwise seen from above.
                down(Key::Comma) - down(Key::Period),
            );
            let (direction, turn) = gamepad::combined(from_keys, pad.motion());
            let cmd = TeleopCommand {
                direction,
                frame: self.frame,
                speed_m_s: self.speed_m_s,
                turn,
                gripper: self.gripper,
            };
            if gamepad::moves(&cmd) {
                moving = true;
                self.step_accum_secs += dt;
                // At the control rate whatever the frame rate (at most 3 steps a frame).
                let mut steps = 0;
                while self.step_accum_secs >= 1.0 / CONTROL_HZ && steps < 3 {
                    self.step_accum_secs -= 1.0 / CONTROL_HZ;
                    steps += 1;
                    if c.notices.report(live.teleop(&cmd)).is_none() {
                        break;
                    }
                }
                if steps > 0 {
                    self.dirty = true;
                }
            } else {
                self.step_accum_secs = 0.0;
            }
        }
        if live.state().playing {
            moving = true;
            self.step_accum_secs += dt;
            while self.step_accum_secs >= 1.0 / CONTROL_HZ {
                self.step_accum_secs -= 1.0 / CONTROL_HZ;
                self.dirty = true;
                match live.step_player() {
                    Ok(true) => {}
                    Ok(false) => {
                        let s = live.state();
                        c.notices.info(format!(
                            "played {} steps: {}",
                            s.step,
                            if s.success { "success" } else { "no success" }
                        ));
                        break;
                    }
                    Err(e) => {
                        c.notices.error(e.chain());
                        break;
                    }
                }
            }
        }
        if moving {
            ctx.request_repaint();
        }
    }

    fn render(&mut self, ctx: &egui::Context, size: [u32; 2], notices: &mut Notices) {
        let Some(live) = &self.live else { return };
        if !self.dirty && size == self.rendered_size && self.orbit_view.is_some() {
            return;
        }
        let t = std::time::Instant::now();
        if let Some(v) = notices.report(live.render(View::Orbit, &self.orbit, size[0], size[1])) {
            self.last_render_ms = t.elapsed().as_secs_f64() * 1e3;
            self.orbit_pic
                .set_rgb(ctx, "orbit", v.width() as usize, v.height() as usize, &v.frame.rgb);
            self.orbit_view = Some(v);
        }
        if let Some(v) = notices.report(live.render(View::Wrist, &self.orbit, 0, 0)) {
            let (w, h) = (v.width() as usize, v.height() as usize);
            self.wrist_pic.set_rgb(ctx, "wrist", w, h, &v.frame.rgb);
            self.depth_pic.set_rgb(ctx, "depth", w, h, &v.depth_rgb());
            self.wrist_view = Some(v);
        }
        if self.mark_mode {
            if let Some(v) = notices.report(live.render(View::Static, &self.orbit, 0, 0)) {
                let (w, h) = (v.width() as usize, v.height() as usize);
                self.static_pic.set_rgb(ctx, "static", w, h, &v.frame.rgb);
                self.static_view = Some(v);
            }
        }
        self.rendered_size = size;
        self.dirty = false;
    }

    /// The scene view: the orbit camera's picture (or a watched job's frame) and the wrist
    /// images, with the overlays; `demo` is a dataset demo's trail and its scrubbed step.
    pub fn view(
        &mut self,
        ui: &mut Ui,
        c: &mut Ctx,
        watched: Option<Arc<LiveFrame>>,
        markers: &[Marker],
        demo: Option<(Vec<[f64; 3]>, usize, Option<(usize, usize, Vec<u8>)>)>,
    ) {
        let avail = ui.available_size();
        // The side column holds two or three square images under their labels.
        let stacked = if self.mark_mode { 3.0 } else { 2.0 };
        let side = (avail.x * 0.28)
            .min((avail.y - 24.0 * stacked) / stacked)
            .clamp(96.0, 300.0);
        let main = Vec2::new((avail.x - side - 16.0).max(100.0), (avail.y - 30.0).max(100.0));
        let size = [
            (main.x as u32).clamp(64, MAX_VIEW[0]),
            (main.y as u32).clamp(48, MAX_VIEW[1]),
        ];
        // A watched frame comes rendered by its job; ask for the next one at this camera.
        if let Some(f) = &watched {
            let new = self.watched_shown.as_ref().is_none_or(|s| !Arc::ptr_eq(s, f));
            if new {
                self.watched_pics.0.set_rgb(
                    ui.ctx(),
                    "watched-orbit",
                    f.orbit.width() as usize,
                    f.orbit.height() as usize,
                    &f.orbit.frame.rgb,
                );
                if let Some(w) = &f.wrist {
                    let (ww, wh) = (w.intrinsics.width as usize, w.intrinsics.height as usize);
                    self.watched_pics.1.set_rgb(ui.ctx(), "watched-wrist", ww, wh, &w.rgb);
                }
                self.watched_shown = Some(f.clone());
            }
        } else {
            self.render(ui.ctx(), size, c.notices);
        }
        let watched_pics = std::mem::take(&mut self.watched_pics);
        let frame_pics = watched.as_ref().map(|_| &watched_pics);
        ui.horizontal_top(|ui| {
            ui.vertical(|ui| {
                let (pic, view) = match (frame_pics, &watched) {
                    (Some((o, _)), Some(f)) => (o, Some(&f.orbit)),
                    _ => (&self.orbit_pic, self.orbit_view.as_ref()),
                };
                let Some((resp, at)) = pic.show(ui, main, "scene view (orbit camera)") else {
                    ui.label("no scene open");
                    return;
                };
                if let Some(view) = view {
                    let view = view.clone();
                    self.draw_overlays(
                        ui,
                        &view,
                        at,
                        watched.as_deref(),
                        markers,
                        demo.as_ref().map(|d| (&d.0, d.1)),
                    );
                    self.orbit_input(ui, &resp, &view, at, c);
                }
                ui.label(
                    RichText::new(if self.mark_mode {
                        "mark: click the handle in any view (drag to move the mark)"
                    } else {
                        "drag to orbit, scroll to zoom, double-click to look at the point under the cursor"
                    })
                    .weak(),
                );
            });
            ui.vertical(|ui| {
                ui.label(RichText::new("wrist camera").strong());
                let side_size = Vec2::splat(side);
                let wrist_pic = match frame_pics {
                    Some((_, w)) => w,
                    None => &self.wrist_pic,
                };
                let mut demo_pic = Picture::default();
                let pic = match demo.as_ref().and_then(|d| d.2.as_ref()) {
                    Some((w, h, rgb)) => {
                        demo_pic.set_rgb(ui.ctx(), "demo-wrist", *w, *h, rgb);
                        &demo_pic
                    }
                    None => wrist_pic,
                };
                if let Some((resp, at)) = pic.show(ui, side_size, "wrist camera RGB") {
                    let view = match &watched {
                        Some(f) => f.wrist.as_ref().map(|w| RenderedView {
                            view: View::Wrist,
                            frame: w.clone(),
                            far_m: 2.0,
                        }),
                        None => self.wrist_view.clone(),
                    };
                    if let Some(view) = view {
                        if demo.is_none() {
                            self.draw_overlays(ui, &view, at, watched.as_deref(), markers, None);
                            if watched.is_none() {
                                self.mark_input(&resp, &view, at, c);
                            }
                        }
                    }
                    resp.on_hover_text(if self.mark_mode {
                        "Click (or drag) on the handle to mark the reference point there"
                    } else {
                        "What the agents see; turn on Mark to click the reference point"
                    });
                }
                if watched.is_none() && demo.is_none() {
                    ui.label(RichText::new("wrist depth").strong());
                    self.depth_pic
                        .show(ui, side_size, "wrist camera depth")
                        .map(|(r, _)| r.on_hover_text("Depth: near is light, far is dark"));
                }
                if self.mark_mode && watched.is_none() {
                    ui.label(RichText::new("static camera").strong());
                    if let Some((resp, at)) = self.static_pic.show(ui, side_size, "static camera RGB") {
                        let resp =
                            resp.on_hover_text("Click the handle to mark the reference point from the static camera");
                        if let Some(view) = self.static_view.clone() {
                            self.draw_overlays(ui, &view, at, None, markers, None);
                            self.mark_input(&resp, &view, at, c);
                        }
                    }
                }
            });
        });
        self.watched_pics = watched_pics;
    }

    fn orbit_input(&mut self, ui: &Ui, resp: &egui::Response, view: &RenderedView, at: ImageRect, c: &mut Ctx) {
        if self.mark_mode {
            self.mark_input(resp, view, at, c);
        } else if resp.dragged() {
            let d = resp.drag_delta();
            self.orbit.orbit(-d.x as f64 * 0.01, d.y as f64 * 0.01);
            self.dirty = true;
        }
        if resp.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.orbit.zoom((-scroll as f64 * 0.002).exp());
                self.dirty = true;
            }
        }
        if resp.double_clicked() {
            if let (Some(p), Some(live)) = (resp.interact_pointer_pos(), &self.live) {
                if let Some(Some(point)) = c.notices.report(live.pick(view, at.to_pixel(p))) {
                    self.orbit.recentre(point);
                    self.dirty = true;
                }
            }
        }
    }

    /// In mark mode, a click (or a drag, to move it) marks the reference point.
    fn mark_input(&mut self, resp: &egui::Response, view: &RenderedView, at: ImageRect, c: &mut Ctx) {
        if !self.mark_mode || !(resp.clicked() || resp.dragged()) {
            return;
        }
        let (Some(p), Some(live)) = (resp.interact_pointer_pos(), &mut self.live) else {
            return;
        };
        if let Some(point) = c.notices.report(live.mark(view, at.to_pixel(p))) {
            if resp.clicked() {
                c.notices.info(format!(
                    "marked the reference point at ({:.3}, {:.3}, {:.3}) m",
                    point[0], point[1], point[2]
                ));
            }
            self.dirty = true;
        }
    }

    fn draw_overlays(
        &self,
        ui: &Ui,
        view: &RenderedView,
        at: ImageRect,
        watched: Option<&LiveFrame>,
        markers: &[Marker],
        demo: Option<(&Vec<[f64; 3]>, usize)>,
    ) {
        let o = Overlay {
            painter: ui.painter_at(at.rect),
            view,
            at,
        };
        if let (Some(h), true, View::Wrist) = (
            watched.and_then(|f| f.key.heatmap.as_ref()),
            self.show.heatmap,
            view.view,
        ) {
            let peak = h.probs.iter().copied().fold(1e-9, f32::max);
            let cell = Vec2::new(at.rect.width() / h.cols as f32, at.rect.height() / h.rows as f32);
            for r in 0..h.rows {
                for col in 0..h.cols {
                    let a = (h.probs[r * h.cols + col] / peak * 200.0) as u8;
                    if a > 8 {
                        let min = at.rect.min + Vec2::new(col as f32 * cell.x, r as f32 * cell.y);
                        o.painter.rect_filled(
                            egui::Rect::from_min_size(min, cell),
                            0.0,
                            Color32::from_rgba_unmultiplied(255, 120, 0, a),
                        );
                    }
                }
            }
        }
        let live = self.live.as_ref();
        if let Some((trail, step)) = demo {
            o.polyline(trail, Stroke::new(2.0, Palette::TRAIL));
            if let Some(p) = trail.get(step) {
                o.marker(*p, Palette::TRAIL, &format!("step {step}"));
            }
        } else if self.show.trail {
            if let Some(l) = live.filter(|_| watched.is_none()) {
                o.polyline(l.trail(), Stroke::new(2.0, Palette::TRAIL));
            }
        }
        let state = live.map(|l| l.state());
        let truth = match watched {
            Some(f) => f.ground_truth_in_world,
            None => state.as_ref().map(|s| s.ground_truth_in_world),
        };
        if self.show.truth {
            if let Some(t) = truth {
                o.marker(t, Palette::TRUTH, "x* ground truth");
            }
        }
        if self.show.marked {
            if let Some(m) = state.as_ref().and_then(|s| s.marked.as_ref()) {
                o.marker(m.pos_in_world, Palette::MARKED, "x* marked");
            }
        }
        if let Some(f) = watched {
            if let Some(k) = f.key.running_average {
                o.marker(k, Palette::KEY, "x* KEY");
            }
        }
        for (p, color, label) in markers {
            o.marker(*p, *color, label);
        }
        if let (Some((_, skill)), Some(s), true) = (&self.skill, &state, self.draw_skill) {
            let x = skill.ref_point_in_world();
            let demo_point = [x.x, x.y, x.z];
            if self.show.demo_point {
                o.marker(demo_point, Palette::DEMO, "x* demos");
            }
            if self.show.components || self.show.field {
                let anchor = match self.anchor {
                    Anchor::Demo => demo_point,
                    Anchor::GroundTruth => s.ground_truth_in_world,
                    Anchor::Marked => s.marked.as_ref().map_or(demo_point, |m| m.pos_in_world),
                };
                let hand = watched.map_or(s.ee_pos_in_world, |f| f.ee_pos_in_world);
                let overlay: SkillOverlay = skill_overlay(skill, anchor, hand);
                if self.show.components {
                    for (i, ring) in overlay.rings.iter().enumerate() {
                        let w = overlay.weights.get(i / 3).copied().unwrap_or(0.1);
                        o.polyline(ring, Stroke::new(1.0 + 3.0 * w as f32, Palette::COMPONENT));
                    }
                }
                if self.show.field && view.view == View::Orbit {
                    for (a, b) in &overlay.arrows {
                        o.arrow(*a, *b, Stroke::new(1.0, Palette::FIELD));
                    }
                }
            }
        }
    }

    /// The Record & mark tab's controls.
    pub fn record_controls(&mut self, ui: &mut Ui, c: &mut Ctx) {
        self.scene_picker(ui, c);
        ui.separator();
        let Some(live) = &mut self.live else {
            ui.label("no scene open");
            return;
        };
        let s = live.state();
        ui.label(RichText::new("Teleop").strong());
        ui.label(
            "W/S: +y/-y, A/D: -x/+x, Q/E: up/down, comma/period: turn left/right; G gripper, F frame, \
             +/- speed, N new episode",
        );
        ui.label(RichText::new(&self.pad_status).weak()).on_hover_text(
            "A gamepad drives the hand too: left stick x/y, right stick up/down and turn; A gripper, \
             Y record/stop, X keep, B discard, Start play, Select frame, d-pad up/down speed",
        );
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.frame, TeleopFrame::World, "world")
                .on_hover_text("Keys move the hand along the world's axes");
            ui.radio_value(&mut self.frame, TeleopFrame::Hand, "hand")
                .on_hover_text("Keys move the hand along its own axes");
        });
        ui.add(
            egui::Slider::new(
                &mut self.speed_m_s,
                TeleopCommand::MIN_SPEED_M_S..=TeleopCommand::MAX_SPEED_M_S,
            )
            .text("speed (m/s)")
            .logarithmic(true),
        )
        .on_hover_text("How fast a held key moves the hand");
        ui.horizontal(|ui| {
            ui.label("gripper:");
            ui.radio_value(&mut self.gripper, GripperCommand::Close, "closed")
                .on_hover_text("The skills push and pull with the fingers closed");
            ui.radio_value(&mut self.gripper, GripperCommand::Open, "open")
                .on_hover_text("Open the fingers (G toggles)");
        });
        if ui
            .button("new episode (N)")
            .on_hover_text("Reset the arm and the objects")
            .clicked()
        {
            self.seed += 1;
            c.notices.report(live.reset(self.seed));
            self.dirty = true;
        }
        ui.separator();
        ui.label(RichText::new("Record").strong());
        ui.horizontal(|ui| {
            ui.label("dataset:");
            ui.text_edit_singleline(&mut self.dataset_name)
                .on_hover_text("Kept demos go to <workspace>/datasets/<this name>");
        });
        ui.horizontal(|ui| {
            let recording = s.recording_steps.is_some();
            let label = if recording { "stop (R)" } else { "record (R)" };
            if ui
                .button(label)
                .on_hover_text("Start or stop recording this episode")
                .clicked()
            {
                if recording {
                    if let Some(n) = c.notices.report(live.stop_recording()) {
                        c.notices.info(format!("recorded {n} steps: keep (K) or discard (X)"));
                    }
                } else {
                    live.start_recording();
                }
            }
            let pending = s.pending_steps.is_some();
            if ui
                .add_enabled(pending, egui::Button::new("keep (K)"))
                .on_hover_text("Append the recorded episode to the dataset")
                .clicked()
            {
                let dir = c.ws.dataset_dir(&self.dataset_name);
                if let Some(p) = c.notices.report(live.keep(&dir)) {
                    c.notices.info(format!("kept {}", p.display()));
                }
            }
            if ui
                .add_enabled(pending, egui::Button::new("discard (X)"))
                .on_hover_text("Drop the recorded episode")
                .clicked()
            {
                live.discard();
            }
        });
        match (s.recording_steps, s.pending_steps) {
            (Some(n), _) => ui.label(RichText::new(format!("recording: {n} steps")).color(Palette::ERROR)),
            (None, Some(n)) => ui.label(format!("{n} steps wait to be kept or discarded")),
            _ => ui.label("not recording"),
        };
        ui.separator();
        ui.label(RichText::new("Reference point").strong());
        ui.checkbox(&mut self.mark_mode, "Mark: click a view")
            .on_hover_text("Click the handle in the wrist, static or orbit view; drag to move the mark");
        match &s.marked {
            Some(MarkedRefPoint {
                pos_in_world: p,
                camera,
                ..
            }) => {
                let e = ((p[0] - s.ground_truth_in_world[0]).powi(2)
                    + (p[1] - s.ground_truth_in_world[1]).powi(2)
                    + (p[2] - s.ground_truth_in_world[2]).powi(2))
                .sqrt();
                ui.label(format!(
                    "marked ({:.3}, {:.3}, {:.3}) m in the {camera} view, {:.1} mm from the ground truth",
                    p[0],
                    p[1],
                    p[2],
                    e * 1e3
                ));
                if ui
                    .small_button("clear mark")
                    .on_hover_text("Forget the marked point")
                    .clicked()
                {
                    live.set_marked(None);
                    self.dirty = true;
                }
            }
            None => {
                ui.label("none marked (kept demos are anchored at the ground truth)");
            }
        }
        ui.separator();
        self.state_panel(ui);
        ui.separator();
        self.toggles(ui);
    }

    /// The scene and skill choosers.
    pub fn scene_picker(&mut self, ui: &mut Ui, c: &mut Ctx) {
        let mut scene = self.scene_name.clone();
        let mut kind = self.skill_kind;
        ui.horizontal(|ui| {
            egui::ComboBox::from_id_salt("scene")
                .selected_text(format!("scene {scene}"))
                .show_ui(ui, |ui| {
                    for s in c.ws.scenes() {
                        ui.selectable_value(&mut scene, s.clone(), s);
                    }
                })
                .response
                .on_hover_text("A-D, or a layout file in the workspace's layouts/");
            egui::ComboBox::from_id_salt("skill kind")
                .selected_text(kind.name())
                .show_ui(ui, |ui| {
                    for k in SkillKind::ALL {
                        ui.selectable_value(&mut kind, k, k.name());
                    }
                })
                .response
                .on_hover_text("The task: which object the start pose faces");
        });
        if scene != self.scene_name || kind != self.skill_kind {
            self.open(&scene, kind, c.notices);
            self.dataset_name = format!("teleop-{}-{}", kind, self.scene_name.replace(['/', '.'], "_"));
        }
    }

    fn state_panel(&self, ui: &mut Ui) {
        let Some(live) = &self.live else { return };
        let s = live.state();
        ui.label(RichText::new("State").strong());
        let p = s.ee_pos_in_world;
        ui.label(format!(
            "step {}{}; hand ({:.3}, {:.3}, {:.3}) m, gripper {:.1} cm",
            s.step,
            if s.success { ", success" } else { "" },
            p[0],
            p[1],
            p[2],
            s.gripper_width_m * 100.0
        ));
        ui.label(format!(
            "drawer {:.1} cm, door {:.2} rad, button {:.1} mm{}",
            s.object.drawer_opening_m * 100.0,
            s.object.door_angle_rad,
            s.object.button_depth_m * 1e3,
            if s.object.led_on { ", LED on" } else { "" }
        ));
        for (i, (q, (lo, hi))) in s.joint_pos_rad.iter().zip(&s.joint_limits_rad).enumerate() {
            let f = ((q - lo) / (hi - lo)).clamp(0.0, 1.0) as f32;
            ui.add(
                egui::ProgressBar::new(f)
                    .desired_width(220.0)
                    .text(format!("joint {} {:+.2} rad", i + 1, q)),
            )
            .on_hover_text(format!("limits {lo:+.2} .. {hi:+.2} rad"));
        }
        ui.label(RichText::new(format!("orbit render {:.1} ms", self.last_render_ms)).weak());
    }

    pub fn toggles(&mut self, ui: &mut Ui) {
        ui.label(RichText::new("Overlays").strong());
        let t = &mut self.show;
        let before = *t;
        ui.horizontal_wrapped(|ui| {
            ui.checkbox(&mut t.trail, "trail")
                .on_hover_text("The end effector's path this episode");
            ui.checkbox(&mut t.truth, RichText::new("x* truth").color(Palette::TRUTH))
                .on_hover_text("The simulation's ground truth");
            ui.checkbox(&mut t.marked, RichText::new("x* marked").color(Palette::MARKED))
                .on_hover_text("The point you marked");
            ui.checkbox(&mut t.demo_point, RichText::new("x* demos").color(Palette::DEMO))
                .on_hover_text("The skill's reference point, from its demos");
            ui.checkbox(&mut t.components, "components")
                .on_hover_text("The GMM's components as one-sigma ellipsoids");
            ui.checkbox(&mut t.field, "velocity field")
                .on_hover_text("GMR velocities around the hand");
            ui.checkbox(&mut t.heatmap, RichText::new("KEY heatmap").color(Palette::KEY))
                .on_hover_text("KEY's heatmap over the wrist image, while a KEY model plays");
        });
        if *t != before {
            self.dirty = true;
        }
    }
}
