//! Builds a layout into a rapier3d world: the desk, the drawer on a prismatic joint, the
//! spring-loaded button with its LED, the hinged cabinet door, the floor, and the URDF Panda
//! as a multibody driven by joint motors.
use std::path::Path;

use kisgmm_core::nalgebra::{Isometry3, Rotation3, Vector3};
#[cfg(test)]
use kisgmm_robots::TCP_FROM_FLANGE_M;
use kisgmm_robots::{ARM_DOF, JointVector, PANDA_URDF, PandaModel};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

#[cfg(test)]
use crate::convert::vec_from_rapier;
use crate::convert::{pose_to_rapier, vec_to_rapier};
use crate::error::{Error, Result};
use kisgmm_core::SkillKind;

use crate::layout::{Layout, Surface};

pub(crate) const PHYSICS_HZ: f64 = 240.0;
/// Rapier's solver substeps in a physics step, and the velocity iterations in each.
const SOLVER_SUBSTEPS: usize = 1;
const SOLVER_VELOCITY_ITERATIONS: usize = 2;
/// The room to a limit, beyond what its speed and its target speed carry it in one physics
/// step, that an arm joint must have for that limit to be left out of the step (see
/// [`Scene::drive`]): 0.05 rad is what 12 rad/s covers in 1/240 s, some five times the speed
/// of the Panda's fastest joint.
const LIMIT_GUARD_RAD: f32 = 0.05;

const G_ROBOT: Group = Group::GROUP_1;
const G_STATIC: Group = Group::GROUP_2;
const G_OBJECT: Group = Group::GROUP_3;
/// The arm's links (not the hand and fingers): the wrist camera does not render them.
pub(crate) const G_ARM: Group = Group::GROUP_4;

/// What a collider looks like to the renderer (its `user_data` indexes these).
#[derive(Clone, Debug)]
pub(crate) enum Material {
    Surface(Surface),
    Led,
}

/// Where the movable parts are and how to read them.
#[derive(Clone, Debug)]
pub(crate) struct Parts {
    /// The 6 m floor (viewers with their own ground leave it out).
    pub floor: ColliderHandle,
    pub drawer: RigidBodyHandle,
    /// The drawer body's place when closed, and the direction it slides out (-y turned with
    /// the desk).
    pub drawer_closed: Vector3<f64>,
    pub drawer_opens_along: Vector3<f64>,
    pub button: RigidBodyHandle,
    pub button_top_z: f64,
    pub door: RigidBodyHandle,
    /// The desk's turn (the closed door's yaw).
    pub desk_yaw_rad: f64,
    /// Anchor points of each skill's object (handle centres, button top), at reset.
    pub drawer_handle: Vector3<f64>,
    pub button_top: Vector3<f64>,
    pub door_handle: Vector3<f64>,
}

/// The robot inside the world.
#[derive(Clone, Debug)]
pub(crate) struct RobotParts {
    pub arm: [MultibodyJointHandle; ARM_DOF],
    pub fingers: [MultibodyJointHandle; 2],
    pub world_from_base: Isometry3<f64>,
}

/// A built scene.
pub(crate) struct Scene {
    pub world: PhysicsWorld,
    pub materials: Vec<Material>,
    pub parts: Parts,
    pub robot: RobotParts,
    pub layout: Layout,
}

/// Per-episode placement of the scene.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Placement {
    /// The desk and everything on it move by this (the displacement study).
    pub desk_offset: Vector3<f64>,
    /// The desk and everything on it turn by this about the vertical through the desk top's
    /// centre (rad, counter-clockwise seen from above), before the offset.
    pub desk_yaw_rad: f64,
    /// The skill's object moves by this in addition (noise on the reference point).
    pub object_offset: Vector3<f64>,
    pub object: Option<SkillKind>,
}

