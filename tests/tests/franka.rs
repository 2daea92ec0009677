//! The real-robot env against a simulated Franka (franka-sim's FCI server on loopback,
//! started and stopped by each test): a GMM skill reaches its reference point on it, the
//! safety layer keeps bad commands from the link, a lost link stops the episode at once and
//! keeps it, a stale command brings the hand to a smooth stop, keyboard teleop (through the
//! session and through the terminal workbench's keys) drives the hand and records demos.
use std::time::{Duration, Instant};

use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{
    Action, EmConfig, Env, GripperCommand, LinearDemoConfig, RefPointSource, ResetOptions, Skill, SkillFitConfig,
    SkillPolicy, linear_system_demos,
};
use kisgmm_robots::franka::{
    Connection, EpisodeOutcome, FrankaEnv, ReachDetector, Realtime, ReflexConfig, RobotConfig, SafetyConfig,
    StartConfig, run_logged_episode,
};
use kisgmm_session::{
    DemoInput, JobEvent, JobOutcome, JobSpec, Operator, OperatorKey, RobotEvaluateSpec, RobotEvent, RobotRecordSpec,
    RobotSuccess, Session,
};
use kisgmm_tests::FrankaSim;

mod rrd;

/// One simulated robot at a time: each server steps MuJoCo at 1 kHz in Python, and two
/// side by side on two cores miss their deadlines.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A config around where the simulated arm stands when it starts: the workspace a box of
/// +-0.2 m (x, y) and +-0.15 m (z) about it.
fn config(sim: &FrankaSim, start_m: [f64; 3]) -> RobotConfig {
    RobotConfig {
        robot: Connection {
            address: sim.address(),
            realtime: Realtime::Ignore,
            control_hz: 30.0,
            max_steps: 150,
            gripper: false,
        },
        safety: SafetyConfig {
            workspace_min_m: [start_m[0] - 0.2, start_m[1] - 0.2, start_m[2] - 0.15],
            workspace_max_m: [start_m[0] + 0.2, start_m[1] + 0.2, start_m[2] + 0.15],
            max_speed_m_s: 0.25,
            max_accel_m_s2: 1.0,
            max_jerk_m_s3: 20.0,
            stale_command_ms: 100,
            // The simulated server (Python, stepping MuJoCo at 1 kHz) stalls for up to about
            // 100 ms on a busy two-core machine; a real robot's FCI is held to 100.
            lost_link_ms: 150,
            max_contact_force_n: 25.0,
            reflex: ReflexConfig {
                lower_torque_nm: [20.0; 7],
                upper_torque_nm: [40.0; 7],
                lower_force_n: [20.0; 6],
                upper_force_n: [40.0; 6],
            },
        },
        start: StartConfig {
            pos_in_world_m: start_m,
            tolerance_m: 0.003,
            approach_speed_m_s: 0.15,
        },
    }
}

/// Where the simulated hand is before anything moves (a first connection, closed again).
fn home(sim: &FrankaSim) -> [f64; 3] {
    let probe = config(sim, [0.3, 0.0, 0.5]);
    // Any box holds the probe: it only reads the state.
    let mut cfg = probe.clone();
    cfg.safety.workspace_min_m = [-1.0; 3];
    cfg.safety.workspace_max_m = [1.0; 3];
    let env = FrankaEnv::connect(cfg, Box::new(no_detector())).unwrap();
    let p = env.state().unwrap().pos_m;
    drop(env);
    // The server takes one client at a time; it resets once the first has gone.
    std::thread::sleep(Duration::from_millis(500));
    p
}

/// A detector that never calls an episode a success (the tests end episodes themselves).
fn no_detector() -> ReachDetector {
    ReachDetector {
        target_m: [0.0; 3],
        tolerance_m: 0.0,
    }
}

/// Connected to the robot `cfg` names and reset, without noise, to its start.
fn at_start(cfg: RobotConfig) -> FrankaEnv {
    let mut env = FrankaEnv::connect(cfg, Box::new(no_detector())).unwrap();
    let exact = ResetOptions {
        start_noise_m: 0.0,
        ..ResetOptions::default()
    };
    env.reset(0, &exact).unwrap();
    env
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

#[test]
fn a_gmm_skill_drives_the_simulated_robot_to_its_reference_point_20_episodes_in_a_row() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    // Synthetic demos that start where the robot starts: x* is the start minus their offset.
    let (skill, x_star) = reach_skill(start);
    let skill = skill.with_ref_point_in_world(Vector3::from(x_star));
    let mut cfg = config(&sim, start);
    // x* sits 0.15 m below the start: the box must hold it.
    cfg.safety.workspace_min_m[2] = x_star[2] - 0.05;
    let mut env = FrankaEnv::connect(
        cfg,
        Box::new(ReachDetector {
            target_m: x_star,
            tolerance_m: 0.01,
        }),
    )
    .unwrap();
    let mut policy = SkillPolicy::new(skill, RefPointSource::Demo, GripperCommand::Open);
    policy.max_speed_m_s = 0.2;
    let dir = tempfile::tempdir().unwrap();
    let opts = ResetOptions {
        start_noise_m: 0.01,
        ..ResetOptions::default()
    };
    let mut reached = Vec::new();
    for episode in 0..20 {
        let path = dir.path().join(format!("ep-{episode:04}.json"));
        let log = run_logged_episode(&mut env, &mut policy, episode, episode as u64, &opts, &path, &|| {}).unwrap();
        let Some(last) = log.steps.last().map(|s| s.ee_pos_in_world) else {
            panic!("episode {episode}: {:?}", log.outcome);
        };
        let d = norm([last[0] - x_star[0], last[1] - x_star[1], last[2] - x_star[2]]);
        assert_eq!(
            log.outcome,
            EpisodeOutcome::Success,
            "episode {episode}: ended {d:.4} m from x* {x_star:?} after {} steps: {:?}",
            log.steps.len(),
            log.steps
                .iter()
                .step_by(10)
                .map(|s| s.ee_pos_in_world)
                .collect::<Vec<_>>()
        );
        assert!(d <= 0.01, "episode {episode}: {d:.4} m");
        assert!(path.exists());
        reached.push((log.steps.len(), d));
    }
    let steps: Vec<usize> = reached.iter().map(|r| r.0).collect();
    let worst_m = reached.iter().map(|r| r.1).fold(0.0, f64::max);
    eprintln!("20 episodes reached x*: steps {steps:?}, the farthest end {worst_m:.4} m from x*");
    let peaks = env.peaks();
    println!("{peaks:?}");
    assert!(
        peaks.speed_m_s <= 0.25 + 1e-9 && peaks.accel_m_s2 <= 1.0 + 1e-9,
        "{peaks:?}"
    );
    assert!(peaks.outside_m < 0.02, "{peaks:?}");
}

