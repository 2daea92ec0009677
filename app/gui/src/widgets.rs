//! Small pieces every panel uses: images as textures, points of the world drawn over a
//! rendered view, colours that mean the same thing everywhere, job status lines.
use egui::{Color32, Pos2, Rect, Stroke, TextureHandle, TextureOptions, Ui, Vec2};
use kisgmm_session::{JobStatus, JobView, RenderedView};

/// The colours of the reference points, the same in every view and legend.
pub struct Palette;

impl Palette {
    /// The skill's own reference point (its demos').
    pub const DEMO: Color32 = Color32::from_rgb(80, 160, 255);
    /// Marked by the operator.
    pub const MARKED: Color32 = Color32::from_rgb(255, 80, 200);
    /// KEY's estimate.
    pub const KEY: Color32 = Color32::from_rgb(255, 170, 0);
    /// The simulation's ground truth.
    pub const TRUTH: Color32 = Color32::from_rgb(60, 220, 90);
    pub const TRAIL: Color32 = Color32::from_rgb(250, 250, 120);
    pub const COMPONENT: Color32 = Color32::from_rgb(120, 220, 255);
    pub const FIELD: Color32 = Color32::from_rgb(255, 255, 255);
    pub const ERROR: Color32 = Color32::from_rgb(230, 70, 70);
}

/// A texture kept across frames and replaced when its image changes.
#[derive(Default)]
pub struct Picture {
    texture: Option<TextureHandle>,
    size: [usize; 2],
}

impl Picture {
    /// Sets the picture to the `w` x `h` RGB image `rgb`.
    pub fn set_rgb(&mut self, ctx: &egui::Context, name: &str, w: usize, h: usize, rgb: &[u8]) {
        if rgb.len() != w * h * 3 || w == 0 || h == 0 {
            return;
        }
        let image = egui::ColorImage::from_rgb([w, h], rgb);
        match &mut self.texture {
            Some(t) => t.set(image, TextureOptions::LINEAR),
            None => self.texture = Some(ctx.load_texture(name, image, TextureOptions::LINEAR)),
        }
        self.size = [w, h];
    }

    /// Shows the picture scaled to fit `max` (keeping its aspect), sensing clicks and drags;
    /// its on-screen rect maps pixels to points.
    pub fn show(&self, ui: &mut Ui, max: Vec2, label: &str) -> Option<(egui::Response, ImageRect)> {
        let t = self.texture.as_ref()?;
        let [w, h] = self.size;
        let scale = (max.x / w as f32).min(max.y / h as f32).max(0.05);
        let size = Vec2::new(w as f32 * scale, h as f32 * scale);
        let response = ui.add(
            egui::Image::from_texture((t.id(), size))
                .sense(egui::Sense::click_and_drag())
                .alt_text(label),
        );
        let rect = ImageRect {
            rect: response.rect,
            pixels: [w as f32, h as f32],
        };
        Some((response, rect))
    }
}

/// Where an image's pixels are on screen.
#[derive(Clone, Copy, Debug)]
pub struct ImageRect {
    pub rect: Rect,
    pub pixels: [f32; 2],
}

impl ImageRect {
    pub fn to_screen(&self, px: [f64; 2]) -> Pos2 {
        Pos2::new(
            self.rect.min.x + (px[0] as f32 + 0.5) / self.pixels[0] * self.rect.width(),
            self.rect.min.y + (px[1] as f32 + 0.5) / self.pixels[1] * self.rect.height(),
        )
    }

    pub fn to_pixel(&self, p: Pos2) -> [f64; 2] {
        [
            ((p.x - self.rect.min.x) / self.rect.width() * self.pixels[0] - 0.5) as f64,
            ((p.y - self.rect.min.y) / self.rect.height() * self.pixels[1] - 0.5) as f64,
        ]
    }
}

/// Draws world points over a rendered view shown at `at`.
pub struct Overlay<'a> {
    pub painter: egui::Painter,
    pub view: &'a RenderedView,
    pub at: ImageRect,
}

