//! Scripted experts: one per skill, driven by the ground-truth reference point, that work in
//! every scene. They produce the demonstrations the GMM skills are fitted to.
use kisgmm_core::nalgebra::{Rotation3, Vector3};
use kisgmm_core::{Action, GripperCommand, Observation, hand_yaw_rad, hand_yaw_rate_toward};

use kisgmm_core::SkillKind;

use crate::layout::Layout;

/// Steps a door demo goes on for after the door opened (see [`ScriptedExpert::steps_after_success`]).
const DOOR_STEPS_AFTER_SUCCESS: usize = 20;
/// The door expert pulls the handle along its arc to this angle, through this many waypoints.
/// Aimed at 1.0 rad instead of 0.8 (the door counts as open at 0.5), its demos carry the door
/// faster through the success angle, and skills fitted to them stall short of it less often
/// where the arm reaches farther. On demo seeds 0 / 1000 / 2000 / 3000 / 4000 (20 steps after
/// success, the best of 10 fits, 100 trials at the ground truth), the mean success in
/// A / B / C / D went from 89 / 95 / 60 / 49% to 96 / 96 / 91 / 88%.
const DOOR_ARC_END_RAD: f64 = 1.0;
const DOOR_ARC_WAYPOINTS: usize = 10;

/// Follows waypoints placed relative to the reference point at a capped speed.
#[derive(Clone, Debug)]
pub struct ScriptedExpert {
    waypoints: Vec<Vector3<f64>>,
    /// Distance at which each waypoint counts as reached.
    tolerances: Vec<f64>,
    /// Whether the expert slows into each waypoint.
    precise: Vec<bool>,
    next: usize,
    gripper: GripperCommand,
    steps_after_success: usize,
    /// The object's turn: the hand turns with it, from the yaw it had at the first step.
    yaw_rad: f64,
    hand_home_yaw_rad: Option<f64>,
    pub max_speed_m_s: f64,
    pub gain_per_s: f64,
}

impl ScriptedExpert {
    /// The expert for `skill` in `layout`, for a reference point at `ref_point_in_world`.
    pub fn new(skill: SkillKind, layout: &Layout, ref_point_in_world: Vector3<f64>) -> Self {
        Self::turned(skill, layout, ref_point_in_world, 0.0)
    }

