//! Angles and turns about the world's vertical.
use nalgebra::{Rotation3, Vector3};

/// An angle wrapped into [-pi, pi): the short way round.
pub fn wrap_angle_rad(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    (a + pi).rem_euclid(2.0 * pi) - pi
}

/// `v` turned by `yaw_rad` about the vertical; at 0 `v` itself, to the bit.
pub fn turn_about_vertical(v: Vector3<f64>, yaw_rad: f64) -> Vector3<f64> {
    if yaw_rad == 0.0 {
        v
    } else {
        Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad) * v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrapping_takes_the_short_way_and_turning_by_zero_is_exact() {
        let pi = std::f64::consts::PI;
        assert!((wrap_angle_rad(6.2) - (6.2 - 2.0 * pi)).abs() < 1e-12);
        assert!((wrap_angle_rad(-3.5) - (2.0 * pi - 3.5)).abs() < 1e-12);
        assert_eq!(wrap_angle_rad(0.25), 0.25);
        let v = Vector3::new(0.1, -0.3, 0.7);
        assert_eq!(turn_about_vertical(v, 0.0), v);
        let t = turn_about_vertical(Vector3::x(), std::f64::consts::FRAC_PI_2);
        assert!((t - Vector3::y()).norm() < 1e-12);
    }
}
