//! A CPU renderer: one ray per pixel cast into the physics scene's colliders, Lambert shading
//! with optional shadows, procedural textures (wood grain, marble, checker) so scenes differ in
//! appearance, and depth in metres along the optical axis.
//!
//! Primary rays do not walk rapier's BVH: each frame lists the colliders in view with the
//! pixel rectangle each can cover and the least depth it can be seen at (its box's faces
//! clipped to the view), and a depth buffer is filled collider by collider, nearest first so
//! that pixels already covered in front skip the colliders behind (ties keep the world's
//! collider order, so the frame does not depend on the draw order); boxes eight pixels at a
//! time, cylinders and balls in closed form, other shapes through parry. Noise textures are
//! baked once per box face on a 2 mm grid. Shading works out each collider's look once, then
//! goes in one pass over the image, runs of up to eight pixels on one face of one collider at a
//! time; another pass turns linear colour into display bytes. On a CPU with AVX2 the whole
//! renderer but `gather` (once a frame) runs compiled for it.
//! Shadow rays (static camera) go through rapier's query pipeline. Tests in `env` check the
//! depth against one query-pipeline ray per pixel, and every fast path's frame against the
//! baseline build's and the per-pixel shading's, to the bit.
use kisgmm_core::nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use kisgmm_core::{CameraFrame, CameraIntrinsics};
use rapier3d::prelude::*;

use crate::convert::{pose_to_rapier, vec_to_rapier};
use crate::scene::{Material, Scene};

/// The cameras of a simulated scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraKind {
    /// On the hand, looking down past the fingers (the agents' camera).
    Wrist,
    /// Fixed in the world, looking at the desk.
    Static,
}

impl CameraKind {
    pub fn name(self) -> &'static str {
        match self {
            CameraKind::Wrist => "wrist",
            CameraKind::Static => "static",
        }
    }
}

impl std::str::FromStr for CameraKind {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Self> {
        match s {
            "wrist" => Ok(CameraKind::Wrist),
            "static" => Ok(CameraKind::Static),
            other => Err(crate::Error::Scene(format!(
                "camera `{other}`: expected wrist or static"
            ))),
        }
    }
}

impl std::fmt::Display for CameraKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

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

/// A layout's texture name resolved once per frame and collider (not matched as a string at
/// every pixel).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Pattern {
    Wood { freq: f32, contrast: f32 },
    Marble,
    Checker,
    Plain,
}

impl Pattern {
    fn of(name: &str) -> Pattern {
        match name {
            "dark-wood" => Pattern::Wood {
                freq: 70.0,
                contrast: 0.28,
            },
            "light-wood" => Pattern::Wood {
                freq: 45.0,
                contrast: 0.14,
            },
            "wood" => Pattern::Wood {
                freq: 55.0,
                contrast: 0.22,
            },
            "marble" => Pattern::Marble,
            "checker" => Pattern::Checker,
            _ => Pattern::Plain,
        }
    }

    /// Brightness factor at a point in the collider's own frame.
    fn brightness(self, p: Vector) -> f32 {
        match self {
            Pattern::Wood { freq, contrast } => {
                // Rings around an axis along x, wobbled by noise: wood grain.
                let wobble = noise3(p * 6.0) * 2.5 + noise3(p * 23.0) * 0.6;
                let r = ((p.y + 0.31) * (p.y + 0.31) + (p.z + 0.53) * (p.z + 0.53)).sqrt() * freq + wobble * 3.0;
                let ring = 0.5 + 0.5 * r.sin();
                1.0 - contrast + contrast * ring * ring * ring + (noise3(p * Vector::new(4.0, 60.0, 60.0)) - 0.5) * 0.08
            }
            Pattern::Marble => {
                let t = (p.x + p.y + p.z) * 12.0 + noise3(p * 8.0) * 6.0 + noise3(p * 30.0) * 1.5;
                0.85 + 0.15 * (t.sin() * 0.5 + 0.5).sqrt()
            }
            Pattern::Checker => Pattern::checker(p.x, p.y),
            Pattern::Plain => 1.0,
        }
    }

    /// The checker's brightness at (x, y) in the collider's frame: 25 cm squares.
    #[inline(always)]
    fn checker(x: f32, y: f32) -> f32 {
        let c = ((x / 0.25).floor() as i64 + (y / 0.25).floor() as i64).rem_euclid(2);
        if c == 0 { 1.0 } else { 0.8 }
    }

    /// Whether the pattern costs enough per point to be worth baking.
    fn is_noise(self) -> bool {
        matches!(self, Pattern::Wood { .. } | Pattern::Marble)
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

/// Spacing of a baked texture's grid on a box face, in metres (a wrist-camera pixel covers
/// about 5 mm of the desk).
const BAKE_SPACING_M: f32 = 0.002;
/// Largest baked face grid; larger faces are textured point by point.
const BAKE_MAX_CELLS: usize = 1 << 21;

/// A noise texture sampled once on a grid over each face of a box (textures depend only on
/// the point in the collider's own frame, so one bake serves every frame and every episode).
struct BakedBox {
    /// Faces by (axis, side): index `axis * 2 + (side > 0) as usize`.
    faces: [Option<BakedFace>; 6],
}

struct BakedFace {
    /// The two in-face axes (the cyclic successors of the face's normal axis).
    axes: [usize; 2],
    /// The face's corner in those axes (at the minus half extents).
    min: [f32; 2],
    dims: [usize; 2],
    values: Vec<f32>,
}

impl BakedFace {
    fn bake(pattern: Pattern, half: Vector, axis: usize, side: f32) -> Option<BakedFace> {
        let axes = [(axis + 1) % 3, (axis + 2) % 3];
        let min = [-half[axes[0]], -half[axes[1]]];
        let dims = axes.map(|a| (2.0 * half[a] / BAKE_SPACING_M).ceil() as usize + 2);
        if dims[0] * dims[1] > BAKE_MAX_CELLS {
            return None;
        }
        let mut values = Vec::with_capacity(dims[0] * dims[1]);
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let mut p = Vector::ZERO;
                p[axis] = side * half[axis];
                p[axes[0]] = min[0] + i as f32 * BAKE_SPACING_M;
                p[axes[1]] = min[1] + j as f32 * BAKE_SPACING_M;
                values.push(pattern.brightness(p));
            }
        }
        Some(BakedFace {
            axes,
            min,
            dims,
            values,
        })
    }

    /// Bilinear lookup at a point on (or next to) the face.
    #[inline(always)]
    fn sample(&self, p: Vector) -> f32 {
        self.sample_in_face(p[self.axes[0]], p[self.axes[1]])
    }

    /// Bilinear lookup at a point given by its coordinates along the face's two axes.
    #[inline(always)]
    fn sample_in_face(&self, a: f32, b: f32) -> f32 {
        let ([gx], [gy]) = (self.grid_coords(0, &[a]), self.grid_coords(1, &[b]));
        self.lerp(gx, gy)
    }

    /// [`BakedFace::sample_in_face`] for several points, the grid coordinates first in one
    /// loop per axis so that the compiler can work on the lanes together; the same operations in
    /// the same order for each point.
    #[inline(always)]
    fn sample_lanes(&self, a: &[f32; LANES], b: &[f32; LANES]) -> [f32; LANES] {
        let (gx, gy) = (self.grid_coords(0, a), self.grid_coords(1, b));
        // `lerp` lane by lane, each step in its own loop over the lanes so that it vectorises.
        // `g as i32` for these coordinates, in a form that vectorises (`as` saturates lane by
        // lane): NaN goes to cell 0 as `as` takes it.
        // SAFETY: the coordinate is NaN (replaced by 0) or in [0, dims - 2] (`grid_coords`
        // clamps), so it truncates to an i32.
        let cell = |g: &[f32; LANES]| g.map(|g| unsafe { if g.is_nan() { 0.0 } else { g }.to_int_unchecked::<i32>() });
        let (i, j) = (cell(&gx), cell(&gy));
        let tx: [f32; LANES] = lanes(|k| gx[k] - i[k] as f32);
        let ty: [f32; LANES] = lanes(|k| gy[k] - j[k] as f32);
        let row = self.dims[0];
        // A face has at most BAKE_MAX_CELLS (2^21) cells, so the index fits an i32.
        let at: [i32; LANES] = lanes(|k| j[k] * row as i32 + i[k]);
        // A cell's two values along x in one read: the fixed wrist frame 65.0 -> 63.1 us least,
        // 66.0 -> 65.1 median (eight interleaved runs each), the same frame.
        let pair = |offset: usize| -> [[f32; 2]; LANES] {
            // SAFETY: `grid_coords` clamps to [0, dims - 2] (NaN, the only other value, gives
            // cell 0), so the pair at `at + row` ends at most at `dims[0] * dims[1] - 1`, and
            // `bake` stores `dims[0] * dims[1]` values.
            lanes(|k| unsafe {
                self.values
                    .as_ptr()
                    .add(at[k] as usize + offset)
                    .cast::<[f32; 2]>()
                    .read_unaligned()
            })
        };
        let (top, bottom) = (pair(0), pair(row));
        lanes(|k| blend([top[k][0], top[k][1], bottom[k][0], bottom[k][1]], tx[k], ty[k]))
    }

    /// Coordinates on the grid along one of the face's axes, clamped to its cells.
    #[inline(always)]
    fn grid_coords<const N: usize>(&self, axis: usize, p: &[f32; N]) -> [f32; N] {
        let (min, top) = (self.min[axis], (self.dims[axis] - 2) as f32);
        let mut g = [0.0; N];
        for (g, &p) in g.iter_mut().zip(p) {
            *g = ((p - min) / BAKE_SPACING_M).clamp(0.0, top);
        }
        g
    }

