//! Skills fitted from demos: GMR velocities, convergence, re-anchoring, files, determinism.
use kisgmm_core::nalgebra::{Matrix3, Vector3};
use kisgmm_core::{
    Components, ConvergenceConfig, DatasetWriter, DemoDataset, EmConfig, Gmm, LinearDemoConfig, Skill, SkillFitConfig,
    linear_system_demos, skill_samples,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fitted(seed: u64) -> Skill {
    let cfg = LinearDemoConfig {
        seed,
        ..LinearDemoConfig::default()
    };
    let demos = linear_system_demos(&cfg);
    Skill::fit("reach", &demos, cfg.control_hz, &SkillFitConfig::default())
        .unwrap()
        .0
}

#[test]
fn gmr_recovers_the_velocities_of_a_known_stable_linear_system() {
    // Exact samples of xdot = A x over a cloud of positions; GMR must return A x there.
    let a = Matrix3::new(-1.0, 0.5, 0.0, -0.5, -1.0, 0.2, 0.0, -0.2, -2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut rows = Vec::new();
    for _ in 0..3000 {
        let x = Vector3::new(
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
        );
        let v = a * x;
        rows.extend_from_slice(&[x[0], x[1], x[2], v[0], v[1], v[2]]);
    }
    let fit = kisgmm_core::fit_gmm(&rows, 6, Components::Fixed(3), &EmConfig::default()).unwrap();
    let gmr = kisgmm_core::Gmr::new(&fit.gmm, 3).unwrap();
    let mut worst: f64 = 0.0;
    for _ in 0..500 {
        let x = Vector3::new(
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.2..0.2),
        );
        let mut v = [0.0; 3];
        gmr.mean_into(x.as_slice(), &mut v);
        let err = (Vector3::from(v) - a * x).norm();
        worst = worst.max(err / (a * x).norm().max(0.05));
    }
    assert!(worst < 0.02, "worst relative velocity error {worst}");
}

#[test]
fn rollouts_from_perturbed_starts_converge_to_the_reference_point() {
    let skill = fitted(0);
    let report = skill.check_convergence(&ConvergenceConfig {
        starts: 30,
        start_noise_m: 0.03,
        ..ConvergenceConfig::default()
    });
    assert!(report.all_reached(), "{report:?}");
    assert!(report.max_final_dist_m() < 0.005, "{report:?}");
    let target = Vector3::from(report.target_in_world);
    assert!(
        (target - skill.ref_point_in_world()).norm() < 0.005,
        "goal-centred demos end at x*"
    );
}

#[test]
fn moving_the_reference_point_translates_rollouts_exactly() {
    let skill = fitted(1);
    let shift = Vector3::new(0.3, -0.2, 0.05);
    let moved = skill.with_ref_point_in_world(skill.ref_point_in_world() + shift);
    let start = skill.ref_point_in_world() + Vector3::new(-0.08, 0.05, 0.12);
    let a = skill.rollout(start, 100);
    let b = moved.rollout(start + shift, 100);
    for (p, q) in a.iter().zip(&b) {
        assert!(((q - p) - shift).norm() < 1e-12, "{p} vs {q}");
    }
    let end = b[b.len() - 1];
    assert!((end - moved.ref_point_in_world()).norm() < 0.005);
}

#[test]
fn skill_file_round_trip_gives_identical_velocities() {
    let skill = fitted(2);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.json");
    skill.save(&p).unwrap();
    let back = Skill::load(&p).unwrap();
    assert_eq!(back.gmm(), skill.gmm());
    assert_eq!(back.stats(), skill.stats());
    for q in [Vector3::new(0.0, 0.0, 0.4), Vector3::new(0.05, -0.1, 0.45)] {
        assert_eq!(back.velocity(&q), skill.velocity(&q));
    }
}

#[test]
fn stochastic_mode_is_seeded_and_stays_in_the_confidence_region() {
    let skill = fitted(3);
    let start = skill.ref_point_in_world() + Vector3::new(-0.1, 0.07, 0.15);
    let a = skill.rollout_stochastic(start, 64, 0.7, 42);
    let b = skill.rollout_stochastic(start, 64, 0.7, 42);
    let c = skill.rollout_stochastic(start, 64, 0.7, 43);
    assert_eq!(a, b);
    assert_ne!(a, c);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let p = start;
    let (mean, cov) = skill.velocity_distribution(&p);
    let inv = Matrix3::from_row_slice(&cov).try_inverse().unwrap();
    for _ in 0..200 {
        let v = skill.sample_velocity(&p, 0.7, &mut rng);
        let d = v - mean;
        let m2 = (d.transpose() * inv * d)[0];
        assert!(m2 <= 3.6649 + 1e-6, "Mahalanobis^2 {m2} outside the 70% region");
    }
}

#[test]
fn same_seed_same_skill_from_a_dataset_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = LinearDemoConfig::default();
    let mut w = DatasetWriter::open_or_create(dir.path(), cfg.dataset_info()).unwrap();
    for d in linear_system_demos(&cfg) {
        w.append(&d).unwrap();
    }
    let data = DemoDataset::load(dir.path()).unwrap();
    let fit_cfg = SkillFitConfig {
        components: Components::Bic { min: 1, max: 4 },
        ..SkillFitConfig::default()
    };
    let (a, _) = Skill::fit("reach", &data.demos, data.info.control_hz, &fit_cfg).unwrap();
    let (b, _) = Skill::fit("reach", &data.demos, data.info.control_hz, &fit_cfg).unwrap();
    assert_eq!(a.gmm(), b.gmm());
    let rows = skill_samples(&data.demos, 1.0 / data.info.control_hz);
    assert_eq!(rows.len(), 10 * 64 * 6);
    // The last step of every demo has zero velocity.
    assert!(
        rows.chunks_exact(6)
            .skip(63)
            .step_by(64)
            .all(|r| r[3..] == [0.0, 0.0, 0.0])
    );
    let _: &Gmm = a.gmm();
}

