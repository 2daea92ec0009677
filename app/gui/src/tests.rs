//! The workbench driven headlessly (egui_kittest), as a person would use it: keys record a
//! teleop demo, a click on the wrist image marks the handle, a tiny training gains curve
//! points, the desk slider moves the desk, a corrupt dataset shows its error.
use std::time::{Duration, Instant};

use egui::{Event, Key, Modifiers, PointerButton, Pos2};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use kisgmm_session::View;
use kisgmm_session::types::DemoDataset;

use crate::app::{Tab, Workbench};

fn project() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn harness(ws: &std::path::Path) -> Harness<'static, Workbench> {
    let app = Workbench::new(ws, &project()).unwrap();
    Harness::builder()
        .with_size((1400.0, 900.0))
        .build_ui_state(|ui, app: &mut Workbench| app.ui(ui), app)
}

fn click_at(h: &mut Harness<'_, Workbench>, pos: Pos2) {
    h.hover_at(pos);
    h.step();
    for pressed in [true, false] {
        h.event(Event::PointerButton {
            pos,
            button: PointerButton::Primary,
            pressed,
            modifiers: Modifiers::NONE,
        });
        h.step();
    }
}

/// Holds `key` for `frames` frames (the scene steps at 30 Hz of the frames' time).
fn hold(h: &mut Harness<'_, Workbench>, key: Key, frames: usize) {
    h.key_down(key);
    for _ in 0..frames {
        h.step();
    }
    h.key_up(key);
    h.step();
}

#[test]
fn keys_record_a_teleop_demo_that_lands_in_the_dataset() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    let start = h.state().scene().live().unwrap().state().ee_pos_in_world;
    h.key_press(Key::R);
    h.step();
    assert!(
        h.state().scene().live().unwrap().state().recording_steps.is_some(),
        "R starts recording"
    );
    hold(&mut h, Key::E, 40);
    let s = h.state().scene().live().unwrap().state();
    assert!(
        start[2] - s.ee_pos_in_world[2] > 0.02,
        "E moved the hand down {:.3} m",
        start[2] - s.ee_pos_in_world[2]
    );
    // < turns the hand counter-clockwise about the vertical, > back.
    let yaw = |h: &Harness<'_, Workbench>| {
        kisgmm_session::types::hand_yaw_rad(h.state().scene().live().unwrap().state().ee_quat_in_world)
    };
    let before = yaw(&h);
    hold(&mut h, Key::Comma, 30);
    let turned = yaw(&h) - before;
    assert!(turned > 0.05, "< turned the hand {turned:.3} rad");
    hold(&mut h, Key::Period, 30);
    assert!((yaw(&h) - before).abs() < turned / 2.0, "> turned it back");
    h.key_press(Key::R);
    h.step();
    let steps = h.state().scene().live().unwrap().state().pending_steps.unwrap();
    assert!(steps >= 15, "{steps} steps recorded");
    // Keep with the button, as a person would.
    h.get_by_label("keep (K)").click();
    h.run_steps(2);
    let d = DemoDataset::load(&ws.path().join("datasets/teleop-drawer-A")).unwrap();
    assert_eq!(d.demos.len(), 1);
    assert_eq!(d.demos[0].len(), steps);
    assert!(
        h.state().notices.errors().next().is_none(),
        "{:?}",
        h.state().notices.items
    );
}

