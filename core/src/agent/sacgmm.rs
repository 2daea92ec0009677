//! SAC-GMM: a SAC agent refines a GMM skill from sparse success. Each episode holds
//! `decisions` decisions of `steps_per_decision` control steps; at each decision the agent
//! sees the end-effector position relative to the skill's reference point and picks a change
//! of the initial mixture's means; the changed skill then drives the arm until the next
//! decision. The reward is 1 on success, which ends the episode.
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::agent::evaluate::TrialResult;
use crate::agent::policy::{Anchoring, Policy, RefPointSource, SkillPolicy};
use crate::agent::refine::GmmDeltaConfig;
use crate::env::{Env, GripperCommand, Observation, ResetOptions};
use crate::error::{Error, Result};
use crate::nn::sac::{ReplayBuffer, Sac, SacConfig, SacLosses};
use crate::skill::Skill;

/// Settings of SAC-GMM refinement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacGmmConfig {
    pub decisions: usize,
    pub steps_per_decision: usize,
    pub delta: GmmDeltaConfig,
    /// The SAC agent; its obs_dim and action_dim are set from the skill.
    pub sac: SacConfig,
    /// Decisions with random actions before SAC acts.
    pub warmup_decisions: usize,
    /// Spread of the warm-up actions around 0.
    pub warmup_std: f64,
    pub updates_per_decision: usize,
}

impl Default for SacGmmConfig {
    fn default() -> Self {
        SacGmmConfig {
            decisions: 4,
            steps_per_decision: 16,
            delta: GmmDeltaConfig::default(),
            // The authors' code: fixed temperature 0.002 for a 0/1 reward.
            sac: SacConfig {
                batch_size: 64,
                alpha: crate::nn::sac::AlphaConfig::Fixed { alpha: 0.002 },
                ..SacConfig::default()
            },
            warmup_decisions: 32,
            warmup_std: 0.3,
            updates_per_decision: 1,
        }
    }
}

/// The most decisions per episode and control steps per decision a config may ask for (the
/// paper's agents take 4 x 16 or so; the limits keep a typo from sizing an episode).
pub const MAX_DECISIONS: usize = 1000;
pub const MAX_STEPS_PER_DECISION: usize = 10_000;

impl SacGmmConfig {
    /// Checks every setting; an error names its key (`decisions`, `sac.actor_lr`).
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_DECISIONS).contains(&self.decisions) {
            return Err(Error::setting(
                "decisions",
                format!("{}: an episode needs 1..={MAX_DECISIONS} decisions", self.decisions),
            ));
        }
        if !(1..=MAX_STEPS_PER_DECISION).contains(&self.steps_per_decision) {
            return Err(Error::setting(
                "steps_per_decision",
                format!("{}: must lie in 1..={MAX_STEPS_PER_DECISION}", self.steps_per_decision),
            ));
        }
        if self.updates_per_decision > 1000 {
            return Err(Error::setting(
                "updates_per_decision",
                format!("{}: at most 1000", self.updates_per_decision),
            ));
        }
        if !(self.warmup_std >= 0.0 && self.warmup_std.is_finite()) {
            return Err(Error::setting(
                "warmup_std",
                format!("{}: must be finite and not negative", self.warmup_std),
            ));
        }
        let d = &self.delta;
        let range = |r: f64| r.is_finite() && r >= 0.0;
        for (key, v) in [
            ("mean_range", d.mean_range),
            ("velocity_range", d.velocity_range.unwrap_or(0.0)),
            ("prior_range", d.prior_range),
        ] {
            if !range(v) {
                return Err(Error::setting(
                    format!("delta.{key}"),
                    format!("{v}: must be finite and not negative"),
                ));
            }
        }
        self.sac.validate().map_err(|e| e.under("sac"))
    }
}

