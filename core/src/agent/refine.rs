//! How a refinement agent changes a skill: its action, in [-1, 1], scaled by a change range,
//! shifts the means (position and velocity parts) of the skill's INITIAL mixture, and
//! optionally its priors; covariances stay as fitted. Deltas never accumulate: each decision
//! is applied to the initial mixture afresh.
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::skill::gmm::Gmm;

/// Change ranges of a refinement action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GmmDeltaConfig {
    /// Largest change of each mean coordinate (0.03 for SAC-GMM, 0.08 for KIS-GMM in the
    /// authors' code).
    pub mean_range: f64,
    /// Largest change of each coordinate of the means' second half, a skill's velocity part
    /// (m/s); None: `mean_range`, as in the authors' code. Our skills move at up to 0.4 m/s,
    /// so a velocity change of `mean_range` (3 mm/s in the configs) cannot slow a motion down.
    pub velocity_range: Option<f64>,
    /// Largest change of each prior before renormalising; 0 leaves the priors alone.
    pub prior_range: f64,
}

impl Default for GmmDeltaConfig {
    fn default() -> Self {
        GmmDeltaConfig {
            mean_range: 0.03,
            velocity_range: None,
            prior_range: 0.0,
        }
    }
}

impl GmmDeltaConfig {
    /// The action's length for a mixture: one entry per mean coordinate, then one per prior
    /// when priors change.
    pub fn action_dim(&self, gmm: &Gmm) -> usize {
        let k = gmm.n_components();
        k * gmm.dim() + if self.prior_range > 0.0 { k } else { 0 }
    }

    /// The initial mixture changed by `action` (entries clipped to [-1, 1]).
    pub fn apply(&self, initial: &Gmm, action: &[f32]) -> Result<Gmm> {
        let want = self.action_dim(initial);
        if action.len() != want {
            return Err(Error::arg(
                "refinement action",
                format!("{} entries, this mixture takes {want}", action.len()),
            ));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(Error::arg("refinement action", format!("entry {i} is not finite")));
        }
        let clip = |a: f32| (a as f64).clamp(-1.0, 1.0);
        let (k, d) = (initial.n_components(), initial.dim());
        let velocity_range = self.velocity_range.unwrap_or(self.mean_range);
        let means: Vec<f64> = initial
            .means()
            .iter()
            .zip(&action[..k * d])
            .enumerate()
            .map(|(i, (m, a))| {
                let range = if i % d < d / 2 { self.mean_range } else { velocity_range };
                m + range * clip(*a)
            })
            .collect();
        let mut weights: Vec<f64> = initial.weights().to_vec();
        if self.prior_range > 0.0 {
            for (w, a) in weights.iter_mut().zip(&action[k * d..]) {
                *w = (*w + self.prior_range * clip(*a)).max(1e-3);
            }
            let total: f64 = weights.iter().sum();
            weights.iter_mut().for_each(|w| *w /= total);
        }
        let covariances = (0..k).flat_map(|c| initial.covariance(c).to_vec()).collect();
        Gmm::new(d, weights, means, covariances)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gmm() -> Gmm {
        Gmm::new(
            2,
            vec![0.6, 0.4],
            vec![0.0, 1.0, 2.0, 3.0],
            vec![1.0, 0.0, 0.0, 1.0, 0.5, 0.1, 0.1, 0.5],
        )
        .unwrap()
    }

    #[test]
    fn deltas_shift_the_initial_means_by_the_range_and_never_accumulate() {
        let g = gmm();
        let cfg = GmmDeltaConfig {
            mean_range: 0.08,
            velocity_range: None,
            prior_range: 0.0,
        };
        assert_eq!(cfg.action_dim(&g), 4);
        assert_eq!(cfg.apply(&g, &[0.0; 4]).unwrap(), g);
        let moved = cfg.apply(&g, &[1.0, -1.0, 0.5, 3.0]).unwrap();
        let want = [0.08, 1.0 - 0.08, 2.0 + 0.04, 3.0 + 0.08];
        for (m, w) in moved.means().iter().zip(want) {
            assert!((m - w).abs() < 1e-12);
        }
        assert_eq!(moved.covariance(1), g.covariance(1));
        // Applied to the initial mixture again: the same result, not twice the shift.
        assert_eq!(cfg.apply(&g, &[1.0, -1.0, 0.5, 3.0]).unwrap(), moved);
    }

    #[test]
    fn priors_change_only_when_asked_and_stay_normalised() {
        let g = gmm();
        let cfg = GmmDeltaConfig {
            mean_range: 0.03,
            velocity_range: None,
            prior_range: 0.2,
        };
        assert_eq!(cfg.action_dim(&g), 6);
        let m = cfg.apply(&g, &[0.0, 0.0, 0.0, 0.0, 1.0, -1.0]).unwrap();
        assert!((m.weights()[0] - 0.8).abs() < 1e-12 && (m.weights()[1] - 0.2).abs() < 1e-12);
        assert!(cfg.apply(&g, &[0.0; 4]).is_err());
        assert!(cfg.apply(&g, &[f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]).is_err());
    }

    #[test]
    fn the_velocity_half_of_each_mean_takes_its_own_range() {
        let g = gmm();
        let cfg = GmmDeltaConfig {
            mean_range: 0.01,
            velocity_range: Some(0.5),
            prior_range: 0.0,
        };
        // Each 2-D mean is [position, velocity].
        let moved = cfg.apply(&g, &[1.0, 1.0, -1.0, -1.0]).unwrap();
        let want = [0.01, 1.5, 2.0 - 0.01, 3.0 - 0.5];
        for (m, w) in moved.means().iter().zip(want) {
            assert!((m - w).abs() < 1e-12, "{m} vs {w}");
        }
    }
}
