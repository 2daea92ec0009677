//! The simulated scenes: physics behaviour, control, layouts, determinism, and GMM skills
//! fitted on scripted demos in A, evaluated in A-D.
use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{
    Action, CancelToken, Components, DatasetWriter, DemoDataset, DisplacementLevel, EmConfig, Env, GripperCommand,
    RefPointSource, ResetOptions, Skill, SkillFitConfig, SkillKind, SkillPolicy, evaluate,
};
use kisgmm_sims::{Layout, SimConfig, SimEnv, dataset_info, first_episode_seed, record_demo, record_until};

fn env(scene: &str, skill: SkillKind) -> SimEnv {
    kisgmm_sims::SimWorkbench::default().sim_env(scene, skill).unwrap()
}

/// Resets with the desk displaced at `level` (none, easy, medium or hard).
fn displaced(level: &str) -> ResetOptions {
    ResetOptions {
        displacement: level.parse::<DisplacementLevel>().unwrap().range(),
        ..ResetOptions::default()
    }
}

fn hold() -> Action {
    Action {
        ee_vel_in_world: [0.0, 0.0, 0.0],
        ee_yaw_rate_rad_s: 0.0,
        gripper: GripperCommand::Close,
    }
}

#[test]
fn the_arm_tracks_a_commanded_velocity_within_5_mm_over_1_s() {
    for (skill, v) in [
        (SkillKind::Drawer, [0.05, -0.04, 0.03]),
        (SkillKind::Button, [-0.06, 0.02, -0.04]),
    ] {
        let mut e = env("A", skill);
        let start = Vector3::from(e.reset(3, &ResetOptions::default()).unwrap().ee_pos_in_world);
        let mut last = start;
        for _ in 0..30 {
            last = Vector3::from(e.step(&Action::velocity(v)).unwrap().observation.ee_pos_in_world);
        }
        let err = ((last - start) - Vector3::from(v)).norm();
        assert!(err < 0.005, "{skill}: {err} m off after 1 s");
    }
}

#[test]
fn a_drawer_or_door_left_alone_stays_shut() {
    for skill in [SkillKind::Drawer, SkillKind::Door] {
        let mut e = env("A", skill);
        e.reset(0, &ResetOptions::default()).unwrap();
        for _ in 0..60 {
            let r = e.step(&hold()).unwrap();
            assert!(!r.success);
        }
        let (opening, angle, _, _) = e.object_state().unwrap();
        assert!(
            opening.abs() < 1e-3 && angle.abs() < 1e-2,
            "{skill}: drawer {opening} m, door {angle} rad"
        );
    }
}

#[test]
fn the_button_springs_back_and_switches_the_led_on_the_way_down() {
    let mut e = env("A", SkillKind::Button);
    let obs = e.reset(0, &ResetOptions::default()).unwrap();
    let mut expert =
        kisgmm_sims::ScriptedExpert::new(SkillKind::Button, &e.config().layout, e.ground_truth_ref_point());
    let mut p = Vector3::from(obs.ee_pos_in_world);
    let mut pressed = false;
    for _ in 0..64 {
        let r = e.step(&expert.act(&p)).unwrap();
        p = Vector3::from(r.observation.ee_pos_in_world);
        if r.success {
            pressed = true;
            break;
        }
    }
    assert!(pressed, "the expert presses the button");
    let (_, _, depth, led) = e.object_state().unwrap();
    assert!(led && depth > 0.01, "pressed {depth} m, LED {led}");
    // Lift away: the spring pushes the button back up.
    for _ in 0..30 {
        e.step(&Action {
            ee_vel_in_world: [0.0, 0.0, 0.15],
            ee_yaw_rate_rad_s: 0.0,
            gripper: GripperCommand::Close,
        })
        .unwrap();
    }
    let (_, _, depth, led) = e.object_state().unwrap();
    assert!(depth < 0.002, "button still down {depth} m");
    assert!(led, "the LED stays on once switched");
}