    /// The bilinear blend at grid coordinates (both at least 0, or NaN).
    #[inline(always)]
    fn lerp(&self, gx: f32, gy: f32) -> f32 {
        // Through i32: the same cell as `as usize` for these coordinates (NaN goes to 0 either
        // way), and a float-to-u64 conversion costs several times a float-to-i32 one on x86.
        let (i, j) = (gx as i32 as usize, gy as i32 as usize);
        let (tx, ty) = (gx - i as f32, gy - j as f32);
        let at = |i: usize, j: usize| self.values[j * self.dims[0] + i];
        blend([at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1)], tx, ty)
    }
}

/// The bilinear blend of a cell's values `[v00, v10, v01, v11]` (x first) at fractions `tx`,
/// `ty` across it: what [`BakedFace::lerp`] and [`BakedFace::sample_lanes`] both compute, in the
/// same order.
#[inline(always)]
fn blend([v00, v10, v01, v11]: [f32; 4], tx: f32, ty: f32) -> f32 {
    let top = v00 + (v10 - v00) * tx;
    let bottom = v01 + (v11 - v01) * tx;
    top + (bottom - top) * ty
}

/// The baked faces of a box with this texture and these half extents, baked on first use.
fn baked_box(name: &str, half: Vector) -> std::sync::Arc<BakedBox> {
    type Cache = std::collections::HashMap<(String, [u32; 3]), std::sync::Arc<BakedBox>>;
    static CACHE: std::sync::OnceLock<std::sync::Mutex<Cache>> = std::sync::OnceLock::new();
    let key = (name.to_string(), [half.x.to_bits(), half.y.to_bits(), half.z.to_bits()]);
    let cache = CACHE.get_or_init(Default::default);
    // A poisoned lock only means another thread panicked mid-bake; the map is still valid.
    let mut map = cache.lock().unwrap_or_else(|e| e.into_inner());
    map.entry(key)
        .or_insert_with(|| {
            std::sync::Arc::new(BakedBox {
                faces: std::array::from_fn(|f| {
                    BakedFace::bake(Pattern::of(name), half, f / 2, if f % 2 == 1 { 1.0 } else { -1.0 })
                }),
            })
        })
        .clone()
}

/// The shapes the renderer intersects in closed form (parry's cylinder ray cast is iterative);
/// anything else goes through parry.
#[derive(Clone, Copy)]
enum Solid {
    Cuboid {
        half: Vector,
    },
    /// Along the local y axis, as parry's cylinders are.
    Cylinder {
        half_height: f32,
        radius: f32,
    },
    Ball {
        radius: f32,
    },
    Other,
}

impl Solid {
    fn of(shape: &dyn Shape) -> Solid {
        if let Some(c) = shape.as_cuboid() {
            Solid::Cuboid { half: c.half_extents }
        } else if let Some(c) = shape.as_cylinder() {
            Solid::Cylinder {
                half_height: c.half_height,
                radius: c.radius,
            }
        } else if let Some(b) = shape.as_ball() {
            Solid::Ball { radius: b.radius }
        } else {
            Solid::Other
        }
    }
}

/// Where a ray is inside a closed-form solid: entry and exit parameters and the outward normal
/// at the entry.
#[inline(always)]
fn span(solid: Solid, o: Vector, d: Vector) -> Option<(f32, f32, Vector)> {
    let axis_n = |a: usize, sign: f32| {
        let mut n = Vector::ZERO;
        n[a] = sign;
        n
    };
    // The roots of a t^2 + b t + c = 0 as an interval (None where the ray misses).
    let roots = |a: f32, b: f32, c: f32| -> Option<(f32, f32)> {
        if a <= f32::EPSILON {
            return (c <= 0.0).then_some((f32::NEG_INFINITY, f32::INFINITY));
        }
        let disc = b * b - 4.0 * a * c;
        (disc >= 0.0).then(|| {
            let s = disc.sqrt();
            ((-b - s) / (2.0 * a), (-b + s) / (2.0 * a))
        })
    };
    match solid {
        Solid::Cuboid { half } => {
            let (mut t_in, mut t_out, mut axis) = (f32::NEG_INFINITY, f32::INFINITY, 0);
            for a in 0..3 {
                let inv = 1.0 / d[a];
                let t1 = (-half[a] - o[a]) * inv;
                let t2 = (half[a] - o[a]) * inv;
                let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if lo > t_in {
                    t_in = lo;
                    axis = a;
                }
                t_out = t_out.min(hi);
            }
            (t_in <= t_out).then(|| (t_in, t_out, axis_n(axis, -d[axis].signum())))
        }
        Solid::Cylinder { half_height, radius } => {
            let (c0, c1) = roots(
                d.x * d.x + d.z * d.z,
                2.0 * (o.x * d.x + o.z * d.z),
                o.x * o.x + o.z * o.z - radius * radius,
            )?;
            let inv = 1.0 / d.y;
            let (y1, y2) = ((-half_height - o.y) * inv, (half_height - o.y) * inv);
            let (y0, y1) = if y1 < y2 { (y1, y2) } else { (y2, y1) };
            let (t_in, t_out) = (c0.max(y0), c1.min(y1));
            (t_in <= t_out).then(|| {
                let n = if y0 >= c0 {
                    axis_n(1, -d.y.signum())
                } else {
                    let p = o + d * t_in;
                    Vector::new(p.x / radius, 0.0, p.z / radius)
                };
                (t_in, t_out, n)
            })
        }
        Solid::Ball { radius } => {
            let (t_in, t_out) = roots(d.dot(d), 2.0 * o.dot(d), o.dot(o) - radius * radius)?;
            Some((t_in, t_out, (o + d * t_in) / radius))
        }
        Solid::Other => None,
    }
}

/// A collider as one frame sees it: the camera ray in the collider's own frame and the part
/// of the image the collider can cover.
struct Primitive<'a> {
    collider: &'a Collider,
    /// The camera centre in the collider's frame.
    origin: Vector,
    /// The ray direction for normalised image coordinates (x, y) is `dir0 + x dir_x + y dir_y`
    /// (camera z = 1, so the ray parameter is the depth along the optical axis).
    dir0: Vector,
    dir_x: Vector,
    dir_y: Vector,
    solid: Solid,
    baked: Option<std::sync::Arc<BakedBox>>,
    /// Pixel rectangle [u0, u1) x [v0, v1) that can contain the collider.
    rect: [usize; 4],
    /// No point of the collider that a ray of the image meets is nearer than this along the
    /// optical axis (the least depth of its box's part in the view, less a margin for
    /// rounding): a pixel already at most this deep keeps its hit.
    depth_bound_m: f32,
    /// The collider's place in the world's collider order: of two hits at exactly the same depth
    /// the earlier collider's is kept, whatever order the colliders are drawn in.
    rank: u32,
}

impl Primitive<'_> {
    fn dir(&self, x: f32, y: f32) -> Vector {
        self.dir0 + self.dir_x * x + self.dir_y * y
    }
}

/// The depth buffer being filled.
struct Raster<'b> {
    width: usize,
    /// The primitives in draw order (a pixel's owner indexes them).
    prims: &'b [Primitive<'b>],
    xs: &'b [f32],
    ys: &'b [f32],
    near: f32,
    depth: &'b mut [f32],
    owner: &'b mut [u32],
    /// Outward normal at each pixel's hit, in its collider's frame.
    normal: &'b mut [Vector],
}

