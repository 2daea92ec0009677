//! Synthetic demonstrations: a point mass driven by a noisy stable linear system towards a
//! reference point. They stand in for recorded demos where no robot or simulation is at hand
//! (the quick start, benchmarks, tests).
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::data::dataset::{DatasetInfo, Demo};

/// Settings of [`linear_system_demos`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinearDemoConfig {
    pub count: usize,
    pub steps: usize,
    pub control_hz: f64,
    pub ref_point_in_world: [f64; 3],
    /// Mean start relative to the reference point (CALVIN's drawer offset by default).
    pub start_offset: [f64; 3],
    /// Standard deviation of the start per axis.
    pub start_noise_m: f64,
    /// Standard deviation of the position noise added at each step.
    pub process_noise_m: f64,
    pub seed: u64,
}

impl Default for LinearDemoConfig {
    fn default() -> Self {
        LinearDemoConfig {
            count: 10,
            steps: 64,
            control_hz: 30.0,
            ref_point_in_world: [0.1, -0.17, 0.35],
            start_offset: [-0.10, 0.07, 0.15],
            start_noise_m: 0.03,
            process_noise_m: 0.0005,
            seed: 0,
        }
    }
}

impl LinearDemoConfig {
    /// The system matrix A of xdot = A (x - x*): a stable spiral in x-y, a decay in z.
    pub fn system_matrix() -> Matrix3<f64> {
        Matrix3::new(-2.5, 1.5, 0.0, -1.5, -2.5, 0.0, 0.0, 0.0, -3.0)
    }

    /// Checks every setting; an error names it (`steps`).
    pub fn validate(&self) -> crate::error::Result<()> {
        use crate::error::Error;
        let max = crate::data::dataset::MAX_DEMO_SAMPLES;
        if !(2..=max).contains(&self.steps) {
            return Err(Error::setting(
                "steps",
                format!("{}: a demo needs 2..={max} steps", self.steps),
            ));
        }
        if !(1..=100_000).contains(&self.count) {
            return Err(Error::setting(
                "count",
                format!("{}: must lie in 1..=100000", self.count),
            ));
        }
        if !(self.control_hz > 0.0 && self.control_hz <= 10_000.0) {
            return Err(Error::setting(
                "control_hz",
                format!("{}: must lie in (0, 10000] Hz", self.control_hz),
            ));
        }
        let distance = |v: f64| (0.0..=crate::env::MAX_RESET_NOISE_M).contains(&v);
        if !distance(self.start_noise_m) || !distance(self.process_noise_m) {
            return Err(Error::setting(
                "start_noise_m",
                "start_noise_m and process_noise_m must be distances in [0, 1] m",
            ));
        }
        if !self
            .ref_point_in_world
            .iter()
            .chain(&self.start_offset)
            .all(|v| v.is_finite())
        {
            return Err(Error::setting(
                "ref_point_in_world",
                "ref_point_in_world and start_offset must be finite",
            ));
        }
        Ok(())
    }

    pub fn dataset_info(&self) -> DatasetInfo {
        DatasetInfo {
            skill: "reach".into(),
            scene: "synthetic".into(),
            control_hz: self.control_hz,
            robot: "point-mass".into(),
            camera: None,
        }
    }
}

/// Demos of xdot = A (x - x*) plus noise, integrated at the control rate.
pub fn linear_system_demos(cfg: &LinearDemoConfig) -> Vec<Demo> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let a = LinearDemoConfig::system_matrix();
    let dt = 1.0 / cfg.control_hz;
    let r = Vector3::from(cfg.ref_point_in_world);
    (0..cfg.count)
        .map(|_| {
            let mut x = Vector3::from(cfg.start_offset)
                + Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal) * cfg.start_noise_m);
            let mut pos = Vec::with_capacity(cfg.steps);
            for _ in 0..cfg.steps {
                pos.push((r + x).into());
                let noise = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal) * cfg.process_noise_m);
                x += a * x * dt + noise;
            }
            Demo {
                t_secs: (0..cfg.steps).map(|i| i as f64 * dt).collect(),
                ee_pos_in_world: pos,
                ee_quat_in_world: vec![[0.0, 0.0, 0.0, 1.0]; cfg.steps],
                gripper_width_m: vec![0.08; cfg.steps],
                n_joints: 0,
                joint_pos_rad: Vec::new(),
                ref_point_in_world: cfg.ref_point_in_world,
                wrist: None,
            }
        })
        .collect()
}
