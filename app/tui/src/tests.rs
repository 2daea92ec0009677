//! The terminal workbench from its state (ratatui's TestBackend) and from keys: every screen
//! renders at 80x24 and other sizes, a key sequence records a demo into a dataset, the cursor
//! and enter mark the handle within 5 mm, keys start, pause, resume and stop a tiny training,
//! enter on Transfer fills the results table as trials end, a panic restores the terminal only
//! from the UI's own thread.
use std::time::{Duration, Instant};

use kisgmm_session::types::DemoDataset;
use kisgmm_session::{JobStatus, View};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use crate::app::{App, Screen};
use crate::ui::render;

fn project() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn screen_text(app: &App, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| render(f, app)).unwrap();
    let buf = t.backend().buffer().clone();
    (0..h)
        .map(|y| (0..w).map(|x| buf[(x, y)].symbol().to_string()).collect::<String>())
        .collect::<Vec<_>>()
        .join("\n")
}

fn press(app: &mut App, code: KeyCode) {
    app.key(KeyEvent::new(code, KeyModifiers::NONE));
}

#[test]
fn every_screen_renders_its_state_at_80x24_and_adapts_to_other_sizes() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    let expect: [(Screen, &[&str]); 7] = [
        (
            Screen::Dashboard,
            &["jobs (0)", "no jobs yet", "log", "events appear here"],
        ),
        (
            Screen::Teleop,
            &["wrist camera", "hand (", "joints", "j7", "not recording"],
        ),
        (Screen::Keypoint, &["cursor pixel (", "nothing marked"]),
        (Screen::Train, &["configs", "button.toml", "tiny: yes", "success (%)"]),
        (Screen::Transfer, &["scene A", "policy: GMM", "results", "95% CI"]),
        (Screen::Datasets, &["datasets (0)", "v validates"]),
        (Screen::Robot, &["robot configs", "panda.toml", "g records demos"]),
    ];
    for (screen, words) in expect {
        app.screen = screen;
        let text = screen_text(&app, 80, 24);
        for w in words {
            assert!(text.contains(w), "{screen:?} lacks `{w}`:\n{text}");
        }
        assert!(text.contains("q quit"), "{text}");
        // All seven tabs and every word of the screen's keys fit 80x24 (the keys wrap to a
        // second line rather than being cut).
        assert!(text.contains("F7 Robot"), "{text}");
        for word in screen.keys().split_whitespace() {
            assert!(text.contains(word), "{screen:?}'s keys lack `{word}` at 80x24:\n{text}");
        }
        // Wider, taller and smaller terminals draw without a panic.
        for (w, h) in [(120, 40), (60, 16), (20, 6)] {
            screen_text(&app, w, h);
        }
    }
    // The wrist image is drawn in half blocks.
    app.screen = Screen::Teleop;
    assert!(screen_text(&app, 80, 24).contains('▀'));
}

/// Records one teleop demo into the default dataset by keys: r, the hand down, r, k.
fn record_a_demo(app: &mut App) {
    press(app, KeyCode::F(2));
    press(app, KeyCode::Char('r'));
    for _ in 0..8 {
        press(app, KeyCode::Char('c'));
    }
    press(app, KeyCode::Char('r'));
    press(app, KeyCode::Char('k'));
    assert!(app.errors().next().is_none(), "{:?}", app.notices);
}