#[test]
fn robot_check_reports_the_state_and_limits_and_moves_nothing() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("robot.toml");
    let cfg = config(&sim, start);
    cfg.save(&file).unwrap();
    let report = kisgmm_session::check_robot(&file).unwrap();
    // What it read is where the arm stands, and the limits are the file's.
    assert!(
        norm(sub(report.state.pos_m, start)) < 0.005,
        "{:?} vs {start:?}",
        report.state.pos_m
    );
    assert_eq!(report.config, cfg);
    assert!(report.state.q_rad.iter().all(|q| q.is_finite()));
    // The check commanded no motion (the server resets its arm for each client, so the
    // loop's own record is what tells).
    assert_eq!(report.state.commanded_v_m_s, [0.0; 3], "the check commanded a motion");
    assert!(
        report.state.dq_rad_s.iter().all(|v| v.abs() < 0.05),
        "the arm moved during the check: {:?}",
        report.state.dq_rad_s
    );
    // A config naming no server says where it looked.
    let mut nowhere = cfg.clone();
    nowhere.robot.address = "127.0.0.1:1".into();
    nowhere.save(&file).unwrap();
    let e = kisgmm_session::check_robot(&file).unwrap_err().to_string();
    assert!(e.contains("127.0.0.1:1"), "{e}");
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[test]
fn nan_out_of_workspace_and_over_speed_commands_never_reach_the_robot() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let cfg = config(&sim, start);
    let (lo, hi) = (cfg.safety.workspace_min_m, cfg.safety.workspace_max_m);
    let mut env = at_start(cfg);
    for bad in [
        [f64::NAN, 0.0, 0.0],
        [0.0, f64::INFINITY, 0.0],
        [0.3, 0.0, 0.0],
        [0.0, 0.0, -1.0],
    ] {
        let e = env.step(&Action::velocity(bad)).unwrap_err();
        assert!(e.to_string().contains("refused"), "{bad:?}: {e}");
    }
    // Pushing up at a legal speed: the steps go until the top of the box, then are refused.
    let mut refused = 0;
    for _ in 0..120 {
        if let Err(e) = env.step(&Action::velocity([0.0, 0.0, 0.2])) {
            assert!(e.to_string().contains("workspace"), "{e}");
            refused += 1;
        }
    }
    assert!(refused > 0, "the top of the box was reached");
    // A second at rest, then the loop's own record of every 1 kHz tick: the commanded speed
    // never passed the limit, and the hand stayed in the box.
    std::thread::sleep(Duration::from_secs(1));
    let p = env.state().unwrap().pos_m;
    let peaks = env.peaks();
    println!("top of the box {:.4} m, hand at {p:?}; {peaks:?}", hi[2]);
    assert!(peaks.speed_m_s <= 0.25 + 1e-9, "{peaks:?}");
    // The simulated arm's own tracking error (it lags, sags and overshoots its command by a
    // centimetre or so) is all the hand goes beyond the box.
    assert!(peaks.outside_m < 0.02, "{peaks:?}");
    for i in 0..3 {
        assert!(p[i] >= lo[i] - 0.02 && p[i] <= hi[i] + 0.02, "{p:?} outside the box");
    }
}

