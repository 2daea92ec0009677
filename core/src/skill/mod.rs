//! Skills as Gaussian-mixture dynamical systems: EM-fitted mixtures, Gaussian mixture
//! regression, the skill anchored at a reference point, and synthetic demonstrations. The
//! tasks a skill can be of ([`SkillKind`]) belong to the environment layer below, which
//! runs them; they are named here too.
pub(crate) mod gmm;
pub(crate) mod gmr;
pub(crate) mod model;
pub(crate) mod synth;

pub use crate::env::SkillKind;
pub use gmm::{Components, EmConfig, Gmm, GmmFit, fit_gmm, fit_gmm_with_progress};
pub use gmr::{Conditional, Gmr};
pub use model::{
    ConvergenceConfig, ConvergenceReport, SKILL_FORMAT, SKILL_VERSION, Skill, SkillFitConfig, SkillStats, skill_samples,
};
pub use synth::{LinearDemoConfig, linear_system_demos};