#[test]
fn the_same_seed_gives_a_bit_identical_trajectory() {
    let run = |seed: u64| {
        let mut e = env("B", SkillKind::Drawer);
        let opts = ResetOptions {
            displacement: Some(kisgmm_core::Displacement::EASY),
            ref_point_noise_m: 0.02,
            ..ResetOptions::default()
        };
        let obs = e.reset(seed, &opts).unwrap();
        let mut x = kisgmm_sims::ScriptedExpert::new(SkillKind::Drawer, &e.config().layout, e.ground_truth_ref_point());
        let mut traj = vec![obs.clone()];
        let mut p = Vector3::from(obs.ee_pos_in_world);
        for _ in 0..40 {
            let r = e.step(&x.act(&p)).unwrap();
            p = Vector3::from(r.observation.ee_pos_in_world);
            traj.push(r.observation);
        }
        traj
    };
    let (a, b, c) = (run(7), run(7), run(8));
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn a_nan_action_is_an_error_not_a_panic() {
    let mut e = env("A", SkillKind::Drawer);
    e.reset(0, &ResetOptions::default()).unwrap();
    assert!(e.step(&Action::velocity([f64::NAN, 0.0, 0.0])).is_err());
    assert!(e.step(&hold()).is_ok(), "the env keeps working after refusing it");
}

#[test]
fn a_malformed_layout_names_the_file_and_the_key() {
    let text = std::fs::read_to_string(kisgmm_sims::layouts_dir().join("A.toml")).unwrap();
    let cases = [
        (
            text.replace("travel_m = [0.0, 0.22]", "travel_m = [0.22, 0.0]"),
            "drawer.travel_m",
        ),
        (
            text.replace("friction_n = 4.0", "friction_n = -4.0"),
            "drawer.friction_n",
        ),
        (
            text.replacen("texture = \"dark-wood\"", "texture = \"velvet\"", 1),
            "desk.surface.texture",
        ),
        (text.replace("fov_deg = 75.0", "fov_deg = 0.0"), "cameras.wrist.fov_deg"),
        (text.replace("radius_m = 0.025\n", ""), "button.radius_m"),
        (text.replace("[desk]\n", "[desk]\ncolour = 3\n"), "desk.colour"),
    ];
    for (bad, key) in cases {
        let err = Layout::parse(&bad, std::path::Path::new("layouts/X.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("layouts/X.toml") && msg.contains(key),
            "expected `{key}` in: {msg}"
        );
    }
    for scene in ["A", "B", "C", "D"] {
        Layout::load_scene(scene).unwrap();
    }
}

/// EM seeds a test's skill is chosen among, and its rollouts per candidate in A. One fit from
/// 10 demos varies widely (the door's from EM seed 0 scored 8% in A in 50 trials with 7
/// components, 67 and 70% in 30 with 8 and 9); the protocol too keeps the best of several fits.
const FIT_CANDIDATES: u64 = 4;
const SELECT_TRIALS: usize = 20;

/// Records 10 scripted demos in A, fits `FIT_CANDIDATES` skills and returns the one that
/// succeeds most often in A at the ground truth (ties: as the protocol breaks them,
/// `select_fit`).
fn fitted_skill(skill: SkillKind, k: usize) -> Skill {
    let dir = tempfile::tempdir().unwrap();
    let mut e = env("A", skill);
    let mut w = DatasetWriter::open_or_create(dir.path(), dataset_info(&e, false)).unwrap();
    let mut seed = 0;
    while w.len() < 10 {
        if let Some(d) = record_demo(&mut e, seed, &ResetOptions::default()).unwrap() {
            w.append(&d).unwrap();
        }
        seed += 1;
        assert!(seed < 30, "the scripted {skill} expert fails too often");
    }
    let data = DemoDataset::load(dir.path()).unwrap();
    let mut fits = Vec::new();
    let mut tried = Vec::new();
    for seed in 0..FIT_CANDIDATES {
        let cfg = SkillFitConfig {
            components: Components::Fixed(k),
            em: EmConfig {
                seed,
                ..EmConfig::default()
            },
        };
        let s = Skill::fit(skill.name(), &data.demos, data.info.control_hz, &cfg)
            .unwrap()
            .0;
        tried.push(kisgmm_core::FitCandidate {
            fit_seed: seed,
            success_rate: success_rate("A", skill, &s, RefPointSource::GroundTruth, SELECT_TRIALS),
            log_likelihood: Some(s.stats().log_likelihood),
        });
        fits.push(s);
    }
    fits.swap_remove(kisgmm_core::select_fit(&tried).unwrap())
}

fn success_rate(scene: &str, skill: SkillKind, s: &Skill, ref_point: RefPointSource, trials: usize) -> f64 {
    let mut e = env(scene, skill);
    let mut p = SkillPolicy::new(s.clone(), ref_point, skill.gripper());
    evaluate(
        &mut e,
        &mut p,
        trials,
        0,
        &ResetOptions::default(),
        &CancelToken::new(),
        &mut |_| {},
    )
    .unwrap()
    .success_rate
}

/// A in 50 trials at least `min_a`; B-D with their ground truth within 20 points of A; B-D
/// with A's reference point mostly failing.
fn check_skill(skill: SkillKind, k: usize, min_a: f64) {
    let s = fitted_skill(skill, k);
    let a = success_rate("A", skill, &s, RefPointSource::GroundTruth, 50);
    assert!(a >= min_a, "{skill} in A: {a}");
    for scene in ["B", "C", "D"] {
        let gt = success_rate(scene, skill, &s, RefPointSource::GroundTruth, 30);
        assert!(
            gt >= a - 0.20,
            "{skill} in {scene} with its ground truth: {gt} vs {a} in A"
        );
        let stale = success_rate(scene, skill, &s, RefPointSource::Demo, 30);
        assert!(
            stale <= 0.35,
            "{skill} in {scene} anchored at A's reference point: {stale}"
        );
    }
}

#[test]
fn gmm_drawer_skill_from_scripted_demos_transfers_with_its_reference_point() {
    // 8 components, not 6: since contacts are recomputed every step, the best of the four
    // 6-component fits scored 87% in A and 63% in C (30 trials), the 8-component one 97 / 90%.
    check_skill(SkillKind::Drawer, 8, 0.70);
}

#[test]
fn gmm_button_skill_from_scripted_demos_transfers_with_its_reference_point() {
    check_skill(SkillKind::Button, 3, 0.80);
}

#[test]
fn gmm_door_skill_from_scripted_demos_transfers_with_its_reference_point() {
    check_skill(SkillKind::Door, 7, 0.70);
}

#[test]
fn sac_gmm_with_a_zero_change_range_runs_the_unrefined_skill() {
    let s = fitted_skill(SkillKind::Button, 3);
    let mut e = env("A", SkillKind::Button);
    let plain: Vec<bool> = {
        let mut p = SkillPolicy::new(s.clone(), RefPointSource::GroundTruth, SkillKind::Button.gripper());
        evaluate(
            &mut e,
            &mut p,
            6,
            40,
            &ResetOptions::default(),
            &CancelToken::new(),
            &mut |_| {},
        )
        .unwrap()
        .trials
        .iter()
        .map(|t| t.success)
        .collect()
    };
    let mut cfg = kisgmm_core::SacGmmConfig::default();
    cfg.delta.mean_range = 0.0;
    cfg.sac.hidden = vec![16];
    cfg.warmup_decisions = 4;
    let mut agent =
        kisgmm_core::SacGmmAgent::new(s, RefPointSource::GroundTruth, SkillKind::Button.gripper(), cfg, 0).unwrap();
    let refined: Vec<bool> = (0..6)
        .map(|t| {
            agent
                .run_episode(
                    &mut e,
                    40 + t,
                    &ResetOptions::default(),
                    false,
                    &mut kisgmm_core::NoPerception,
                )
                .unwrap()
                .success
        })
        .collect();
    assert_eq!(plain, refined);
    // Learning episodes fill the replay buffer and update SAC once warm-up is over.
    for t in 0..10 {
        agent
            .run_episode(
                &mut e,
                100 + t,
                &ResetOptions::default(),
                true,
                &mut kisgmm_core::NoPerception,
            )
            .unwrap();
    }
    assert!(agent.last_losses.is_some());
}

/// Regression: a medium or hard desk displacement could put the skill's start out of the
/// arm's reach, and reset failed ("no joint solution"); the desk is now displaced again.
#[test]
fn every_displacement_level_resets_and_moves_the_desk_by_its_range() {
    for skill in [SkillKind::Drawer, SkillKind::Button, SkillKind::Door] {
        let mut e = env("A", skill);
        for (level, (lo, hi)) in [("medium", (0.10, 0.20)), ("hard", (0.20, 0.30))] {
            let opts = displaced(level);
            for seed in 0..12 {
                let home = Vector3::from(
                    e.reset(seed, &ResetOptions::default())
                        .unwrap()
                        .ref_point_in_world
                        .unwrap(),
                );
                let moved = Vector3::from(e.reset(seed, &opts).unwrap().ref_point_in_world.unwrap());
                let d = moved - home;
                let dist = (d.x * d.x + d.y * d.y).sqrt();
                assert!(
                    d.z.abs() < 1e-6 && dist >= lo - 1e-9 && dist <= hi + 1e-9,
                    "{skill} {level} seed {seed}: {d}"
                );
            }
        }
    }
}

#[test]
fn door_demos_go_on_past_success_and_drawer_demos_stop_at_it() {
    for skill in [SkillKind::Door, SkillKind::Drawer] {
        let mut e = env("A", skill);
        let demo = record_demo(&mut e, 0, &ResetOptions::default())
            .unwrap()
            .expect("the expert succeeds at seed 0");
        // Replay the same episode to find the step of success.
        let obs = e.reset(0, &ResetOptions::default()).unwrap();
        let mut expert = kisgmm_sims::ScriptedExpert::new(skill, &e.config().layout, e.ground_truth_ref_point());
        let tail = expert.steps_after_success();
        let mut p = Vector3::from(obs.ee_pos_in_world);
        let success_step = (0..e.max_steps())
            .find(|_| {
                let r = e.step(&expert.act(&p)).unwrap();
                p = Vector3::from(r.observation.ee_pos_in_world);
                r.success
            })
            .unwrap();
        assert_eq!(tail, if skill == SkillKind::Door { 20 } else { 0 });
        assert_eq!(demo.len(), success_step + 2 + tail, "{skill}");
    }
}

#[test]
fn record_until_tops_a_dataset_up_to_its_target_and_gives_up_on_an_expert_that_always_fails() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ResetOptions::default();
    let mut e = env("A", SkillKind::Button);
    let mut w = DatasetWriter::open_or_create(dir.path(), dataset_info(&e, false)).unwrap();
    let mut calls = 0;
    let s = record_until(&mut e, &mut w, 2, 0, &opts, &CancelToken::new(), &mut |_| calls += 1).unwrap();
    assert_eq!((s.recorded, w.len(), calls), (2, 2, 2), "{s:?}");
    // Already at the target: nothing recorded.
    let s = record_until(&mut e, &mut w, 2, 2, &opts, &CancelToken::new(), &mut |_| {}).unwrap();
    assert_eq!((s.recorded, w.len()), (0, 2));
    // An episode of one step: the expert never succeeds, so it gives up after its failure
    // bound, naming the skill and scene, and the demos already written stay.
    let mut cfg = SimConfig::new(Layout::load_scene("A").unwrap(), SkillKind::Button);
    cfg.max_steps = 1;
    let mut short = SimEnv::new(cfg).unwrap();
    let err = record_until(&mut short, &mut w, 3, 10, &opts, &CancelToken::new(), &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("button") && err.contains("scene A") && err.contains("11 times"),
        "{err}"
    );
    // A raised cancel stops it before the next episode, the dataset as it was.
    let cancel = CancelToken::new();
    cancel.cancel();
    let err = record_until(&mut e, &mut w, 3, 0, &opts, &cancel, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, kisgmm_sims::Error::Core(kisgmm_core::Error::Cancelled)),
        "{err}"
    );
    drop(w);
    assert_eq!(DemoDataset::load(dir.path()).unwrap().demos.len(), 2);
}