impl Placement {
    /// Where the point the layout puts at `p_in_layout`, moved by `then` (in the desk's
    /// frame), lands in the world. An unturned desk adds the offset first and then `then`,
    /// as before turns existed: the same f64 sums, so the same physics to the bit.
    pub fn place(&self, layout: &Layout, p_in_layout: Vector3<f64>, then: &[Vector3<f64>]) -> Vector3<f64> {
        if self.desk_yaw_rad == 0.0 {
            return then.iter().fold(p_in_layout + self.desk_offset, |p, d| p + d);
        }
        let pivot = v3(layout.desk.top_center_in_world);
        let p = then.iter().fold(p_in_layout, |p, d| p + d);
        pivot + self.desk_offset + self.turn() * (p - pivot)
    }

    /// The desk's turn, as a rotation of the world.
    pub fn turn(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.desk_yaw_rad)
    }

    fn turn_to_rapier(&self) -> Rotation {
        Rotation::from_rotation_z(self.desk_yaw_rad as f32)
    }

    /// A joint whose first body is the ground and whose second sits turned with the desk:
    /// the ground's joint frame turned the same way, so that the joint starts at rest.
    fn turn_joint(&self, joint: impl Into<GenericJoint>) -> GenericJoint {
        let mut j: GenericJoint = joint.into();
        if self.desk_yaw_rad != 0.0 {
            j.local_frame1.rotation = self.turn_to_rapier() * j.local_frame1.rotation;
        }
        j
    }
}

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

impl Scene {
    pub fn build(layout: &Layout, placement: &Placement, q0: &JointVector, finger_open_m: f64) -> Result<Scene> {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.8);
        world.integration_parameters.dt = (1.0 / PHYSICS_HZ) as f32;
        // One solver substep of two velocity iterations, not two substeps of one. Rapier
        // rebuilds the arm's 9x9 mass matrix and its LU factors at every substep (29% of the
        // physics' time in a profile of scripted episodes), while at 240 Hz the arm's pose
        // hardly moves within a step. `kisgmm bench sim`, three interleaved runs each: a 240 Hz
        // step (its "physics substep") 47.1-51.7 -> 32.2-32.5 us, 2,356-2,586 -> 3,702-3,733
        // env steps/s without rendering. A full Table 1 (216 cells of 100 trials): the mean of
        // its 72 rows 73.0 -> 73.5%, the door's rows up by as much as 3.3 points, 13 rows down
        // by at most 1.3 (4 trials in 300). A single iteration lets the gripper slip off the
        // door handle: the door skill trained in A, over a grid of door places in scene D
        // (`kisgmm layouts map`, 20 trials a place), 76% on average and 0% at worst with one,
        // 100% everywhere with two.
        world.integration_parameters.num_solver_iterations = SOLVER_SUBSTEPS;
        world.integration_parameters.num_internal_pgs_iterations = SOLVER_VELOCITY_ITERATIONS;
        // Every contact pair is recomputed every step. With rapier's contact recycling (on by
        // default) a pair whose relative pose drifted less than 5 cm keeps its old points and
        // normal: a hand that touched the drawer front's top edge coming in from above went on
        // being pushed along that slanted normal while it moved straight down 1 cm clear of
        // the front, and stopped short of the handle. Measured on the seed-0 drawer GMM at the
        // ground truth, 100 trials at medium / hard displacement: 81 / 83% with recycling,
        // 97 / 98% without; a physics substep costs 8% more (`kisgmm bench sim`: 47.8 against
        // 51.9 us, two runs each).
        world.integration_parameters.contact_recycling = false;
        let mut materials: Vec<Material> = Vec::new();
        let mut material = |m: Material| -> u128 {
            materials.push(m);
            (materials.len() - 1) as u128
        };
        let place = |p: Vector3<f64>, then: &[Vector3<f64>]| placement.place(layout, p, then);
        let turn = placement.turn();
        let turn_r = placement.turn_to_rapier();
        let obj = |k: SkillKind| {
            if placement.object == Some(k) {
                placement.object_offset
            } else {
                Vector3::zeros()
            }
        };

