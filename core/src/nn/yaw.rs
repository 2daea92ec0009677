//! The yaw of a bar handle from the wrist camera's depth, around the point KEY puts it at.
//!
//! KEY finds where the handle is; which way it points follows from the geometry the depth
//! image already holds, whatever the handle's colour, texture or light: the topmost surface
//! near KEY's point is the bar's top face (the camera looks down on it), and its points lie
//! along the bar. Their principal direction on the desk plane is the handle's axis, and so the
//! object's turn about the vertical. A handle along the world's x axis (every layout sets its
//! objects down that way) has yaw 0.
use nalgebra::{Matrix4, Point3, Vector3};

use crate::env::CameraFrame;

/// Points within this horizontal distance of KEY's point are searched (m): the drawer's
/// handle is 8 cm long, the door's 12 cm; its posts, 3.4 and 5 cm off the centre, reach 7 cm
/// back to the front, which lies outside.
const SEARCH_RADIUS_M: f64 = 0.045;
/// ... and within this height of it (KEY's height is off by less than a centimetre).
const SEARCH_HALF_HEIGHT_M: f64 = 0.03;
/// The top face: points this close below the highest one found. The bar is 2.4 cm thick, its
/// posts' tops are 6 mm below its top.
const TOP_BAND_M: f64 = 0.004;
/// Fewer points on the top face than this give no estimate.
const MIN_POINTS: usize = 8;
/// The spread along the bar must exceed the spread across it by this factor (variances); a
/// button's round top has none.
const MIN_ELONGATION: f64 = 3.0;

/// The yaw (rad, in (-pi/2, pi/2]) of the bar whose top face the depth shows near
/// `near_in_world`, or None where too little of a bar is seen there. A line has no sense, so
/// the yaw is folded into a half turn: objects turned by more than a quarter turn either way
/// are outside what it can tell.
pub fn handle_yaw_rad(frame: &CameraFrame, near_in_world: &Vector3<f64>) -> Option<f64> {
    let k = &frame.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    if frame.depth_m.len() != w * h {
        return None;
    }
    let world_from_camera = Matrix4::from_row_slice(&frame.world_from_camera);
    let mut points: Vec<Vector3<f64>> = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let z = frame.depth_m[v * w + u] as f64;
            if !(z > 0.0 && z.is_finite()) {
                continue;
            }
            let c = k.back_project([u as f64, v as f64], z);
            let p = world_from_camera.transform_point(&Point3::new(c[0], c[1], c[2])).coords;
            let d = p - near_in_world;
            if d.x.hypot(d.y) <= SEARCH_RADIUS_M && d.z.abs() <= SEARCH_HALF_HEIGHT_M {
                points.push(p);
            }
        }
    }
    let top = points.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
    points.retain(|p| p.z >= top - TOP_BAND_M);
    principal_yaw(&points)
}

/// The direction of largest spread of `points` on the desk plane as a yaw in (-pi/2, pi/2],
/// or None with too few points or no clear direction.
fn principal_yaw(points: &[Vector3<f64>]) -> Option<f64> {
    if points.len() < MIN_POINTS {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |(x, y), p| (x + p.x / n, y + p.y / n));
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.x - mx, p.y - my);
        sxx += dx * dx / n;
        syy += dy * dy / n;
        sxy += dx * dy / n;
    }
    // The eigenvalues of the 2x2 covariance, and the major axis' angle.
    let mean = (sxx + syy) / 2.0;
    let half_gap = ((sxx - syy) / 2.0).hypot(sxy);
    let (major, minor) = (mean + half_gap, (mean - half_gap).max(1e-12));
    if major < MIN_ELONGATION * minor {
        return None;
    }
    Some(fold_half_turn(0.5 * (2.0 * sxy).atan2(sxx - syy)))
}

/// An axis' angle folded into (-pi/2, pi/2].
pub(crate) fn fold_half_turn(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let mut a = a % pi;
    if a <= -pi / 2.0 {
        a += pi;
    } else if a > pi / 2.0 {
        a -= pi;
    }
    a
}

/// The running mean of an episode's yaw estimates (axes: averaged on the doubled angle, so
/// that -89 and 89 degrees average to 90, not 0).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct YawAverage {
    sum_cos: f64,
    sum_sin: f64,
    n: usize,
}