/// `kisgmm demos record` used to start at `--seed` on every call, so recording into one folder
/// twice appended the same episodes again.
#[test]
fn recording_into_a_dataset_twice_repeats_no_episode() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ResetOptions::default();
    let mut e = env("A", SkillKind::Button);
    let info = dataset_info(&e, false);
    let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
    let s = record_until(&mut e, &mut w, 2, 0, &opts, &CancelToken::new(), &mut |_| {}).unwrap();
    assert_eq!((s.first_seed, s.next_seed, w.next_episode_seed()), (0, 2, Some(2)));
    drop(w);
    // A second call with the same base seed, as `demos record --seed 0` twice.
    let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
    let s = record_until(&mut e, &mut w, 4, 0, &opts, &CancelToken::new(), &mut |_| {}).unwrap();
    assert_eq!((s.recorded, s.first_seed, s.next_seed), (2, 2, 4));
    drop(w);
    let starts: Vec<[f64; 3]> = DemoDataset::load(dir.path())
        .unwrap()
        .demos
        .iter()
        .map(|d| d.ee_pos_in_world[0])
        .collect();
    assert_eq!(starts.len(), 4);
    for i in 0..4 {
        for j in 0..i {
            assert_ne!(starts[i], starts[j], "demos {j} and {i} start alike");
        }
    }
    // A higher base seed is honoured; a dataset that keeps no seeds goes on after its count.
    let w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
    assert_eq!((first_episode_seed(&w, 1), first_episode_seed(&w, 9)), (4, 9));
    let legacy = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::open_or_create(legacy.path(), info).unwrap();
    let demo = record_demo(&mut e, 0, &opts).unwrap().unwrap();
    w.append(&demo).unwrap();
    assert_eq!((w.next_episode_seed(), first_episode_seed(&w, 3)), (None, 4));
}