#[test]
fn a_click_on_the_handle_in_the_wrist_image_marks_it_within_5_mm_and_the_manifest_keeps_it() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    h.get_by_label("Mark: click a view").click();
    h.run_steps(3);
    let (px, truth, w, hgt) = {
        let live = h.state().scene().live().unwrap();
        let r = live.render(View::Wrist, &live.default_orbit(), 0, 0).unwrap();
        let truth = live.state().ground_truth_in_world;
        (r.project(truth).unwrap(), truth, r.width() as f32, r.height() as f32)
    };
    let rect = h.get_by_label("wrist camera RGB").rect();
    let pos = Pos2::new(
        rect.min.x + (px[0].round() as f32 + 0.5) / w * rect.width(),
        rect.min.y + (px[1].round() as f32 + 0.5) / hgt * rect.height(),
    );
    click_at(&mut h, pos);
    let marked = h
        .state()
        .scene()
        .live()
        .unwrap()
        .state()
        .marked
        .expect("the click marked a point");
    let e = (0..3)
        .map(|i| (marked.pos_in_world[i] - truth[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(e < 0.005, "marked {:.1} mm from the ground truth", e * 1e3);
    assert_eq!(marked.camera, "wrist");
    // Recorded and kept, the demo's dataset carries the mark in its manifest.
    h.get_by_label("Mark: click a view").click();
    h.run_steps(2);
    h.key_press(Key::R);
    h.step();
    hold(&mut h, Key::W, 30);
    h.key_press(Key::R);
    h.step();
    h.key_press(Key::K);
    h.run_steps(2);
    let manifest = std::fs::read_to_string(ws.path().join("datasets/teleop-drawer-A/manifest.toml")).unwrap();
    let d = DemoDataset::load(&ws.path().join("datasets/teleop-drawer-A")).unwrap();
    let m = d
        .marked_ref_point
        .unwrap_or_else(|| panic!("no marked point in\n{manifest}"));
    let e = (0..3)
        .map(|i| (m.pos_in_world[i] - truth[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        e < 0.005 && manifest.contains("[marked_ref_point]"),
        "{:.1} mm\n{manifest}",
        e * 1e3
    );
    assert_eq!(d.demos[0].ref_point_in_world, m.pos_in_world);
}

#[test]
fn a_tiny_training_launched_from_the_form_gains_curve_points() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    h.state_mut().tab = Tab::Refine;
    h.run_steps(2);
    h.get_by_label("button.toml (example)").click();
    h.run_steps(2);
    {
        let f = h.state_mut().train.form_mut().unwrap();
        f.demos.count = 3;
        f.demos.fit_candidates = 1;
        f.train.episodes = 4;
        f.train.eval_every = 2;
        f.train.eval_trials = 2;
        f.train.checkpoint_every = 2;
        f.train.encoder_episodes = 1;
        f.train.encoder.train_steps = 3;
        f.train.key.batch_size = 4;
        f.train.key.frame_capacity = 10;
        f.train.key.detector.channels = vec![8, 8];
        f.train.sacgmm.warmup_decisions = 4;
        f.train.sacgmm.sac.hidden = vec![16];
        f.train.sacgmm.sac.batch_size = 4;
    }
    h.run_steps(2);
    assert!(
        h.state().train.form_error().is_none(),
        "{:?}",
        h.state().train.form_error()
    );
    // Recorded for rerun: the top bar's toggle, set to a file in the workspace.
    h.get_by_label("rerun").click();
    h.run_steps(2);
    h.get_by_label("save .rrd").click();
    h.run_steps(2);
    h.get_by_label("start").click();
    h.run_steps(2);
    let id = h.state().train.job.expect("start launched a job");
    let t = Instant::now();
    // Paused by its button once the first point is in, the job trains no further episode
    // until Space resumes it.
    let progress = |h: &Harness<'_, Workbench>| h.state().session().job(id).unwrap().view().progress;
    while h.state().session().job(id).unwrap().view().curve.is_empty() && t.elapsed() < Duration::from_secs(300) {
        h.step();
        std::thread::sleep(Duration::from_millis(20));
    }
    h.get_by_label("pause (Space)").click();
    h.run_steps(2);
    assert!(h.state().session().job(id).unwrap().is_paused());
    // The episode under way may end; then the job falls quiet (a second with no progress,
    // however long that episode took on a busy machine) short of its last episode.
    let (mut held, mut quiet, waiting) = (progress(&h), Instant::now(), Instant::now());
    while quiet.elapsed() < Duration::from_secs(1) && waiting.elapsed() < Duration::from_secs(30) {
        h.step();
        std::thread::sleep(Duration::from_millis(20));
        if progress(&h) != held {
            (held, quiet) = (progress(&h), Instant::now());
        }
    }
    assert!(
        quiet.elapsed() >= Duration::from_secs(1),
        "the paused job never fell quiet"
    );
    let v = h.state().session().job(id).unwrap().view();
    assert!(!v.status.is_over(), "a paused job went on to its end: {:?}", v.status);
    assert!(h.query_by_label("paused").is_some(), "the status bar says paused");
    h.key_press(Key::Space);
    h.run_steps(2);
    assert!(
        !h.state().session().job(id).unwrap().is_paused(),
        "Space resumed the job"
    );
    let mut seen = Vec::new();
    loop {
        h.step();
        let n = h.state().session().job(id).unwrap().view().curve.len();
        if seen.last() != Some(&n) {
            seen.push(n);
        }
        if h.state().session().job(id).unwrap().is_over() || t.elapsed() > Duration::from_secs(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let v = h.state().session().job(id).unwrap().view();
    assert!(v.status.is_over() && v.outcome.is_some(), "{:?}: {:?}", v.status, v.log);
    assert_eq!(v.curve.len(), 3, "points at episodes 0, 2 and 4");
    assert!(seen.len() >= 3, "the curve grew while the job ran: {seen:?}");
    assert!(ws.path().join("runs").read_dir().unwrap().count() == 1);
    let recordings: Vec<_> = ws
        .path()
        .join("recordings")
        .read_dir()
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(recordings.len(), 1, "{recordings:?}");
    assert!(recordings[0].extension().is_some_and(|e| e == "rrd"));
    assert!(std::fs::metadata(&recordings[0]).unwrap().len() > 1000);
    // The plot shows it (its legend names the series).
    h.run_steps(2);
    assert!(h.query_by_label("evaluated").is_some() || h.query_by_label_contains("success").is_some());
    // The run's checkpoints, each with its evaluated success; play takes one to Transfer.
    h.get_by_label_contains("seed0: kis-gmm button").click();
    h.run_steps(2);
    assert!(
        h.query_by_label_contains("episode 4, ").is_some(),
        "the episode-4 checkpoint lists its evaluated success"
    );
    h.query_all_by_label("play")
        .next()
        .expect("a play button per checkpoint")
        .click();
    h.run_steps(2);
    assert_eq!(h.state().tab, Tab::Transfer);
    assert!(
        h.state().transfer.run.is_some(),
        "the Transfer tab plays the chosen run"
    );
    // The first listed is a pointer the run wrote (a tiny run may have no best yet).
    let chosen = h.state().transfer.checkpoint.clone();
    let run = kisgmm_session::types::RunDir::new(ws.path().join("runs/button-kis-gmm-seed0"));
    assert!(
        run.pointer(&chosen).unwrap().is_some(),
        "{chosen} is not a pointer of the run"
    );
}

#[test]
fn the_turn_slider_turns_the_desk_and_the_pose_box_anchors_played_skills_at_the_pose() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    h.state_mut().tab = Tab::Transfer;
    h.run_steps(3);
    h.get_by_role_and_label(egui::accesskit::Role::Slider, "turn (deg)")
        .set_value_accesskit(-20.0);
    h.run_steps(3);
    let s = h.state().scene().live().unwrap().state();
    assert!(
        (s.desk_yaw_rad.to_degrees() + 20.0).abs() < 1e-6,
        "{} {:?}",
        s.desk_yaw_rad,
        h.state().notices.errors().collect::<Vec<_>>()
    );
    assert_eq!(s.anchoring, kisgmm_session::types::Anchoring::Point);
    h.get_by_label("turn the skill with the object (pose-anchored)").click();
    h.run_steps(2);
    let s = h.state().scene().live().unwrap().state();
    assert_eq!(s.anchoring, kisgmm_session::types::Anchoring::Pose);
    // Turned the other way its near corner would come into the robot's base (it stands at
    // the desk's front left): refused, the desk stays where it was.
    h.get_by_role_and_label(egui::accesskit::Role::Slider, "turn (deg)")
        .set_value_accesskit(30.0);
    h.run_steps(3);
    let s = h.state().scene().live().unwrap().state();
    assert!((s.desk_yaw_rad.to_degrees() + 20.0).abs() < 1e-6, "{}", s.desk_yaw_rad);
    assert!(h.state().notices.errors().any(|e| e.contains("turned by 30 degrees")));
    // "centre" puts the desk back unturned.
    h.get_by_label("centre").click();
    h.run_steps(3);
    assert_eq!(h.state().scene().live().unwrap().state().desk_yaw_rad, 0.0);
}

#[test]
fn the_desk_slider_moves_the_desk_in_the_scene() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    h.state_mut().tab = Tab::Transfer;
    h.run_steps(3);
    let before = h.state().scene().live().unwrap().state().ground_truth_in_world;
    h.get_by_role_and_label(egui::accesskit::Role::Slider, "x offset (m)")
        .set_value_accesskit(0.1);
    h.run_steps(3);
    let s = h.state().scene().live().unwrap().state();
    assert!((s.desk_offset_m[0] - 0.1).abs() < 1e-9, "{:?}", s.desk_offset_m);
    assert!((s.ground_truth_in_world[0] - before[0] - 0.1).abs() < 1e-6);
    // A preset level moves it within the level's range.
    h.get_by_label("hard").click();
    h.run_steps(3);
    let o = h.state().scene().live().unwrap().state().desk_offset_m;
    let d = o[0].hypot(o[1]);
    assert!(
        (0.2..=0.3).contains(&d) || h.state().notices.errors().next().is_some(),
        "{d}"
    );
}

#[test]
fn a_corrupt_dataset_shows_its_file_and_field() {
    let ws = tempfile::tempdir().unwrap();
    let bad = ws.path().join("datasets/bad");
    // A good dataset first (through the session, as the workbench makes them), then its
    // manifest spoilt.
    let spec = kisgmm_session::JobSpec::Record(kisgmm_session::RecordSpec {
        source: kisgmm_session::DemoSource::Synthetic(Default::default()),
        count: 2,
        out: bad.clone(),
        rerun: None,
    });
    kisgmm_session::Session::simulated()
        .start_detached(spec)
        .unwrap()
        .wait()
        .unwrap();
    let manifest = std::fs::read_to_string(bad.join("manifest.toml")).unwrap();
    let spoilt = manifest.replace("control_hz = 30.0", "control_hz = \"fast\"");
    assert_ne!(spoilt, manifest);
    std::fs::write(bad.join("manifest.toml"), spoilt).unwrap();
    let mut h = harness(ws.path());
    h.state_mut().tab = Tab::Datasets;
    h.run_steps(2);
    h.get_by_label("refresh").click();
    h.run_steps(2);
    h.get_by_label("bad (unreadable)").click();
    h.run_steps(2);
    let e = h
        .state()
        .datasets
        .check_error()
        .expect("the dataset is refused")
        .to_string();
    assert!(e.contains("manifest.toml") && e.contains("control_hz"), "{e}");
    assert!(
        h.query_by_label_contains("invalid:").is_some(),
        "the error is shown in the window"
    );
}

#[test]
fn fitting_by_bic_draws_its_curve_and_loads_the_skill() {
    let ws = tempfile::tempdir().unwrap();
    let mut h = harness(ws.path());
    h.state_mut().tab = Tab::Skill;
    h.run_steps(2);
    h.get_by_label("record scripted demos").click();
    let wait = |h: &mut Harness<'_, Workbench>| {
        // The click is taken in the next frame; then the job runs in the background.
        h.run_steps(2);
        let t = Instant::now();
        while h.state().session().running() > 0 && t.elapsed() < Duration::from_secs(120) {
            h.step();
            std::thread::sleep(Duration::from_millis(20));
        }
        h.run_steps(2);
    };
    wait(&mut h);
    h.state_mut().skill.k_range = (2, 4);
    h.get_by_label("fit").click();
    wait(&mut h);
    let logs: Vec<String> = h
        .state()
        .session()
        .jobs()
        .iter()
        .flat_map(|j| j.view().log.clone())
        .collect();
    let bic: Vec<usize> = h.state().skill.bic_curve().iter().map(|(k, _)| *k).collect();
    assert!(
        h.state().notices.errors().next().is_none(),
        "{:?}\n{logs:?}",
        h.state().notices.items
    );
    let jobs: Vec<String> = h
        .state()
        .session()
        .jobs()
        .iter()
        .map(|j| format!("{} {:?}", j.view().title, j.view().status))
        .collect();
    assert_eq!(bic, vec![2, 3, 4], "{jobs:?} {logs:?}");
    let (_, s) = h.state().scene().skill.as_ref().expect("the fitted skill is loaded");
    assert!((2..=4).contains(&s.gmm().n_components()));
    assert!(h.query_by_label("BIC").is_some(), "the BIC curve is drawn");
}
