//! A target scene as an agent meets it: the ground truth is taken out of every observation,
//! and only the harness that wraps the scene keeps a probe to measure the detector with.
use crate::env::contract::{Action, CameraFrame, Env, Observation, ResetOptions, StepResult};
use crate::error::Result;

/// A target scene as an agent meets it: the ground truth is taken out of every observation
/// before the agent sees it, and the wrapped env cannot be reached through this type, so
/// nothing an agent does with it can read the reference point. The harness that builds one
/// also gets a [`GroundTruthProbe`] to measure the detector against; agents never hold it.
///
/// ```compile_fail
/// # fn f(t: kisgmm_core::TargetEnv<Box<dyn kisgmm_core::Env>>) {
/// let _ = t.inner; // private: the wrapped env (and its ground truth) is out of reach
/// # }
/// ```
pub struct TargetEnv<E> {
    inner: E,
    probe: GroundTruthProbe,
}

/// The ground truth a [`TargetEnv`] withheld from its last observation, for measurement
/// (KEY's error in a target scene) by the harness only.
#[derive(Clone, Debug, Default)]
pub struct GroundTruthProbe(std::sync::Arc<std::sync::Mutex<(Option<[f64; 3]>, Option<f64>)>>);

impl GroundTruthProbe {
    /// The reference point behind the latest observation, if the scene has one.
    pub fn latest(&self) -> Option<[f64; 3]> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).0
    }

    /// The object's yaw behind the latest observation, if the scene has one.
    pub fn latest_yaw_rad(&self) -> Option<f64> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).1
    }

    fn set(&self, p: Option<[f64; 3]>, yaw_rad: Option<f64>) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = (p, yaw_rad);
    }
}

impl<E: Env> TargetEnv<E> {
    pub fn new(inner: E) -> (Self, GroundTruthProbe) {
        let probe = GroundTruthProbe::default();
        (
            TargetEnv {
                inner,
                probe: probe.clone(),
            },
            probe,
        )
    }

    fn withhold(&self, mut obs: Observation) -> Observation {
        self.probe.set(obs.ref_point_in_world.take(), obs.ref_yaw_rad.take());
        obs
    }
}

impl<E: Env> Env for TargetEnv<E> {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> Result<Observation> {
        let obs = self.inner.reset(seed, options)?;
        Ok(self.withhold(obs))
    }

    fn step(&mut self, action: &Action) -> Result<StepResult> {
        let mut r = self.inner.step(action)?;
        r.observation = self.withhold(r.observation);
        Ok(r)
    }

    fn control_hz(&self) -> f64 {
        self.inner.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.inner.max_steps()
    }

    fn wrist_frame(&mut self) -> Result<Option<CameraFrame>> {
        self.inner.wrist_frame()
    }
}