/// Regression: a medium displacement whose start the arm reached could still put the button's
/// top out of its reach with the gripper pointing down (joint 6 at its limit). Every model,
/// ground truth included, failed there (13 of Table 2's 100 medium trials); such a desk is now
/// displaced again. These seeds drew one before.
#[test]
fn a_displaced_button_stays_within_the_arms_reach() {
    let mut e = env("A", SkillKind::Button);
    let opts = displaced("medium");
    let failed: Vec<u64> = [5, 8, 9, 12, 16, 26, 31, 33]
        .into_iter()
        .filter(|&seed| record_demo(&mut e, seed, &opts).unwrap().is_none())
        .collect();
    assert!(failed.is_empty(), "the scripted expert failed on seeds {failed:?}");
}

/// Regression: rapier recycles a contact pair's points while the pair's relative pose drifts
/// less than its recycle distance (5 cm by default), so a contact made at the drawer front's
/// top edge while the hand came in from above and behind kept its slanted normal as the hand
/// went on straight down beside the front, 1 cm clear of it. Pushed along that stale normal,
/// the hand stopped about 8 mm short of the gap behind the handle bar, twisted and slid off:
/// most of the drawer's failures at the ground truth under a displaced desk (GMM at medium
/// displacement 81%, 97% without recycling). With recycling this path stops 2.9 cm short on
/// each of the three seeds.
#[test]
fn the_hand_passes_the_drawer_front_without_a_stale_contact_stopping_it() {
    let mut e = env("A", SkillKind::Drawer);
    let opts = displaced("medium");
    let mut stopped = Vec::new();
    for seed in [7, 13, 59] {
        let mut pos = Vector3::from(e.reset(seed, &opts).unwrap().ee_pos_in_world);
        let handle = e.ground_truth_ref_point();
        // Into the gap between the handle bar and the drawer front the way the fitted skills
        // come: down and toward the desk at once, then straight down.
        let gap = handle + Vector3::new(0.0, 0.035, -0.015);
        for (target, steps) in [(gap + Vector3::new(-0.01, -0.015, 0.065), 20), (gap, 25)] {
            for _ in 0..steps {
                let v = (target - pos) * 8.0;
                let v = if v.norm() > 0.3 { v * (0.3 / v.norm()) } else { v };
                let obs = e.step(&Action::velocity([v.x, v.y, v.z])).unwrap().observation;
                pos = Vector3::from(obs.ee_pos_in_world);
            }
        }
        let short_m = pos.z - gap.z;
        if short_m > 0.003 {
            stopped.push((seed, short_m));
        }
    }
    assert!(
        stopped.is_empty(),
        "the hand stopped above the gap (seed, metres short): {stopped:?}"
    );
}