        // Floor and desk (static).
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        let floor_mat = material(Material::Surface(layout.lighting.floor.clone()));
        let floor = world.insert_collider(
            ColliderBuilder::cuboid(3.0, 3.0, 0.01)
                .translation(Vector::new(0.0, 0.0, -0.01))
                .collision_groups(groups(G_STATIC, G_ROBOT | G_ARM))
                .user_data(floor_mat),
            Some(ground),
        );
        let d = &layout.desk;
        let top = place(v3(d.top_center_in_world), &[]);
        let desk_mat = material(Material::Surface(d.surface.clone()));
        world.insert_collider(
            ColliderBuilder::cuboid(
                (d.size_m[0] / 2.0) as f32,
                (d.size_m[1] / 2.0) as f32,
                (d.size_m[2] / 2.0) as f32,
            )
            .translation(vec_to_rapier(&(top - Vector3::new(0.0, 0.0, d.size_m[2] / 2.0))))
            .rotation(turn_r.to_scaled_axis())
            .collision_groups(groups(G_STATIC, G_ROBOT | G_ARM))
            .user_data(desk_mat),
            Some(ground),
        );

        // Drawer: a box sliding out of the desk front along -y, handle bar along x.
        let dr = &layout.drawer;
        let center = place(
            v3(dr.front_center_in_world),
            &[
                obj(SkillKind::Drawer),
                Vector3::new(0.0, dr.size_m[1] / 2.0 + 0.002, 0.0),
            ],
        );
        let drawer = insert_slider(&mut world, &center, placement.desk_yaw_rad);
        let drawer_mat = material(Material::Surface(dr.surface.clone()));
        let handle_mat = material(Material::Surface(dr.handle_surface.clone()));
        world.insert_collider(
            ColliderBuilder::cuboid(
                (dr.size_m[0] / 2.0) as f32,
                (dr.size_m[1] / 2.0) as f32,
                (dr.size_m[2] / 2.0) as f32,
            )
            .density(200.0)
            .collision_groups(groups(G_OBJECT, G_ROBOT | G_ARM))
            .user_data(drawer_mat),
            Some(drawer),
        );
        let handle_local = Vector3::new(0.0, -dr.size_m[1] / 2.0 - 0.002 - dr.handle_standoff_m, 0.0);
        let handle = BarHandle {
            center_local: handle_local,
            length_m: dr.handle_length_m,
            half_thickness_m: dr.handle_radius_m,
            standoff_m: dr.handle_standoff_m,
            post_gap_m: 0.001,
            density: Some(200.0),
        };
        handle.insert(&mut world, drawer, handle_mat);
        let drawer_joint = PrismaticJointBuilder::new(Vector::new(0.0, -1.0, 0.0))
            .local_anchor1(vec_to_rapier(&center))
            .local_anchor2(Vector::ZERO)
            .limits([dr.travel_m[0] as f32, dr.travel_m[1] as f32])
            .motor_velocity(0.0, 1.0)
            .motor_max_force(dr.friction_n as f32)
            .motor_model(MotorModel::ForceBased);
        world.insert_impulse_joint(ground, drawer, placement.turn_joint(drawer_joint));

