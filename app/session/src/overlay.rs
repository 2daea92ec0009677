//! What a view draws over a scene for a skill: its mixture's components as ellipsoids around
//! the reference point and its GMR velocity field as arrows around the hand.
use kisgmm_core::Skill;
use kisgmm_core::nalgebra::{Matrix3, Vector3};

/// A skill drawn in the world: each component's one-sigma ellipsoid as three rings (its
/// principal planes), and velocity arrows (start, end).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkillOverlay {
    pub rings: Vec<Vec<[f64; 3]>>,
    /// Component weights, one per three rings (for a front-end's line width or colour).
    pub weights: Vec<f64>,
    pub arrows: Vec<([f64; 3], [f64; 3])>,
}

/// Points per ring.
const RING_POINTS: usize = 40;
/// Arrow grid: points per axis, their spacing, and how long an arrow is per m/s.
const GRID: i32 = 2;
const GRID_STEP_M: f64 = 0.03;
const ARROW_SECS: f64 = 0.15;

/// The overlay of `skill` anchored at `anchor_in_world`, with arrows on a grid around
/// `hand_in_world`.
pub fn skill_overlay(skill: &Skill, anchor_in_world: [f64; 3], hand_in_world: [f64; 3]) -> SkillOverlay {
    let skill = skill.with_ref_point_in_world(Vector3::from(anchor_in_world));
    let x_star = skill.ref_point_in_world();
    let g = skill.gmm();
    let d = g.dim();
    let mut out = SkillOverlay::default();
    for k in 0..g.n_components() {
        let m = g.mean(k);
        let c = g.covariance(k);
        let cov = Matrix3::from_fn(|i, j| c[i * d + j]);
        let Some(l) = cov.cholesky().map(|ch| ch.l()) else {
            continue;
        };
        let centre = x_star + Vector3::new(m[0], m[1], m[2]);
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let ring = (0..=RING_POINTS)
                .map(|i| {
                    let t = i as f64 / RING_POINTS as f64 * std::f64::consts::TAU;
                    let mut u = Vector3::zeros();
                    u[a] = t.cos();
                    u[b] = t.sin();
                    let p = centre + l * u;
                    [p.x, p.y, p.z]
                })
                .collect();
            out.rings.push(ring);
        }
        out.weights.push(g.weights()[k]);
    }
    let hand = Vector3::from(hand_in_world);
    for i in -GRID..=GRID {
        for j in -GRID..=GRID {
            for h in -1..=1 {
                let p = hand + Vector3::new(i as f64, j as f64, h as f64) * GRID_STEP_M;
                let v = skill.velocity(&p);
                if v.iter().all(|x| x.is_finite()) {
                    let q = p + v * ARROW_SECS;
                    out.arrows.push(([p.x, p.y, p.z], [q.x, q.y, q.z]));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use kisgmm_core::{LinearDemoConfig, SkillFitConfig, linear_system_demos};

    use super::*;

    #[test]
    fn the_overlay_moves_with_the_anchor_and_its_arrows_point_the_way_the_skill_moves() {
        let cfg = LinearDemoConfig::default();
        let demos = linear_system_demos(&cfg);
        let (skill, _) = Skill::fit("reach", &demos, cfg.control_hz, &SkillFitConfig::default()).unwrap();
        let x = skill.ref_point_in_world();
        let a = skill_overlay(&skill, [x.x, x.y, x.z], [x.x + 0.1, x.y, x.z + 0.1]);
        assert_eq!(a.rings.len(), 3 * skill.gmm().n_components());
        assert_eq!(a.arrows.len(), 5 * 5 * 3);
        let b = skill_overlay(&skill, [x.x + 0.2, x.y, x.z], [x.x + 0.3, x.y, x.z + 0.1]);
        for (ra, rb) in a.rings.iter().zip(&b.rings) {
            assert!((rb[0][0] - ra[0][0] - 0.2).abs() < 1e-9);
        }
        // Above and beside the target, the field points back toward it.
        let (from, to) = a.arrows[a.arrows.len() / 2];
        let toward = Vector3::from(to) - Vector3::from(from);
        let back = x - Vector3::from(from);
        assert!(toward.dot(&back) > 0.0, "{toward:?} vs {back:?}");
    }
}