/// Regression: the start pose's IK tried five seeds and then settled for the hand turned half
/// a turn about the tool axis. The hand is symmetric, but its wrist camera then faces the
/// floor: 21 of table 1's 100 drawer evaluation starts in scene C, and 5 of 100 with the desk
/// displaced hard in A, started so, and KEY never saw the handle (KIS-GMM zero-shot in C
/// 73% on average over three seeds, 91% once every start held the skill's orientation).
#[test]
fn every_drawer_start_holds_the_skills_orientation_not_a_half_turned_hand() {
    let mut a = env("A", SkillKind::Drawer);
    a.reset(0, &ResetOptions::default()).unwrap();
    let start_rot = a.tcp_in_world().unwrap().rotation;
    for (scene, level) in [("C", "none"), ("A", "hard")] {
        let mut e = env(scene, SkillKind::Drawer);
        let turned: Vec<u64> = (2_000_000..2_000_100u64)
            .filter(|&seed| {
                e.reset(seed, &displaced(level)).unwrap();
                e.tcp_in_world().unwrap().rotation.angle_to(&start_rot) > 0.2
            })
            .collect();
        assert!(turned.is_empty(), "{scene} {level}: starts {turned:?} turned away");
    }
}

fn turned(yaw_rad: f64, render: bool) -> ResetOptions {
    ResetOptions {
        desk_yaw_rad: Some(yaw_rad),
        render,
        ..ResetOptions::default()
    }
}