impl Overlay<'_> {
    fn screen(&self, p: [f64; 3]) -> Option<Pos2> {
        self.view.project(p).map(|px| self.at.to_screen(px))
    }

    /// A marker: a ring of `color` with a label.
    pub fn marker(&self, p: [f64; 3], color: Color32, label: &str) {
        if let Some(s) = self.screen(p) {
            self.painter.circle_stroke(s, 6.0, Stroke::new(2.0, color));
            self.painter.circle_filled(s, 2.0, color);
            self.painter.text(
                s + Vec2::new(8.0, -8.0),
                egui::Align2::LEFT_BOTTOM,
                label,
                egui::FontId::proportional(12.0),
                color,
            );
        }
    }

    /// A polyline through the world points (parts behind the camera left out).
    pub fn polyline(&self, points: &[[f64; 3]], stroke: Stroke) {
        let mut run: Vec<Pos2> = Vec::new();
        for p in points {
            match self.screen(*p) {
                Some(s) => run.push(s),
                None => {
                    if run.len() > 1 {
                        self.painter.line(std::mem::take(&mut run), stroke);
                    }
                    run.clear();
                }
            }
        }
        if run.len() > 1 {
            self.painter.line(run, stroke);
        }
    }

    pub fn arrow(&self, from: [f64; 3], to: [f64; 3], stroke: Stroke) {
        if let (Some(a), Some(b)) = (self.screen(from), self.screen(to)) {
            self.painter.arrow(a, b - a, stroke);
        }
    }
}

/// What a person asked of a job from its status-bar line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobAction {
    Cancel,
    Pause,
    Resume,
}

/// A line about a job: its title, status, progress and the time left, with its pause /
/// resume and cancel buttons.
pub fn job_line(ui: &mut Ui, v: &JobView) -> Option<JobAction> {
    let mut action = None;
    ui.horizontal(|ui| {
        let status = match &v.status {
            JobStatus::Running => egui::RichText::new("running"),
            JobStatus::Paused => egui::RichText::new(v.status_label()).color(Palette::KEY),
            JobStatus::Finished => egui::RichText::new("finished").color(Palette::TRUTH),
            JobStatus::Failed(_) => egui::RichText::new("failed").color(Palette::ERROR),
            JobStatus::Cancelled => egui::RichText::new("cancelled").color(Palette::KEY),
        };
        ui.label(status);
        let fraction = match v.status {
            JobStatus::Finished => v.fraction().unwrap_or(1.0) as f32,
            _ => v.fraction().unwrap_or(0.0) as f32,
        };
        let text = match v.progress {
            Some((done, total, unit)) => format!("{done}/{total} {}", unit.name()),
            None => v.phase.clone(),
        };
        ui.add(egui::ProgressBar::new(fraction).desired_width(140.0).text(text))
            .on_hover_text(&v.phase);
        let left = v
            .remaining_secs()
            .map_or(String::new(), |s| format!(", {} left", duration(s)));
        ui.label(format!("{} ({}{left})", v.title, duration(v.elapsed_secs)));
        if !v.status.is_over() {
            let paused = v.status == JobStatus::Paused;
            if ui
                .small_button(if paused { "resume" } else { "pause" })
                .on_hover_text("Hold the job at its next episode, trial or stage, keeping everything in memory, or let it go on")
                .clicked()
            {
                action = Some(if paused { JobAction::Resume } else { JobAction::Pause });
            }
            if ui
                .small_button("cancel")
                .on_hover_text("Stop the job at its next episode or trial; what it finished stays, and running it again resumes it")
                .clicked()
            {
                action = Some(JobAction::Cancel);
            }
        }
    });
    action
}

/// Seconds as `1 h 02 min`, `3 min 05 s` or `12 s`.
pub fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{} h {:02} min", s / 3600, s % 3600 / 60)
    } else if s >= 60 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{s} s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_map_to_screen_and_back() {
        let r = ImageRect {
            rect: Rect::from_min_size(Pos2::new(10.0, 20.0), Vec2::new(200.0, 100.0)),
            pixels: [100.0, 50.0],
        };
        let s = r.to_screen([49.0, 24.0]);
        // Pixel 49's centre is 49.5 pixels from the image's left edge: 99 points of 200.
        assert_eq!(s, Pos2::new(109.0, 69.0));
        let p = r.to_pixel(s);
        assert!((p[0] - 49.0).abs() < 1e-4 && (p[1] - 24.0).abs() < 1e-4, "{p:?}");
        assert_eq!(duration(3725.0), "1 h 02 min");
        assert_eq!(duration(185.0), "3 min 05 s");
    }
}