#[test]
fn a_killed_server_stops_the_episode_within_200_ms_and_the_episode_is_saved_as_aborted() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let mut env = at_start(config(&sim, start));
    // A policy that circles slowly; the server dies after 20 steps.
    struct Circle(usize);
    impl kisgmm_core::Policy for Circle {
        fn reset(&mut self, _: &kisgmm_core::Observation) -> kisgmm_core::Result<()> {
            self.0 = 0;
            Ok(())
        }
        fn act(&mut self, _: &kisgmm_core::Observation) -> kisgmm_core::Result<Action> {
            self.0 += 1;
            let a = self.0 as f64 * 0.1;
            Ok(Action::velocity([0.05 * a.cos(), 0.05 * a.sin(), 0.0]))
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep-0000.json");
    let killed_at = std::sync::Arc::new(std::sync::Mutex::new(None::<Instant>));
    let k2 = killed_at.clone();
    let pid = sim.pid();
    let killer = std::thread::spawn(move || {
        // The reset in the episode takes a moment; then 20 steps at 30 Hz.
        std::thread::sleep(Duration::from_millis(1500));
        *k2.lock().unwrap() = Some(Instant::now());
        kill(pid);
    });
    let log = run_logged_episode(
        &mut env,
        &mut Circle(0),
        0,
        0,
        &ResetOptions {
            start_noise_m: 0.0,
            ..ResetOptions::default()
        },
        &path,
        &|| {},
    )
    .unwrap();
    let stopped = Instant::now();
    killer.join().unwrap();
    let killed = killed_at.lock().unwrap().expect("the server was killed");
    let after = stopped.duration_since(killed);
    println!("the episode stopped {} ms after the kill", after.as_millis());
    assert!(
        after < Duration::from_millis(200),
        "the episode stopped {} ms after the kill",
        after.as_millis()
    );
    let EpisodeOutcome::Aborted(why) = &log.outcome else {
        panic!("{:?}", log.outcome);
    };
    assert!(why.contains("link"), "{why}");
    // On disk as it was when the link went: nothing lost.
    let saved = kisgmm_robots::franka::EpisodeLog::load(&path).unwrap();
    assert_eq!(saved, log);
    assert!(saved.steps.len() >= 10, "{} steps kept", saved.steps.len());
}

fn kill(pid: u32) {
    let ok = std::process::Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
}

#[test]
fn a_stale_command_brings_the_hand_to_a_smooth_stop() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let cfg = config(&sim, start);
    let a_max = cfg.safety.max_accel_m_s2;
    let mut env = at_start(cfg);
    // Up to speed along x (a stall of the simulated server longer than the stale time stops
    // the run-up, which then starts again), then silence.
    let mut steps = 0;
    let moving = loop {
        env.step(&Action::velocity([0.15, 0.0, 0.0])).unwrap();
        steps += 1;
        let s = env.state().unwrap();
        if norm(s.commanded_v_m_s) > 0.14 || steps == 60 {
            break s;
        }
    };
    assert!(norm(moving.commanded_v_m_s) > 0.14, "{:?}", moving.commanded_v_m_s);
    let t = Instant::now();
    let mut samples = Vec::new();
    while t.elapsed() < Duration::from_millis(800) {
        let s = env.state().unwrap();
        samples.push((t.elapsed(), norm(s.commanded_v_m_s), norm(s.commanded_a_m_s2), s.pos_m));
        std::thread::sleep(Duration::from_millis(2));
    }
    let (_, v_end, _, p_end) = *samples.last().unwrap();
    assert!(v_end < 1e-3, "the hand still moves at {v_end} m/s");
    // Still moving for the first 100 ms (the stale time), stopped well before 0.8 s, never
    // decelerating harder than the limit.
    assert!(
        samples
            .iter()
            .any(|(t, v, _, _)| *t < Duration::from_millis(90) && *v > 0.1)
    );
    let peak = samples.iter().map(|(_, _, a, _)| *a).fold(0.0, f64::max);
    assert!(peak <= a_max + 1e-9, "peak deceleration {peak} m/s^2");
    // What the simulated arm did meanwhile (it follows its command with a lag of a centimetre
    // or two and wobbles about it; a real Panda tracks to about a millimetre).
    std::thread::sleep(Duration::from_millis(800));
    let p_now = env.state().unwrap().pos_m;
    println!(
        "stopped at commanded speed {v_end:.2e} m/s, peak deceleration {peak:.3} m/s^2; the arm {:.4} m from where it was at the stop",
        norm([p_now[0] - p_end[0], p_now[1] - p_end[1], p_now[2] - p_end[2]])
    );
}

/// A reach skill fitted to synthetic demos that start where the robot starts, and its x*.
fn reach_skill(start: [f64; 3]) -> (Skill, [f64; 3]) {
    let demo_cfg = LinearDemoConfig::default();
    let x_star = [
        start[0] - demo_cfg.start_offset[0],
        start[1] - demo_cfg.start_offset[1],
        start[2] - demo_cfg.start_offset[2],
    ];
    let demos = linear_system_demos(&LinearDemoConfig {
        ref_point_in_world: x_star,
        ..demo_cfg.clone()
    });
    let (skill, _) = Skill::fit(
        "reach",
        &demos,
        demo_cfg.control_hz,
        &SkillFitConfig {
            components: kisgmm_core::Components::Fixed(3),
            em: EmConfig::default(),
        },
    )
    .unwrap();
    (skill, x_star)
}

/// Events of a robot job until `until` says stop (or it is over), each handed to `on`.
fn drive(job: &mut kisgmm_session::JobHandle, on: &mut dyn FnMut(&JobEvent)) {
    let t = Instant::now();
    while !job.is_over() {
        assert!(t.elapsed() < Duration::from_secs(180), "the robot job never ended");
        if let Some(e) = job.next_event(Duration::from_millis(20)) {
            if let JobEvent::Failed(why) = &e {
                panic!("the job failed: {why}");
            }
            on(&e);
        }
    }
}

/// What a finished recording job reports.
fn recorded(job: kisgmm_session::JobHandle) -> kisgmm_core::RecordSummary {
    let JobOutcome::Recorded { summary, .. } = job.wait().unwrap() else {
        panic!("not a recording");
    };
    summary
}

/// A demo sampled at the control rate moves under 1 cm from one sample to the next.
fn assert_no_jumps(demo: &kisgmm_core::Demo) {
    for w in demo.ee_pos_in_world.windows(2) {
        assert!(
            norm([w[1][0] - w[0][0], w[1][1] - w[0][1], w[1][2] - w[0][2]]) < 0.01,
            "{w:?}"
        );
    }
}