#[test]
fn a_turned_desk_turns_every_object_and_its_reference_point_with_it() {
    // Clockwise: turned the other way past 18 degrees, the desk's front left corner comes
    // within 15 cm of the robot's base.
    let yaw = -0.4_f64;
    let layout = Layout::load_scene("A").unwrap();
    let pivot = Vector3::from(layout.desk.top_center_in_world);
    let r = kisgmm_core::nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    for skill in SkillKind::ALL {
        let mut e = env("A", skill);
        let at_rest = e.reset(0, &ResetOptions::default()).unwrap();
        assert_eq!(at_rest.ref_yaw_rad, (skill != SkillKind::Button).then_some(0.0));
        let unturned = e.ground_truth_ref_point();
        let first = e.reset(0, &turned(yaw, false)).unwrap();
        let expected = pivot + r * (unturned - pivot);
        assert!((e.ground_truth_ref_point() - expected).norm() < 1e-9, "{skill}");
        // The round button has no heading; the handles turn with the desk.
        assert_eq!(
            first.ref_yaw_rad,
            (skill != SkillKind::Button).then_some(yaw),
            "{skill}"
        );
        assert_eq!(e.desk_yaw_rad(), yaw);
        // Joints built turned start at rest: nothing opens or springs by itself.
        for _ in 0..30 {
            e.step(&hold()).unwrap();
        }
        let (drawer, door, button, led) = e.object_state().unwrap();
        assert!(
            drawer.abs() < 1e-3 && door.abs() < 1e-3 && button.abs() < 2e-3 && !led,
            "{skill}: {drawer} {door} {button}"
        );
    }
    // Past 45 degrees is refused, naming the option.
    let mut e = env("A", SkillKind::Drawer);
    let err = e.reset(0, &turned(-1.0, false)).unwrap_err().to_string();
    assert!(err.contains("desk_yaw_rad"), "{err}");
    // A turn that brings the desk into the robot's base, too.
    let err = e.reset(0, &turned(0.4, false)).unwrap_err().to_string();
    assert!(
        err.contains("turned by 23 degrees") && err.contains("robot's base"),
        "{err}"
    );
    let range = ResetOptions {
        displacement: Some(kisgmm_core::Displacement::turn(-0.1)),
        ..ResetOptions::default()
    };
    let err = e.reset(0, &range).unwrap_err().to_string();
    assert!(err.contains("yaw_max_rad"), "{err}");
}