impl Raster<'_> {
    /// Depth-tests every pixel of the primitive's rectangle with a closed-form span.
    #[inline(always)]
    fn fill(&mut self, p: &Primitive, index: usize, span: impl Fn(Vector, Vector) -> Option<(f32, f32, Vector)>) {
        let [u0, u1, v0, v1] = p.rect;
        for v in v0..v1 {
            let row = p.dir0 + p.dir_y * self.ys[v];
            for u in u0..u1 {
                let idx = v * self.width + u;
                if self.depth[idx] < p.depth_bound_m {
                    continue;
                }
                let dir = row + p.dir_x * self.xs[u];
                if let Some((t_in, t_out, n)) = span(p.origin, dir) {
                    let t = t_in.max(self.near);
                    if t_out >= self.near && self.nearer(t, idx, p.rank) {
                        self.depth[idx] = t;
                        self.owner[idx] = index as u32;
                        // A ray starting inside sees the surface facing back along it.
                        self.normal[idx] = if t_in < self.near { -dir.normalize() } else { n };
                    }
                }
            }
        }
    }

    /// [`Raster::fill`] for a box, eight pixels of a row at a time: the slab test is written
    /// lane by lane over arrays so that the compiler turns it into vector instructions. Every
    /// lane does the same float operations in the same order as [`span`] does for its pixel, so
    /// the frame is the same to the bit (`kisgmm bench sim` prints its hash). Measured with
    /// that bench's fixed wrist frame: 334 us a frame before, 302 us with it (medians).
    #[inline(always)]
    fn fill_cuboid(&mut self, p: &Primitive, index: usize, half: Vector) {
        let [u0, u1, v0, v1] = p.rect;
        let (o, dir_x) = (p.origin, p.dir_x);
        // The slab planes' offsets from the camera, as `span` forms them.
        let lo_planes = [-half.x - o.x, -half.y - o.y, -half.z - o.z];
        let hi_planes = [half.x - o.x, half.y - o.y, half.z - o.z];
        let dx = [dir_x.x, dir_x.y, dir_x.z];
        for v in v0..v1 {
            let row = p.dir0 + p.dir_y * self.ys[v];
            let row = [row.x, row.y, row.z];
            let mut u = u0;
            while u < u1 {
                let n = (u1 - u).min(LANES);
                let first = v * self.width + u;
                if self.depth[first..first + n].iter().all(|&d| d < p.depth_bound_m) {
                    u += n;
                    continue;
                }
                // `xs` is padded by LANES entries past the image, so a whole chunk is there.
                let mut xk = [0.0f32; LANES];
                xk.copy_from_slice(&self.xs[u..u + LANES]);
                let mut d = [[0.0f32; LANES]; 3];
                let mut t_in = [f32::NEG_INFINITY; LANES];
                let mut t_out = [f32::INFINITY; LANES];
                // u32 like the f32 lanes it is blended with (a usize lane would span two).
                let mut axis = [0u32; LANES];
                for a in 0..3 {
                    for k in 0..LANES {
                        let da = row[a] + dx[a] * xk[k];
                        d[a][k] = da;
                        let inv = 1.0 / da;
                        let t1 = lo_planes[a] * inv;
                        let t2 = hi_planes[a] * inv;
                        let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                        if lo > t_in[k] {
                            t_in[k] = lo;
                            axis[k] = a as u32;
                        }
                        t_out[k] = t_out[k].min(hi);
                    }
                }
                // The common case, a whole chunk on the box's faces in front of the near plane
                // and nearer than what its pixels hold: what the loop below does for each lane,
                // for all of them at once. The fixed wrist frame, ten interleaved runs of each
                // build in a noisy spell of the VM: 122.8 -> 105.8 us least, 130.6 -> 110.4 us
                // median; the frames the same to the bit.
                if n == LANES {
                    let mut all = true;
                    for k in 0..LANES {
                        let held = self.depth[first + k];
                        all &= (t_in[k] <= t_out[k]) & (t_in[k] >= self.near) & (t_in[k] < held);
                    }
                    if all {
                        self.depth[first..first + LANES].copy_from_slice(&t_in);
                        self.owner[first..first + LANES].fill(index as u32);
                        // `span`'s face normal and the lane loop's below, written a third way:
                        // one shared helper measured 1-5% slower on the fixed frame (eight
                        // interleaved runs each), in both forms and with the loop keeping its own.
                        for k in 0..LANES {
                            let a = axis[k] as usize;
                            let along = |c: usize| if a == c { -d[c][k].signum() } else { 0.0 };
                            self.normal[first + k] = Vector::new(along(0), along(1), along(2));
                        }
                        u += n;
                        continue;
                    }
                }
                for k in 0..n {
                    let (t_in, t_out) = (t_in[k], t_out[k]);
                    if t_in > t_out {
                        continue;
                    }
                    let idx = first + k;
                    let t = t_in.max(self.near);
                    if t_out >= self.near && self.nearer(t, idx, p.rank) {
                        let dir = Vector::new(d[0][k], d[1][k], d[2][k]);
                        self.depth[idx] = t;
                        self.owner[idx] = index as u32;
                        self.normal[idx] = if t_in < self.near {
                            -dir.normalize()
                        } else {
                            let (mut n, a) = (Vector::ZERO, axis[k] as usize);
                            n[a] = -dir[a].signum();
                            n
                        };
                    }
                }
                u += n;
            }
        }
    }

    /// Whether a hit at depth `t` by the primitive of this rank replaces the pixel's hit.
    #[inline(always)]
    fn nearer(&self, t: f32, idx: usize, rank: u32) -> bool {
        let d = self.depth[idx];
        t < d || (t == d && self.prims.get(self.owner[idx] as usize).is_some_and(|q| rank < q.rank))
    }

    fn fill_with_parry(&mut self, p: &Primitive, index: usize) {
        let [u0, u1, v0, v1] = p.rect;
        for v in v0..v1 {
            for u in u0..u1 {
                let idx = v * self.width + u;
                if self.depth[idx] < p.depth_bound_m {
                    continue;
                }
                let dir = p.dir(self.xs[u], self.ys[v]);
                let ray = Ray::new(p.origin + dir * self.near, dir);
                let max_toi = self.depth[idx] - self.near;
                if let Some(hit) = p.collider.shape().cast_local_ray_and_get_normal(&ray, max_toi, true) {
                    self.depth[idx] = hit.time_of_impact + self.near;
                    self.owner[idx] = index as u32;
                    self.normal[idx] = if hit.time_of_impact > 0.0 {
                        hit.normal
                    } else {
                        -dir.normalize()
                    };
                }
            }
        }
    }
}

/// The colliders the camera can see, each with its pixel rectangle.
fn gather<'a>(
    scene: &'a Scene,
    cam: &CameraModel,
    filter: &QueryFilter,
    world_from_camera: &Pose,
) -> Vec<Primitive<'a>> {
    let view = View::of(&cam.intrinsics, cam.near_m, cam.far_m);
    let camera_from_world = world_from_camera.inverse();
    let mut prims = Vec::new();
    for (handle, collider) in scene.world.colliders.iter() {
        if !collider.is_enabled() || !filter.test(&scene.world.bodies, handle, collider) {
            continue;
        }
        let aabb = collider.shape().compute_local_aabb();
        // Most of the world's colliders lie wholly outside the view: its planes rule them out
        // by their bounding spheres before their corners are transformed and clipped.
        let centre = camera_from_world.transform_point(collider.position().transform_point(aabb.center()));
        if !view.may_hold_sphere(centre, aabb.half_extents().length()) {
            continue;
        }
        let local_from_camera = collider.position().inverse() * *world_from_camera;
        let Some((rect, depth_bound_m)) = view.image_part(&local_from_camera, &aabb) else {
            continue;
        };
        let solid = Solid::of(collider.shape());
        let baked = match (solid, scene.materials.get(collider.user_data as usize)) {
            (Solid::Cuboid { half }, Some(Material::Surface(s))) if Pattern::of(&s.texture).is_noise() => {
                Some(baked_box(&s.texture, half))
            }
            _ => None,
        };
        let rot = local_from_camera.rotation;
        prims.push(Primitive {
            collider,
            origin: local_from_camera.translation,
            dir0: rot * Vector::Z,
            dir_x: rot * Vector::X,
            dir_y: rot * Vector::Y,
            solid,
            baked,
            rect,
            depth_bound_m,
            rank: prims.len() as u32,
        });
    }
    // Nearest first, so that farther colliders (the floor under the desk, the desk under the
    // drawer) skip the pixels already covered in front of them.
    prims.sort_by(|a, b| a.depth_bound_m.total_cmp(&b.depth_bound_m));
    prims
}

/// The part of the camera's view the image's rays cover, in the camera frame: the half-spaces
/// `a x + b y + c z + d >= 0` through the outermost pixel centres' rays and the near plane, each
/// widened by [`VIEW_MARGIN_M`] (at unit depth), so that every ray of the image lies inside
/// with room for rounding.
///
/// Before colliders were clipped to it, the floor's depth bound was the near plane's (its
/// corners, 3 m off to the sides, lie behind the camera), so it came first and was tested over
/// the whole image in every wrist frame even where the desk hid it. Over the scripted episodes
/// in A-D: 2,112 eight-pixel box tests a frame -> 1,212, a render's mean 120.6-124.0 ->
/// 105.2-107.6 us (three interleaved runs each), the frames the same to the bit.
struct View {
    intrinsics: CameraIntrinsics,
    near_m: f32,
    far_m: f32,
    planes: [[f64; 4]; 5],
    /// The four corners of the view's near face.
    near_corners: [Vector; 4],
}

/// A box's part inside the [`View`].
struct ViewPart {
    depth_min_m: f32,
    /// The least and greatest x / z and y / z (normalised image coordinates) of its points.
    x_range: [f32; 2],
    y_range: [f32; 2],
}

/// How far the [`View`] reaches past the image's outermost rays (in normalised image
/// coordinates, about a tenth of a wrist pixel) and past the near plane (in metres): room for
/// the corners' and the rays' rounding in f32 (about 1e-6 m at the floor's 4 m).
const VIEW_MARGIN_M: f32 = 1e-3;

impl View {
    fn of(k: &CameraIntrinsics, near_m: f64, far_m: f64) -> View {
        let margin = VIEW_MARGIN_M as f64;
        let ends = |c: f64, f: f64, n: u32| {
            let (a, b) = ((0.0 - c) / f, (n.saturating_sub(1) as f64 - c) / f);
            (a.min(b) - margin, a.max(b) + margin)
        };
        let (x_lo, x_hi) = ends(k.cx, k.fx, k.width);
        let (y_lo, y_hi) = ends(k.cy, k.fy, k.height);
        // The near plane comes closer by at most half its distance, so depths stay positive.
        let near = near_m - margin.min(near_m / 2.0);
        let corner = |x: f64, y: f64| Vector::new((x * near) as f32, (y * near) as f32, near as f32);
        View {
            intrinsics: *k,
            near_m: near_m as f32,
            far_m: far_m as f32,
            planes: [
                [1.0, 0.0, -x_lo, 0.0],
                [-1.0, 0.0, x_hi, 0.0],
                [0.0, 1.0, -y_lo, 0.0],
                [0.0, -1.0, y_hi, 0.0],
                [0.0, 0.0, 1.0, -near],
            ],
            near_corners: [
                corner(x_lo, y_lo),
                corner(x_hi, y_lo),
                corner(x_lo, y_hi),
                corner(x_hi, y_hi),
            ],
        }
    }

