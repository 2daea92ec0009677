//! The pinhole camera model shared by recorded datasets, simulated and real cameras.
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Pinhole intrinsics in pixels. The camera looks along +z of its frame, x right, y down
/// (the OpenCV convention); pixel (0, 0) is the centre of the top-left pixel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    /// Square pixels with the given vertical field of view and the principal point centred.
    pub fn from_fov(width: u32, height: u32, fov_y_deg: f64) -> Self {
        let f = height as f64 / (2.0 * (fov_y_deg.to_radians() / 2.0).tan());
        CameraIntrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let ok = self.width > 0
            && self.height > 0
            && [self.fx, self.fy, self.cx, self.cy].iter().all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::arg("camera intrinsics", format!("{self:?}")))
        }
    }

    /// Pixel (u, v) and depth z of a point in the camera frame; None behind the camera.
    pub fn project(&self, p_in_camera: [f64; 3]) -> Option<([f64; 2], f64)> {
        let [x, y, z] = p_in_camera;
        (z > 0.0).then(|| ([self.fx * x / z + self.cx, self.fy * y / z + self.cy], z))
    }

    /// The point in the camera frame seen at pixel (u, v) at depth z (along the optical axis).
    pub fn back_project(&self, uv: [f64; 2], z: f64) -> [f64; 3] {
        [(uv[0] - self.cx) / self.fx * z, (uv[1] - self.cy) / self.fy * z, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calvin_gripper_camera_focal_length() {
        let c = CameraIntrinsics::from_fov(84, 84, 75.0);
        assert!((c.fx - 54.73).abs() < 0.01, "{}", c.fx);
    }

    #[test]
    fn project_then_back_project_is_identity() {
        let c = CameraIntrinsics::from_fov(84, 84, 75.0);
        let p = [0.03, -0.05, 0.4];
        let (uv, z) = c.project(p).unwrap();
        let q = c.back_project(uv, z);
        for i in 0..3 {
            assert!((p[i] - q[i]).abs() < 1e-12);
        }
        assert!(c.project([0.0, 0.0, -1.0]).is_none());
    }
}