/// A GMM skill refined by SAC.
pub struct SacGmmAgent {
    cfg: SacGmmConfig,
    initial: Skill,
    ref_point: RefPointSource,
    gripper: GripperCommand,
    sac: Sac,
    buffer: ReplayBuffer,
    decisions_seen: usize,
    pub last_losses: Option<SacLosses>,
    watch: Option<DecisionWatch>,
    anchoring: Anchoring,
}

/// One decision of an episode, as a viewer sees it.
#[derive(Clone, Debug)]
pub struct Decision {
    /// Of the episode, from 0, and the control steps before it.
    pub index: usize,
    pub step: usize,
    /// The action in [-1, 1].
    pub action: Vec<f32>,
    /// What the action did to each component's mean (its GMM dimensions, relative to x*).
    pub mean_deltas: Vec<Vec<f64>>,
    /// The refined skill, anchored where it drives the hand from here.
    pub skill: Skill,
}

/// The decisions an agent takes, queued for a viewer that drains them (a recording).
#[derive(Clone, Debug, Default)]
pub struct DecisionWatch(std::sync::Arc<std::sync::Mutex<Vec<Decision>>>);

impl DecisionWatch {
    /// The decisions since the last call, oldest first.
    pub fn take(&self) -> Vec<Decision> {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn push(&self, d: Decision) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(d);
    }
}

/// SAC's state: the hand relative to the anchor, in the skill's frame (turned back by the
/// anchor's yaw where the skill is pose-anchored; the world's axes, exactly, at yaw 0), then
/// the perception's features.
fn features(obs: &Observation, ref_point: &Vector3<f64>, yaw_rad: f64, extra: &[f32]) -> Vec<f32> {
    let x = crate::math::turn_about_vertical(Vector3::from(obs.ee_pos_in_world) - ref_point, -yaw_rad);
    let mut f: Vec<f32> = x.iter().map(|v| *v as f32).collect();
    f.extend_from_slice(extra);
    f
}

/// What the agent perceives at each decision beyond the end-effector position: image
/// features, a keypoint estimate. `decision` may also re-anchor the skill (KIS-GMM grounds
/// it at the detector's running average); None keeps the anchor the episode started with.
pub trait Perception {
    /// Length of the extra features.
    fn extra_dim(&self) -> usize;
    /// At the start of an episode (forget per-episode state).
    fn begin_episode(&mut self) {}
    /// At a decision, after `step` control steps of the episode (0 at its start).
    fn decision(
        &mut self,
        env: &mut dyn Env,
        obs: &Observation,
        step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)>;
    /// After control step `step` (counted from 1 over the episode) between two decisions:
    /// may re-anchor the skill for the rest of the segment (KIS-GMM folds more of KEY's
    /// predictions into its running average). The SAC action is not changed.
    fn between_decisions(
        &mut self,
        _env: &mut dyn Env,
        _obs: &Observation,
        _step: usize,
    ) -> Result<Option<Vector3<f64>>> {
        Ok(None)
    }
    /// At the end of an episode, with its outcome.
    fn end_episode(&mut self, _success: bool) -> Result<()> {
        Ok(())
    }
    /// The object's yaw (rad) as perceived so far this episode, for a pose-anchored skill;
    /// None keeps the yaw the episode started with.
    fn anchor_yaw_rad(&self) -> Option<f64> {
        None
    }
}

/// No perception: the observation is the end-effector position alone.
pub struct NoPerception;

impl Perception for NoPerception {
    fn extra_dim(&self) -> usize {
        0
    }

    fn decision(
        &mut self,
        _env: &mut dyn Env,
        _obs: &Observation,
        _step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)> {
        Ok((Vec::new(), None))
    }
}

/// The agent's learning state beyond its tensors, for checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacGmmState {
    pub decisions_seen: usize,
    pub sac_rng: crate::data::checkpoint::RngState,
}