    /// The pixel rectangle [u0, u1) x [v0, v1) that can hold a collider (its box in its own
    /// frame) and a depth no point of it in view is nearer than, less a margin for rounding;
    /// None where no ray of the image can meet it.
    fn image_part(&self, local_from_camera: &Pose, aabb: &Aabb) -> Option<([usize; 4], f32)> {
        let (k, near, far) = (&self.intrinsics, self.near_m, self.far_m);
        let (w, h) = (k.width as usize, k.height as usize);
        let camera_from_local = local_from_camera.inverse();
        // Indexed by bits: 1 on x's upper side, 2 on y's, 4 on z's.
        let corners: [Vector; 8] = std::array::from_fn(|c| {
            camera_from_local.transform_point(Vector::new(
                if c & 1 == 0 { aabb.mins.x } else { aabb.maxs.x },
                if c & 2 == 0 { aabb.mins.y } else { aabb.maxs.y },
                if c & 4 == 0 { aabb.mins.z } else { aabb.maxs.z },
            ))
        });
        // Whether a point of the camera frame lies in the box (widened by the view's margin).
        let in_box = |c: Vector| {
            let p = local_from_camera.transform_point(c);
            (p - aabb.mins).min_element() > -VIEW_MARGIN_M && (aabb.maxs - p).min_element() > -VIEW_MARGIN_M
        };
        let (z_lo, z_hi) = corners.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.z), hi.max(p.z))
        });
        if z_hi < near || z_lo > far {
            return None;
        }
        // The box's part at depth >= near projects inside the projections of its corners in
        // front of the near plane and of its edges' crossings of that plane.
        let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) =
            (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY);
        let mut project = |p: Vector| {
            let (u, v) = (
                k.fx as f32 * p.x / p.z + k.cx as f32,
                k.fy as f32 * p.y / p.z + k.cy as f32,
            );
            u_lo = u_lo.min(u);
            u_hi = u_hi.max(u);
            v_lo = v_lo.min(v);
            v_hi = v_hi.max(v);
        };
        for (c, p) in corners.iter().enumerate() {
            if p.z >= near {
                project(*p);
            }
            for bit in [1, 2, 4] {
                let q = corners[c | bit];
                if c & bit == 0 && (p.z < near) != (q.z < near) {
                    project(*p + (q - *p) * ((near - p.z) / (q.z - p.z)));
                }
            }
        }
        let lo = |x: f32, n: usize| (x.floor().max(0.0) as usize).min(n);
        let hi = |x: f32, n: usize| ((x.ceil() + 1.0).max(0.0) as usize).min(n);
        let mut rect = [lo(u_lo, w), hi(u_hi, w), lo(v_lo, h), hi(v_hi, h)];
        let mut depth_bound_m = z_lo.max(near) - DEPTH_BOUND_MARGIN_M;
        // Where no corner of the near plane's part of the view lies in the box, the box's part
        // in the view is bounded by its faces clipped to the view, which give that part's own
        // least depth (the floor's corners, far off to the sides, lie behind the camera, so the
        // corners' least depth is the near plane's) and an extent that can be narrower.
        let near_corner_inside = self.near_corners.iter().any(|c| in_box(*c));
        if !near_corner_inside {
            // No ray of the image meets the box where this is None.
            let part = self.clip_box(&corners)?;
            let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
            let clipped = [
                lo(fx * part.x_range[0] + cx, w),
                hi(fx * part.x_range[1] + cx, w),
                lo(fy * part.y_range[0] + cy, h),
                hi(fy * part.y_range[1] + cy, h),
            ];
            rect = [
                rect[0].max(clipped[0]),
                rect[1].min(clipped[1]),
                rect[2].max(clipped[2]),
                rect[3].min(clipped[3]),
            ];
            depth_bound_m = depth_bound_m.max(part.depth_min_m.max(near) - DEPTH_BOUND_MARGIN_M);
        }
        (rect[0] < rect[1] && rect[2] < rect[3]).then_some((rect, depth_bound_m))
    }

    /// Whether a ball (its centre in the camera frame) may reach into the view: false only
    /// where it lies wholly outside one of the view's planes, by more than [`VIEW_MARGIN_M`]
    /// besides (room for the centre's rounding against the corners').
    fn may_hold_sphere(&self, centre: Vector, radius: f32) -> bool {
        let c = [centre.x as f64, centre.y as f64, centre.z as f64];
        let room = radius as f64 * (1.0 + 1e-3) + VIEW_MARGIN_M as f64;
        self.planes.iter().all(|[a, b, cz, d]| {
            let norm = (a * a + b * b + cz * cz).sqrt();
            (a * c[0] + b * c[1] + cz * c[2] + d) / norm >= -room
        })
    }

    /// Clips each face of a box (its corners in the camera frame, the corner's index having bit
    /// `1 << axis` set on that axis's upper side) to the view. Every corner of the box's part in
    /// the view is a corner of a clipped face unless it is a corner of the view's near face,
    /// which the caller rules out; so the clipped faces' corners give that part's least depth
    /// and image extent. None where no face reaches into the view, and then no ray of the image
    /// meets the box (such a ray's points in the box would join its inside to the view's).
    fn clip_box(&self, corners: &[Vector; 8]) -> Option<ViewPart> {
        let corners = corners.map(|c| [c.x as f64, c.y as f64, c.z as f64]);
        let (mut z_min, mut x_range, mut y_range) = (
            f64::INFINITY,
            [f64::INFINITY, f64::NEG_INFINITY],
            [f64::INFINITY, f64::NEG_INFINITY],
        );
        for axis in 0..3 {
            let (b1, b2) = (1 << ((axis + 1) % 3), 1 << ((axis + 2) % 3));
            for side in [0, 1 << axis] {
                let mut poly = [[0.0f64; 3]; 9];
                let quad = [side, side | b1, side | b1 | b2, side | b2];
                for (p, c) in poly.iter_mut().zip(quad) {
                    *p = corners[c];
                }
                let mut len = 4;
                for plane in &self.planes {
                    len = clip_polygon(&mut poly, len, plane);
                    if len == 0 {
                        break;
                    }
                }
                for p in &poly[..len] {
                    z_min = z_min.min(p[2]);
                    let (x, y) = (p[0] / p[2], p[1] / p[2]);
                    x_range = [x_range[0].min(x), x_range[1].max(x)];
                    y_range = [y_range[0].min(y), y_range[1].max(y)];
                }
            }
        }
        z_min.is_finite().then(|| ViewPart {
            depth_min_m: z_min as f32,
            x_range: x_range.map(|x| x as f32),
            y_range: y_range.map(|y| y as f32),
        })
    }
}

/// Sutherland-Hodgman: the first `len` points of `poly` (a convex polygon) clipped to the
/// half-space `plane` in place; returns the new length. A convex quad clipped by five planes
/// has at most nine corners, which `poly` holds.
fn clip_polygon(poly: &mut [[f64; 3]; 9], len: usize, plane: &[f64; 4]) -> usize {
    let side = |p: &[f64; 3]| plane[0] * p[0] + plane[1] * p[1] + plane[2] * p[2] + plane[3];
    let mut out = [[0.0f64; 3]; 9];
    let mut n = 0;
    for i in 0..len {
        // Not `(i + 1) % len`: an integer division per edge was a quarter of `gather`'s time.
        let (p, q) = (poly[i], poly[if i + 1 == len { 0 } else { i + 1 }]);
        let (sp, sq) = (side(&p), side(&q));
        if sp >= 0.0 && n < out.len() {
            out[n] = p;
            n += 1;
        }
        if (sp >= 0.0) != (sq >= 0.0) && n < out.len() {
            let s = sp / (sp - sq);
            out[n] = std::array::from_fn(|c| p[c] + (q[c] - p[c]) * s);
            n += 1;
        }
    }
    *poly = out;
    n
}

/// `std::array::from_fn` for the renderer's lanes, inlined: LLVM kept `from_fn`'s calls in the
/// texture and lane loops out of line, compiled for baseline x86-64 (9% of a wrist frame's
/// samples in a profile).
#[inline(always)]
fn lanes<T: Copy + Default, const N: usize>(f: impl Fn(usize) -> T) -> [T; N] {
    let mut out = [T::default(); N];
    for (k, out) in out.iter_mut().enumerate() {
        *out = f(k);
    }
    out
}

/// Pixels of a row that [`Raster::fill_cuboid`] tests together.
const LANES: usize = 8;

/// Rounding room in a collider's depth bound: its corners' depths and a ray's hit depth are
/// computed along different paths in f32 (about 1e-7 m apart at the wrist camera's 0.1-1 m).
const DEPTH_BOUND_MARGIN_M: f32 = 1e-4;

/// What a camera sees: every collider, or all but the arm's links (the wrist camera).
pub(crate) fn camera_filter(hide_arm: bool) -> QueryFilter<'static> {
    if hide_arm {
        QueryFilter::default().groups(InteractionGroups::new(
            Group::ALL,
            !crate::scene::G_ARM,
            InteractionTestMode::And,
        ))
    } else {
        QueryFilter::default()
    }
}

/// Half the thickness below which a long box counts as a bar (a handle) for picking.
const BAR_MAX_HALF_THICKNESS_M: f32 = 0.025;

/// Where an operator means when they click on a part: the ray from `origin` along `dir` hits
/// the visible surface; on a bar (the handles) or a cylinder (the button) the point is taken to
/// its axis, on a ball to its centre, since a reference point sits on the part's centre and a
/// camera sees only its surface (the handles are 12 mm thick on each side of their axis). Elsewhere it is the surface point.
/// None where the ray hits nothing within `max_m`.
pub(crate) fn part_point(
    scene: &Scene,
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    max_m: f64,
    hide_arm: bool,
) -> Option<Vector3<f64>> {
    let dir = dir.try_normalize(1e-12)?;
    let qp = scene.world.query_pipeline_with_filter(camera_filter(hide_arm));
    let ray = Ray::new(
        crate::convert::vec_to_rapier(origin),
        crate::convert::vec_to_rapier(&dir),
    );
    let (handle, toi) = qp.cast_ray(&ray, max_m as f32, true)?;
    let hit = origin + dir * toi as f64;
    let collider = scene.world.colliders.get(handle)?;
    let pose = collider.position();
    let centre = Vector3::new(
        pose.translation.x as f64,
        pose.translation.y as f64,
        pose.translation.z as f64,
    );
    // The closest point to `hit` on the segment through the centre along local `axis`.
    let on_axis = |local: Vector, half: f32| {
        let a = pose.rotation * local;
        let axis = Vector3::new(a.x as f64, a.y as f64, a.z as f64);
        centre + axis * (hit - centre).dot(&axis).clamp(-half as f64, half as f64)
    };
    Some(match Solid::of(collider.shape()) {
        Solid::Cylinder { half_height, .. } => on_axis(Vector::Y, half_height),
        // A bar (a handle: long along one axis, a few centimetres across): its axis.
        Solid::Cuboid { half } => {
            let e = [half.x, half.y, half.z];
            let long = (0..3).max_by(|&i, &j| e[i].total_cmp(&e[j])).unwrap_or(0);
            let across = (0..3).filter(|&i| i != long).map(|i| e[i]).fold(0.0f32, f32::max);
            if e[long] > 2.0 * across && across < BAR_MAX_HALF_THICKNESS_M {
                on_axis([Vector::X, Vector::Y, Vector::Z][long], e[long])
            } else {
                hit
            }
        }
        Solid::Ball { .. } => centre,
        Solid::Other => hit,
    })
}