    /// The expert for an object turned by `yaw_rad` about the vertical (the desk turned):
    /// its path turns with the object about the object's anchor (the handle's centre or the
    /// button's top), and [`ScriptedExpert::act_observed`] turns the hand with it.
    pub fn turned(skill: SkillKind, layout: &Layout, ref_point_in_world: Vector3<f64>, yaw_rad: f64) -> Self {
        let sk = layout.skill(skill);
        let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad);
        // The object anchor (handle centre or button top) the waypoints are defined from.
        // (Unturned, `turn` is the identity, which leaves a vector as it is to the bit.)
        let anchor = ref_point_in_world - turn * Vector3::from(sk.ref_point_offset_m);
        let (waypoints, tolerances) = match skill {
            SkillKind::Drawer => {
                // Fingertips down into the gap between the handle bar and the drawer front, then pull.
                let gap = anchor + Vector3::new(0.0, layout.drawer.handle_standoff_m / 2.0, -0.02);
                (
                    vec![
                        gap + Vector3::new(0.0, 0.0, 0.07),
                        gap,
                        gap + Vector3::new(0.0, -0.18, 0.0),
                    ],
                    vec![0.006, 0.005, 0.01],
                )
            }
            SkillKind::Button => (
                vec![
                    anchor + Vector3::new(0.0, 0.0, 0.04),
                    anchor + Vector3::new(0.0, 0.0, -0.03),
                ],
                vec![0.01, 0.004],
            ),
            SkillKind::Door => {
                let d = &layout.door;
                let handle_from_hinge =
                    Vector3::new(d.handle_from_hinge_m, -d.thickness_m / 2.0 - d.handle_standoff_m, 0.0);
                let hinge = anchor - handle_from_hinge;
                let gap_local = Vector3::new(
                    d.handle_from_hinge_m,
                    -d.thickness_m / 2.0 - d.handle_standoff_m / 2.0,
                    -0.02,
                );
                let mut w = vec![hinge + gap_local + Vector3::new(0.0, 0.0, 0.07), hinge + gap_local];
                let mut tol = vec![0.006, 0.005];
                for i in 1..=DOOR_ARC_WAYPOINTS {
                    let theta = DOOR_ARC_END_RAD * i as f64 / DOOR_ARC_WAYPOINTS as f64;
                    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), -theta);
                    let mut p = r * Vector3::new(gap_local.x, gap_local.y, 0.0);
                    p.z = gap_local.z;
                    w.push(hinge + p);
                    tol.push(0.02);
                }
                (w, tol)
            }
        };
        let waypoints = if yaw_rad == 0.0 {
            waypoints
        } else {
            waypoints.into_iter().map(|w| anchor + turn * (w - anchor)).collect()
        };
        let n = waypoints.len();
        let precise = (0..n)
            .map(|i| skill != SkillKind::Door || i < 2 || i + 1 == n)
            .collect();
        ScriptedExpert {
            waypoints,
            tolerances,
            precise,
            next: 0,
            gripper: skill.gripper(),
            steps_after_success: if skill == SkillKind::Door {
                DOOR_STEPS_AFTER_SUCCESS
            } else {
                0
            },
            yaw_rad,
            hand_home_yaw_rad: None,
            max_speed_m_s: 0.4,
            gain_per_s: 8.0,
        }
    }

    /// Steps a demo goes on for after the task succeeded.
    ///
    /// The door: a demo cut at the step of success ends at the success angle with a zero
    /// velocity, so the GMM learns to stop right there, and rolled out the door often came to
    /// rest just short of its 0.5 rad. Where the arm reaches farther (the cabinet moved right
    /// in C and D) it pulls the door along more slowly, and a skill ending that close to the
    /// threshold stalls below it. With the arc then ending at 0.8 rad, on demo seeds
    /// 0 / 1000 / 2000 / 3000 / 4000 the best of 10 fits scored, as the mean over the five in
    /// 100 trials at the ground truth in A / B / C / D, 89 / 95 / 60 / 49% carried on for 20
    /// steps and 73 / 80 / 20 / 25% for 8. On the drawer the tail measured no clear gain and
    /// cost the sim test's fit its transfer to C (60% against 82% in A), so drawer and button
    /// demos stop at success.
    pub fn steps_after_success(&self) -> usize {
        self.steps_after_success
    }

    pub fn waypoints(&self) -> &[Vector3<f64>] {
        &self.waypoints
    }

    /// The command for the TCP at `ee_pos_in_world`.
    pub fn act(&mut self, ee_pos_in_world: &Vector3<f64>) -> Action {
        while self.next + 1 < self.waypoints.len()
            && (self.waypoints[self.next] - ee_pos_in_world).norm() < self.tolerances[self.next]
        {
            self.next += 1;
        }
        let err = self.waypoints[self.next] - ee_pos_in_world;
        // Proportional, capped: it slows into the precise waypoints (where the fingers must
        // arrive where aimed); through the others (the door's arc) it keeps full speed.
        let v = if self.precise[self.next] || err.norm() < 1e-9 {
            err * self.gain_per_s
        } else {
            err.normalize() * self.max_speed_m_s
        };
        let n = v.norm();
        let v = if n > self.max_speed_m_s {
            v * (self.max_speed_m_s / n)
        } else {
            v
        };
        Action {
            ee_vel_in_world: [v.x, v.y, v.z],
            ee_yaw_rate_rad_s: 0.0,
            gripper: self.gripper,
        }
    }

    /// The command for the hand as `obs` shows it: [`ScriptedExpert::act`], and for a
    /// turned object the turn of the hand with it (from the yaw the hand had at the first
    /// call; an unturned object's expert holds the hand as it is).
    pub fn act_observed(&mut self, obs: &Observation) -> Action {
        let mut a = self.act(&Vector3::from(obs.ee_pos_in_world));
        if self.yaw_rad != 0.0 {
            let now = hand_yaw_rad(obs.ee_quat_in_world);
            let home = *self.hand_home_yaw_rad.get_or_insert(now);
            a.ee_yaw_rate_rad_s = hand_yaw_rate_toward(home + self.yaw_rad, now);
        }
        a
    }
}
