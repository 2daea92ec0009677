//! The scene's solids for viewers that draw them themselves (rerun): each collider's shape in
//! its own frame, its colour and its pose in the world now.
use kisgmm_core::nalgebra::{UnitQuaternion, Vector3};

use crate::scene::{Material, Scene};

/// A solid's shape in its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PartShape {
    Box {
        half_size_m: [f64; 3],
    },
    /// Along the part's z axis, centred.
    Cylinder {
        half_height_m: f64,
        radius_m: f64,
    },
    Ball {
        radius_m: f64,
    },
    /// From the part's origin along its z axis for `length_m`.
    Capsule {
        length_m: f64,
        radius_m: f64,
    },
}

/// One solid of the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenePart {
    /// Stable for the scene: `<group>/<index>` (`floor`, `desk`, `drawer`, `button`, `door`,
    /// `robot`).
    pub name: String,
    pub shape: PartShape,
    pub pos_in_world: [f64; 3],
    /// (x, y, z, w).
    pub quat_in_world: [f64; 4],
    /// Linear RGB in [0, 1].
    pub color: [f32; 3],
    /// Whether it can move (the objects and the arm); the rest is logged once.
    pub moving: bool,
}

fn v(p: rapier3d::math::Vector) -> Vector3<f64> {
    Vector3::new(p.x as f64, p.y as f64, p.z as f64)
}

pub(crate) fn scene_parts(scene: &Scene) -> Vec<ScenePart> {
    let mut out = Vec::new();
    for (i, (handle, collider)) in scene.world.colliders.iter().enumerate() {
        let parent = collider.parent();
        let group = match parent {
            _ if handle == scene.parts.floor => "floor",
            Some(p) if p == scene.parts.drawer => "drawer",
            Some(p) if p == scene.parts.button => "button",
            Some(p) if p == scene.parts.door => "door",
            Some(p) if scene.world.bodies.get(p).is_some_and(|b| b.is_fixed()) => "desk",
            None => "desk",
            Some(_) => "robot",
        };
        let pose = collider.position();
        let rot = UnitQuaternion::from_quaternion(kisgmm_core::nalgebra::Quaternion::new(
            pose.rotation.w as f64,
            pose.rotation.x as f64,
            pose.rotation.y as f64,
            pose.rotation.z as f64,
        ));
        let mut pos = v(pose.translation);
        let shape = collider.shape();
        // Rapier's cylinders and capsules lie along their y axis (capsules between two points):
        // turn them onto z, the viewer's axis.
        let y_to_z =
            UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::y()).unwrap_or_else(UnitQuaternion::identity);
        let (shape, rot) = if let Some(c) = shape.as_cuboid() {
            let h = v(c.half_extents);
            (
                PartShape::Box {
                    half_size_m: [h.x, h.y, h.z],
                },
                rot,
            )
        } else if let Some(c) = shape.as_cylinder() {
            (
                PartShape::Cylinder {
                    half_height_m: c.half_height as f64,
                    radius_m: c.radius as f64,
                },
                rot * y_to_z,
            )
        } else if let Some(b) = shape.as_ball() {
            (
                PartShape::Ball {
                    radius_m: b.radius as f64,
                },
                rot,
            )
        } else if let Some(c) = shape.as_capsule() {
            let (a, b) = (v(c.segment.a), v(c.segment.b));
            let axis = b - a;
            let turn = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(UnitQuaternion::identity);
            pos += rot * a;
            (
                PartShape::Capsule {
                    length_m: axis.norm(),
                    radius_m: c.radius as f64,
                },
                rot * turn,
            )
        } else {
            continue;
        };
        let color = match scene.materials.get(collider.user_data as usize) {
            Some(Material::Surface(s)) => s.color.map(|c| c as f32),
            Some(Material::Led) => scene.layout.button.led_off_color.map(|c| c as f32),
            None => [0.85, 0.85, 0.85],
        };
        let q = rot.quaternion();
        out.push(ScenePart {
            name: format!("{group}/{i}"),
            shape,
            pos_in_world: [pos.x, pos.y, pos.z],
            quat_in_world: [q.i, q.j, q.k, q.w],
            color,
            moving: !matches!(group, "desk" | "floor"),
        });
    }
    out
}