/// Renders an RGB-D frame of the scene. Visibility is a depth buffer filled collider by
/// collider, each ray tested only against the colliders whose image rectangle holds its pixel
/// (boxes in closed form, other shapes through parry); shadow rays go through rapier's query
/// pipeline.
pub(crate) fn render(scene: &Scene, cam: &CameraModel, state: &RenderState) -> CameraFrame {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { render_avx2(scene, cam, state) };
        }
    }
    render_impl(scene, cam, state)
}

/// [`render_impl`] compiled for AVX2: the same operations in the same order on wider vectors,
/// so the same frame to the bit. No fused multiply-adds: Rust never contracts a multiply and
/// an add, and a function's target features leave crates' `cfg(target_feature = "fma")` paths
/// (glam's quaternion products) off, unlike `-C target-cpu=native`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn render_avx2(scene: &Scene, cam: &CameraModel, state: &RenderState) -> CameraFrame {
    render_impl(scene, cam, state)
}

#[inline(always)]
fn render_impl(scene: &Scene, cam: &CameraModel, state: &RenderState) -> CameraFrame {
    let filter = camera_filter(state.hide_arm);
    let vis = visibility(scene, cam, &filter);
    let (lin, depth_m) = shade(scene, state, &filter, &vis);
    CameraFrame {
        intrinsics: cam.intrinsics,
        world_from_camera: cam.world_from_camera_row_major(),
        rgb: to_display(&lin),
        depth_m,
    }
}

/// What each pixel sees: the colliders in view, the rays' image coordinates, and per pixel the
/// nearest hit's depth, collider and normal.
struct Visibility<'a> {
    prims: Vec<Primitive<'a>>,
    width: usize,
    /// Normalised image x per column, padded by LANES entries (the last column repeated).
    xs: Vec<f32>,
    ys: Vec<f32>,
    depth: Vec<f32>,
    /// Index into `prims`, or NO_OWNER.
    owner: Vec<u32>,
    normal: Vec<Vector>,
}

/// A pixel no collider covers.
const NO_OWNER: u32 = u32::MAX;

#[inline(always)]
fn visibility<'a>(scene: &'a Scene, cam: &CameraModel, filter: &QueryFilter) -> Visibility<'a> {
    let k = cam.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let (near, far) = (cam.near_m as f32, cam.far_m as f32);
    let world_from_camera = pose_to_rapier(&cam.world_from_camera);
    let prims = gather(scene, cam, filter, &world_from_camera);
    // Padded past the image for [`Raster::fill_cuboid`]'s last chunk of a row.
    let xs: Vec<f32> = (0..w + LANES)
        .map(|u| ((u.min(w.saturating_sub(1)) as f64 - k.cx) / k.fx) as f32)
        .collect();
    let ys: Vec<f32> = (0..h).map(|v| ((v as f64 - k.cy) / k.fy) as f32).collect();
    let mut depth = vec![far; w * h];
    let mut owner = vec![NO_OWNER; w * h];
    let mut normal = vec![Vector::Z; w * h];
    for (i, p) in prims.iter().enumerate() {
        let mut raster = Raster {
            width: w,
            prims: &prims,
            xs: &xs,
            ys: &ys,
            near,
            depth: &mut depth,
            owner: &mut owner,
            normal: &mut normal,
        };
        // One loop per kind of solid, so each inlines its own intersection.
        match p.solid {
            Solid::Cuboid { half } => raster.fill_cuboid(p, i, half),
            Solid::Cylinder { half_height, radius } => {
                raster.fill(p, i, |o, d| span(Solid::Cylinder { half_height, radius }, o, d))
            }
            Solid::Ball { radius } => raster.fill(p, i, |o, d| span(Solid::Ball { radius }, o, d)),
            Solid::Other => raster.fill_with_parry(p, i),
        }
    }
    Visibility {
        prims,
        width: w,
        xs,
        ys,
        depth,
        owner,
        normal,
    }
}

/// The scene's lights in the world: unit directions the light travels along, and intensities.
fn world_lights(scene: &Scene) -> Vec<(Vector, f32)> {
    scene
        .layout
        .lighting
        .lights
        .iter()
        .map(|l| {
            (
                vec_to_rapier(&Vector3::new(l.direction[0], l.direction[1], l.direction[2]).normalize()),
                l.intensity as f32,
            )
        })
        .collect()
}

/// The LED's colour in this state.
fn led_color(scene: &Scene, state: &RenderState) -> [f64; 3] {
    if state.led_on {
        scene.layout.button.led_on_color
    } else {
        scene.layout.button.led_off_color
    }
}

/// How one collider looks in a frame: what [`shade`] works out once per collider.
struct Look {
    color: [f32; 3],
    /// None for an emissive collider (its colour, unshaded).
    pattern: Option<Pattern>,
    /// The scene's lights in the collider's frame.
    lights_local: Vec<Vector>,
    /// Without shadow rays, the shade of each box face (it does not depend on the point).
    face_shade: Option<[f32; 6]>,
    /// Without shadow rays and with a plain pattern, each box face's colour.
    plain_colors: Option<[[f32; 3]; 6]>,
}

/// What shading a frame reads besides each collider's look: the visibility, the lights and
/// the shadow rays' pipeline. Its methods are the per-pixel and per-run steps of [`shade`],
/// inlined into it so that they are compiled with the renderer's target features. As closures
/// LLVM kept three of them out of line, compiled for baseline x86-64, where the checker's
/// `floor` is a call into libm: inlined, a wrist render over the scripted episodes in A-D took
/// 110.4-113.2 against 111.4-117.0 us and the fixed frame 96.2-102.3 against 100.6-104.6 us
/// (interleaved runs, three and five of each).
struct Shader<'v, 's> {
    width: usize,
    xs: &'v [f32],
    ys: &'v [f32],
    depth: &'v [f32],
    normal: &'v [Vector],
    qp: Option<QueryPipeline<'s>>,
    /// The scene's lights in the world: unit directions the light travels along, and intensities.
    lights: Vec<(Vector, f32)>,
    ambient: f32,
}

impl Shader<'_, '_> {
    /// Ambient plus each light that reaches the point with normal `n` (`local` in the
    /// collider's frame, where a shadow ray starts).
    #[inline(always)]
    fn shade_at(&self, p: &Primitive, lights_local: &[Vector], n: Vector, local: Vector) -> f32 {
        let mut shade = self.ambient;
        for (l, (l_world, intensity)) in lights_local.iter().zip(&self.lights) {
            let lambert = -n.dot(*l);
            if lambert <= 0.0 {
                continue;
            }
            let lit = self.qp.as_ref().is_none_or(|qp| {
                let pose = p.collider.position();
                let shadow_ray = Ray::new(pose.transform_point(local + n * 1e-3), -*l_world);
                qp.cast_ray(&shadow_ray, 3.0, true).is_none()
            });
            if lit {
                shade += intensity * lambert;
            }
        }
        shade
    }

    /// One pixel, in full.
    #[inline(always)]
    fn one(&self, p: &Primitive, look: &Look, (u, v): (usize, usize), lin: &mut [f32], depth_m: &mut [f32]) {
        let idx = v * self.width + u;
        let t = self.depth[idx];
        depth_m[idx] = t;
        let Some(pattern) = look.pattern else {
            lin[idx * 3..idx * 3 + 3].copy_from_slice(&look.color);
            return;
        };
        let n = self.normal[idx];
        let face = face_of(n);
        let on_face = n == face_normal(face);
        if let (Some(c), true) = (look.plain_colors, on_face) {
            lin[idx * 3..idx * 3 + 3].copy_from_slice(&c[face]);
            return;
        }
        let local = p.origin + p.dir(self.xs[u], self.ys[v]) * t;
        let brightness = match p.baked.as_ref().and_then(|b| b.faces[face].as_ref()) {
            Some(baked) => baked.sample(local),
            None => pattern.brightness(local),
        };
        let shade = match look.face_shade {
            Some(shade) if on_face => shade[face],
            _ => self.shade_at(p, &look.lights_local, n, local),
        };
        let c = look.color.map(|c| c * brightness * shade);
        lin[idx * 3..idx * 3 + 3].copy_from_slice(&c);
    }

    /// A run of `len` (at most LANES) pixels of a row from `u` on one face of the collider,
    /// without shadow rays: shaded LANES lanes at a time, each lane doing what `one` does for
    /// its pixel (lanes past the run take its first depth and are not written). False where the
    /// face's texture is worked out point by point (noise on a face too large to bake).
    #[inline(always)]
    fn run(
        &self,
        p: &Primitive,
        look: &Look,
        face: usize,
        (u, v, len): (usize, usize, usize),
        lin: &mut [f32],
        depth_m: &mut [f32],
    ) -> bool {
        let (Some(pattern), Some(face_shade)) = (look.pattern, look.face_shade) else {
            return false;
        };
        let baked = p.baked.as_ref().and_then(|b| b.faces[face].as_ref());
        if look.plain_colors.is_none() && baked.is_none() && pattern != Pattern::Checker {
            return false;
        }
        let depth = self.depth;
        let first = v * self.width + u;
        depth_m[first..first + len].copy_from_slice(&depth[first..first + len]);
        let out = &mut lin[first * 3..(first + len) * 3];
        if let Some(c) = look.plain_colors {
            for px in out.chunks_exact_mut(3) {
                px.copy_from_slice(&c[face]);
            }
            return true;
        }
        let mut t = [depth[first]; LANES];
        t[..len].copy_from_slice(&depth[first..first + len]);
        // `xs` is padded by LANES entries past the image.
        let mut x = [0.0f32; LANES];
        x.copy_from_slice(&self.xs[u..u + LANES]);
        let y = self.ys[v];
        // `local` as `one` forms it, on the axes the texture reads.
        let local = |c: usize| -> [f32; LANES] {
            lanes(|k| p.origin[c] + (p.dir0[c] + p.dir_x[c] * x[k] + p.dir_y[c] * y) * t[k])
        };
        let brightness = match baked {
            Some(baked) => baked.sample_lanes(&local(baked.axes[0]), &local(baked.axes[1])),
            None => {
                let (px, py) = (local(0), local(1));
                lanes(|k| Pattern::checker(px[k], py[k]))
            }
        };
        let shade = face_shade[face];
        for (px, b) in out.chunks_exact_mut(3).zip(brightness) {
            for (out, c) in px.iter_mut().zip(look.color) {
                *out = c * b * shade;
            }
        }
        true
    }