/// Ticks `app` until `done` holds or `secs` pass.
fn tick_until(app: &mut App, secs: u64, mut done: impl FnMut(&App) -> bool) {
    let t = Instant::now();
    while !done(app) && t.elapsed() < Duration::from_secs(secs) {
        app.tick();
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn keys_record_a_demo_into_the_dataset() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    press(&mut app, KeyCode::F(2));
    assert_eq!(app.screen, Screen::Teleop);
    let start = app.live.as_ref().unwrap().state().ee_pos_in_world;
    press(&mut app, KeyCode::Char('r'));
    for _ in 0..8 {
        press(&mut app, KeyCode::Char('c'));
    }
    press(&mut app, KeyCode::Char('r'));
    let s = app.live.as_ref().unwrap().state();
    assert!(start[2] - s.ee_pos_in_world[2] > 0.02, "c moved the hand down");
    assert_eq!(s.pending_steps, Some(1 + 8 * 3));
    assert!(screen_text(&app, 80, 24).contains("k keep"));
    press(&mut app, KeyCode::Char('k'));
    let d = DemoDataset::load(&ws.path().join("datasets/teleop-drawer-A")).unwrap();
    assert_eq!(d.demos.len(), 1);
    assert_eq!(d.demos[0].len(), 25);
    assert!(app.errors().next().is_none(), "{:?}", app.notices);
    press(&mut app, KeyCode::F(6));
    assert!(screen_text(&app, 80, 24).contains("teleop-drawer-A (1 demos)"));
    press(&mut app, KeyCode::Char('v'));
    assert!(screen_text(&app, 80, 24).contains("valid: 1 demos"));
    // < and > turn the hand about the vertical.
    press(&mut app, KeyCode::F(2));
    let yaw = |app: &App| kisgmm_session::types::hand_yaw_rad(app.live.as_ref().unwrap().state().ee_quat_in_world);
    let before = yaw(&app);
    for _ in 0..5 {
        press(&mut app, KeyCode::Char(','));
    }
    let turned = yaw(&app) - before;
    assert!(turned > 0.1, "< turned the hand {turned:.3} rad");
    for _ in 0..5 {
        press(&mut app, KeyCode::Char('.'));
    }
    assert!((yaw(&app) - before).abs() < turned / 2.0, "> turned it back");
}

#[test]
fn enter_on_transfer_fits_the_teleop_skill_then_fills_the_results_table_as_trials_end() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    record_a_demo(&mut app);
    press(&mut app, KeyCode::F(5));
    press(&mut app, KeyCode::Char('-'));
    assert_eq!(app.trials, 5);
    // The first enter fits the dataset's skill; the second plays it, once fitted.
    press(&mut app, KeyCode::Enter);
    assert!(app.evals.is_empty());
    tick_until(&mut app, 120, |a| a.session.jobs().iter().all(|j| j.is_over()));
    assert!(app.errors().next().is_none(), "{:?}", app.notices);
    press(&mut app, KeyCode::Enter);
    assert_eq!(app.evals.len(), 1, "{:?}", app.notices);
    let id = app.evals[0].job;
    let mut partial = None;
    tick_until(&mut app, 240, |a| {
        let v = a.session.job(id).unwrap().view();
        if v.trials.done > 0 && v.trials.done < 5 && partial.is_none() {
            partial = Some(screen_text(a, 80, 24));
        }
        v.status.is_over()
    });
    let v = app.session.job(id).unwrap().view();
    assert_eq!(v.status, JobStatus::Finished, "{:?}", v.log);
    assert_eq!(v.trials.done, 5);
    let text = screen_text(&app, 80, 24);
    let row = text
        .lines()
        .find(|l| l.contains("GMM at the truth"))
        .unwrap_or_else(|| {
            panic!(
                "no results row:
{text}"
            )
        });
    assert!(
        row.contains("/5") && row.contains('%') && row.contains("finished"),
        "{row}"
    );
    // The row was there, counting, before the last trial ended.
    let partial = partial.expect("the table was drawn while trials ran");
    assert!(
        partial
            .lines()
            .any(|l| l.contains("GMM at the truth") && l.contains("running")),
        "{partial}"
    );
}