impl SacGmmAgent {
    pub fn new(
        skill: Skill,
        ref_point: RefPointSource,
        gripper: GripperCommand,
        mut cfg: SacGmmConfig,
        extra_obs_dim: usize,
    ) -> Result<Self> {
        cfg.validate()?;
        cfg.sac.obs_dim = 3 + extra_obs_dim;
        cfg.sac.action_dim = cfg.delta.action_dim(skill.gmm());
        let sac = Sac::new(cfg.sac.clone(), crate::nn::torch::compute_device())?;
        let buffer = ReplayBuffer::new(cfg.sac.obs_dim, cfg.sac.action_dim, cfg.sac.replay_capacity);
        Ok(SacGmmAgent {
            cfg,
            initial: skill,
            ref_point,
            gripper,
            sac,
            buffer,
            decisions_seen: 0,
            last_losses: None,
            watch: None,
            anchoring: Anchoring::Point,
        })
    }

    /// Whether episodes anchor the skill at the object's point or its pose (the skill's frame
    /// turned with the ground truth's or the perception's yaw).
    pub fn set_anchoring(&mut self, anchoring: Anchoring) {
        self.anchoring = anchoring;
    }

    /// Queue every decision taken from now on to `watch` (None: stop).
    pub fn set_decision_watch(&mut self, watch: Option<DecisionWatch>) {
        self.watch = watch;
    }

    /// Where episodes take the skill's starting anchor from.
    pub fn set_ref_point_source(&mut self, r: RefPointSource) {
        self.ref_point = r;
    }

    pub fn sac(&self) -> &Sac {
        &self.sac
    }

    pub fn config(&self) -> &SacGmmConfig {
        &self.cfg
    }

    pub fn initial_skill(&self) -> &Skill {
        &self.initial
    }

