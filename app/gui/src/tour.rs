//! The screenshot tour (`kisgmm gui --tour DIR`): the real window walks through every panel
//! in use, as a person would work (teleop and record, mark the handle, replay the demo, fit
//! and play a skill, train a small run, play it in a moved scene, run an experiment), and
//! saves a screenshot of each into DIR. It drives the app through the same calls its buttons
//! make.
use std::path::PathBuf;
use std::time::{Duration, Instant};

use kisgmm_session::types::{GripperCommand, SkillKind};
use kisgmm_session::{TeleopCommand, TeleopFrame, View};

use crate::app::{Ctx, Tab, Workbench};

type Action = Box<dyn FnMut(&egui::Context, &mut Workbench) -> bool>;

/// One step: an action (run each frame until it says it is done), then a screenshot.
struct Step {
    what: &'static str,
    action: Action,
    shot: Option<&'static str>,
    /// Longest the action may take before the tour moves on.
    limit: Duration,
}

pub struct Tour {
    dir: PathBuf,
    steps: Vec<Step>,
    at: usize,
    since: Instant,
    /// Frames to wait after the action, so the picture is drawn, before the screenshot.
    settle: u32,
    shot_taken: bool,
}

fn teleop(app: &mut Workbench, direction: [f64; 3], turn: f64, steps: usize) {
    let cmd = TeleopCommand {
        direction,
        frame: TeleopFrame::World,
        speed_m_s: 0.12,
        turn,
        gripper: GripperCommand::Close,
    };
    if let Some(l) = app.scene.live.as_mut() {
        for _ in 0..steps {
            if app.notices.report(l.teleop(&cmd)).is_none() {
                break;
            }
        }
    }
    app.scene.mark_dirty();
}

fn job_over(app: &Workbench, id: Option<kisgmm_session::JobId>) -> bool {
    id.and_then(|id| app.session.job(id)).is_none_or(|j| j.is_over())
}

