//! The kisgmm desktop workbench: an egui/eframe app where a researcher records demos, marks keypoints, fits skills, launches refinement and watches transfer live, over the session layer.
//!
//! Every panel holds its state, handles its input and draws; all work starts as a job of the
//! session (`kisgmm-session`) and the live scene it offers, never through the engine itself.
mod app;
pub mod bench;
mod datasets;
mod experiments;
mod gamepad;
mod rerun;
mod scene;
mod skill;
mod tour;
mod train;
mod transfer;
mod widgets;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

pub use app::{Notices, Tab, Workbench};
pub use gamepad::Gamepads;
pub use scene::ScenePanel;
pub use tour::Tour;

/// Everything that can go wrong in kisgmm-gui.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Session(#[from] kisgmm_session::Error),
    /// The window could not be opened (no display, no OpenGL).
    #[error("cannot open the window: {0}")]
    Window(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Opens the workbench window over the workspace at `workspace`; with `tour`, it walks
/// through every panel in use, saves a screenshot of each into that folder, and closes.
pub fn run(workspace: &Path, project: &Path, tour: Option<PathBuf>) -> Result<()> {
    let app = Workbench::new(workspace, project)?.with_gamepads(Gamepads::connect());
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("kisgmm workbench")
            .with_inner_size([1400.0, 880.0]),
        ..Default::default()
    };
    let tour = tour.map(Tour::new);
    eframe::run_native(
        "kisgmm workbench",
        options,
        Box::new(move |_cc| Ok(Box::new(Windowed { app, tour }) as Box<dyn eframe::App>)),
    )
    .map_err(|e| Error::Window(e.to_string()))
}

/// The workbench in its window, with its tour when one was asked for.
struct Windowed {
    app: Workbench,
    tour: Option<Tour>,
}

impl eframe::App for Windowed {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        if let Some(t) = &mut self.tour {
            t.before_frame(ui.ctx(), &mut self.app);
        }
        self.app.ui(ui);
    }
}
