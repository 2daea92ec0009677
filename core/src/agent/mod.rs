//! Agents acting in an environment: the policy contract and the GMM skill as a policy, the
//! trial loop that measures success, and SAC-GMM, which refines a skill's mixture from
//! sparse success.
pub(crate) mod evaluate;
pub(crate) mod policy;
pub(crate) mod refine;
pub(crate) mod sacgmm;

pub use evaluate::{EvalReport, KeyAccuracy, MAX_TRIALS, TrialResult, check_trials, evaluate};
pub use policy::{Anchoring, Policy, RefPointSource, SkillPolicy};
pub use refine::GmmDeltaConfig;
pub use sacgmm::{Decision, DecisionWatch, NoPerception, Perception, SacGmmAgent, SacGmmConfig, SacGmmState};