#[test]
fn hand_guided_demos_go_into_the_dataset_at_the_control_rate_anchored_where_the_hand_touched() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let dir = tempfile::tempdir().unwrap();
    let config_file = dir.path().join("robot.toml");
    config(&sim, start).save(&config_file).unwrap();
    let out = dir.path().join("datasets/guided");
    let operator = Operator::default();
    let mut job = Session::simulated()
        .start_detached(JobSpec::RobotRecord(RobotRecordSpec {
            config: config_file,
            skill: "reach".into(),
            count: 2,
            out: out.clone(),
            ref_point_in_world: None,
            input: DemoInput::Guiding,
            operator: operator.clone(),
        }))
        .unwrap();
    // The operator: touch, a demo of a second, one dropped, one of half a second.
    let script = [
        (OperatorKey::Touch, 300),
        (OperatorKey::Begin, 1000),
        (OperatorKey::End, 200),
        (OperatorKey::Begin, 300),
        (OperatorKey::Redo, 200),
        (OperatorKey::Begin, 500),
        (OperatorKey::End, 0),
    ];
    let keys = {
        let operator = operator.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(1500));
            for (key, then_ms) in script {
                operator.press(key);
                std::thread::sleep(Duration::from_millis(then_ms));
            }
        })
    };
    let mut touched = None;
    let mut saved = Vec::new();
    drive(&mut job, &mut |e| match e {
        JobEvent::Robot(RobotEvent::Touched { pos_m }) => touched = Some(*pos_m),
        JobEvent::Robot(RobotEvent::DemoSaved { steps, .. }) => saved.push(*steps),
        _ => {}
    });
    keys.join().unwrap();
    let summary = recorded(job);
    assert_eq!((summary.recorded, summary.failures), (2, 1), "{summary:?}");
    // 30 Hz: about 30 steps in the second, about 15 in the half second.
    assert!(
        (25..=36).contains(&saved[0]) && (12..=20).contains(&saved[1]),
        "{saved:?}"
    );
    let touched = touched.expect("the touch was reported");
    let data = kisgmm_core::DemoDataset::load(&out).unwrap();
    assert_eq!(data.demos.len(), 2);
    let summary = kisgmm_core::DemoDataset::summary(&out).unwrap().unwrap();
    assert_eq!(summary.marked_ref_point.unwrap().pos_in_world, touched);
    assert_eq!(summary.info.control_hz, 30.0);
    for demo in &data.demos {
        assert_eq!(demo.ref_point_in_world, touched);
        assert_eq!(demo.joint_pos_rad.len(), 7 * demo.len());
        // Nobody guides the simulated arm: it stays about where it was (in guiding mode it
        // sags and sways by a few centimetres), sampled without jumps.
        for p in &demo.ee_pos_in_world {
            assert!(
                norm([p[0] - start[0], p[1] - start[1], p[2] - start[2]]) < 0.1,
                "{p:?} vs {start:?}"
            );
        }
        assert_no_jumps(demo);
        let dt = demo.t_secs[1] - demo.t_secs[0];
        assert!((dt - 1.0 / 30.0).abs() < 1e-9);
    }
}

#[test]
fn a_skill_is_evaluated_on_the_robot_through_the_session_and_the_operator_judges_each_episode() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let (skill, x_star) = reach_skill(start);
    let dir = tempfile::tempdir().unwrap();
    let skill_file = dir.path().join("reach.json");
    skill.save(&skill_file).unwrap();
    let mut cfg = config(&sim, start);
    cfg.safety.workspace_min_m[2] = x_star[2] - 0.05;
    let config_file = dir.path().join("robot.toml");
    cfg.save(&config_file).unwrap();
    let operator = Operator::default();
    let mut job = Session::simulated()
        .start_detached(JobSpec::RobotEvaluate(RobotEvaluateSpec {
            config: config_file,
            skill_file,
            ref_point_in_world: x_star,
            episodes: 2,
            seed: 7,
            start_noise_m: 0.005,
            success: RobotSuccess::Operator,
            out: dir.path().join("eval"),
            operator: operator.clone(),
        }))
        .unwrap();
    // Each prompt is an episode starting: the verdicts redo, success, failure, a second in.
    let verdicts = std::sync::Mutex::new(vec![OperatorKey::Failure, OperatorKey::Success, OperatorKey::Redo]);
    let mut outcomes = Vec::new();
    std::thread::scope(|scope| {
        drive(&mut job, &mut |e| match e {
            JobEvent::Robot(RobotEvent::Prompt(_)) => {
                let key = verdicts.lock().unwrap().pop().expect("no more than three episodes");
                let operator = operator.clone();
                scope.spawn(move || {
                    std::thread::sleep(Duration::from_millis(2500));
                    operator.press(key);
                });
            }
            JobEvent::Robot(RobotEvent::Episode {
                episode, outcome, path, ..
            }) => {
                outcomes.push((
                    *episode,
                    outcome.clone(),
                    path.file_name().unwrap().to_string_lossy().to_string(),
                ));
            }
            _ => {}
        });
    });
    let JobOutcome::RobotEvaluated {
        successes,
        failures,
        redone,
        episodes_dir,
    } = job.wait().unwrap()
    else {
        panic!("not a robot evaluation");
    };
    assert_eq!((successes, failures, redone), (1, 1, 1), "{outcomes:?}");
    assert_eq!(
        outcomes,
        vec![
            (0, EpisodeOutcome::Redo, "ep-0000.json".to_string()),
            (0, EpisodeOutcome::Success, "ep-0000-try1.json".to_string()),
            (1, EpisodeOutcome::Failure, "ep-0001.json".to_string()),
        ]
    );
    for (_, outcome, file) in &outcomes {
        let log = kisgmm_robots::franka::EpisodeLog::load(&episodes_dir.join(file)).unwrap();
        assert_eq!(&log.outcome, outcome);
        // Judged 2.5 s in (75 steps at 30 Hz): well before the episode's 150 steps ran out.
        assert!(
            log.steps.len() > 60 && log.steps.len() < 90,
            "{file}: {} steps",
            log.steps.len()
        );
    }
}

