//! Conversions between the engine's f64 nalgebra types and rapier's f32 glam types.
use kisgmm_core::nalgebra::{Isometry3, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};

pub(crate) fn vec_to_rapier(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

#[cfg(test)]
pub(crate) fn vec_from_rapier(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

pub(crate) fn pose_to_rapier(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose::from_parts(
        vec_to_rapier(&p.translation.vector),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}
