//! A skill: a Gaussian-mixture dynamical system over [x - x*, xdot] anchored at a reference
//! point x* in the world. Moving x* moves the whole motion with it, which is what transfer to
//! other scenes relies on.
use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::data::dataset::Demo;
use crate::data::fsio::write_bytes_atomic;
use crate::error::{Error, Result};
use crate::math::linalg;
use crate::math::stats::chi2_quantile;
use crate::skill::gmm::{Components, EmConfig, Gmm, GmmFit, fit_gmm_with_progress};
use crate::skill::gmr::Gmr;

pub const SKILL_FORMAT: &str = "kisgmm-skill";
pub const SKILL_VERSION: u32 = 1;
/// Position and velocity are 3-D each.
const STATE_DIM: usize = 3;

/// Turns demos into the skill's training rows [x - x*, xdot] (n x 6, row-major), with
/// xdot = (x[t+1] - x[t]) / dt and xdot = 0 at each demo's last step.
pub fn skill_samples(demos: &[Demo], dt_secs: f64) -> Vec<f64> {
    let mut rows = Vec::with_capacity(demos.iter().map(|d| d.len() * 6).sum());
    for d in demos {
        let n = d.len();
        for t in 0..n {
            let p = d.ee_pos_in_world[t];
            for j in 0..3 {
                rows.push(p[j] - d.ref_point_in_world[j]);
            }
            for j in 0..3 {
                rows.push(if t + 1 < n {
                    (d.ee_pos_in_world[t + 1][j] - p[j]) / dt_secs
                } else {
                    0.0
                });
            }
        }
    }
    rows
}

/// How a skill is fitted from demos.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkillFitConfig {
    pub components: Components,
    pub em: EmConfig,
}

impl Default for SkillFitConfig {
    fn default() -> Self {
        SkillFitConfig {
            components: Components::Fixed(3),
            em: EmConfig::default(),
        }
    }
}

/// What the fit saw and found, kept with the skill.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillStats {
    pub n_demos: usize,
    pub n_samples: usize,
    pub log_likelihood: f64,
    pub mean_log_likelihood: f64,
    pub bic: f64,
    pub bic_by_k: Vec<(usize, f64)>,
    pub em_iterations: usize,
    pub em_converged: bool,
    pub fit: SkillFitConfig,
    /// Mean and standard deviation of the demos' first positions relative to x*.
    pub start_offset_mean: [f64; 3],
    pub start_offset_std: [f64; 3],
    /// Mean of the demos' last positions relative to x* (0 for goal-centred demos).
    pub goal_offset: [f64; 3],
    /// Median demo length in control steps.
    pub demo_steps: usize,
}

/// A skill learned from demonstrations.
#[derive(Clone, Debug)]
pub struct Skill {
    name: String,
    ref_point_in_world: Vector3<f64>,
    /// How far the skill's frame is turned about the vertical through x* (rad): 0 as the
    /// demos were recorded; a pose-anchored skill turns with its object. Not stored in the
    /// skill file (it is where the object stands in one episode, not part of the skill).
    ref_yaw_rad: f64,
    dt_secs: f64,
    gmm: Gmm,
    gmr: Gmr,
    stats: SkillStats,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SkillFile {
    format: String,
    version: u32,
    name: String,
    ref_point_in_world: [f64; 3],
    dt_secs: f64,
    gmm: Gmm,
    stats: SkillStats,
}

impl Skill {
    /// Fits a skill to `demos` recorded at `control_hz`. Its reference point is the mean of
    /// the demos' reference points.
    pub fn fit(name: &str, demos: &[Demo], control_hz: f64, cfg: &SkillFitConfig) -> Result<(Skill, GmmFit)> {
        Self::fit_with_progress(name, demos, control_hz, cfg, &mut |_, _| {})
    }