#[test]
fn a_turned_skill_frame_turns_the_whole_field_about_the_reference_point() {
    let skill = fitted(0);
    let x_star = skill.ref_point_in_world();
    let yaw = 0.5_f64;
    let turned = skill.with_ref_yaw_rad(yaw);
    let r = kisgmm_core::nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..50 {
        let d = Vector3::new(
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.1..0.1),
        );
        // The turned field at the turned position is the field turned.
        let v = turned.velocity(&(x_star + r * d));
        let expected = r * skill.velocity(&(x_star + d));
        assert!((v - expected).norm() < 1e-12, "{v} vs {expected}");
        let (mean, cov) = turned.velocity_distribution(&(x_star + r * d));
        let (m0, c0) = skill.velocity_distribution(&(x_star + d));
        assert!((mean - r * m0).norm() < 1e-12);
        let c = Matrix3::from_row_slice(&cov);
        let c_expected = r.matrix() * Matrix3::from_row_slice(&c0) * r.matrix().transpose();
        assert!((c - c_expected).norm() < 1e-12);
    }
    // Unturned is the skill itself, exactly; re-anchoring and a new mixture keep the turn.
    let back = turned.with_ref_yaw_rad(0.0);
    let p = x_star + Vector3::new(0.05, -0.03, 0.02);
    assert_eq!(back.velocity(&p), skill.velocity(&p));
    assert_eq!(turned.with_ref_point_in_world(p).ref_yaw_rad(), yaw);
    assert_eq!(turned.with_gmm(turned.gmm().clone()).unwrap().ref_yaw_rad(), yaw);
}

#[test]
fn a_pose_anchored_policy_turns_with_the_ground_truth_yaw_and_a_point_anchored_one_does_not() {
    use kisgmm_core::{Anchoring, GripperCommand, Observation, Policy, RefPointSource, SkillPolicy};
    let skill = fitted(0);
    // A hand pointing down (tool z along -z) with its x axis along world x.
    let down = [1.0, 0.0, 0.0, 0.0];
    let obs = |yaw: Option<f64>| Observation {
        ee_pos_in_world: [0.05, -0.1, 0.5],
        ee_quat_in_world: down,
        joint_pos_rad: vec![0.0; 7],
        joint_vel_rad_s: vec![0.0; 7],
        gripper_width_m: 0.0,
        wrist: None,
        ref_point_in_world: Some([0.0, 0.0, 0.4]),
        ref_yaw_rad: yaw,
    };
    let first = obs(Some(0.4));
    let mut point = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, GripperCommand::Close);
    point.reset(&first).unwrap();
    assert_eq!(point.skill().ref_yaw_rad(), 0.0);
    assert_eq!(point.act(&first).unwrap().ee_yaw_rate_rad_s, 0.0);
    let mut pose = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, GripperCommand::Close)
        .with_anchoring(Anchoring::Pose);
    pose.reset(&first).unwrap();
    assert_eq!(pose.skill().ref_yaw_rad(), 0.4);
    // The hand turns toward the object's yaw (counter-clockwise), capped.
    let a = pose.act(&first).unwrap();
    assert!(
        a.ee_yaw_rate_rad_s > 1.0 && a.ee_yaw_rate_rad_s <= 1.5,
        "{}",
        a.ee_yaw_rate_rad_s
    );
    // An object without a heading (no ground-truth yaw): the pose is the point, the hand holds.
    let round = obs(None);
    let mut pose = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, GripperCommand::Close)
        .with_anchoring(Anchoring::Pose);
    pose.reset(&round).unwrap();
    assert_eq!(pose.skill().ref_yaw_rad(), 0.0);
    let (a, b) = (pose.act(&round).unwrap(), point.act(&round).unwrap());
    assert_eq!(a, b);
}

#[test]
fn the_hand_yaw_is_the_heading_of_its_x_axis() {
    // Pointing down, then turned about the vertical by 0.3 rad.
    let down = kisgmm_core::nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let turned = kisgmm_core::nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3) * down;
    let q = |u: kisgmm_core::nalgebra::UnitQuaternion<f64>| [u.i, u.j, u.k, u.w];
    assert!(kisgmm_core::hand_yaw_rad(q(down)).abs() < 1e-12);
    assert!((kisgmm_core::hand_yaw_rad(q(turned)) - 0.3).abs() < 1e-12);
    // The short way round, capped.
    assert!((kisgmm_core::hand_yaw_rate_toward(0.1, 0.0) - 0.4).abs() < 1e-12);
    // From -3.1 to 3.1 rad is 0.083 rad clockwise, not 6.2 counter-clockwise.
    let r = kisgmm_core::hand_yaw_rate_toward(3.1, -3.1);
    assert!((r - 4.0 * (6.2 - std::f64::consts::TAU)).abs() < 1e-9, "{r}");
    assert_eq!(kisgmm_core::hand_yaw_rate_toward(1.0, 0.0), 1.5);
}