#[test]
fn a_panic_restores_the_terminal_from_the_ui_thread_only() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let restored = Arc::new(AtomicUsize::new(0));
    let guard = {
        let restored = restored.clone();
        Arc::new(crate::PanicGuard::new(move || {
            restored.fetch_add(1, Ordering::SeqCst);
        }))
    };
    // A job's thread panicking (the session catches it, the job fails) leaves the screen.
    let g = guard.clone();
    let print = std::thread::spawn(move || g.on_panic()).join().unwrap();
    assert_eq!(restored.load(Ordering::SeqCst), 0);
    assert!(!print, "a job's panic message is not printed over the screen");
    // The UI's own panic restores it before the message is printed.
    assert!(guard.on_panic());
    assert_eq!(restored.load(Ordering::SeqCst), 1);
}

#[test]
fn ctrl_c_quits_from_every_screen() {
    let ws = tempfile::tempdir().unwrap();
    for screen in Screen::ALL {
        let mut app = App::new(ws.path(), &project()).unwrap();
        app.screen = screen;
        app.key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert!(app.quit, "ctrl-c did not quit {screen:?}");
    }
}

#[test]
fn the_cursor_and_enter_mark_the_handles_centre_within_5_mm() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    press(&mut app, KeyCode::F(3));
    let (target, truth) = {
        let l = app.live.as_ref().unwrap();
        let r = l.render(View::Wrist, &l.default_orbit(), 0, 0).unwrap();
        let truth = l.state().ground_truth_in_world;
        let px = r.project(truth).unwrap();
        ([px[0].round(), px[1].round()], truth)
    };
    // Walk the cursor there: five pixels with shift, then one at a time.
    let mut guard = 0;
    while app.cursor != target && guard < 400 {
        guard += 1;
        let (dx, dy) = (target[0] - app.cursor[0], target[1] - app.cursor[1]);
        let (code, far) = if dx.abs() >= 1.0 {
            (if dx > 0.0 { KeyCode::Right } else { KeyCode::Left }, dx.abs() >= 5.0)
        } else {
            (if dy > 0.0 { KeyCode::Down } else { KeyCode::Up }, dy.abs() >= 5.0)
        };
        let m = if far { KeyModifiers::SHIFT } else { KeyModifiers::NONE };
        app.key(KeyEvent::new(code, m));
    }
    assert_eq!(app.cursor, target);
    press(&mut app, KeyCode::Enter);
    let m = app.live.as_ref().unwrap().state().marked.expect("enter marked a point");
    let e = (0..3)
        .map(|i| (m.pos_in_world[i] - truth[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(e < 0.005, "{:.1} mm", e * 1e3);
    let text = screen_text(&app, 80, 24);
    assert!(text.contains("mm from the ground truth"), "{text}");
}

#[test]
fn keys_start_and_stop_a_tiny_training() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    press(&mut app, KeyCode::F(4));
    let i = app
        .configs
        .iter()
        .position(|c| c.path.ends_with("button.toml"))
        .unwrap();
    for _ in 0..i {
        press(&mut app, KeyCode::Down);
    }
    assert!(app.tiny, "tiny is on at first");
    // Recorded for rerun into the workspace (ctrl-r: off -> file).
    app.key(KeyEvent::new(KeyCode::Char('r'), KeyModifiers::CONTROL));
    assert!(screen_text(&app, 80, 24).contains("rerun file"));
    press(&mut app, KeyCode::Char('s'));
    let id = app.train_job.expect("s started a job");
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(240) {
        app.tick();
        if !app.session.job(id).unwrap().view().curve.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        !app.session.job(id).unwrap().view().curve.is_empty(),
        "the curve gained its first point"
    );
    // p holds the job where it is; u lets it go on.
    press(&mut app, KeyCode::Char('p'));
    assert_eq!(app.session.job(id).unwrap().view().status, JobStatus::Paused);
    // The episode under way may end; then the job falls quiet (a second with no progress,
    // however long that episode took on a busy machine) short of its last episode.
    let progress = |app: &App| app.session.job(id).unwrap().view().progress;
    let (mut held, mut quiet) = (progress(&app), Instant::now());
    tick_until(&mut app, 30, |a| {
        if progress(a) != held {
            (held, quiet) = (progress(a), Instant::now());
        }
        quiet.elapsed() >= Duration::from_secs(1)
    });
    assert!(
        quiet.elapsed() >= Duration::from_secs(1),
        "the paused job never fell quiet"
    );
    assert!(
        !app.session.job(id).unwrap().is_over(),
        "a paused job went on to its end"
    );
    press(&mut app, KeyCode::F(1));
    assert!(screen_text(&app, 80, 24).contains("paused"));
    press(&mut app, KeyCode::F(4));
    press(&mut app, KeyCode::Char('u'));
    assert_eq!(app.session.job(id).unwrap().view().status, JobStatus::Running);
    assert_eq!(app.session.jobs().len(), 1, "u resumed the paused job, no new one");
    press(&mut app, KeyCode::Char('x'));
    let t = Instant::now();
    while !app.session.job(id).unwrap().is_over() && t.elapsed() < Duration::from_secs(60) {
        app.tick();
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = app.session.job(id).unwrap().view().status.clone();
    assert!(
        matches!(status, JobStatus::Cancelled | JobStatus::Finished),
        "{status:?}: {:?}",
        app.session.job(id).unwrap().view().log
    );
    // What was recorded before the stop is kept, under its name.
    let recordings: Vec<_> = ws
        .path()
        .join("recordings")
        .read_dir()
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(recordings.len(), 1, "{recordings:?}");
    assert!(recordings[0].extension().is_some_and(|e| e == "rrd"), "{recordings:?}");
    assert!(std::fs::metadata(&recordings[0]).unwrap().len() > 1000);
    // The dashboard shows it.
    press(&mut app, KeyCode::F(1));
    let text = screen_text(&app, 80, 24);
    assert!(
        text.contains("jobs (1)") && text.contains("train kis-gmm button"),
        "{text}"
    );
}

#[test]
fn a_robot_recoverys_answer_redraws_the_screen_and_a_vanished_one_is_not_left_under_way() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    app.screen = Screen::Robot;
    let (tx, rx) = std::sync::mpsc::channel();
    app.robot_recovery = Some(rx);
    assert!(!app.tick(), "nothing to show yet");
    // The recovery's connection is the robot's until it answers: no job starts meanwhile.
    press(&mut app, KeyCode::Char('g'));
    assert!(app.robot_job.is_none());
    assert!(
        app.notices
            .back()
            .is_some_and(|(error, m)| *error && m.contains("a recovery is under way")),
        "{:?}",
        app.notices.back()
    );
    tx.send(Ok("robot recovered: mode Reflex before, Idle now".to_string()))
        .unwrap();
    assert!(app.tick(), "the answer changes the screen");
    assert!(app.robot_recovery.is_none());
    assert!(screen_text(&app, 80, 24).contains("robot recovered: mode Reflex before, Idle now"));
    // An answer of several lines is one line on the status bar.
    let (tx, rx) = std::sync::mpsc::channel();
    app.robot_recovery = Some(rx);
    tx.send(Err(
        "recovering the robot of sim.toml: connecting:\nlibfranka: no realtime kernel".to_string(),
    ))
    .unwrap();
    assert!(app.tick());
    assert_eq!(
        app.notices.back().map(|(_, m)| m.as_str()),
        Some("recovering the robot of sim.toml: connecting: libfranka: no realtime kernel")
    );
    // A recovery whose thread ended without answering.
    let (tx, rx) = std::sync::mpsc::channel::<Result<String, String>>();
    app.robot_recovery = Some(rx);
    drop(tx);
    assert!(app.tick());
    assert!(app.robot_recovery.is_none());
    assert!(
        app.notices
            .back()
            .is_some_and(|(error, m)| *error && m.contains("without an answer"))
    );
}

#[test]
fn a_line_written_to_stderr_is_shown_on_the_status_line_and_counted() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    app.stderr_line("  ");
    assert_eq!(app.stderr_lines, 0, "blank lines are not news");
    app.stderr_line("libfranka: Running kernel does not have realtime capabilities.");
    assert_eq!(app.stderr_lines, 1);
    let text = screen_text(&app, 80, 24);
    assert!(text.contains("stderr: libfranka: Running kernel does not"), "{text}");
    // The error a failed connection returned, then the same text printed on its way: the
    // error stays on the status line.
    app.note(
        true,
        "recovering the robot of panda.toml: connecting: libfranka: no realtime kernel",
    );
    app.stderr_line("libfranka: no realtime kernel");
    assert_eq!(app.stderr_lines, 2);
    assert_eq!(
        app.notices.back(),
        Some(&(
            true,
            "recovering the robot of panda.toml: connecting: libfranka: no realtime kernel".to_string()
        ))
    );
}