    /// As [`Skill::fit`], reporting each number of components tried as `(k, bic)`.
    pub fn fit_with_progress(
        name: &str,
        demos: &[Demo],
        control_hz: f64,
        cfg: &SkillFitConfig,
        progress: &mut dyn FnMut(usize, f64),
    ) -> Result<(Skill, GmmFit)> {
        if demos.is_empty() {
            return Err(Error::arg("demos", "no demos to fit a skill to"));
        }
        if !(control_hz.is_finite() && control_hz > 0.0) {
            return Err(Error::arg("control_hz", format!("{control_hz}")));
        }
        let dt_secs = 1.0 / control_hz;
        let rows = skill_samples(demos, dt_secs);
        let fit = fit_gmm_with_progress(&rows, 2 * STATE_DIM, cfg.components, &cfg.em, progress)?;
        let n = demos.len() as f64;
        let mut ref_point = Vector3::zeros();
        let mut start_mean = [0.0; 3];
        let mut start_sq = [0.0; 3];
        let mut goal = [0.0; 3];
        for d in demos {
            let r = d.ref_point_in_world;
            let (first, last) = (d.ee_pos_in_world[0], d.ee_pos_in_world[d.len() - 1]);
            for j in 0..3 {
                ref_point[j] += r[j] / n;
                let s = first[j] - r[j];
                start_mean[j] += s / n;
                start_sq[j] += s * s / n;
                goal[j] += (last[j] - r[j]) / n;
            }
        }
        let start_std = std::array::from_fn(|j| (start_sq[j] - start_mean[j] * start_mean[j]).max(0.0).sqrt());
        let mut lens: Vec<usize> = demos.iter().map(Demo::len).collect();
        lens.sort_unstable();
        let stats = SkillStats {
            n_demos: demos.len(),
            n_samples: rows.len() / 6,
            log_likelihood: fit.log_likelihood,
            mean_log_likelihood: fit.mean_log_likelihood,
            bic: fit.bic,
            bic_by_k: fit.bic_by_k.clone(),
            em_iterations: fit.iterations,
            em_converged: fit.converged,
            fit: cfg.clone(),
            start_offset_mean: start_mean,
            start_offset_std: start_std,
            goal_offset: goal,
            demo_steps: lens[lens.len() / 2],
        };
        let skill = Skill::from_gmm(name, fit.gmm.clone(), ref_point, dt_secs, stats)?;
        Ok((skill, fit))
    }

    /// A skill from an existing mixture over [x - x*, xdot].
    pub fn from_gmm(
        name: &str,
        gmm: Gmm,
        ref_point_in_world: Vector3<f64>,
        dt_secs: f64,
        stats: SkillStats,
    ) -> Result<Skill> {
        if gmm.dim() != 2 * STATE_DIM {
            return Err(Error::arg(
                "skill mixture",
                format!("needs dimension 6, has {}", gmm.dim()),
            ));
        }
        if !ref_point_in_world.iter().all(|v| v.is_finite()) || !(dt_secs > 0.0 && dt_secs.is_finite()) {
            return Err(Error::arg(
                "skill",
                "reference point and dt_secs must be finite, dt_secs > 0",
            ));
        }
        let gmr = Gmr::new(&gmm, STATE_DIM)?;
        Ok(Skill {
            name: name.to_string(),
            ref_point_in_world,
            ref_yaw_rad: 0.0,
            dt_secs,
            gmm,
            gmr,
            stats,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn gmm(&self) -> &Gmm {
        &self.gmm
    }

    pub fn stats(&self) -> &SkillStats {
        &self.stats
    }

    pub fn dt_secs(&self) -> f64 {
        self.dt_secs
    }

    pub fn ref_point_in_world(&self) -> Vector3<f64> {
        self.ref_point_in_world
    }

    /// Re-anchors the skill: the whole motion moves with the reference point.
    pub fn set_ref_point_in_world(&mut self, p: Vector3<f64>) {
        self.ref_point_in_world = p;
    }

    /// The same skill anchored at another reference point.
    pub fn with_ref_point_in_world(&self, p: Vector3<f64>) -> Skill {
        let mut s = self.clone();
        s.ref_point_in_world = p;
        s
    }

    /// How far the skill's frame is turned about the vertical through x* (rad).
    pub fn ref_yaw_rad(&self) -> f64 {
        self.ref_yaw_rad
    }

    /// Turns the skill's frame about the vertical through x*: the whole motion turns with the
    /// object it was demonstrated on (a pose-anchored skill).
    pub fn set_ref_yaw_rad(&mut self, yaw_rad: f64) {
        self.ref_yaw_rad = yaw_rad;
    }

    /// The same skill with its frame turned by `yaw_rad` about the vertical through x*.
    pub fn with_ref_yaw_rad(&self, yaw_rad: f64) -> Skill {
        let mut s = self.clone();
        s.ref_yaw_rad = yaw_rad;
        s
    }

    /// The same skill with another mixture (same dimension), for refinement agents.
    pub fn with_gmm(&self, gmm: Gmm) -> Result<Skill> {
        let mut s = Skill::from_gmm(
            &self.name,
            gmm,
            self.ref_point_in_world,
            self.dt_secs,
            self.stats.clone(),
        )?;
        s.ref_yaw_rad = self.ref_yaw_rad;
        Ok(s)
    }

    /// The turn of the skill's frame (None when it is not turned: the world's axes, exactly).
    fn frame_turn(&self) -> Option<nalgebra::Rotation3<f64>> {
        (self.ref_yaw_rad != 0.0).then(|| nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), self.ref_yaw_rad))
    }

    /// A world position in the skill's frame: relative to x*, turned back by the frame's yaw.
    fn in_skill_frame(&self, pos_in_world: &Vector3<f64>) -> Vector3<f64> {
        let x = pos_in_world - self.ref_point_in_world;
        self.frame_turn().map_or(x, |r| r.inverse() * x)
    }

    /// The commanded velocity (m/s) at a position in the world: the GMR conditional mean.
    pub fn velocity(&self, pos_in_world: &Vector3<f64>) -> Vector3<f64> {
        let x = self.in_skill_frame(pos_in_world);
        let mut v = [0.0; 3];
        self.gmr.mean_into(x.as_slice(), &mut v);
        let v = Vector3::from(v);
        self.frame_turn().map_or(v, |r| r * v)
    }

    /// Mean and covariance (row-major 3x3) of p(xdot | x) at a position in the world.
    pub fn velocity_distribution(&self, pos_in_world: &Vector3<f64>) -> (Vector3<f64>, [f64; 9]) {
        let x = self.in_skill_frame(pos_in_world);
        let c = self.gmr.conditional(x.as_slice());
        let mean = Vector3::new(c.mean[0], c.mean[1], c.mean[2]);
        let Some(r) = self.frame_turn() else {
            let mut cov = [0.0; 9];
            cov.copy_from_slice(&c.covariance);
            return (mean, cov);
        };
        // Turned into the world: R S R^T.
        let s = nalgebra::Matrix3::from_row_slice(&c.covariance[..9]);
        let m = r.matrix() * s * r.matrix().transpose();
        let mut cov = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                cov[i * 3 + j] = m[(i, j)];
            }
        }
        (r * mean, cov)
    }