#[test]
fn keyboard_teleop_jogs_the_hand_through_the_safety_layer_stops_at_the_wall_and_records_demos() {
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let dir = tempfile::tempdir().unwrap();
    let config_file = dir.path().join("robot.toml");
    let cfg = config(&sim, start);
    let wall_x = cfg.safety.workspace_max_m[0];
    cfg.save(&config_file).unwrap();
    let out = dir.path().join("datasets/teleop");
    let x_star = [start[0], start[1] - 0.1, start[2] - 0.05];
    let operator = Operator::default();
    let mut job = Session::simulated()
        .start_detached(JobSpec::RobotRecord(RobotRecordSpec {
            config: config_file,
            skill: "reach".into(),
            count: 2,
            out: out.clone(),
            ref_point_in_world: Some(x_star),
            input: DemoInput::Keyboard,
            operator: operator.clone(),
        }))
        .unwrap();
    // A held key as a terminal reports it: a press every 50 ms.
    let hold = |operator: &Operator, v_m_s: [f64; 3], ms: u64| {
        for _ in 0..ms / 50 {
            operator.jog(v_m_s);
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let keys = {
        let operator = operator.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(1500));
            // Toward the +x wall 0.2 m away at 0.2 m/s for 2.5 s: it stops there, no error.
            hold(&operator, [0.2, 0.0, 0.0], 2500);
            std::thread::sleep(Duration::from_millis(500));
            // A demo: 0.6 s of -y at 0.1 m/s, then at rest.
            operator.press(OperatorKey::Begin);
            hold(&operator, [0.0, -0.1, 0.0], 600);
            std::thread::sleep(Duration::from_millis(300));
            operator.press(OperatorKey::End);
            // One dropped, one of half a second at rest.
            operator.press(OperatorKey::Begin);
            std::thread::sleep(Duration::from_millis(300));
            operator.press(OperatorKey::Redo);
            std::thread::sleep(Duration::from_millis(200));
            operator.press(OperatorKey::Begin);
            std::thread::sleep(Duration::from_millis(500));
            operator.press(OperatorKey::End);
        })
    };
    let mut hand = Vec::new();
    let mut saved = Vec::new();
    drive(&mut job, &mut |e| match e {
        JobEvent::Robot(RobotEvent::Hand { pos_m, .. }) => hand.push(*pos_m),
        JobEvent::Robot(RobotEvent::DemoSaved { steps, .. }) => saved.push(*steps),
        _ => {}
    });
    keys.join().unwrap();
    let summary = recorded(job);
    assert_eq!((summary.recorded, summary.failures), (2, 1), "{summary:?}");
    // The jog reached the wall and stopped inside the box (the loop brakes within its
    // stopping distance of it).
    let max_x = hand.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
    eprintln!(
        "hand samples {}, farthest x {:.4} m (wall {wall_x:.4}); demos {saved:?}",
        hand.len(),
        max_x
    );
    assert!(
        max_x > wall_x - 0.06 && max_x <= wall_x + 0.003,
        "farthest x {max_x} vs the wall {wall_x}"
    );
    // About 0.9 s and 0.5 s at 30 Hz.
    assert!(
        (20..=36).contains(&saved[0]) && (10..=20).contains(&saved[1]),
        "{saved:?}"
    );
    let data = kisgmm_core::DemoDataset::load(&out).unwrap();
    assert_eq!(data.demos.len(), 2);
    let d = &data.demos[0];
    assert_eq!(d.ref_point_in_world, x_star);
    let (first, last) = (d.ee_pos_in_world[0], d.ee_pos_in_world[d.len() - 1]);
    let moved = [last[0] - first[0], last[1] - first[1], last[2] - first[2]];
    eprintln!("demo 0 moved {moved:?} m");
    // 0.6 s of presses and the last one's 0.2 s hold at 0.1 m/s, less the ramps: about 7.5 cm.
    assert!((-0.095..=-0.04).contains(&moved[1]), "{moved:?}");
    assert!(moved[0].abs() < 0.015 && moved[2].abs() < 0.015, "{moved:?}");
    for demo in &data.demos {
        assert_eq!(demo.joint_pos_rad.len(), 7 * demo.len());
        assert_no_jumps(demo);
    }
    // The second demo was recorded at rest.
    let d = &data.demos[1];
    let (first, last) = (d.ee_pos_in_world[0], d.ee_pos_in_world[d.len() - 1]);
    assert!(norm([last[0] - first[0], last[1] - first[1], last[2] - first[2]]) < 0.01);
}