#[test]
fn the_expert_works_a_turned_desk_only_by_turning_the_hand_with_it() {
    for (skill, deg) in [
        (SkillKind::Drawer, -20.0_f64),
        (SkillKind::Drawer, 15.0),
        (SkillKind::Door, -30.0),
        (SkillKind::Door, 15.0),
    ] {
        let mut e = env("A", skill);
        let opts = turned(deg.to_radians(), false);
        for seed in 0..3 {
            let demo = record_demo(&mut e, seed, &opts).unwrap();
            assert!(
                demo.is_some(),
                "{skill} at {deg} degrees, seed {seed}: the expert failed"
            );
        }
    }
    // The cause the hand's turn fixes: held as in scene A, its body runs into the turned
    // drawer's front before the fingers reach the handle (measured: 0 of 20 at -20 degrees,
    // 20 of 20 turning).
    let mut e = env("A", SkillKind::Drawer);
    let opts = turned(-20f64.to_radians(), false);
    let mut ok = 0;
    for seed in 0..3 {
        let first = e.reset(seed, &opts).unwrap();
        let mut x = kisgmm_sims::ScriptedExpert::turned(
            SkillKind::Drawer,
            &e.config().layout,
            e.ground_truth_ref_point(),
            e.ground_truth_yaw_rad(),
        );
        let mut p = Vector3::from(first.ee_pos_in_world);
        for _ in 0..e.max_steps() {
            let r = e.step(&x.act(&p)).unwrap();
            p = Vector3::from(r.observation.ee_pos_in_world);
            if r.done {
                ok += r.success as usize;
                break;
            }
        }
    }
    assert_eq!(ok, 0, "a hand held unturned worked the turned drawer");
}

#[test]
fn the_handles_yaw_is_read_from_the_wrist_depth_within_3_degrees() {
    for skill in [SkillKind::Drawer, SkillKind::Door] {
        // (At -30 the drawer swings so close to the robot that some starts do not see its
        // handle's top.)
        for deg in [-20.0_f64, -10.0, 0.0, 15.0] {
            let mut e = env("A", skill);
            let obs = e.reset(1, &turned(deg.to_radians(), true)).unwrap();
            let frame = obs.wrist.as_ref().unwrap();
            let est = kisgmm_core::handle_yaw_rad(frame, &e.ground_truth_ref_point())
                .unwrap_or_else(|| panic!("{skill} at {deg}: no handle seen"));
            assert!(
                (est.to_degrees() - deg).abs() < 3.0,
                "{skill} at {deg}: read {:.1}",
                est.to_degrees()
            );
        }
    }
    // The button's round top gives no heading.
    let mut e = env("A", SkillKind::Button);
    let obs = e.reset(1, &turned(0.3, true)).unwrap();
    assert_eq!(
        kisgmm_core::handle_yaw_rad(obs.wrist.as_ref().unwrap(), &e.ground_truth_ref_point()),
        None
    );
}
