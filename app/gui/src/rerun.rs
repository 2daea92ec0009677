//! The rerun toggle in the top bar: where the jobs started from the window record to (off,
//! a file in the workspace, a viewer started for it, a running viewer).
use egui::Ui;
use kisgmm_session::{DEFAULT_VIEWER_ADDR, JobSpec, RerunSink, RerunSpec, Workspace};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RerunTarget {
    Off,
    /// `recordings/<job>-<time>.rrd` in the workspace.
    File,
    /// A viewer started for each job (`rerun` on the PATH).
    Spawn,
    /// The viewer at `addr`.
    Connect,
}

impl RerunTarget {
    const ALL: [RerunTarget; 4] = [
        RerunTarget::Off,
        RerunTarget::File,
        RerunTarget::Spawn,
        RerunTarget::Connect,
    ];

    fn label(self) -> &'static str {
        match self {
            RerunTarget::Off => "off",
            RerunTarget::File => "save .rrd",
            RerunTarget::Spawn => "open viewer",
            RerunTarget::Connect => "connect",
        }
    }
}

/// The toggle's state.
#[derive(Clone, Debug, PartialEq)]
pub struct RerunToggle {
    pub target: RerunTarget,
    pub addr: String,
    /// A training run's steps are kept every this many episodes.
    pub train_every: usize,
}

impl Default for RerunToggle {
    fn default() -> RerunToggle {
        RerunToggle {
            target: RerunTarget::Off,
            addr: DEFAULT_VIEWER_ADDR.into(),
            train_every: 10,
        }
    }
}

impl RerunToggle {
    /// `spec` recording as the toggle says, and where to (None: as it is).
    pub fn apply(&self, spec: JobSpec, ws: &Workspace) -> (JobSpec, Option<RerunSink>) {
        if !spec.can_record() {
            return (spec, None);
        }
        let sink = match self.target {
            RerunTarget::Off => return (spec, None),
            RerunTarget::File => RerunSink::Save(ws.recording_file(spec.kind())),
            RerunTarget::Spawn => RerunSink::Spawn,
            RerunTarget::Connect => RerunSink::Connect(self.addr.clone()),
        };
        let every = match spec {
            JobSpec::Train(_) | JobSpec::Refine(_) => self.train_every.max(1),
            _ => 1,
        };
        (
            spec.recorded(RerunSpec {
                sink: sink.clone(),
                every,
            }),
            Some(sink),
        )
    }

    pub fn ui(&mut self, ui: &mut Ui) {
        egui::ComboBox::from_label("rerun")
            .selected_text(self.target.label())
            .show_ui(ui, |ui| {
                for t in RerunTarget::ALL {
                    ui.selectable_value(&mut self.target, t, t.label());
                }
            })
            .response
            .on_hover_text(
                "Record the jobs you start (train, refine, evaluate, experiment) for the rerun viewer: \
                 the scene in 3-D step by step, the wrist camera, KEY, the skill and the curves",
            );
        if self.target == RerunTarget::Connect {
            ui.add(egui::TextEdit::singleline(&mut self.addr).desired_width(230.0))
                .on_hover_text("The viewer's gRPC address");
        }
        if self.target != RerunTarget::Off {
            ui.add(
                egui::DragValue::new(&mut self.train_every)
                    .range(1..=1000)
                    .prefix("train steps every ")
                    .suffix(" ep"),
            )
            .on_hover_text("A training run's curves go in at every episode; its steps every this many episodes");
        }
    }
}
