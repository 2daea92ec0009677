//! A CPU renderer: one ray per pixel cast into the physics scene through rapier's query
//! pipeline, Lambert shading with optional shadows, procedural textures (wood grain, marble,
//! checker) so scenes differ in appearance, and depth in metres along the optical axis.
use kisgmm_core::nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use kisgmm_core::{CameraFrame, CameraIntrinsics};
use rapier3d::prelude::*;

use crate::convert::vec_to_rapier;
use crate::scene::{Material, Scene};

/// A camera placed in the world.
#[derive(Clone, Debug)]
pub struct CameraModel {
    pub intrinsics: CameraIntrinsics,
    /// Camera axes: x right, y down, z forward.
    pub world_from_camera: Isometry3<f64>,
    pub near_m: f64,
    pub far_m: f64,
}

impl CameraModel {
    /// A camera at `eye` looking at `target`, world +z up.
    pub fn look_at(intrinsics: CameraIntrinsics, eye: Vector3<f64>, target: Vector3<f64>, far_m: f64) -> Self {
        let z = (target - eye).normalize();
        let up = Vector3::z();
        let x = z.cross(&up).try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        CameraModel {
            intrinsics,
            world_from_camera: Isometry3::from_parts(eye.into(), UnitQuaternion::from_rotation_matrix(&rot)),
            near_m: 0.01,
            far_m,
        }
    }

    pub fn world_from_camera_row_major(&self) -> [f64; 16] {
        let m = self.world_from_camera.to_homogeneous();
        std::array::from_fn(|i| m[(i / 4, i % 4)])
    }
}

fn hash3(x: i32, y: i32, z: i32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ (z as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0xffff) as f32 / 65535.0
}

/// Smooth value noise in [0, 1].
fn noise3(p: Vector) -> f32 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (ix, iy, iz) = (fx as i32, fy as i32, fz as i32);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (s(p.x - fx), s(p.y - fy), s(p.z - fz));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c = |dx, dy, dz| hash3(ix + dx, iy + dy, iz + dz);
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), tx);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), tx);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), tx);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), tx);
    lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz)
}

/// Brightness factor of a texture at a point in the collider's own frame.
fn texture(name: &str, p: Vector) -> f32 {
    match name {
        "wood" | "dark-wood" | "light-wood" => {
            // Rings around an axis along x, wobbled by noise: wood grain.
            let (freq, contrast) = match name {
                "dark-wood" => (70.0, 0.28),
                "light-wood" => (45.0, 0.14),
                _ => (55.0, 0.22),
            };
            let wobble = noise3(p * 6.0) * 2.5 + noise3(p * 23.0) * 0.6;
            let r = ((p.y + 0.31) * (p.y + 0.31) + (p.z + 0.53) * (p.z + 0.53)).sqrt() * freq + wobble * 3.0;
            let ring = 0.5 + 0.5 * r.sin();
            1.0 - contrast + contrast * ring * ring * ring + (noise3(p * Vector::new(4.0, 60.0, 60.0)) - 0.5) * 0.08
        }
        "marble" => {
            let t = (p.x + p.y + p.z) * 12.0 + noise3(p * 8.0) * 6.0 + noise3(p * 30.0) * 1.5;
            0.85 + 0.15 * (t.sin() * 0.5 + 0.5).sqrt()
        }
        "checker" => {
            let c = ((p.x / 0.25).floor() as i64 + (p.y / 0.25).floor() as i64).rem_euclid(2);
            if c == 0 { 1.0 } else { 0.8 }
        }
        _ => 1.0,
    }
}

/// What the renderer needs beyond the scene: the LED state and the camera's switches.
pub(crate) struct RenderState {
    pub led_on: bool,
    pub shadows: bool,
    /// Leave the arm's links out (the wrist camera, which rides on the arm, never sees them).
    pub hide_arm: bool,
}

/// Entries of the linear-to-display gamma table.
const GAMMA_STEPS: usize = 4096;

/// Linear intensity in [0, 1] to an 8-bit display value (gamma 2.2), tabulated.
fn gamma_table() -> &'static [u8; GAMMA_STEPS] {
    static TABLE: std::sync::OnceLock<[u8; GAMMA_STEPS]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|i| ((i as f32 / (GAMMA_STEPS - 1) as f32).powf(1.0 / 2.2) * 255.0 + 0.5) as u8)
    })
}