impl Tour {
    pub fn new(dir: PathBuf) -> Tour {
        let mut steps: Vec<Step> = Vec::new();
        let mut add = |what, shot, limit_s: u64, action: Action| {
            steps.push(Step {
                what,
                action,
                shot,
                limit: Duration::from_secs(limit_s),
            })
        };
        add(
            "drive the hand down toward the drawer handle while recording",
            Some("record"),
            10,
            Box::new(|_, app| {
                app.tab = Tab::Record;
                if let Some(l) = app.scene.live.as_mut() {
                    l.start_recording();
                }
                // Down toward the handle, turning the hand a little on the way and back.
                teleop(app, [0.4, 0.5, -0.6], 0.5, 10);
                teleop(app, [0.4, 0.5, -0.6], -0.5, 10);
                teleop(app, [0.0, 0.0, -1.0], 0.0, 8);
                true
            }),
        );
        add(
            "keep the demo, mark the handle from the wrist camera",
            Some("mark"),
            10,
            Box::new(|_, app| {
                let dataset = app.ws.dataset_dir(&app.scene.dataset_name);
                app.scene.mark_mode = true;
                if let Some(l) = app.scene.live.as_mut() {
                    let truth = l.state().ground_truth_in_world;
                    if app.notices.report(l.stop_recording()).is_some() {
                        app.notices.report(l.keep(&dataset));
                    }
                    if let Some(r) = app.notices.report(l.render(View::Static, &l.default_orbit(), 0, 0)) {
                        if let Some(px) = r.project(truth) {
                            app.notices.report(l.mark(&r, [px[0].round(), px[1].round()]));
                        }
                    }
                }
                app.scene.mark_dirty();
                true
            }),
        );
        add(
            "replay the kept demo in the dataset browser",
            Some("datasets"),
            10,
            Box::new(|_, app| {
                app.scene.mark_mode = false;
                app.tab = Tab::Datasets;
                app.datasets.refresh(&app.ws);
                let mut ctx = Ctx {
                    session: &mut app.session,
                    ws: &app.ws,
                    project: &app.project,
                    notices: &mut app.notices,
                    rerun: &app.rerun,
                };
                app.datasets.select_named(&app.scene.dataset_name, &mut ctx);
                app.datasets.scrub = 14;
                true
            }),
        );
        add(
            "record scripted drawer demos, fit a skill by BIC and play it at the ground truth",
            Some("skill"),
            240,
            Box::new({
                let mut started = false;
                let mut fit = false;
                move |_, app| {
                    app.tab = Tab::Skill;
                    if !started {
                        started = true;
                        let out = app.ws.dataset_dir("scripted-drawer-A");
                        let mut ctx = Ctx {
                            session: &mut app.session,
                            ws: &app.ws,
                            project: &app.project,
                            notices: &mut app.notices,
                            rerun: &app.rerun,
                        };
                        app.skill.record_scripted(&mut ctx, SkillKind::Drawer, "A", 10, out);
                        return false;
                    }
                    if !job_over(app, app.skill.job) {
                        return false;
                    }
                    if !fit {
                        fit = true;
                        app.skill.dataset = "scripted-drawer-A".into();
                        app.skill.auto = true;
                        app.skill.k_range = (4, 8);
                        app.skill.out_name = "drawer-A".into();
                        let mut ctx = Ctx {
                            session: &mut app.session,
                            ws: &app.ws,
                            project: &app.project,
                            notices: &mut app.notices,
                            rerun: &app.rerun,
                        };
                        app.skill.fit(&mut ctx);
                        return false;
                    }
                    if app.scene.skill.is_none() {
                        return false;
                    }
                    app.scene.anchor = kisgmm_session::Anchor::GroundTruth;
                    app.scene.play(&mut app.notices);
                    // Let it drive a second.
                    for _ in 0..30 {
                        if let Some(l) = app.scene.live.as_mut() {
                            if !app.notices.report(l.step_player()).unwrap_or(false) {
                                break;
                            }
                        }
                    }
                    app.scene.mark_dirty();
                    true
                }
            }),
        );
        add(
            "train a small KIS-GMM run and watch its curves",
            Some("refine"),
            480,
            Box::new({
                let mut started = false;
                move |_, app| {
                    app.tab = Tab::Refine;
                    if !started {
                        started = true;
                        let config = app.project.join("configs/button.toml");
                        let mut ctx = Ctx {
                            session: &mut app.session,
                            ws: &app.ws,
                            project: &app.project,
                            notices: &mut app.notices,
                            rerun: &app.rerun,
                        };
                        app.train.load(&config, &mut ctx);
                        if let Some(f) = app.train.form_mut() {
                            f.demos.count = 10;
                            f.demos.fit_candidates = 3;
                            f.train.episodes = 60;
                            f.train.eval_every = 10;
                            f.train.eval_trials = 10;
                            f.train.checkpoint_every = 10;
                            f.train.encoder_episodes = 5;
                        }
                        app.train.run_name = "button-kis-gmm-tour".into();
                        app.train.start(&mut ctx);
                        return false;
                    }
                    // Once trained, the run selected: its checkpoints with their success.
                    let over = job_over(app, app.train.job);
                    if over {
                        app.train.select_run(&app.ws, "button-kis-gmm-tour");
                    }
                    over
                }
            }),
        );
        add(
            "play the trained run zero-shot in scene B with the desk moved",
            Some("transfer"),
            60,
            Box::new({
                let mut started: Option<Instant> = None;
                move |ctx, app| {
                    app.tab = Tab::Transfer;
                    if started.is_none() {
                        started = Some(Instant::now());
                        app.scene.open("B", SkillKind::Button, &mut app.notices);
                        app.transfer.policy = crate::transfer::PolicyChoice::Run;
                        let mut c = Ctx {
                            session: &mut app.session,
                            ws: &app.ws,
                            project: &app.project,
                            notices: &mut app.notices,
                            rerun: &app.rerun,
                        };
                        app.transfer.select_run(&mut c, "button-kis-gmm-tour");
                        app.transfer.offset = [0.06, -0.04];
                        // Turned too, and played pose-anchored (the button's pose is its point).
                        app.transfer.yaw_deg = -15.0;
                        app.transfer.pose_anchored = true;
                        app.scene
                            .set_desk_pose(app.transfer.offset, app.transfer.yaw_deg.to_radians(), c.notices);
                        app.transfer.trials = 5;
                        app.transfer.start_run(&mut c, &mut app.scene);
                        return false;
                    }
                    ctx.request_repaint();
                    started.is_some_and(|t| t.elapsed() > Duration::from_secs(8))
                }
            }),
        );
        add(
            "run table 1's smoke profile and show its stages",
            Some("experiments"),
            60,
            Box::new({
                let mut started: Option<Instant> = None;
                move |_, app| {
                    app.tab = Tab::Experiments;
                    if started.is_none() {
                        started = Some(Instant::now());
                        app.experiments.selected = Some(app.project.join("experiments/table1.toml"));
                        app.experiments.quick = true;
                        let mut c = Ctx {
                            session: &mut app.session,
                            ws: &app.ws,
                            project: &app.project,
                            notices: &mut app.notices,
                            rerun: &app.rerun,
                        };
                        app.experiments.run(&mut c);
                        return false;
                    }
                    started.is_some_and(|t| t.elapsed() > Duration::from_secs(25))
                }
            }),
        );
        Tour {
            dir,
            steps,
            at: 0,
            since: Instant::now(),
            settle: 0,
            shot_taken: false,
        }
    }

    /// Runs the tour's current step; once every step is done it closes the window.
    pub fn before_frame(&mut self, ctx: &egui::Context, app: &mut Workbench) {
        ctx.request_repaint_after(Duration::from_millis(50));
        let Some(step) = self.steps.get_mut(self.at) else {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            return;
        };
        if self.settle == 0 {
            let done = (step.action)(ctx, app) || self.since.elapsed() > step.limit;
            if !done {
                return;
            }
            eprintln!("tour: {} ({:.0} s)", step.what, self.since.elapsed().as_secs_f64());
            self.settle = 1;
            return;
        }
        self.settle += 1;
        // A few frames for textures and plots to show what the step did.
        if self.settle < 8 {
            return;
        }
        if let (Some(name), false) = (step.shot, self.shot_taken) {
            self.shot_taken = true;
            let path = self.dir.join(format!("{name}.png"));
            ctx.request_screenshot(move |image| {
                if let Err(e) = save_png(&path, &image) {
                    eprintln!("tour: cannot save {}: {e}", path.display());
                } else {
                    eprintln!("tour: saved {}", path.display());
                }
            });
            return;
        }
        if self.settle < 14 {
            return;
        }
        self.at += 1;
        self.since = Instant::now();
        self.settle = 0;
        self.shot_taken = false;
    }
}

fn save_png(path: &std::path::Path, image: &egui::ColorImage) -> std::io::Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p)?;
    }
    let [w, h] = image.size;
    let rgb: Vec<u8> = image.pixels.iter().flat_map(|c| [c.r(), c.g(), c.b()]).collect();
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(std::io::Error::other)?;
    writer.write_image_data(&rgb).map_err(std::io::Error::other)?;
    Ok(())
}
