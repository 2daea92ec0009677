//! `kisgmm bench gui`: the cost of a workbench frame with the scene view live, measured
//! headlessly: egui's whole frame (the panels, the orbit view rendered by the ray caster at up
//! to 640x480 as the hand moves under teleop, the wrist images, the overlays), without the
//! GPU's part, which a window adds.
use std::path::Path;
use std::time::Instant;

use egui::{Event, Key, Modifiers, RawInput, Rect, Vec2};

use crate::app::{Tab, Workbench};

/// One frame's timings (ms): the whole egui frame, and the orbit render within it.
pub struct FrameTimes {
    pub frame_ms: Vec<f64>,
    pub render_ms: Vec<f64>,
    pub view_size: [u32; 2],
}

/// Runs `frames` frames of the Record tab in a 1400x900 window, the hand moving under teleop
/// and the orbit view rendered again every frame.
pub fn scene_view(workspace: &Path, project: &Path, frames: usize) -> crate::Result<FrameTimes> {
    let mut app = Workbench::new(workspace, project)?;
    app.tab = Tab::Record;
    let ctx = egui::Context::default();
    let screen = Rect::from_min_size(egui::Pos2::ZERO, Vec2::new(1400.0, 900.0));
    let mut out = FrameTimes {
        frame_ms: Vec::with_capacity(frames),
        render_ms: Vec::with_capacity(frames),
        view_size: [0, 0],
    };
    let dt = 1.0 / 30.0;
    for i in 0..frames + 5 {
        // Up and down in turns, so the hand stays in the workspace.
        let key = if (i / 40) % 2 == 0 { Key::E } else { Key::Q };
        let mut input = RawInput {
            screen_rect: Some(screen),
            time: Some(i as f64 * dt),
            predicted_dt: dt as f32,
            ..RawInput::default()
        };
        input.events.push(Event::Key {
            key,
            physical_key: None,
            pressed: true,
            repeat: i > 0,
            modifiers: Modifiers::NONE,
        });
        // The view changes every frame (the hand moves; a person orbits): render it each time.
        app.scene.mark_dirty();
        let t = Instant::now();
        let _ = ctx.run_ui(input, |ui| app.ui(ui));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if i >= 5 {
            out.frame_ms.push(ms);
            out.render_ms.push(app.scene.last_render_ms);
        }
    }
    out.view_size = app.scene.rendered_size();
    Ok(out)
}
