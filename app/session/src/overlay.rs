//! What a view draws over a scene for a skill: its mixture's components as ellipsoids around
//! the reference point and its GMR velocity field as arrows around the hand.
use kisgmm_core::Skill;
use kisgmm_core::nalgebra::{Matrix3, Vector3};

/// A skill drawn in the world: each component's one-sigma ellipsoid (as three rings in its
/// principal planes for a painter, whole for a viewer that draws ellipsoids), and velocity
/// arrows (start, end).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkillOverlay {
    pub rings: Vec<Vec<[f64; 3]>>,
    pub ellipsoids: Vec<Ellipsoid>,
    /// Component weights, one per three rings (for a front-end's line width or colour).
    pub weights: Vec<f64>,
    pub arrows: Vec<([f64; 3], [f64; 3])>,
}

/// A component's one-sigma ellipsoid of position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipsoid {
    pub centre_in_world: [f64; 3],
    /// Along its own axes.
    pub half_sizes_m: [f64; 3],
    /// Its axes in the world (x, y, z, w).
    pub quat_in_world: [f64; 4],
    pub weight: f64,
}

/// The ellipsoid of covariance `cov` around `centre`: the axes are its eigenvectors (turned
/// into a right-handed frame), the half sizes the square roots of its eigenvalues.
fn ellipsoid(centre: Vector3<f64>, cov: Matrix3<f64>, weight: f64) -> Ellipsoid {
    let e = cov.symmetric_eigen();
    let mut axes = e.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.column_mut(2).neg_mut();
    }
    let rot = kisgmm_core::nalgebra::UnitQuaternion::from_matrix(&axes);
    let q = rot.quaternion();
    Ellipsoid {
        centre_in_world: [centre.x, centre.y, centre.z],
        half_sizes_m: e.eigenvalues.map(|l| l.max(0.0).sqrt()).into(),
        quat_in_world: [q.i, q.j, q.k, q.w],
        weight,
    }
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
        out.ellipsoids.push(ellipsoid(centre, cov, g.weights()[k]));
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

    #[test]
    fn an_ellipsoid_s_axes_and_half_sizes_give_back_its_covariance() {
        let cov = Matrix3::new(0.004, 0.001, 0.0, 0.001, 0.002, 0.0005, 0.0, 0.0005, 0.001);
        let e = ellipsoid(Vector3::new(0.1, 0.2, 0.3), cov, 0.5);
        let [x, y, z, w] = e.quat_in_world;
        let r =
            kisgmm_core::nalgebra::UnitQuaternion::from_quaternion(kisgmm_core::nalgebra::Quaternion::new(w, x, y, z))
                .to_rotation_matrix();
        let s = Matrix3::from_diagonal(&Vector3::from(e.half_sizes_m).map(|h| h * h));
        let back = r.matrix() * s * r.matrix().transpose();
        assert!((back - cov).abs().max() < 1e-12, "{back} vs {cov}");
        assert_eq!(e.centre_in_world, [0.1, 0.2, 0.3]);
    }
}