    /// The agent's tensors (SAC and its replay buffer) under `prefix`.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, tch::Tensor)> {
        let mut out = self.sac.state_tensors(&format!("{prefix}.sac"));
        out.extend(self.buffer.state_tensors(&format!("{prefix}.replay")));
        out
    }

    pub fn state(&self) -> SacGmmState {
        SacGmmState {
            decisions_seen: self.decisions_seen,
            sac_rng: self.sac.rng_state(),
        }
    }

    /// Puts SAC's noise generator back to `s` (taken with [`Sac::rng_state`]).
    pub fn set_rng_state(&mut self, s: &crate::data::RngState) {
        self.sac.set_rng_state(s);
    }

    /// Restores what `state_tensors` and `state` saved.
    pub fn load_state(
        &mut self,
        prefix: &str,
        t: &std::collections::BTreeMap<String, tch::Tensor>,
        s: &SacGmmState,
    ) -> Result<()> {
        self.sac.load_state_tensors(&format!("{prefix}.sac"), t)?;
        self.buffer.load_state_tensors(&format!("{prefix}.replay"), t)?;
        self.decisions_seen = s.decisions_seen;
        self.sac.set_rng_state(&s.sac_rng);
        Ok(())
    }

    /// Runs one episode. With `learn`, actions explore (random during warm-up), transitions
    /// go to the replay buffer and SAC updates after each decision; without, actions are the
    /// deterministic policy's.
    pub fn run_episode(
        &mut self,
        env: &mut dyn Env,
        seed: u64,
        options: &ResetOptions,
        learn: bool,
        perception: &mut dyn Perception,
    ) -> Result<TrialResult> {
        if perception.extra_dim() + 3 != self.cfg.sac.obs_dim {
            return Err(Error::arg(
                "perception",
                format!(
                    "gives {} extra features, the agent was built for {}",
                    perception.extra_dim(),
                    self.cfg.sac.obs_dim - 3
                ),
            ));
        }
        let mut obs = env.reset(seed, options)?;
        let mut policy =
            SkillPolicy::new(self.initial.clone(), self.ref_point, self.gripper).with_anchoring(self.anchoring);
        policy.reset(&obs)?;
        let hand_home_yaw_rad = crate::env::hand_yaw_rad(obs.ee_quat_in_world);
        let mut anchor = policy.skill().ref_point_in_world();
        let mut yaw = policy.skill().ref_yaw_rad();
        let pose = self.anchoring == Anchoring::Pose;
        let perceived_yaw = |p: &dyn Perception, yaw: f64| if pose { p.anchor_yaw_rad().unwrap_or(yaw) } else { yaw };
        perception.begin_episode();
        let (mut extra, a0) = perception.decision(env, &obs, 0)?;
        if let Some(a) = a0 {
            anchor = a;
            yaw = perceived_yaw(perception, yaw);
        }
        let mut steps = 0;
        let mut success = false;
        for d in 0..self.cfg.decisions {
            let s = features(&obs, &anchor, yaw, &extra);
            let action: Vec<f32> = if learn && self.decisions_seen < self.cfg.warmup_decisions {
                self.random_action(seed, d)
            } else {
                self.sac.act(&s, !learn)?
            };
            let gmm = self.cfg.delta.apply(self.initial.gmm(), &action)?;
            let refined = self.initial.with_gmm(gmm)?;
            if let Some(w) = &self.watch {
                let (before, after) = (self.initial.gmm(), refined.gmm());
                w.push(Decision {
                    index: d,
                    step: steps,
                    action: action.clone(),
                    mean_deltas: (0..before.n_components())
                        .map(|k| before.mean(k).iter().zip(after.mean(k)).map(|(a, b)| b - a).collect())
                        .collect(),
                    skill: refined.with_ref_point_in_world(anchor).with_ref_yaw_rad(yaw),
                });
            }
            // The segment's skill, anchored where KEY (or the env) puts the reference point.
            let (gripper, anchoring) = (self.gripper, self.anchoring);
            let hold = |anchor: Vector3<f64>, yaw: f64| {
                SkillPolicy::new(
                    refined.with_ref_point_in_world(anchor).with_ref_yaw_rad(yaw),
                    RefPointSource::Demo,
                    gripper,
                )
                .with_anchoring(anchoring)
                .with_hand_home_yaw_rad(hand_home_yaw_rad)
            };
            let mut held = hold(anchor, yaw);
            held.reset(&obs)?;
            let mut reward = 0.0;
            let mut done = false;
            for k in 0..self.cfg.steps_per_decision {
                let r = env.step(&held.act(&obs)?)?;
                steps += 1;
                obs = r.observation;
                if r.success {
                    success = true;
                    reward = 1.0;
                }
                if r.done {
                    done = true;
                    break;
                }
                if k + 1 < self.cfg.steps_per_decision {
                    if let Some(a) = perception.between_decisions(env, &obs, steps)? {
                        anchor = a;
                        yaw = perceived_yaw(perception, yaw);
                        held = hold(anchor, yaw);
                        held.reset(&obs)?;
                    }
                }
            }
            let last = done || d + 1 == self.cfg.decisions;
            if !last {
                let (e, a) = perception.decision(env, &obs, steps)?;
                extra = e;
                if let Some(a) = a {
                    anchor = a;
                    yaw = perceived_yaw(perception, yaw);
                }
            }
            if learn {
                self.buffer.push(
                    &s,
                    &action,
                    reward,
                    &features(&obs, &anchor, yaw, &extra),
                    success || last,
                )?;
                self.decisions_seen += 1;
                if self.decisions_seen >= self.cfg.warmup_decisions {
                    for _ in 0..self.cfg.updates_per_decision {
                        self.last_losses = Some(self.sac.update(&self.buffer)?);
                    }
                }
            }
            if last {
                break;
            }
        }
        perception.end_episode(success)?;
        Ok(TrialResult { seed, success, steps })
    }

    /// A warm-up action: Gaussian around 0 (the unrefined skill) with `warmup_std`, clipped to
    /// [-1, 1], reproducible from the episode seed and decision.
    fn random_action(&self, seed: u64, decision: usize) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed.wrapping_mul(31).wrapping_add(decision as u64));
        (0..self.cfg.sac.action_dim)
            .map(|_| (rng.sample::<f32, _>(rand_distr::StandardNormal) * self.cfg.warmup_std as f32).clamp(-1.0, 1.0))
            .collect()
    }
}
