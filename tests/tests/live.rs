//! The live scene the workbenches drive: a click on a handle marks its reference point, teleop
//! episodes are kept into datasets, the desk moves with its sliders, demos go to the trash and
//! back.
use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{DatasetWriter, DemoDataset, GripperCommand, SkillKind};
use kisgmm_session::{LiveScene, TeleopCommand, TeleopFrame, View};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (Vector3::from(a) - Vector3::from(b)).norm()
}

#[test]
fn a_click_on_the_handles_centre_pixel_marks_its_reference_point_within_5_mm() {
    for (skill, views) in [
        (SkillKind::Drawer, [View::Wrist, View::Static, View::Orbit]),
        (SkillKind::Door, [View::Wrist, View::Static, View::Orbit]),
        (SkillKind::Button, [View::Wrist, View::Static, View::Orbit]),
    ] {
        let mut live = LiveScene::open("A", skill).unwrap();
        let orbit = live.default_orbit();
        let truth = live.state().ground_truth_in_world;
        for view in views {
            let r = live.render(view, &orbit, 320, 240).unwrap();
            let px = r.project(truth).expect("the handle is in front of the camera");
            let centre = [px[0].round(), px[1].round()];
            let marked = live.mark(&r, centre).unwrap();
            let e = dist(marked, truth);
            assert!(e < 0.005, "{skill} in the {} view: marked {e:.4} m off", view.name());
            // The depth alone gives the surface the camera sees, a handle's radius nearer.
            let surface = r.back_project(centre).unwrap();
            assert!(dist(surface, truth) < 0.03, "{skill} {}", view.name());
            assert_eq!(live.state().marked.unwrap().camera, view.name());
        }
    }
}

#[test]
fn a_teleop_episode_is_kept_into_a_dataset_with_the_marked_point_and_trashed_and_restored() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("teleop");
    let mut live = LiveScene::open("A", SkillKind::Drawer).unwrap();
    // Mark the handle as the episode starts, from the wrist camera.
    let r = live.render(View::Wrist, &live.default_orbit(), 0, 0).unwrap();
    let px = r.project(live.state().ground_truth_in_world).unwrap();
    let marked = live.mark(&r, [px[0].round(), px[1].round()]).unwrap();
    let start = live.state().ee_pos_in_world;
    live.start_recording();
    let down = TeleopCommand {
        direction: [0.0, 0.0, -1.0],
        frame: TeleopFrame::World,
        speed_m_s: 0.1,
        turn: 0.0,
        gripper: GripperCommand::Close,
    };
    for _ in 0..15 {
        live.teleop(&down).unwrap();
    }
    let moved = live.state().ee_pos_in_world;
    assert!(
        start[2] - moved[2] > 0.03,
        "the hand went down {:.3} m",
        start[2] - moved[2]
    );
    assert_eq!(live.stop_recording().unwrap(), 16);
    // Kept, the demo is anchored at the mark and the manifest holds it.
    let path = live.keep(&data).unwrap();
    assert!(path.ends_with("demo_0000.npz"));
    let d = DemoDataset::load(&data).unwrap();
    assert_eq!(d.demos.len(), 1);
    assert_eq!(d.demos[0].len(), 16);
    assert_eq!(d.demos[0].ref_point_in_world, marked);
    assert!(d.demos[0].wrist.is_some(), "teleop demos carry the wrist frames");
    let m = d.marked_ref_point.clone().unwrap();
    assert_eq!(m.pos_in_world, marked);
    assert!(dist(m.pos_in_world, live.state().ground_truth_in_world) < 0.005);
    // The manifest says where the demo was recorded: the scene's seed and the desk's pose.
    let origin = d.origins[0].clone().expect("a teleop demo has its origin");
    assert_eq!(origin.input, kisgmm_core::OperatorInput::Teleop);
    assert_eq!(origin.episode_seed, Some(live.state().seed));
    assert_eq!(origin.desk_offset_m, [0.0, 0.0]);
    // Too short an episode is refused.
    live.start_recording();
    live.teleop(&down).unwrap();
    assert!(live.stop_recording().unwrap_err().to_string().contains("at least"));
    // Into the trash and back.
    let mut w = DatasetWriter::open_existing(&data).unwrap();
    let t = w.trash("demo_0000.npz").unwrap();
    assert!(t.trash_path.exists());
    assert_eq!(DemoDataset::load(&data).unwrap().demos.len(), 0);
    w.restore(&t).unwrap();
    assert_eq!(DemoDataset::load(&data).unwrap().demos.len(), 1);
}