    /// A velocity drawn from p(xdot | x) inside its `confidence` region (e.g. 0.7: the
    /// ellipsoid holding 70% of the probability), by rejection.
    pub fn sample_velocity(&self, pos_in_world: &Vector3<f64>, confidence: f64, rng: &mut impl Rng) -> Vector3<f64> {
        let (mean, mut cov) = self.velocity_distribution(pos_in_world);
        let mut l = [0.0; 9];
        let mut jitter = 1e-12;
        while !linalg::cholesky(&cov, 3, &mut l) {
            for i in 0..3 {
                cov[i * 4] += jitter;
            }
            jitter *= 10.0;
            if jitter > 1.0 {
                return mean;
            }
        }
        let r2 = chi2_quantile(3, confidence.clamp(1e-6, 1.0 - 1e-9));
        let z = loop {
            let z: [f64; 3] = std::array::from_fn(|_| rng.sample(StandardNormal));
            if z.iter().map(|v| v * v).sum::<f64>() <= r2 {
                break z;
            }
        };
        let mut v = mean;
        for i in 0..3 {
            for j in 0..=i {
                v[i] += l[i * 3 + j] * z[j];
            }
        }
        v
    }

    /// Integrates the field from `start_in_world` for `steps` control steps (explicit Euler at
    /// the skill's dt). Returns steps + 1 positions, the start first.
    pub fn rollout(&self, start_in_world: Vector3<f64>, steps: usize) -> Vec<Vector3<f64>> {
        let mut p = start_in_world;
        let mut out = Vec::with_capacity(steps + 1);
        out.push(p);
        for _ in 0..steps {
            p += self.velocity(&p) * self.dt_secs;
            out.push(p);
        }
        out
    }