    /// A run of `len` (at most LANES) pixels of a plain collider off its box faces (where the
    /// camera's near plane lies inside it, the normal is the ray's), without shadow rays: what
    /// `one` does for each, lane by lane (lanes past the run take its first normal and are not
    /// written).
    #[inline(always)]
    fn plain_points(&self, look: &Look, first: usize, len: usize, lin: &mut [f32], depth_m: &mut [f32]) {
        let mut n = [self.normal[first]; LANES];
        n[..len].copy_from_slice(&self.normal[first..first + len]);
        let mut shade = [self.ambient; LANES];
        for (l, (_, intensity)) in look.lights_local.iter().zip(&self.lights) {
            for (shade, n) in shade.iter_mut().zip(&n) {
                let lambert = -n.dot(*l);
                // `shade_at` skips `lambert <= 0.0`, so a NaN is added.
                if !(lambert <= 0.0) {
                    *shade += intensity * lambert;
                }
            }
        }
        depth_m[first..first + len].copy_from_slice(&self.depth[first..first + len]);
        for (px, shade) in lin[first * 3..(first + len) * 3].chunks_exact_mut(3).zip(shade) {
            for (out, c) in px.iter_mut().zip(look.color) {
                *out = c * 1.0 * shade;
            }
        }
    }
}

/// Linear colour (three values per pixel) and depth in metres (0 where nothing is hit).
///
/// What is the same for all of a collider's pixels (its look, its lights, without shadow rays a
/// box face's shade) is worked out once per collider; then one pass over the image shades each
/// pixel with its owner's look, a run of up to eight pixels of a row at a time where they lie
/// on one face of one box (baked, checker or plain) or on a plain collider off its faces (the
/// hand where the camera's near plane lies inside it). Each pixel gets the values the per-pixel
/// formula gives (the test keeps that formula and compares the frames to the bit). Measured
/// with `kisgmm bench sim`'s fixed wrist frame, together with the AVX2 build and the display
/// pass below: 161.6-161.9 us a frame before, 117.5-123.7 after (medians of three runs each).
/// It then went collider by collider over each one's rectangle, visiting about 19,800 pixels
/// a wrist frame for its 7,056, and shaded box edges, the checker floor and plain faces a pixel
/// at a time. With the one pass and runs on every kind of box face (three interleaved runs
/// each): the fixed frame 118.7-127.9 -> 109.1-115.5 us, a render during the episodes
/// 142.5-145.7 -> 116.4-130.5 us.
#[inline(always)]
fn shade(scene: &Scene, state: &RenderState, filter: &QueryFilter, vis: &Visibility) -> (Vec<f32>, Vec<f32>) {
    let Visibility {
        prims,
        width: w,
        xs,
        ys,
        depth,
        owner,
        normal,
    } = vis;
    let w = *w;
    let light = &scene.layout.lighting;
    let shader = Shader {
        width: w,
        xs,
        ys,
        depth,
        normal,
        qp: state.shadows.then(|| scene.world.query_pipeline_with_filter(*filter)),
        lights: world_lights(scene),
        ambient: light.ambient as f32,
    };
    let bg = light.background.map(|c| c as f32);
    let led = led_color(scene, state);
    let looks: Vec<Look> = prims
        .iter()
        .map(|p| {
            let (color, pattern) = match scene.materials.get(p.collider.user_data as usize) {
                Some(Material::Surface(s)) => (s.color.map(|c| c as f32), Some(Pattern::of(&s.texture))),
                Some(Material::Led) if state.led_on => (led.map(|c| c as f32), None),
                Some(Material::Led) => (led.map(|c| c as f32), Some(Pattern::Plain)),
                None => ([1.0, 0.0, 1.0], None),
            };
            let rot = p.collider.position().rotation;
            let lights_local: Vec<Vector> = shader.lights.iter().map(|(l, _)| rot.inverse() * *l).collect();
            // A normal equal in value to the face's gives the same shade (a zero of the other
            // sign only changes the sign of a zero lambert, skipped either way).
            let face_shade: Option<[f32; 6]> = (shader.qp.is_none() && pattern.is_some())
                .then(|| std::array::from_fn(|f| shader.shade_at(p, &lights_local, face_normal(f), Vector::ZERO)));
            let plain_colors = (pattern == Some(Pattern::Plain))
                .then_some(face_shade)
                .flatten()
                .map(|shade| shade.map(|s| color.map(|c| c * 1.0 * s)));
            Look {
                color,
                pattern,
                lights_local,
                face_shade,
                plain_colors,
            }
        })
        .collect();
    let mut lin = vec![0.0f32; depth.len() * 3];
    for px in lin.chunks_exact_mut(3) {
        px.copy_from_slice(&bg);
    }
    let mut depth_m = vec![0.0f32; depth.len()];
    for v in 0..ys.len() {
        let row = v * w;
        let mut u = 0;
        while u < w {
            let first = row + u;
            let o = owner[first];
            let (Some(p), Some(look)) = (prims.get(o as usize), looks.get(o as usize)) else {
                u += 1;
                continue;
            };
            let n = normal[first];
            let face = face_of(n);
            if n == face_normal(face) {
                let len = 1
                    + (1..LANES.min(w - u))
                        .take_while(|&k| owner[first + k] == o && normal[first + k] == n)
                        .count();
                if len > 1 && shader.run(p, look, face, (u, v, len), &mut lin, &mut depth_m) {
                    u += len;
                    continue;
                }
            } else if look.pattern == Some(Pattern::Plain) && look.face_shade.is_some() {
                let off_face = |m: Vector| m != face_normal(face_of(m));
                let len = 1
                    + (1..LANES.min(w - u))
                        .take_while(|&k| owner[first + k] == o && off_face(normal[first + k]))
                        .count();
                if len > 1 {
                    shader.plain_points(look, first, len, &mut lin, &mut depth_m);
                    u += len;
                    continue;
                }
            }
            shader.one(p, look, (u, v), &mut lin, &mut depth_m);
            u += 1;
        }
    }
    (lin, depth_m)
}

/// The face a normal points out of: `axis * 2 + (positive as usize)`, as the baked faces are
/// indexed.
#[inline(always)]
fn face_of(n: Vector) -> usize {
    n.abs().max_position() * 2 + (n.max_element() > 0.0) as usize
}

/// The normal a box's face (or a cylinder's cap) gives, by face index.
#[inline(always)]
fn face_normal(face: usize) -> Vector {
    let mut n = Vector::ZERO;
    n[face / 2] = if face % 2 == 1 { 1.0 } else { -1.0 };
    n
}

/// Linear intensity in [0, 1] to display bytes through the gamma table. The index is the one
/// `(c.clamp(0.0, 1.0) * 4095.0 + 0.5) as u32` gives for every input (`max` and `min` give
/// `clamp`'s value and take NaN to 0, where `clamp` keeps NaN and `as` takes it to 0), in a
/// loop the compiler vectorises: 8.1 against 19.7 us for a wrist frame's 84 x 84 x 3 values
/// in the baseline build (mean over scripted episodes in A-D).
#[inline(always)]
fn to_display(lin: &[f32]) -> Vec<u8> {
    let gamma = gamma_table();
    let mut steps = vec![0u16; lin.len()];
    for (s, &c) in steps.iter_mut().zip(lin) {
        let x = c.max(0.0).min(1.0) * (GAMMA_STEPS - 1) as f32 + 0.5;
        // SAFETY: x is finite and in [0.5, 4095.5] (`c.max(0.0)` is never NaN), so it truncates
        // to an i32 in [0, 4095].
        *s = unsafe { x.to_int_unchecked::<i32>() } as u16;
    }
    let mut rgb = vec![0u8; lin.len()];
    for (out, &i) in rgb.iter_mut().zip(&steps) {
        *out = gamma[(i as usize).min(GAMMA_STEPS - 1)];
    }
    rgb
}