#[test]
fn a_turn_command_turns_the_hand_about_the_vertical_and_the_demo_records_it() {
    use kisgmm_core::hand_yaw_rad;
    let mut live = LiveScene::open("A", SkillKind::Door).unwrap();
    let home = hand_yaw_rad(live.state().ee_quat_in_world);
    live.start_recording();
    let turn = TeleopCommand {
        direction: [0.0; 3],
        frame: TeleopFrame::World,
        speed_m_s: TeleopCommand::DEFAULT_SPEED_M_S,
        turn: 1.0,
        gripper: GripperCommand::Open,
    };
    // One second at the control rate: the full command turns at TURN_RATE_RAD_S.
    for _ in 0..30 {
        live.teleop(&turn).unwrap();
    }
    let turned = hand_yaw_rad(live.state().ee_quat_in_world) - home;
    assert!(
        (turned - TeleopCommand::TURN_RATE_RAD_S).abs() < 0.1,
        "the hand turned {turned:.3} rad in a second, not {}",
        TeleopCommand::TURN_RATE_RAD_S
    );
    // Half the speed turns half as fast, the other way for a negative command.
    let back = TeleopCommand {
        turn: -1.0,
        speed_m_s: TeleopCommand::DEFAULT_SPEED_M_S / 2.0,
        ..turn
    };
    assert!((back.yaw_rate_rad_s() + TeleopCommand::TURN_RATE_RAD_S / 2.0).abs() < 1e-12);
    assert_eq!(TeleopCommand { turn: f64::NAN, ..turn }.yaw_rate_rad_s(), 0.0);
    live.stop_recording().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("door");
    live.keep(&data).unwrap();
    let d = DemoDataset::load(&data).unwrap();
    let quats = &d.demos[0].ee_quat_in_world;
    let recorded = hand_yaw_rad(quats[quats.len() - 1]) - hand_yaw_rad(quats[0]);
    assert!(
        (recorded - turned).abs() < 0.05,
        "the demo holds a turn of {recorded:.3} rad"
    );
}

#[test]
fn the_desk_moves_by_its_sliders_and_a_placement_into_the_robot_is_refused() {
    let mut live = LiveScene::open("A", SkillKind::Button).unwrap();
    let before = live.state().ground_truth_in_world;
    live.set_desk_offset([0.05, 0.08]).unwrap();
    let after = live.state().ground_truth_in_world;
    assert!((after[0] - before[0] - 0.05).abs() < 1e-6 && (after[1] - before[1] - 0.08).abs() < 1e-6);
    assert_eq!(live.state().desk_offset_m, [0.05, 0.08]);
    let e = live.set_desk_offset([-0.3, -0.5]).unwrap_err().to_string();
    assert!(e.contains("robot's base"), "{e}");
    assert_eq!(live.state().desk_offset_m, [0.05, 0.08], "the desk stays where it was");
}

#[test]
fn a_pose_anchored_skill_turns_the_hand_with_a_turned_desk_and_a_point_anchored_one_holds_it() {
    use kisgmm_core::{Anchoring, LinearDemoConfig, Skill, SkillFitConfig, hand_yaw_rad, linear_system_demos};
    use kisgmm_session::Anchor;
    let cfg = LinearDemoConfig::default();
    let skill = Skill::fit(
        "drawer",
        &linear_system_demos(&cfg),
        cfg.control_hz,
        &SkillFitConfig::default(),
    )
    .unwrap()
    .0;
    let turn_of = |anchoring: Anchoring| {
        let mut live = LiveScene::open("A", SkillKind::Drawer).unwrap();
        live.set_desk_pose([0.0, 0.0], -0.3).unwrap();
        live.set_anchoring(anchoring);
        live.play(&skill, Anchor::GroundTruth).unwrap();
        let home = hand_yaw_rad(live.state().ee_quat_in_world);
        for _ in 0..20 {
            live.step_player().unwrap();
        }
        hand_yaw_rad(live.state().ee_quat_in_world) - home
    };
    let pose = turn_of(Anchoring::Pose);
    assert!(
        (pose + 0.3).abs() < 0.05,
        "pose-anchored: the hand turned {pose:.3} rad, not -0.3"
    );
    let point = turn_of(Anchoring::Point);
    assert!(point.abs() < 0.02, "point-anchored: the hand turned {point:.3} rad");
}

#[test]
fn an_episode_recorded_on_a_turned_desk_is_not_kept() {
    let mut live = LiveScene::open("A", SkillKind::Drawer).unwrap();
    live.set_desk_pose([0.0, 0.0], -0.2).unwrap();
    live.start_recording();
    for _ in 0..12 {
        live.teleop(&TeleopCommand {
            direction: [0.0, 0.0, -1.0],
            frame: TeleopFrame::World,
            speed_m_s: 0.05,
            turn: 0.0,
            gripper: GripperCommand::Close,
        })
        .unwrap();
    }
    live.stop_recording().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let e = live.keep(&dir.path().join("demos")).unwrap_err().to_string();
    assert!(e.contains("turned by -11 degrees") && e.contains("no yaw"), "{e}");
    assert!(!dir.path().join("demos").exists(), "nothing was written");
}