        // Button: a cylinder on a vertical prismatic joint, pushed back up by a spring.
        let b = &layout.button;
        let btop = place(v3(b.top_center_in_world), &[obj(SkillKind::Button)]);
        let half_h = 0.0125;
        let bcenter = btop - Vector3::new(0.0, 0.0, half_h);
        let button = insert_slider(&mut world, &bcenter, 0.0);
        let button_mat = material(Material::Surface(b.surface.clone()));
        world.insert_collider(
            ColliderBuilder::cylinder(half_h as f32, b.radius_m as f32)
                .rotation(Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0))
                .density(500.0)
                .collision_groups(groups(G_OBJECT, G_ROBOT | G_ARM))
                .user_data(button_mat),
            Some(button),
        );
        let button_joint = PrismaticJointBuilder::new(Vector::new(0.0, 0.0, -1.0))
            .local_anchor1(vec_to_rapier(&bcenter))
            .local_anchor2(Vector::ZERO)
            .limits([0.0, b.travel_m as f32])
            .motor_position(0.0, b.spring_n_per_m as f32, 5.0)
            .motor_model(MotorModel::ForceBased);
        world.insert_impulse_joint(ground, button, button_joint);
        let led_mat = material(Material::Led);
        world.insert_collider(
            ColliderBuilder::ball(b.led_radius_m as f32)
                .translation(vec_to_rapier(&place(
                    v3(b.led_center_in_world),
                    &[obj(SkillKind::Button)],
                )))
                .collision_groups(groups(G_STATIC, G_ROBOT | G_ARM))
                .user_data(led_mat),
            Some(ground),
        );

        // Cabinet with a door hinged at its left edge; the handle bar runs along x.
        let c = &layout.door;
        let cab_bottom = place(v3(c.cabinet_bottom_center_in_world), &[obj(SkillKind::Door)]);
        let cs = c.cabinet_size_m;
        let cab_mat = material(Material::Surface(c.cabinet_surface.clone()));
        world.insert_collider(
            ColliderBuilder::cuboid((cs[0] / 2.0) as f32, (cs[1] / 2.0) as f32, (cs[2] / 2.0) as f32)
                .translation(vec_to_rapier(&(cab_bottom + Vector3::new(0.0, 0.0, cs[2] / 2.0))))
                .rotation(turn_r.to_scaled_axis())
                .collision_groups(groups(G_STATIC, G_ROBOT | G_ARM))
                .user_data(cab_mat),
            Some(ground),
        );
        let hinge =
            cab_bottom + turn * Vector3::new(-cs[0] / 2.0, -cs[1] / 2.0 - c.thickness_m / 2.0 - 0.002, cs[2] / 2.0);
        let door = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(vec_to_rapier(&hinge))
                .rotation(turn_r.to_scaled_axis())
                .can_sleep(false),
        );
        let door_mat = material(Material::Surface(c.surface.clone()));
        let dhandle_mat = material(Material::Surface(c.handle_surface.clone()));
        world.insert_collider(
            ColliderBuilder::cuboid(
                (cs[0] / 2.0 - 0.004) as f32,
                (c.thickness_m / 2.0) as f32,
                (cs[2] / 2.0 - 0.004) as f32,
            )
            .translation(Vector::new((cs[0] / 2.0) as f32, 0.0, 0.0))
            .density(300.0)
            .collision_groups(groups(G_OBJECT, G_ROBOT | G_ARM))
            .user_data(door_mat),
            Some(door),
        );
        let dhandle_local = Vector3::new(c.handle_from_hinge_m, -c.thickness_m / 2.0 - c.handle_standoff_m, 0.0);
        let handle = BarHandle {
            center_local: dhandle_local,
            length_m: c.handle_length_m,
            half_thickness_m: c.handle_radius_m,
            standoff_m: c.handle_standoff_m,
            post_gap_m: 0.0,
            density: None,
        };
        handle.insert(&mut world, door, dhandle_mat);
        // Hinge about +z; positive angles swing the free edge toward -y.
        let door_joint = RevoluteJointBuilder::new(Vector::new(0.0, 0.0, -1.0))
            .local_anchor1(vec_to_rapier(&hinge))
            .local_anchor2(Vector::ZERO)
            .limits([c.range_rad[0] as f32, c.range_rad[1] as f32])
            .motor_velocity(0.0, 1.0)
            .motor_max_force(c.friction_nm as f32)
            .motor_model(MotorModel::ForceBased);
        world.insert_impulse_joint(ground, door, placement.turn_joint(door_joint));

        let parts = Parts {
            floor,
            drawer,
            drawer_closed: center,
            drawer_opens_along: turn * Vector3::new(0.0, -1.0, 0.0),
            button,
            button_top_z: btop.z,
            door,
            desk_yaw_rad: placement.desk_yaw_rad,
            drawer_handle: center + turn * handle_local,
            button_top: btop,
            door_handle: hinge + turn * dhandle_local,
        };
        let robot_mat = material(Material::Surface(Surface {
            color: [0.92, 0.92, 0.92],
            texture: "plain".into(),
        }));
        let robot = insert_panda(&mut world, layout, q0, finger_open_m, robot_mat)?;
        Ok(Scene {
            world,
            materials,
            parts,
            robot,
            layout: layout.clone(),
        })
    }

    /// Arm joint positions and velocities, and the finger opening (both fingers).
    pub fn joint_state(&self) -> (JointVector, JointVector, f64) {
        let mut q = JointVector::zeros();
        let mut qd = JointVector::zeros();
        for (i, h) in self.robot.arm.iter().enumerate() {
            if let Some((mb, link)) = self.world.multibody_joints.get(*h) {
                if let Some(l) = mb.link(link) {
                    q[i] = l.joint().coords()[3] as f64;
                    qd[i] = mb.joint_velocity(l)[0] as f64;
                }
            }
        }
        let mut width = 0.0;
        for h in &self.robot.fingers {
            if let Some((mb, link)) = self.world.multibody_joints.get(*h) {
                if let Some(l) = mb.link(link) {
                    width += l.joint().coords()[0] as f64;
                }
            }
        }
        (q, qd, width)
    }

    /// Sets the arm's motor velocity targets and the fingers' position targets, for the next
    /// physics step.
    ///
    /// An arm joint's limit is left out of that step where the joint is too far from it to
    /// reach it. Rapier builds a limit's constraint in every substep however far the joint is:
    /// within its range the constraint's impulse is bounded to zero, so it only costs a solve
    /// with the mass matrix. Left out, it changes nothing else either: the motor clamps its
    /// target velocity to what would carry the joint to a limit within a substep, which a joint
    /// this far inside never asks for. `kisgmm bench sim`, four interleaved runs each: a
    /// substep 47.3-47.8 -> 44.8-46.7 us (medians 47.4 and 45.0), 2,553-2,580 -> 2,610-2,718 env
    /// steps/s without rendering; every frame of the scripted episodes in A-D and the quick
    /// Table 1's cells the same to the bit.
    pub fn drive(&mut self, model: &PandaModel, qd: &JointVector, finger_target_m: f64) {
        let dt_secs = self.world.integration_parameters.dt;
        for (i, h) in self.robot.arm.iter().enumerate() {
            if let Some((mb, link)) = self.world.multibody_joints.get_mut(*h) {
                let speed_rad_s = mb.link(link).map_or(f32::INFINITY, |l| mb.joint_velocity(l)[0].abs());
                if let Some(l) = mb.link_mut(link) {
                    let target_rad_s = qd[i] as f32;
                    l.joint.data.set_motor_velocity(JointAxis::AngX, target_rad_s, 20000.0);
                    l.joint
                        .data
                        .set_motor_max_force(JointAxis::AngX, model.max_torque_nm[i] as f32);
                    let q = l.joint.coords()[JointAxis::AngX as usize];
                    let limits = &l.joint.data.limits[JointAxis::AngX as usize];
                    let room_rad = (q - limits.min).min(limits.max - q);
                    // NaN anywhere keeps the limit.
                    let out_of_reach = room_rad > LIMIT_GUARD_RAD + (speed_rad_s + target_rad_s.abs()) * dt_secs;
                    l.joint.data.limit_axes.set(JointAxesMask::ANG_X, !out_of_reach);
                }
            }
        }
        for h in &self.robot.fingers {
            if let Some((mb, link)) = self.world.multibody_joints.get_mut(*h) {
                if let Some(l) = mb.link_mut(link) {
                    l.joint
                        .data
                        .set_motor_position(JointAxis::LinX, finger_target_m as f32, 2000.0, 100.0);
                    l.joint.data.set_motor_max_force(JointAxis::LinX, 70.0);
                }
            }
        }
    }

    /// How far the drawer is open (m).
    pub fn drawer_opening_m(&self) -> f64 {
        self.world.bodies.get(self.parts.drawer).map_or(0.0, |b| {
            if self.parts.desk_yaw_rad == 0.0 {
                // As before turns existed, to the bit (and the sign of a zero).
                return self.parts.drawer_closed.y - b.translation().y as f64;
            }
            let moved = Vector3::new(
                b.translation().x as f64,
                b.translation().y as f64,
                b.translation().z as f64,
            ) - self.parts.drawer_closed;
            moved.dot(&self.parts.drawer_opens_along)
        })
    }

    /// How deep the button is pressed (m).
    pub fn button_depth_m(&self) -> f64 {
        self.world
            .bodies
            .get(self.parts.button)
            .map_or(0.0, |b| self.parts.button_top_z - (b.translation().z as f64 + 0.0125))
    }

    /// How far the door is open (rad).
    pub fn door_angle_rad(&self) -> f64 {
        self.world.bodies.get(self.parts.door).map_or(0.0, |b| {
            let x = b.rotation() * Vector::X;
            let turned = -(x.y as f64).atan2(x.x as f64);
            if self.parts.desk_yaw_rad == 0.0 {
                return turned;
            }
            // Relative to the closed door, which faces the way the desk turned.
            kisgmm_core::wrap_angle_rad(turned + self.parts.desk_yaw_rad)
        })
    }

    /// TCP pose in the world from the rapier hand body (for checks against the model).
    #[cfg(test)]
    pub fn tcp_from_bodies(&self) -> Option<Vector3<f64>> {
        let hand = self
            .world
            .multibody_joints
            .get(self.robot.fingers[0])
            .and_then(|(mb, link)| mb.link(link).and_then(|l| l.parent_id()).and_then(|p| mb.link(p)))?
            .rigid_body_handle();
        let body = self.world.bodies.get(hand)?;
        let p = body
            .position()
            .transform_point(Vector::new(0.0, 0.0, TCP_FROM_FLANGE_M as f32));
        Some(vec_from_rapier(p))
    }
}