/// The shading as it was written first, one pixel at a time with every term worked out at the
/// pixel: the reference [`shade`] is checked against, to the bit.
#[cfg(test)]
fn shade_per_pixel(
    scene: &Scene,
    state: &RenderState,
    filter: &QueryFilter,
    vis: &Visibility,
) -> (Vec<f32>, Vec<u8>, Vec<f32>) {
    let gamma = gamma_table();
    let Visibility {
        prims,
        width: w,
        xs,
        ys,
        depth,
        owner,
        normal,
    } = vis;
    let w = *w;
    let h = depth.len() / w;
    let qp = state.shadows.then(|| scene.world.query_pipeline_with_filter(*filter));
    let light = &scene.layout.lighting;
    let lights = world_lights(scene);
    let ambient = light.ambient as f32;
    let bg = light.background.map(|c| c as f32);
    let led = led_color(scene, state);
    // Per collider: how it looks, and the lights in its own frame.
    enum Look {
        Surface { color: [f32; 3], pattern: Pattern },
        Emissive([f32; 3]),
    }
    let looks: Vec<(Look, Vec<Vector>)> = prims
        .iter()
        .map(|p| {
            let look = match scene.materials.get(p.collider.user_data as usize) {
                Some(Material::Surface(s)) => Look::Surface {
                    color: s.color.map(|c| c as f32),
                    pattern: Pattern::of(&s.texture),
                },
                Some(Material::Led) if state.led_on => Look::Emissive(led.map(|c| c as f32)),
                Some(Material::Led) => Look::Surface {
                    color: led.map(|c| c as f32),
                    pattern: Pattern::Plain,
                },
                None => Look::Emissive([1.0, 0.0, 1.0]),
            };
            let rot = p.collider.position().rotation;
            (look, lights.iter().map(|(l, _)| rot.inverse() * *l).collect())
        })
        .collect();
    let mut rgb = vec![0u8; w * h * 3];
    let mut lin = vec![0.0f32; w * h * 3];
    let mut depth_m = vec![0.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let idx = v * w + u;
            let owner = owner[idx] as usize;
            let color = match (prims.get(owner), looks.get(owner)) {
                (Some(p), Some((look, lights_local))) => {
                    let t = depth[idx];
                    depth_m[idx] = t;
                    match look {
                        Look::Emissive(c) => *c,
                        Look::Surface { color, pattern } => {
                            let local = p.origin + p.dir(xs[u], ys[v]) * t;
                            let n = normal[idx];
                            let face = n.abs().max_position() * 2 + (n.max_element() > 0.0) as usize;
                            let brightness = match p.baked.as_ref().and_then(|b| b.faces[face].as_ref()) {
                                Some(baked) => sample_per_pixel(baked, local),
                                None => pattern.brightness(local),
                            };
                            let mut shade = ambient;
                            for (l, (l_world, intensity)) in lights_local.iter().zip(&lights) {
                                let lambert = -n.dot(*l);
                                if lambert <= 0.0 {
                                    continue;
                                }
                                let lit = qp.as_ref().is_none_or(|qp| {
                                    let pose = p.collider.position();
                                    let shadow_ray = Ray::new(pose.transform_point(local + n * 1e-3), -*l_world);
                                    qp.cast_ray(&shadow_ray, 3.0, true).is_none()
                                });
                                if lit {
                                    shade += intensity * lambert;
                                }
                            }
                            color.map(|c| c * brightness * shade)
                        }
                    }
                }
                _ => bg,
            };
            lin[idx * 3..idx * 3 + 3].copy_from_slice(&color);
            let px = &mut rgb[idx * 3..idx * 3 + 3];
            for (out, c) in px.iter_mut().zip(color) {
                // `as` saturates (and takes NaN to 0), so the index is in range without a check;
                // through u32, as a float-to-u64 conversion costs several times more on x86.
                let i = (c.clamp(0.0, 1.0) * (GAMMA_STEPS - 1) as f32 + 0.5) as u32 as usize;
                *out = gamma[i.min(GAMMA_STEPS - 1)];
            }
        }
    }
    (lin, rgb, depth_m)
}

/// [`BakedFace::sample`] as it was written first, so that the reference shares none of the
/// texture lookup it checks.
#[cfg(test)]
fn sample_per_pixel(face: &BakedFace, p: Vector) -> f32 {
    let gx = ((p[face.axes[0]] - face.min[0]) / BAKE_SPACING_M).clamp(0.0, (face.dims[0] - 2) as f32);
    let gy = ((p[face.axes[1]] - face.min[1]) / BAKE_SPACING_M).clamp(0.0, (face.dims[1] - 2) as f32);
    let (i, j) = (gx as u32 as usize, gy as u32 as usize);
    let (tx, ty) = (gx - i as f32, gy - j as f32);
    let at = |i: usize, j: usize| face.values[j * face.dims[0] + i];
    let top = at(i, j) + (at(i + 1, j) - at(i, j)) * tx;
    let bottom = at(i, j + 1) + (at(i + 1, j + 1) - at(i, j + 1)) * tx;
    top + (bottom - top) * ty
}