/// The terminal workbench's Robot screen as an operator uses it over SSH: k starts keyboard
/// teleop, held arrow keys move the hand (the screen shows where it is), t touches the
/// reference point, b / e record a demo into the workspace's dataset, c ends the job.
#[test]
fn the_terminal_workbench_teleops_the_simulated_robot_by_keyboard_and_records_a_demo() {
    use kisgmm_tui::{App, Screen};
    use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let ws = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(ws.path().join("robots")).unwrap();
    config(&sim, start).save(&ws.path().join("robots/sim.toml")).unwrap();
    let project = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let mut app = App::new(ws.path(), &project).unwrap();
    app.screen = Screen::Robot;
    assert!(
        app.robot_configs[0].path.ends_with("robots/sim.toml"),
        "{:?}",
        app.robot_configs
    );
    let text = |app: &App| {
        let mut t = ratatui::Terminal::new(ratatui::backend::TestBackend::new(80, 24)).unwrap();
        t.draw(|f| kisgmm_tui::render(f, app)).unwrap();
        let buf = t.backend().buffer().clone();
        (0..24)
            .map(|y| (0..80).map(|x| buf[(x, y)].symbol().to_string()).collect::<String>())
            .collect::<Vec<_>>()
            .join("\n")
    };
    let key = |app: &mut App, code: KeyCode| app.key(KeyEvent::new(code, KeyModifiers::NONE));
    // Events for `ms`, with `code` pressed every 50 ms (a held key's repeats) if given.
    let run = |app: &mut App, code: Option<KeyCode>, ms: u64| {
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(ms) {
            if let Some(c) = code {
                app.key(KeyEvent::new(c, KeyModifiers::NONE));
            }
            app.tick();
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let hand = |app: &App| app.robot_view().and_then(|v| v.robot_hand).map(|(p, _)| p);
    key(&mut app, KeyCode::Char('k'));
    let t = Instant::now();
    while hand(&app).is_none() {
        assert!(t.elapsed() < Duration::from_secs(30), "no hand shown:\n{}", text(&app));
        run(&mut app, None, 100);
    }
    let before = hand(&app).unwrap();
    // One second of the right arrow at the default 0.1 m/s: about 10 cm in +x.
    run(&mut app, Some(KeyCode::Right), 1000);
    run(&mut app, None, 600);
    let after = hand(&app).unwrap();
    let screen = text(&app);
    eprintln!("{screen}");
    eprintln!(
        "right arrow for 1 s: {:.4} m in x, {:.4} in y",
        after[0] - before[0],
        after[1] - before[1]
    );
    assert!(
        (0.06..=0.13).contains(&(after[0] - before[0])),
        "{before:?} -> {after:?}"
    );
    assert!((after[1] - before[1]).abs() < 0.01 && (after[2] - before[2]).abs() < 0.01);
    assert!(
        screen.contains("hand (") && screen.contains("jog 0.100 m/s") && screen.contains("arrows x/y"),
        "{screen}"
    );
    // Touch here, then a demo: half a second of the down arrow (-y), then at rest.
    key(&mut app, KeyCode::Char('t'));
    run(&mut app, None, 300);
    key(&mut app, KeyCode::Char('b'));
    run(&mut app, Some(KeyCode::Down), 500);
    run(&mut app, None, 400);
    assert!(text(&app).contains("recording"), "{}", text(&app));
    key(&mut app, KeyCode::Char('e'));
    run(&mut app, None, 500);
    key(&mut app, KeyCode::Char('c'));
    let t = Instant::now();
    while !app.robot_view().is_some_and(|v| v.status.is_over()) {
        assert!(t.elapsed() < Duration::from_secs(30), "the job did not end");
        run(&mut app, None, 100);
    }
    let dir = ws.path().join(format!("datasets/{}", app.robot_dataset_name()));
    let data = kisgmm_core::DemoDataset::load(&dir).unwrap();
    assert_eq!(data.demos.len(), 1);
    let d = &data.demos[0];
    let touched = kisgmm_core::DemoDataset::summary(&dir)
        .unwrap()
        .unwrap()
        .marked_ref_point
        .unwrap();
    assert_eq!(d.ref_point_in_world, touched.pos_in_world);
    let (first, last) = (d.ee_pos_in_world[0], d.ee_pos_in_world[d.len() - 1]);
    eprintln!("demo: {} steps, moved {:.4} m in y", d.len(), last[1] - first[1]);
    assert!((-0.08..=-0.03).contains(&(last[1] - first[1])), "{first:?} -> {last:?}");
    // x recovers the robot (one standing ready: nothing to clear), the screen drawing on.
    std::thread::sleep(Duration::from_millis(500));
    key(&mut app, KeyCode::Char('x'));
    let t = Instant::now();
    while !text(&app).contains("robot recovered: mode Idle before, Idle now") {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "no recovery shown:\n{}",
            text(&app)
        );
        run(&mut app, None, 100);
    }
}

#[test]
fn sac_gmm_trains_on_the_robot_from_its_recorded_demos_grounded_at_the_marked_point_and_resumes_after_a_stop() {
    use kisgmm_core::{DatasetInfo, DatasetWriter, MarkedRefPoint, RobotJobConfig, RobotSuccess, RunDir};
    use kisgmm_session::TrainSpec;
    let _one = serial();
    let sim = FrankaSim::start();
    let start = home(&sim);
    let dir = tempfile::tempdir().unwrap();
    // A dataset as `robot record` leaves it: demos that end at x*, the point it marks.
    let demo_cfg = LinearDemoConfig::default();
    let x_star: [f64; 3] = std::array::from_fn(|i| start[i] - demo_cfg.start_offset[i]);
    let demos = linear_system_demos(&LinearDemoConfig {
        ref_point_in_world: x_star,
        ..demo_cfg.clone()
    });
    let dataset = dir.path().join("datasets/robot-drawer");
    let mut writer = DatasetWriter::open_or_create(
        &dataset,
        DatasetInfo {
            skill: "drawer".into(),
            scene: "robot".into(),
            control_hz: demo_cfg.control_hz,
            robot: "panda".into(),
            camera: None,
        },
    )
    .unwrap();
    for d in &demos {
        writer.append(d).unwrap();
    }
    writer
        .set_marked_ref_point(Some(MarkedRefPoint {
            pos_in_world: x_star,
            camera: "touch".into(),
            pixel: [0.0, 0.0],
        }))
        .unwrap();
    let mut robot_cfg = config(&sim, start);
    robot_cfg.safety.workspace_min_m[2] = x_star[2] - 0.05;
    let robot_file = dir.path().join("robot.toml");
    robot_cfg.save(&robot_file).unwrap();
    // The shipped robot config, made short: success by a reach, 4 episodes, evaluations of 2.
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/robot-drawer.toml");
    let mut cfg = kisgmm_core::JobConfig::load(&shipped).unwrap();
    cfg.robot = Some(RobotJobConfig {
        config: robot_file,
        demos: dataset,
        ref_point_in_world: None,
        success: RobotSuccess::Reach { tolerance_m: 0.01 },
    });
    cfg.demos.count = demos.len();
    cfg.demos.components = "3".into();
    cfg.train.episodes = 4;
    cfg.train.eval_every = 2;
    cfg.train.eval_trials = 2;
    cfg.train.sacgmm.warmup_decisions = 4;
    cfg.train.sacgmm.sac.batch_size = 8;
    let out = dir.path().join("runs/robot-drawer");
    // A run the session refuses before anything connects or is written: its error, once
    // the test has seen that no run folder was made.
    let refused_run = |cfg: kisgmm_core::JobConfig, folder: &str, why: &str| -> String {
        let out = dir.path().join("runs").join(folder);
        let e = Session::simulated()
            .start_detached(JobSpec::Train(TrainSpec {
                config: Some(cfg),
                out: out.clone(),
                stop_after: None,
                rerun: None,
                operator: None,
            }))
            .unwrap()
            .wait()
            .expect_err(why);
        assert!(!out.exists(), "{} was made", out.display());
        e.to_string()
    };
    // An operator-judged run from a front-end without operator keys.
    let mut judged = cfg.clone();
    judged.robot.as_mut().unwrap().success = RobotSuccess::Operator;
    let refused = refused_run(judged, "judged", "no operator keys");
    assert!(refused.contains("robot.success"), "{refused}");
    // One whose decisions would end each episode before the robot's 150 steps (the scenes'
    // 4 x 16), naming the key, the robot's file and the setting that fits.
    let mut short = cfg.clone();
    short.train.sacgmm.steps_per_decision = 16;
    let msg = refused_run(short, "short", "episodes cut short");
    for part in [
        "train.sacgmm.steps_per_decision",
        "after 64 steps",
        "max_steps = 150",
        "robot.toml",
        "steps_per_decision = 38",
    ] {
        assert!(msg.contains(part), "{part} not in: {msg}");
    }

    let train = |spec: TrainSpec| {
        let mut job = Session::simulated().start_detached(JobSpec::Train(spec)).unwrap();
        let mut connected = 0;
        drive(&mut job, &mut |e| {
            if let JobEvent::Robot(RobotEvent::Connected { .. }) = e {
                connected += 1;
            }
        });
        assert_eq!(connected, 1);
        let JobOutcome::Trained { episodes, best, .. } = job.wait().unwrap() else {
            panic!("not a training");
        };
        (episodes, best)
    };
    let t = Instant::now();
    // The first two episodes recorded for rerun, as a run in a scene is.
    let recording = dir.path().join("robot-run.rrd");
    let (episodes, _) = train(TrainSpec {
        config: Some(cfg.clone()),
        out: out.clone(),
        stop_after: Some(2),
        rerun: Some(kisgmm_session::RerunSpec::new(kisgmm_session::RerunSink::Save(
            recording.clone(),
        ))),
        operator: None,
    });
    assert_eq!(episodes, 2);
    {
        use kisgmm_session::rerun_paths as paths;
        let chunks = rrd::read_chunks(&recording);
        let entities = rrd::entities_holding(
            &chunks,
            &[
                paths::HAND,
                paths::TRAJECTORY,
                paths::SAC_DECISIONS,
                paths::EPISODE_SUCCESS,
            ],
        );
        // The point the dataset marks, as what it is: the robot has no ground truth.
        let marked = format!("{}/marked", paths::REF_POINT);
        assert!(entities.contains(&format!("/{marked}")), "{entities:?}");
        assert!(!entities.iter().any(|e| e.contains("ground_truth")), "{entities:?}");
        let pos = rerun::Points3D::descriptor_positions().component;
        let at = rrd::column::<3>(&chunks, &marked, paths::EPISODE, pos);
        assert!(!at.is_empty());
        for (_, p) in &at {
            for i in 0..3 {
                assert!((p[0][i] as f64 - x_star[i]).abs() < 1e-6, "{p:?} against {x_star:?}");
            }
        }
        // Both training episodes, step by step.
        assert_eq!(rrd::hand_episodes(&chunks), std::collections::BTreeSet::from([0, 1]));
    }
    let mut resumed = TrainSpec::resume(out.clone()).unwrap();
    resumed.stop_after = None;
    let (episodes, best) = train(resumed);
    assert_eq!(episodes, 4);
    let run = RunDir::new(&out);
    let curve = run.read_curve().unwrap();
    let points: Vec<(usize, f64)> = curve.iter().map(|p| (p.episode, p.success_rate)).collect();
    eprintln!(
        "robot training: curve {points:?}, best {best:?}, {:.0} s in all",
        t.elapsed().as_secs_f64()
    );
    assert_eq!(points.iter().map(|p| p.0).collect::<Vec<_>>(), vec![0, 2, 4]);
    // Grounded at the marked point, the unrefined skill reaches it from both starts.
    assert_eq!(points[0].1, 1.0, "{points:?}");
    // The run folder is a training run like a scene's: its config (with the robot), the
    // skill fitted to the robot's demos, grounded where the dataset marks x*.
    let saved = kisgmm_core::JobConfig::load(&run.config_path()).unwrap();
    assert_eq!(saved, cfg);
    let skill = Skill::load(&run.skill_path()).unwrap();
    assert_eq!(skill.gmm().n_components(), 3);
    assert!(run.checkpoint(&kisgmm_core::CheckpointRef::Best).unwrap().exists());
}

#[test]
fn the_franka_hand_closes_and_opens_on_command_and_its_width_goes_into_the_observations() {
    let _one = serial();
    // The hand's server listens on the protocol's fixed port: the serial lock keeps it to
    // one at a time.
    let sim = FrankaSim::start_with(true, &[]);
    let start = home(&sim);
    let mut cfg = config(&sim, start);
    cfg.robot.gripper = true;
    let mut env = at_start(cfg);
    // A reset opens the hand.
    assert!((env.gripper_width_m() - 0.08).abs() < 1e-3, "{}", env.gripper_width_m());
    let grip = |g: GripperCommand| Action {
        gripper: g,
        ..Action::velocity([0.0; 3])
    };
    let until = |env: &mut FrankaEnv, g: GripperCommand, done: &dyn Fn(f64) -> bool| -> usize {
        for step in 1..=30 {
            let r = env.step(&grip(g)).unwrap();
            if done(r.observation.gripper_width_m) {
                return step;
            }
        }
        panic!("the hand's width is {} after 30 steps of {g:?}", env.gripper_width_m());
    };
    let closed = until(&mut env, GripperCommand::Close, &|w| w < 0.002);
    let opened = until(&mut env, GripperCommand::Open, &|w| w > 0.078);
    println!("closed within {closed} steps, open again within {opened}");
    // Teleop drives it the same way, and `robot check` reports its width.
    for _ in 0..10 {
        env.teleop_tick([0.0; 3], GripperCommand::Close).unwrap();
    }
    assert!(env.gripper_width_m() < 0.002, "{}", env.gripper_width_m());
    assert_eq!(env.report().unwrap().gripper_width_m, Some(env.gripper_width_m()));
}

#[test]
fn a_reflex_stops_the_episode_with_its_reason_and_nothing_moves_until_the_operator_recovers() {
    let _one = serial();
    // franka-sim's limit checker makes a broken limit a reflex, as the robot does.
    let sim = FrankaSim::start_with(false, &["--enforce-motion-limits"]);
    let start = home(&sim);
    let mut cfg = config(&sim, start);
    // A box the arm cannot reach the walls of, so that only the robot's own limits stop a
    // hand driven straight down (its joints speed up as the arm folds).
    cfg.safety.workspace_min_m = [-2.0; 3];
    cfg.safety.workspace_max_m = [2.0; 3];
    cfg.robot.max_steps = 400;
    let mut env = at_start(cfg.clone());
    struct Down;
    impl kisgmm_core::Policy for Down {
        fn reset(&mut self, _: &kisgmm_core::Observation) -> kisgmm_core::Result<()> {
            Ok(())
        }
        fn act(&mut self, _: &kisgmm_core::Observation) -> kisgmm_core::Result<Action> {
            Ok(Action::velocity([0.0, 0.0, -0.25]))
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep-0000.json");
    let exact = ResetOptions {
        start_noise_m: 0.0,
        ..ResetOptions::default()
    };
    let log = run_logged_episode(&mut env, &mut Down, 0, 0, &exact, &path, &|| {}).unwrap();
    let EpisodeOutcome::Aborted(why) = &log.outcome else {
        panic!("{:?}", log.outcome);
    };
    assert!(why.contains("reflex"), "{why}");
    println!("aborted after {} steps: {why}", log.steps.len());
    let saved = kisgmm_robots::franka::EpisodeLog::load(&path).unwrap();
    assert_eq!(saved, log);
    assert!(saved.steps.len() >= 30, "{} steps kept", saved.steps.len());
    // Nothing recovers by itself: a second later steps and resets are still refused with the
    // reason, and the hand stands where the reflex left it.
    let stopped_at = saved.steps.last().unwrap().ee_pos_in_world;
    std::thread::sleep(Duration::from_secs(1));
    let e = env.step(&Action::velocity([0.0, 0.0, 0.05])).unwrap_err().to_string();
    assert!(e.contains("reflex"), "{e}");
    let e = env.reset(0, &exact).unwrap_err().to_string();
    assert!(e.contains("reflex"), "{e}");
    // The operator's recovery; then the arm goes back to its start and takes commands.
    env.recover().unwrap();
    let held = env.state().unwrap().pos_m;
    assert!(
        norm(sub(held, stopped_at)) < 0.05,
        "the hand moved from {stopped_at:?} to {held:?}"
    );
    let obs = env.reset(0, &exact).unwrap();
    assert!(
        norm(sub(obs.ee_pos_in_world, start)) < 0.01,
        "{:?}",
        obs.ee_pos_in_world
    );
    env.step(&Action::velocity([0.0, 0.0, 0.05])).unwrap();
    drop(env);
    // `kisgmm robot recover` on a robot that stands ready does nothing but report it.
    std::thread::sleep(Duration::from_millis(500));
    let r = kisgmm_robots::franka::recover(&cfg).unwrap();
    assert_eq!((r.mode_before.as_str(), r.mode_after.as_str()), ("Idle", "Idle"));
}

#[test]
fn a_push_over_the_contact_limit_brakes_the_hand_stops_the_episode_and_waits_for_the_operator() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let push = dir.path().join("push_n");
    let sim = FrankaSim::start_pushed(&push);
    let start = home(&sim);
    let cfg = config(&sim, start);
    let (a_max, limit_n) = (cfg.safety.max_accel_m_s2, cfg.safety.max_contact_force_n);
    let mut env = at_start(cfg);
    // Under the limit nothing happens.
    std::fs::write(&push, format!("{}", limit_n - 5.0)).unwrap();
    let forward = Action::velocity([0.15, 0.0, 0.0]);
    let mut steps = 0;
    while norm(env.state().unwrap().commanded_v_m_s) < 0.14 {
        env.step(&forward).unwrap();
        steps += 1;
        assert!(steps < 60, "never up to speed");
    }
    assert!(env.state().unwrap().ext_force_n > limit_n - 6.0);
    // A push over it: the step after it is refused with the reason, the hand braked within
    // the acceleration limit.
    std::fs::write(&push, format!("{}", limit_n + 15.0)).unwrap();
    let pushed = Instant::now();
    let e = loop {
        match env.step(&forward) {
            Ok(_) => assert!(pushed.elapsed() < Duration::from_secs(1), "the push was never felt"),
            Err(e) => break e.to_string(),
        }
    };
    println!("stopped {} ms after the push: {e}", pushed.elapsed().as_millis());
    assert!(e.contains("safety.max_contact_force_n") && e.contains("40.0 N"), "{e}");
    assert!(env.peaks().accel_m_s2 <= a_max + 1e-9, "{:?}", env.peaks());
    // Still pushed, a recovery trips again at once; released, nothing moves until the
    // operator recovers, and then the arm goes back to its start.
    let e = env.recover().unwrap_err().to_string();
    assert!(e.contains("safety.max_contact_force_n"), "{e}");
    std::fs::remove_file(&push).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert!(env.step(&forward).is_err());
    env.recover().unwrap();
    let obs = env
        .reset(
            0,
            &ResetOptions {
                start_noise_m: 0.0,
                ..ResetOptions::default()
            },
        )
        .unwrap();
    assert!(
        norm(sub(obs.ee_pos_in_world, start)) < 0.01,
        "{:?}",
        obs.ee_pos_in_world
    );
}