impl YawAverage {
    pub fn push(&mut self, yaw_rad: f64) {
        self.sum_cos += (2.0 * yaw_rad).cos();
        self.sum_sin += (2.0 * yaw_rad).sin();
        self.n += 1;
    }

    /// The mean so far; None before the first estimate.
    pub fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| fold_half_turn(0.5 * self.sum_sin.atan2(self.sum_cos)))
    }

    pub fn count(&self) -> usize {
        self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::CameraIntrinsics;

    /// A camera 20 cm above `centre` looking straight down, seeing a 2.4 cm wide, `len` long
    /// bar turned by `yaw` whose top is at the centre's height, over a floor 10 cm below.
    fn bar_frame(centre: Vector3<f64>, yaw: f64, len: f64) -> CameraFrame {
        let k = CameraIntrinsics::from_fov(84, 84, 75.0);
        let eye = centre + Vector3::new(0.0, 0.0, 0.2);
        // Camera axes: x right = world x, y down = world -y, z forward = world -z.
        #[rustfmt::skip]
        let world_from_camera = [
            1.0, 0.0, 0.0, eye.x,
            0.0, -1.0, 0.0, eye.y,
            0.0, 0.0, -1.0, eye.z,
            0.0, 0.0, 0.0, 1.0,
        ];
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut depth_m = vec![0.0f32; 84 * 84];
        for v in 0..84 {
            for u in 0..84 {
                let ray = k.back_project([u as f64, v as f64], 1.0);
                let at = |z: f64| Vector3::new(eye.x + ray[0] * z, eye.y - ray[1] * z, eye.z - z);
                let p = at(0.2);
                let d = p - centre;
                let (along, across) = (c * d.x + s * d.y, -s * d.x + c * d.y);
                depth_m[v * 84 + u] = if along.abs() <= len / 2.0 && across.abs() <= 0.012 {
                    0.2
                } else {
                    0.3
                };
            }
        }
        CameraFrame {
            intrinsics: k,
            world_from_camera,
            rgb: vec![0; 84 * 84 * 3],
            depth_m,
        }
    }

    #[test]
    fn a_turned_bar_gives_its_yaw() {
        let centre = Vector3::new(0.1, -0.2, 0.33);
        for deg in [-40.0f64, -30.0, -10.0, 0.0, 15.0, 30.0, 40.0] {
            let yaw = deg.to_radians();
            let est = handle_yaw_rad(&bar_frame(centre, yaw, 0.08), &centre).expect("a bar is seen");
            assert!(
                (est - yaw).abs() < 2f64.to_radians(),
                "{deg} deg: estimated {:.1}",
                est.to_degrees()
            );
            // KEY 1.5 cm off along and across the bar.
            let off = centre + Vector3::new(0.015, -0.015, 0.005);
            let est = handle_yaw_rad(&bar_frame(centre, yaw, 0.08), &off).expect("a bar is seen");
            assert!(
                (est - yaw).abs() < 3f64.to_radians(),
                "{deg} deg, off: {:.1}",
                est.to_degrees()
            );
        }
    }

    #[test]
    fn a_round_top_or_nothing_gives_no_yaw() {
        let centre = Vector3::new(0.0, 0.0, 0.4);
        // A square 2.4 x 2.4 cm top: no direction.
        assert_eq!(handle_yaw_rad(&bar_frame(centre, 0.3, 0.024), &centre), None);
        // Looking somewhere else entirely.
        assert_eq!(
            handle_yaw_rad(&bar_frame(centre, 0.3, 0.08), &(centre + Vector3::new(0.3, 0.0, 0.0))),
            None
        );
    }

    #[test]
    fn the_average_of_axes_folds_across_a_quarter_turn() {
        let mut a = YawAverage::default();
        assert_eq!(a.mean(), None);
        a.push(89f64.to_radians());
        a.push(-89f64.to_radians());
        let m = a.mean().unwrap();
        assert!((m.abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{m}");
        let mut b = YawAverage::default();
        b.push(0.2);
        b.push(0.3);
        assert!((b.mean().unwrap() - 0.25).abs() < 1e-3);
        assert!((fold_half_turn(std::f64::consts::PI + 0.1) - 0.1).abs() < 1e-9);
        assert!(
            (fold_half_turn(-std::f64::consts::FRAC_PI_2 - 0.1) - (std::f64::consts::FRAC_PI_2 - 0.1)).abs() < 1e-9
        );
    }
}