    /// As [`Skill::rollout`] with velocities sampled in the confidence region, seeded.
    pub fn rollout_stochastic(
        &self,
        start_in_world: Vector3<f64>,
        steps: usize,
        confidence: f64,
        seed: u64,
    ) -> Vec<Vector3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = start_in_world;
        let mut out = vec![p];
        for _ in 0..steps {
            p += self.sample_velocity(&p, confidence, &mut rng) * self.dt_secs;
            out.push(p);
        }
        out
    }

    /// Where rollouts should end: x* plus the demos' mean end offset (in the demos' frame: a
    /// turned frame does not turn it, nor the start statistics).
    pub fn target_in_world(&self) -> Vector3<f64> {
        self.ref_point_in_world + Vector3::from(self.stats.goal_offset)
    }

    /// Rolls the field out from perturbed starts around the demos' mean start and reports
    /// how close each rollout gets to the target.
    pub fn check_convergence(&self, cfg: &ConvergenceConfig) -> ConvergenceReport {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let steps = if cfg.steps == 0 {
            3 * self.stats.demo_steps.max(1)
        } else {
            cfg.steps
        };
        let target = self.target_in_world();
        let start_mean = self.ref_point_in_world + Vector3::from(self.stats.start_offset_mean);
        let mut final_dist_m = Vec::with_capacity(cfg.starts);
        let mut closest_to_ref_m = Vec::with_capacity(cfg.starts);
        for _ in 0..cfg.starts {
            let noise = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal) * cfg.start_noise_m);
            let path = self.rollout(start_mean + noise, steps);
            let last = path[path.len() - 1];
            final_dist_m.push(if last.iter().all(|v| v.is_finite()) {
                (last - target).norm()
            } else {
                f64::INFINITY
            });
            closest_to_ref_m.push(
                path.iter()
                    .map(|p| (p - self.ref_point_in_world).norm())
                    .fold(f64::INFINITY, f64::min),
            );
        }
        let reached = final_dist_m.iter().filter(|&&d| d <= cfg.tolerance_m).count();
        ConvergenceReport {
            target_in_world: target.into(),
            steps,
            tolerance_m: cfg.tolerance_m,
            reached,
            final_dist_m,
            closest_to_ref_m,
        }
    }

    /// Saves the skill as a versioned JSON file, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let file = SkillFile {
            format: SKILL_FORMAT.into(),
            version: SKILL_VERSION,
            name: self.name.clone(),
            ref_point_in_world: self.ref_point_in_world.into(),
            dt_secs: self.dt_secs,
            gmm: self.gmm.clone(),
            stats: self.stats.clone(),
        };
        let text = serde_json::to_string_pretty(&file)
            .map_err(|e| Error::Numerical(format!("cannot serialise skill: {e}")))?;
        write_bytes_atomic(path, text.as_bytes())
    }

    /// Loads and validates a skill file.
    pub fn load(path: &Path) -> Result<Skill> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let probe: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::invalid(path, "file", format!("not JSON: {e}")))?;
        match probe.get("format").and_then(|v| v.as_str()) {
            Some(SKILL_FORMAT) => {}
            other => {
                return Err(Error::invalid(
                    path,
                    "format",
                    format!("{other:?}, expected \"{SKILL_FORMAT}\""),
                ));
            }
        }
        match probe.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v >= 1 && v <= SKILL_VERSION as u64 => {}
            other => {
                return Err(Error::invalid(
                    path,
                    "version",
                    format!("{other:?} is not supported (this kisgmm reads version {SKILL_VERSION})"),
                ));
            }
        }
        // Each field on its own first, so that an error names it (`dt_secs`, `gmm`: a short
        // covariance array), not the whole file.
        fn field<T: serde::de::DeserializeOwned>(probe: &serde_json::Value, path: &Path, key: &str) -> Result<()> {
            match probe.get(key) {
                Some(v) => T::deserialize(v)
                    .map(drop)
                    .map_err(|e| Error::invalid(path, key, e.to_string())),
                None => Err(Error::invalid(path, key, "missing")),
            }
        }
        field::<String>(&probe, path, "name")?;
        field::<[f64; 3]>(&probe, path, "ref_point_in_world")?;
        field::<f64>(&probe, path, "dt_secs")?;
        field::<Gmm>(&probe, path, "gmm")?;
        field::<SkillStats>(&probe, path, "stats")?;
        let file: SkillFile =
            serde_json::from_value(probe).map_err(|e| Error::invalid(path, "skill", e.to_string()))?;
        // The mixture was checked as it was read (Gmm deserialises through Gmm::new).
        Skill::from_gmm(
            &file.name,
            file.gmm,
            Vector3::from(file.ref_point_in_world),
            file.dt_secs,
            file.stats,
        )
        .map_err(|e| Error::invalid(path, "skill", e.to_string()))
    }
}

/// Settings of [`Skill::check_convergence`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConvergenceConfig {
    pub starts: usize,
    /// Standard deviation of the start perturbation per axis.
    pub start_noise_m: f64,
    /// Control steps per rollout; 0 means three times the median demo length.
    pub steps: usize,
    /// A rollout has converged when it ends this close to the target.
    pub tolerance_m: f64,
    pub seed: u64,
}

impl Default for ConvergenceConfig {
    fn default() -> Self {
        ConvergenceConfig {
            starts: 20,
            start_noise_m: 0.03,
            steps: 0,
            tolerance_m: 0.01,
            seed: 0,
        }
    }
}

/// The outcome of a convergence check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceReport {
    pub target_in_world: [f64; 3],
    pub steps: usize,
    pub tolerance_m: f64,
    /// How many rollouts ended within the tolerance.
    pub reached: usize,
    pub final_dist_m: Vec<f64>,
    /// Closest approach of each rollout to the reference point.
    pub closest_to_ref_m: Vec<f64>,
}

impl ConvergenceReport {
    pub fn starts(&self) -> usize {
        self.final_dist_m.len()
    }

    pub fn all_reached(&self) -> bool {
        self.reached == self.starts()
    }

    pub fn median_final_dist_m(&self) -> f64 {
        let mut v = self.final_dist_m.clone();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    }

    pub fn max_final_dist_m(&self) -> f64 {
        self.final_dist_m.iter().copied().fold(f64::NEG_INFINITY, f64::max)
    }
}