/// A dynamic body at `center`, turned by `yaw_rad` about the vertical, that cannot rotate: it
/// moves only along its prismatic joint.
fn insert_slider(world: &mut PhysicsWorld, center: &Vector3<f64>, yaw_rad: f64) -> RigidBodyHandle {
    world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(vec_to_rapier(center))
            .rotation(Vector::new(0.0, 0.0, yaw_rad as f32))
            .can_sleep(false)
            .enabled_rotations(false, false, false),
    )
}

/// A bar handle along x on a body, held by two posts reaching back (+y) to the surface it
/// stands off from.
struct BarHandle {
    center_local: Vector3<f64>,
    length_m: f64,
    half_thickness_m: f64,
    standoff_m: f64,
    /// Extra clearance between the posts and the bar.
    post_gap_m: f64,
    /// The bar's density; rapier's default where None.
    density: Option<f32>,
}

impl BarHandle {
    fn insert(&self, world: &mut PhysicsWorld, body: RigidBodyHandle, mat: u128) {
        let half = self.half_thickness_m as f32;
        let mut bar = ColliderBuilder::cuboid((self.length_m / 2.0) as f32, half, half)
            .translation(vec_to_rapier(&self.center_local))
            .friction(0.3)
            .collision_groups(groups(G_OBJECT, G_ROBOT | G_ARM))
            .user_data(mat);
        if let Some(d) = self.density {
            bar = bar.density(d);
        }
        world.insert_collider(bar, Some(body));
        for sx in [-1.0, 1.0] {
            let post = self.center_local
                + Vector3::new(sx * self.length_m * 0.42, self.standoff_m / 2.0 + self.post_gap_m, 0.0);
            world.insert_collider(
                ColliderBuilder::cuboid(0.006, (self.standoff_m / 2.0) as f32, 0.006)
                    .translation(vec_to_rapier(&post))
                    .collision_groups(groups(G_OBJECT, G_ROBOT | G_ARM))
                    .user_data(mat),
                Some(body),
            );
        }
    }
}