/// Choosing `spawn` (ctrl-r) starts the viewer on a thread of its own: the key returns at
/// once, the screen goes on being drawn while the viewer comes up, and the status line says
/// where it listens when it does. Before, the viewer was started when a job started, and the
/// screen stood still until it listened.
#[test]
fn choosing_spawn_starts_the_viewer_while_the_screen_goes_on() {
    let ws = tempfile::tempdir().unwrap();
    let mut app = App::new(ws.path(), &project()).unwrap();
    // A stand-in for `rerun` that takes a second to listen, as the real viewer does.
    let script = ws.path().join("slow-rerun");
    std::fs::write(
        &script,
        "#!/usr/bin/env python3\n\
         import socket, sys, time\n\
         port = int([a for a in sys.argv if a.startswith('--port=')][0].split('=')[1])\n\
         print('stand-in starting', file=sys.stderr, flush=True)\n\
         time.sleep(1.0)\n\
         s = socket.socket(); s.bind(('127.0.0.1', port)); s.listen()\n\
         time.sleep(5)\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    app.viewer_launcher = kisgmm_session::ViewerLauncher {
        program: script.into(),
        port,
        bind_timeout: Duration::from_secs(20),
    };
    let ctrl_r = KeyEvent::new(KeyCode::Char('r'), KeyModifiers::CONTROL);
    app.key(ctrl_r);
    let t = Instant::now();
    app.key(ctrl_r);
    assert!(
        t.elapsed() < Duration::from_millis(500),
        "the key waited {:?}",
        t.elapsed()
    );
    assert!(screen_text(&app, 80, 24).contains("rerun spawn"));
    let last = |app: &App| app.notices.back().map(|(_, m)| m.clone()).unwrap_or_default();
    assert!(last(&app).contains("starting now"), "{}", last(&app));
    // Round the choices once more while it comes up: the start under way is kept, not raced
    // by a second viewer for the port.
    for _ in 0..4 {
        app.key(ctrl_r);
    }
    assert!(screen_text(&app, 80, 24).contains("rerun spawn"));
    let addr = format!("rerun+http://127.0.0.1:{port}/proxy");
    let mut frames = 0;
    while !last(&app).contains("listening") {
        assert!(t.elapsed() < Duration::from_secs(20), "no answer: {}", last(&app));
        app.tick();
        screen_text(&app, 80, 24);
        frames += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(last(&app), format!("rerun viewer listening at {addr}"));
    assert!(
        frames > 10,
        "the screen was drawn {frames} times while the viewer came up"
    );
    assert!(screen_text(&app, 80, 24).contains("listening"));
    // Said once, not at every tick; one viewer was started.
    app.tick();
    assert_eq!(app.notices.iter().filter(|(_, m)| m.contains("listening")).count(), 1);
    assert!(app.notices.iter().all(|(error, _)| !error), "{:?}", app.notices);
    let log = std::fs::read_to_string(ws.path().join("logs/rerun-viewer.log")).unwrap();
    assert_eq!(log.matches("stand-in starting").count(), 1, "{log}");
}