/// The frame by every way the renderer draws it, each with its linear colours: as `render`
/// does (the AVX2 build where the CPU has it), the baseline build, and the baseline visibility
/// with the per-pixel shading.
#[cfg(test)]
pub(crate) fn frames_by_every_path(
    scene: &Scene,
    cam: &CameraModel,
    state: &RenderState,
) -> Vec<(&'static str, Vec<f32>, CameraFrame)> {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn shade_avx2(scene: &Scene, state: &RenderState, filter: &QueryFilter, vis: &Visibility) -> Vec<f32> {
        shade(scene, state, filter, vis).0
    }
    let filter = camera_filter(state.hide_arm);
    let vis = visibility(scene, cam, &filter);
    let frame = |rgb, depth_m| CameraFrame {
        intrinsics: cam.intrinsics,
        world_from_camera: cam.world_from_camera_row_major(),
        rgb,
        depth_m,
    };
    let (baseline_lin, baseline_depth) = shade(scene, state, &filter, &vis);
    // Where the CPU has no AVX2, `render` runs the baseline build.
    #[allow(unused_mut)]
    let mut render_lin = baseline_lin.clone();
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        render_lin = unsafe { shade_avx2(scene, state, &filter, &vis) };
    }
    let baseline_frame = frame(to_display(&baseline_lin), baseline_depth);
    let (lin, rgb, depth_m) = shade_per_pixel(scene, state, &filter, &vis);
    vec![
        ("render", render_lin, render(scene, cam, state)),
        ("baseline build", baseline_lin, baseline_frame),
        ("per-pixel shading", lin, frame(rgb, depth_m)),
    ]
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_bytes_are_the_clamped_formulas_for_every_kind_of_value() {
        let reference = |c: f32| {
            let i = (c.clamp(0.0, 1.0) * (GAMMA_STEPS - 1) as f32 + 0.5) as u32 as usize;
            gamma_table()[i.min(GAMMA_STEPS - 1)]
        };
        let mut values = vec![
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            1.0,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
            1.0 + f32::EPSILON,
            -f32::EPSILON,
        ];
        // Every table step's rounding boundary and its neighbouring floats, and a sweep over
        // the bit patterns (NaNs with payloads, subnormals, both signs).
        for i in 0..=GAMMA_STEPS as i64 {
            let edge = (i as f32 - 0.5) / (GAMMA_STEPS - 1) as f32;
            values.extend((-3..=3).map(|k| f32::from_bits((edge.to_bits() as i64 + k) as u32)));
        }
        values.extend((0..=u32::MAX).step_by(4093).map(f32::from_bits));
        let got = to_display(&values);
        assert_eq!(got.len(), values.len());
        for (v, g) in values.iter().zip(got) {
            assert_eq!(g, reference(*v), "{v:e} ({:08x})", v.to_bits());
        }
    }

    /// Whether a local point is inside the solid (closed).
    fn inside(solid: Solid, p: Vector) -> bool {
        match solid {
            Solid::Cuboid { half } => (0..3).all(|a| p[a].abs() <= half[a]),
            Solid::Cylinder { half_height, radius } => {
                p.y.abs() <= half_height && p.x * p.x + p.z * p.z <= radius * radius
            }
            Solid::Ball { radius } => p.length() <= radius,
            Solid::Other => false,
        }
    }

    /// A pseudo-random stream in [-1, 1).
    fn stream(mut seed: u32) -> impl FnMut() -> f32 {
        move || {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        }
    }

    /// Buffers of a small raster (a width that is not a multiple of LANES, so rows end in a
    /// part chunk), with depths prefilled at random so that some pixels are already covered.
    struct Buffers {
        xs: Vec<f32>,
        ys: Vec<f32>,
        depth: Vec<f32>,
        owner: Vec<u32>,
        normal: Vec<Vector>,
    }

    const W: usize = 37;
    const H: usize = 23;

    impl Buffers {
        fn new(rnd: &mut impl FnMut() -> f32) -> Buffers {
            Buffers {
                xs: (0..W + LANES).map(|u| (u.min(W - 1) as f32 - 18.0) / 30.0).collect(),
                ys: (0..H).map(|v| (v as f32 - 11.0) / 30.0).collect(),
                depth: (0..W * H).map(|_| 0.3 + 0.5 * rnd().abs()).collect(),
                owner: vec![u32::MAX; W * H],
                normal: vec![Vector::Z; W * H],
            }
        }

        fn raster<'b>(&'b mut self, prims: &'b [Primitive<'b>]) -> Raster<'b> {
            Raster {
                width: W,
                prims,
                xs: &self.xs,
                ys: &self.ys,
                near: 0.01,
                depth: &mut self.depth,
                owner: &mut self.owner,
                normal: &mut self.normal,
            }
        }
    }

    fn primitive<'a>(collider: &'a Collider, rnd: &mut impl FnMut() -> f32, rank: u32) -> Primitive<'a> {
        let rot = Rot3::from_scaled_axis(Vector::new(rnd(), rnd(), rnd()) * 2.0);
        Primitive {
            collider,
            origin: Vector::new(rnd(), rnd(), rnd()) * 0.5,
            dir0: rot * Vector::Z,
            dir_x: rot * Vector::X,
            dir_y: rot * Vector::Y,
            solid: Solid::of(collider.shape()),
            baked: None,
            rect: [
                (rnd().abs() * 10.0) as usize,
                W - (rnd().abs() * 10.0) as usize,
                (rnd().abs() * 6.0) as usize,
                H - (rnd().abs() * 6.0) as usize,
            ],
            depth_bound_m: 0.2 * rnd().abs(),
            rank,
        }
    }

    /// The eight-lane box fill draws the same depths, owners and normals, to the bit, as the
    /// per-pixel fill through `span`, including rays that start inside a box, pixels that are
    /// already nearer and pixels still empty.
    #[test]
    fn box_fill_in_lanes_matches_the_per_pixel_fill() {
        let mut rnd = stream(7);
        let colliders: Vec<Collider> = (0..11)
            .map(|i| {
                let half = Vector::new(
                    0.05 + 0.3 * rnd().abs(),
                    0.02 + 0.3 * rnd().abs(),
                    0.01 + 0.2 * rnd().abs(),
                );
                // Two boxes hold the camera's centre, so their rays start inside.
                let half = if i < 2 { half + Vector::splat(0.6) } else { half };
                ColliderBuilder::cuboid(half.x, half.y, half.z).build()
            })
            .collect();
        let prims: Vec<Primitive> = colliders
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mut p = primitive(c, &mut rnd, i as u32);
                // Three boxes stand wholly in front of the camera, looked at from 0.6-0.8 m, so
                // that whole chunks of eight lie on them in front of what they hold (the
                // raster's path for a whole chunk at once).
                if i >= 8 {
                    p.origin = p.dir0 * -(0.6 + 0.2 * rnd().abs());
                }
                p
            })
            .collect();
        let mut lanes = Buffers::new(&mut stream(11));
        let mut pixels = Buffers::new(&mut stream(11));
        // The top rows start empty, as a frame does.
        for b in [&mut lanes, &mut pixels] {
            b.depth[..W * H / 2].fill(f32::INFINITY);
        }
        let bits = |b: &Buffers| -> Vec<[u32; 4]> {
            b.depth
                .iter()
                .zip(&b.normal)
                .map(|(d, n)| [d.to_bits(), n.x.to_bits(), n.y.to_bits(), n.z.to_bits()])
                .collect()
        };
        // The boxes in front first; compared after each box, since the ones holding the camera
        // cover what they are drawn over.
        for i in (8..11).chain(0..8) {
            let p = &prims[i];
            let Solid::Cuboid { half } = p.solid else {
                unreachable!()
            };
            lanes.raster(&prims).fill_cuboid(p, i, half);
            pixels
                .raster(&prims)
                .fill(p, i, |o, d| span(Solid::Cuboid { half }, o, d));
            assert_eq!(lanes.owner, pixels.owner, "after box {i}");
            assert_eq!(bits(&lanes), bits(&pixels), "after box {i}");
        }
        let drawn = lanes.owner.iter().filter(|&&o| o != u32::MAX).count();
        assert!(drawn > W * H / 4, "only {drawn} pixels drawn");
    }

    /// Two hits at exactly the same depth keep the earlier collider's, whichever is drawn
    /// first (the renderer draws nearest first, not in the world's order).
    /// Every pixel whose ray meets a box (the slab test the raster runs) lies in the box's
    /// rectangle at no less than its depth bound, for boxes all around the camera: some
    /// holding it, some crossing the near plane, some far and wide like the floor (whose
    /// corners lie behind the camera while it is seen well in front).
    #[test]
    fn image_parts_hold_every_pixel_their_rays_meet() {
        let k = CameraIntrinsics::from_fov(84, 84, 60.0);
        let (near, far) = (0.01f32, 3.0f32);
        let view = View::of(&k, near as f64, far as f64);
        let xs: Vec<f32> = (0..k.width).map(|u| ((u as f64 - k.cx) / k.fx) as f32).collect();
        let ys: Vec<f32> = (0..k.height).map(|v| ((v as f64 - k.cy) / k.fy) as f32).collect();
        let mut rnd = stream(3);
        let (mut hits, mut tightened, mut unseen) = (0usize, 0usize, 0usize);
        for i in 0..1500 {
            let half = match i % 5 {
                // Floor-like: wide and thin.
                0 => Vector::new(
                    3.0 * rnd().abs() + 0.5,
                    3.0 * rnd().abs() + 0.5,
                    0.01 + 0.02 * rnd().abs(),
                ),
                // Small parts near the lens.
                1 => Vector::new(0.005, 0.005, 0.005) + Vector::new(rnd(), rnd(), rnd()).abs() * 0.05,
                _ => Vector::new(rnd(), rnd(), rnd()).abs() * 0.5 + Vector::splat(0.002),
            };
            let reach = if i % 5 == 1 { 0.1 } else { 1.2 };
            let camera_from_local = Pose::from_parts(
                Vector::new(rnd() * reach, rnd() * reach, rnd() * reach + reach * 0.6),
                Rot3::from_scaled_axis(Vector::new(rnd(), rnd(), rnd()) * 3.0),
            );
            let local_from_camera = camera_from_local.inverse();
            let aabb = Aabb::new(-half, half);
            let part = view.image_part(&local_from_camera, &aabb);
            let rot = local_from_camera.rotation;
            let (origin, dir0, dir_x, dir_y) = (
                local_from_camera.translation,
                rot * Vector::Z,
                rot * Vector::X,
                rot * Vector::Y,
            );
            let behind = (0..8).any(|c| {
                let p = Vector::new(
                    if c & 1 == 0 { -half.x } else { half.x },
                    if c & 2 == 0 { -half.y } else { half.y },
                    if c & 4 == 0 { -half.z } else { half.z },
                );
                camera_from_local.transform_point(p).z < near
            });
            let mut met = false;
            for (v, &y) in ys.iter().enumerate() {
                for (u, &x) in xs.iter().enumerate() {
                    let dir = dir0 + dir_x * x + dir_y * y;
                    let Some((t_in, t_out, _)) = span(Solid::Cuboid { half }, origin, dir) else {
                        continue;
                    };
                    let t = t_in.max(near);
                    if t_out < near || t >= far {
                        continue;
                    }
                    met = true;
                    hits += 1;
                    let Some(([u0, u1, v0, v1], bound)) = part else {
                        panic!("box {i}: pixel ({u}, {v}) meets it at {t} m but it counts as unseen");
                    };
                    assert!(
                        (u0..u1).contains(&u) && (v0..v1).contains(&v),
                        "box {i}: pixel ({u}, {v}) outside [{u0}, {u1}) x [{v0}, {v1})"
                    );
                    assert!(
                        t > bound,
                        "box {i}: pixel ({u}, {v}) at {t} m, nearer than the bound {bound} m"
                    );
                }
            }
            if !met {
                unseen += 1;
            }
            if let (true, Some((_, bound))) = (behind, part) {
                if met && bound > near + 0.05 {
                    tightened += 1;
                }
            }
        }
        assert!(hits > 1_000_000, "{hits} hits");
        assert!(tightened > 50, "{tightened} boxes behind the camera with a far bound");
        assert!(unseen > 50, "{unseen} boxes out of view");
    }

    #[test]
    fn equal_depths_keep_the_earlier_collider_in_any_draw_order() {
        let collider = ColliderBuilder::cuboid(0.2, 0.2, 0.2).build();
        let facing = |rank: u32| Primitive {
            collider: &collider,
            origin: Vector::new(0.0, 0.0, -1.0),
            dir0: Vector::Z,
            dir_x: Vector::X,
            dir_y: Vector::Y,
            solid: Solid::of(collider.shape()),
            baked: None,
            rect: [0, W, 0, H],
            depth_bound_m: 0.0,
            rank,
        };
        for first_drawn in [0u32, 1] {
            let prims = [facing(first_drawn), facing(1 - first_drawn)];
            let mut buf = Buffers::new(&mut stream(5));
            buf.depth.fill(10.0);
            let half = Vector::splat(0.2);
            buf.raster(&prims).fill_cuboid(&prims[0], 0, half);
            buf.raster(&prims).fill_cuboid(&prims[1], 1, half);
            let drawn: Vec<u32> = buf.owner.iter().copied().filter(|&o| o != u32::MAX).collect();
            assert!(!drawn.is_empty());
            // The owner is the draw index of the rank-0 primitive.
            let rank0_index = if first_drawn == 0 { 0 } else { 1 };
            assert!(
                drawn.iter().all(|&o| o == rank0_index),
                "draw order {first_drawn}: {drawn:?}"
            );
        }
    }

    #[test]
    fn closed_form_spans_are_exact() {
        let shapes: Vec<(Solid, SharedShape)> = vec![
            (
                Solid::Cylinder {
                    half_height: 0.02,
                    radius: 0.025,
                },
                SharedShape::cylinder(0.02, 0.025),
            ),
            (Solid::Ball { radius: 0.03 }, SharedShape::ball(0.03)),
            (
                Solid::Cuboid {
                    half: Vector::new(0.1, 0.02, 0.05),
                },
                SharedShape::cuboid(0.1, 0.02, 0.05),
            ),
        ];
        let mut rnd = stream(1);
        for (solid, shape) in &shapes {
            let mut hits = 0;
            for _ in 0..1000 {
                let o = Vector::new(rnd(), rnd(), rnd()).normalize() * (0.2 + 0.3 * rnd().abs());
                let target = Vector::new(rnd(), rnd(), rnd()) * 0.07;
                let d = (target - o) * (1.0 + rnd().abs());
                let ours = span(*solid, o, d).filter(|(_, t_out, _)| *t_out >= 0.0);
                // Marching along the ray in 0.2 mm steps: outside before the entry, inside
                // just after it, never inside on a miss.
                let step = 2e-4 / d.length();
                let first_inside = (0..(3.0 / step) as usize)
                    .map(|i| i as f32 * step)
                    .find(|t| inside(*solid, o + d * *t));
                match (ours, first_inside) {
                    (Some((t_in, t_out, n)), Some(t)) => {
                        hits += 1;
                        assert!(t >= t_in - step && t <= t_in + 2.0 * step, "entry {t_in}, marched {t}");
                        assert!(t_out >= t_in);
                        assert!((n.length() - 1.0).abs() < 1e-4 && n.dot(d) <= 0.0, "normal {n} for {d}");
                    }
                    (None, None) => {}
                    // Grazing rays can cross the surface between two marching steps.
                    (Some((t_in, t_out, _)), None) => assert!((t_out - t_in) * d.length() < 4e-4),
                    (None, Some(t)) => panic!("missed, but {} is inside", o + d * t),
                }
                // parry is exact for boxes and balls.
                if !matches!(solid, Solid::Cylinder { .. }) {
                    let theirs = shape.cast_local_ray(&Ray::new(o, d), 10.0, true);
                    assert_eq!(ours.is_some(), theirs.is_some());
                    if let (Some((t, _, _)), Some(b)) = (ours, theirs) {
                        assert!((t - b).abs() < 1e-5, "{t} vs {b}");
                    }
                }
            }
            assert!(hits > 100, "{hits}");
        }
    }
}