/// The Panda's URDF, parsed once per process: every episode's reset builds a new world, and
/// parsing the XML was 4% of `kisgmm bench sim`'s time (the bodies built from it are the same).
fn panda_urdf() -> Result<&'static rapier3d_urdf::urdf_rs::Robot> {
    static PARSED: std::sync::OnceLock<std::result::Result<rapier3d_urdf::urdf_rs::Robot, String>> =
        std::sync::OnceLock::new();
    PARSED
        .get_or_init(|| {
            // Through the loader's own entry point, which cleans the XML before urdf-rs reads it.
            UrdfRobot::from_str(PANDA_URDF, UrdfLoaderOptions::default(), Path::new("."))
                .map(|(_, urdf)| urdf)
                .map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(|e| Error::Scene(format!("cannot load the Panda URDF (robots/urdf/panda.urdf): {e}")))
}

fn insert_panda(
    world: &mut PhysicsWorld,
    layout: &Layout,
    q0: &JointVector,
    finger_m: f64,
    mat: u128,
) -> Result<RobotParts> {
    let base = Isometry3::translation(
        layout.robot.base_pos_in_world[0],
        layout.robot.base_pos_in_world[1],
        layout.robot.base_pos_in_world[2],
    );
    let mut opts = UrdfLoaderOptions {
        create_colliders_from_collision_shapes: true,
        create_colliders_from_visual_shapes: false,
        apply_imported_mass_props: true,
        make_roots_fixed: true,
        // The flange frame carries no geometry: fold it into link 7 (one multibody link less).
        squeeze_empty_fixed_links: true,
        enable_joint_collisions: false,
        shift: pose_to_rapier(&base),
        ..UrdfLoaderOptions::default()
    };
    opts.collider_blueprint = opts
        .collider_blueprint
        .collision_groups(groups(G_ROBOT, G_STATIC | G_OBJECT))
        .friction(0.8)
        .user_data(mat);
    opts.rigid_body_blueprint = opts.rigid_body_blueprint.gravity_scale(0.0).can_sleep(false);
    let urdf = panda_urdf()?;
    let robot = UrdfRobot::from_robot(urdf, opts, Path::new("."));
    let link_names: Vec<String> = robot
        .links
        .iter()
        .map(|l| urdf.links[l.urdf_link_index].name.clone())
        .collect();
    let joint_names: Vec<String> = robot
        .joints
        .iter()
        .map(|j| urdf.joints[j.urdf_joint_index].name.clone())
        .collect();
    let handles = robot.insert_using_multibody_joints(
        &mut world.bodies,
        &mut world.colliders,
        &mut world.multibody_joints,
        UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
    );
    // Capsules instead of the URDF's cylinders: parry casts rays and computes contacts for
    // capsules in closed form, for cylinders only iteratively (GJK), which costs far more.
    // The arm's links join their own group.
    for (link, name) in handles.links.iter().zip(&link_names) {
        let arm_link = name.starts_with("panda_link");
        for c in &link.colliders {
            if let Some(col) = world.colliders.get_mut(c.handle) {
                if arm_link {
                    col.set_collision_groups(groups(G_ARM, G_STATIC | G_OBJECT));
                }
                if let Some(cyl) = col.shape().as_cylinder() {
                    let (h, r) = (cyl.half_height, cyl.radius);
                    col.set_shape(SharedShape::capsule_y((h - r).max(0.005), r));
                }
            }
        }
    }
    let find = |name: &str| -> Result<MultibodyJointHandle> {
        joint_names
            .iter()
            .position(|n| n == name)
            .and_then(|i| handles.joints[i].joint)
            .ok_or_else(|| Error::Scene(format!("the Panda has no multibody joint `{name}`")))
    };
    let mut arm = Vec::with_capacity(ARM_DOF);
    for i in 0..ARM_DOF {
        arm.push(find(&format!("panda_joint{}", i + 1))?);
    }
    let arm: [MultibodyJointHandle; ARM_DOF] = arm.try_into().map_err(|_| Error::Scene("arm joints".into()))?;
    let fingers = [find("panda_finger_joint1")?, find("panda_finger_joint2")?];
    // Joints start at 0: move them to the start pose.
    let dof_of = |h: &MultibodyJointHandle| {
        world
            .multibody_joints
            .get(*h)
            .and_then(|(m, link)| m.link(link))
            .map(|l| l.assembly_id())
    };
    let arm_dofs: Vec<Option<usize>> = arm.iter().map(dof_of).collect();
    let finger_dofs: Vec<Option<usize>> = fingers.iter().map(dof_of).collect();
    if let Some((mb, _)) = world.multibody_joints.get_mut(arm[0]) {
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (i, dof) in arm_dofs.iter().enumerate() {
            if let Some(d) = dof {
                disp[*d] = q0[i] as f32;
            }
        }
        for d in finger_dofs.iter().flatten() {
            disp[*d] = (finger_m / 2.0) as f32;
        }
        mb.apply_displacements(&disp);
        mb.forward_kinematics(&world.bodies, true);
        mb.update_rigid_bodies(&mut world.bodies, false);
    }
    Ok(RobotParts {
        arm,
        fingers,
        world_from_base: base,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use kisgmm_robots::READY_POSE_RAD;

    /// Every arm joint's limit built back into the scene's next step, as rapier would have it.
    fn build_every_limit(scene: &mut Scene) {
        for h in &scene.robot.arm {
            let link = scene
                .world
                .multibody_joints
                .get_mut(*h)
                .and_then(|(mb, link)| mb.link_mut(link));
            link.unwrap().joint.data.limit_axes.insert(JointAxesMask::ANG_X);
        }
    }

    /// Leaving the limits out that a joint cannot reach in a step changes nothing: a world driven
    /// so, and one that builds every limit in every step, driven alike (the first joint at its
    /// top speed into its upper limit and held there, the others swept both ways at theirs),
    /// agree to the bit in every joint and object, while limits were left out in most steps.
    #[test]
    fn arm_limits_left_out_out_of_reach_change_no_bit() {
        let layout = Layout::load_scene("A").unwrap();
        let model = PandaModel::new().unwrap();
        let q0 = JointVector::from_column_slice(&READY_POSE_RAD);
        let build = || Scene::build(&layout, &Placement::default(), &q0, model.finger_max_m * 2.0).unwrap();
        let (mut gated, mut reference) = (build(), build());
        let (mut left_out, mut built) = (0, 0);
        for step in 0..600 {
            let t = step as f64 / PHYSICS_HZ;
            let qd = JointVector::from_fn(|i, _| {
                let top = model.max_velocity_rad_s[i];
                if i == 0 {
                    top
                } else {
                    top * (t * (1.0 + i as f64)).sin()
                }
            });
            gated.drive(&model, &qd, model.finger_max_m);
            reference.drive(&model, &qd, model.finger_max_m);
            build_every_limit(&mut reference);
            for h in &gated.robot.arm {
                let (mb, link) = gated.world.multibody_joints.get(*h).unwrap();
                match mb
                    .link(link)
                    .unwrap()
                    .joint
                    .data
                    .limit_axes
                    .contains(JointAxesMask::ANG_X)
                {
                    true => built += 1,
                    false => left_out += 1,
                }
            }
            gated.world.step();
            reference.world.step();
            let bits = |s: &Scene| {
                let (q, qd, width) = s.joint_state();
                let mut b: Vec<u64> = q.iter().chain(qd.iter()).map(|v| v.to_bits()).collect();
                b.extend([width, s.drawer_opening_m(), s.button_depth_m(), s.door_angle_rad()].map(f64::to_bits));
                b
            };
            assert_eq!(bits(&gated), bits(&reference), "step {step}");
        }
        let q1 = gated.joint_state().0[0];
        assert!(
            (q1 - model.upper_rad[0]).abs() < 0.01,
            "joint 1 at {q1} rad, its limit {}",
            model.upper_rad[0]
        );
        assert!(left_out > 5 * built, "{left_out} limits left out, {built} built");
    }
}