/// Renders an RGB-D frame of the scene.
pub(crate) fn render(scene: &Scene, cam: &CameraModel, state: &RenderState) -> CameraFrame {
    let gamma = gamma_table();
    let k = cam.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth_m = vec![0.0f32; w * h];
    let filter = if state.hide_arm {
        QueryFilter::default().groups(InteractionGroups::new(
            Group::ALL,
            !crate::scene::G_ARM,
            InteractionTestMode::And,
        ))
    } else {
        QueryFilter::default()
    };
    let qp = scene.world.query_pipeline_with_filter(filter);
    let rot = cam.world_from_camera.rotation.to_rotation_matrix();
    let origin = vec_to_rapier(&cam.world_from_camera.translation.vector);
    let light = &scene.layout.lighting;
    let lights: Vec<(Vector, f32)> = light
        .lights
        .iter()
        .map(|l| {
            (
                vec_to_rapier(&Vector3::new(l.direction[0], l.direction[1], l.direction[2]).normalize()),
                l.intensity as f32,
            )
        })
        .collect();
    let ambient = light.ambient as f32;
    let bg = light.background.map(|c| c as f32);
    let (led_off, led_on) = (scene.layout.button.led_off_color, scene.layout.button.led_on_color);
    for v in 0..h {
        for u in 0..w {
            let dir_cam = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
            // With z = 1 in the camera frame, the time of impact is the depth along the axis.
            let dir = vec_to_rapier(&(rot * dir_cam));
            let ray = Ray::new(origin + dir * cam.near_m as f32, dir);
            let idx = v * w + u;
            // The nearest hit first, then the normal from that one collider.
            let nearest = qp
                .cast_ray(&ray, (cam.far_m - cam.near_m) as f32, true)
                .and_then(|(handle, _)| {
                    let c = &scene.world.colliders[handle];
                    c.shape()
                        .cast_ray_and_get_normal(c.position(), &ray, (cam.far_m - cam.near_m) as f32, true)
                        .map(|hit| (handle, hit))
                });
            let color = match nearest {
                Some((handle, hit)) => {
                    depth_m[idx] = hit.time_of_impact + cam.near_m as f32;
                    let point = ray.point_at(hit.time_of_impact);
                    let collider = &scene.world.colliders[handle];
                    let (albedo, emissive) = match scene.materials.get(collider.user_data as usize) {
                        Some(Material::Surface(s)) => {
                            let local = collider.position().inverse_transform_point(point);
                            let t = texture(&s.texture, local);
                            (s.color.map(|c| c as f32 * t), false)
                        }
                        Some(Material::Led) => (
                            if state.led_on { led_on } else { led_off }.map(|c| c as f32),
                            state.led_on,
                        ),
                        None => ([1.0, 0.0, 1.0], false),
                    };
                    if emissive {
                        albedo
                    } else {
                        let n = hit.normal;
                        let mut shade = ambient;
                        for (l, intensity) in &lights {
                            let lambert = (-n.dot(*l)).max(0.0);
                            if lambert <= 0.0 {
                                continue;
                            }
                            let lit = !state.shadows || {
                                let shadow_ray = Ray::new(point + n * 1e-3, -*l);
                                qp.cast_ray(&shadow_ray, 3.0, true).is_none()
                            };
                            if lit {
                                shade += intensity * lambert;
                            }
                        }
                        albedo.map(|c| c * shade)
                    }
                }
                None => bg,
            };
            for c in 0..3 {
                rgb[idx * 3 + c] = gamma[(color[c].clamp(0.0, 1.0) * (GAMMA_STEPS - 1) as f32 + 0.5) as usize];
            }
        }
    }
    CameraFrame {
        intrinsics: k,
        world_from_camera: cam.world_from_camera_row_major(),
        rgb,
        depth_m,
    }
}

/// Writes an RGB image as a PNG file, atomically.
pub fn write_png(path: &std::path::Path, width: u32, height: u32, rgb: &[u8]) -> crate::Result<()> {
    kisgmm_core::write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(rgb).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// A depth image as a grey PNG-ready RGB buffer (near white, far dark, nothing black).
pub fn depth_to_rgb(depth_m: &[f32], far_m: f32) -> Vec<u8> {
    depth_m
        .iter()
        .flat_map(|&d| {
            let g = if d <= 0.0 {
                0
            } else {
                (255.0 * (1.0 - (d / far_m).clamp(0.0, 1.0))) as u8
            };
            [g, g, g]
        })
        .collect()
}
