//! Skills as Gaussian-mixture dynamical systems: EM-fitted mixtures, Gaussian mixture
//! regression, the skill anchored at a reference point, the known skill kinds, and synthetic
//! demonstrations.
pub(crate) mod gmm;
pub(crate) mod gmr;
pub(crate) mod kind;
pub(crate) mod model;
pub(crate) mod synth;

pub use gmm::{Components, EmConfig, Gmm, GmmFit, fit_gmm, fit_gmm_with_progress};
pub use gmr::{Conditional, Gmr};
pub use kind::SkillKind;
pub use model::{
    ConvergenceConfig, ConvergenceReport, SKILL_FORMAT, SKILL_VERSION, Skill, SkillFitConfig, SkillStats, skill_samples,
};
pub use synth::{LinearDemoConfig, linear_system_demos};
