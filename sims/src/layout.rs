//! Scene layouts: a complete description of a scene as data (`layouts/*.toml`). The format
//! is documented in `layouts/README.md`; every file is validated on load.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use kisgmm_core::SkillKind;

/// The largest camera image side (pixels): 4096 x 4096 RGB-D is about 100 MB a frame.
pub const MAX_CAMERA_PX: u32 = 4096;
/// The strongest light a layout may have (the scenes use 0.3-1.0).
pub const MAX_LIGHT_INTENSITY: f64 = 10.0;
/// How far beyond the desk's edge an object's reference place may lie (m).
const ON_DESK_MARGIN_M: f64 = 0.05;
/// The farthest the robot's base may stand from the desk's footprint (m): the Panda's reach.
const MAX_BASE_TO_DESK_M: f64 = 0.855;

/// Procedural surface patterns the renderer knows.
pub const TEXTURES: &[&str] = &["plain", "wood", "dark-wood", "light-wood", "marble", "checker"];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Surface {
    /// Linear RGB in [0, 1].
    pub color: [f64; 3],
    #[serde(default = "plain")]
    pub texture: String,
}

fn plain() -> String {
    "plain".into()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotLayout {
    pub base_pos_in_world: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeskLayout {
    /// Centre of the desk's top face.
    pub top_center_in_world: [f64; 3],
    /// Width (x), depth (y), height (z) of the desk body.
    pub size_m: [f64; 3],
    pub surface: Surface,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrawerLayout {
    /// Centre of the closed drawer's front face.
    pub front_center_in_world: [f64; 3],
    /// Width (x), depth (y), height (z).
    pub size_m: [f64; 3],
    /// Opening range along -y.
    pub travel_m: [f64; 2],
    /// Force that resists motion (velocity control toward 0 with this force).
    pub friction_n: f64,
    /// Handle bar (length along x, radius) and how far it stands off the front.
    pub handle_length_m: f64,
    pub handle_radius_m: f64,
    pub handle_standoff_m: f64,
    pub surface: Surface,
    pub handle_surface: Surface,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ButtonLayout {
    /// Centre of the button's top face when released.
    pub top_center_in_world: [f64; 3],
    pub radius_m: f64,
    pub travel_m: f64,
    /// Spring stiffness pushing the button back up.
    pub spring_n_per_m: f64,
    /// The LED switches on when the button passes this depth on the way down.
    pub switch_depth_m: f64,
    pub led_center_in_world: [f64; 3],
    pub led_radius_m: f64,
    pub surface: Surface,
    pub led_off_color: [f64; 3],
    pub led_on_color: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoorLayout {
    /// The cabinet box on the desk: centre of its bottom face and size (x, y, z).
    pub cabinet_bottom_center_in_world: [f64; 3],
    pub cabinet_size_m: [f64; 3],
    /// Opening range about the vertical hinge at the door's left edge (+z up; opens toward -y).
    pub range_rad: [f64; 2],
    /// Torque that resists motion.
    pub friction_nm: f64,
    pub thickness_m: f64,
    pub handle_length_m: f64,
    pub handle_radius_m: f64,
    pub handle_standoff_m: f64,
    /// Handle position from the hinge along the door's width.
    pub handle_from_hinge_m: f64,
    pub cabinet_surface: Surface,
    pub surface: Surface,
    pub handle_surface: Surface,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightLayout {
    /// Direction the light travels (from the light toward the scene).
    pub direction: [f64; 3],
    pub intensity: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingLayout {
    pub ambient: f64,
    pub shadows: bool,
    pub lights: Vec<LightLayout>,
    pub background: [f64; 3],
    pub floor: Surface,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WristCameraLayout {
    pub width: u32,
    pub height: u32,
    pub fov_deg: f64,
    pub near_m: f64,
    pub far_m: f64,
    /// Camera position in the hand frame (hand z points along the fingers).
    pub pos_in_hand: [f64; 3],
    /// Tilt of the view about the hand's y axis (positive turns it toward the fingers).
    pub tilt_deg: f64,
    /// Cast shadow rays too (twice the rays).
    pub shadows: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticCameraLayout {
    pub width: u32,
    pub height: u32,
    pub fov_deg: f64,
    pub pos_in_world: [f64; 3],
    pub look_at_in_world: [f64; 3],
    pub far_m: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamerasLayout {
    pub wrist: WristCameraLayout,
    #[serde(rename = "static")]
    pub static_cam: StaticCameraLayout,
}

/// Where a skill's reference point lies on its object, and where its episodes start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillLayout {
    /// Offset of the reference point from the object's anchor (drawer: the handle centre;
    /// button: the top centre; door: the handle centre), in the world frame.
    pub ref_point_offset_m: [f64; 3],
    /// Mean start of the TCP relative to the reference point.
    pub start_offset_m: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillsLayout {
    pub drawer: SkillLayout,
    pub button: SkillLayout,
    pub door: SkillLayout,
}

/// A complete scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    pub name: String,
    pub description: String,
    pub robot: RobotLayout,
    pub desk: DeskLayout,
    pub drawer: DrawerLayout,
    pub button: ButtonLayout,
    pub door: DoorLayout,
    pub lighting: LightingLayout,
    pub cameras: CamerasLayout,
    pub skills: SkillsLayout,
}

/// Where scene files live: `KISGMM_LAYOUTS`, else `layouts/` in the working directory or
/// one above it, else the checkout this binary was built from.
pub fn layouts_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("KISGMM_LAYOUTS") {
        return PathBuf::from(d);
    }
    for candidate in ["layouts", "../layouts"] {
        let p = PathBuf::from(candidate);
        if p.join("A.toml").exists() {
            return p;
        }
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../layouts"))
}

impl Layout {
    /// Reads and validates a layout file.
    pub fn load(path: &Path) -> Result<Layout> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates layout text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Layout> {
        let layout: Layout = toml::from_str(text).map_err(|e| Error::Layout {
            path: path.to_path_buf(),
            key: kisgmm_core::toml_error_key(text, &e),
            problem: e.message().to_string(),
        })?;
        layout.validate(path)?;
        Ok(layout)
    }

    /// The layout of a scene by name (`A` loads `A.toml` from [`layouts_dir`]) or by path.
    pub fn load_scene(scene: &str) -> Result<Layout> {
        let p = Path::new(scene);
        if p.extension().is_some_and(|e| e == "toml") || p.components().count() > 1 {
            return Self::load(p);
        }
        Self::load(&layouts_dir().join(format!("{scene}.toml")))
    }

    /// The skill's placement.
    pub fn skill(&self, kind: SkillKind) -> &SkillLayout {
        match kind {
            SkillKind::Drawer => &self.skills.drawer,
            SkillKind::Button => &self.skills.button,
            SkillKind::Door => &self.skills.door,
        }
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |key: &str, problem: String| Error::Layout {
            path: PathBuf::from(path),
            key: key.into(),
            problem,
        };
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(key, format!("{v} must be a positive number")))
            }
        };
        let finite = |key: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(bad(key, format!("{v:?} must be finite")))
            }
        };
        let surface = |key: &str, s: &Surface| {
            if s.color.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(bad(
                    &format!("{key}.color"),
                    format!("{:?}: components must lie in [0, 1]", s.color),
                ));
            }
            if !TEXTURES.contains(&s.texture.as_str()) {
                return Err(bad(
                    &format!("{key}.texture"),
                    format!("`{}` is not one of {TEXTURES:?}", s.texture),
                ));
            }
            Ok(())
        };
        let range = |key: &str, r: [f64; 2]| {
            if r[0].is_finite() && r[1].is_finite() && r[0] < r[1] {
                Ok(())
            } else {
                Err(bad(key, format!("{r:?} must be [low, high] with low < high")))
            }
        };
        finite("robot.base_pos_in_world", &self.robot.base_pos_in_world)?;
        finite("desk.top_center_in_world", &self.desk.top_center_in_world)?;
        for (i, v) in self.desk.size_m.iter().enumerate() {
            positive(&format!("desk.size_m[{i}]"), *v)?;
        }
        surface("desk.surface", &self.desk.surface)?;
        let d = &self.drawer;
        finite("drawer.front_center_in_world", &d.front_center_in_world)?;
        for (i, v) in d.size_m.iter().enumerate() {
            positive(&format!("drawer.size_m[{i}]"), *v)?;
        }
        range("drawer.travel_m", d.travel_m)?;
        positive("drawer.friction_n", d.friction_n)?;
        positive("drawer.handle_length_m", d.handle_length_m)?;
        positive("drawer.handle_radius_m", d.handle_radius_m)?;
        positive("drawer.handle_standoff_m", d.handle_standoff_m)?;
        surface("drawer.surface", &d.surface)?;
        surface("drawer.handle_surface", &d.handle_surface)?;
        let b = &self.button;
        finite("button.top_center_in_world", &b.top_center_in_world)?;
        positive("button.radius_m", b.radius_m)?;
        positive("button.travel_m", b.travel_m)?;
        positive("button.spring_n_per_m", b.spring_n_per_m)?;
        positive("button.switch_depth_m", b.switch_depth_m)?;
        if b.switch_depth_m >= b.travel_m {
            return Err(bad(
                "button.switch_depth_m",
                format!("{} must be less than travel_m {}", b.switch_depth_m, b.travel_m),
            ));
        }
        positive("button.led_radius_m", b.led_radius_m)?;
        surface("button.surface", &b.surface)?;
        let door = &self.door;
        finite(
            "door.cabinet_bottom_center_in_world",
            &door.cabinet_bottom_center_in_world,
        )?;
        for (i, v) in door.cabinet_size_m.iter().enumerate() {
            positive(&format!("door.cabinet_size_m[{i}]"), *v)?;
        }
        range("door.range_rad", door.range_rad)?;
        positive("door.friction_nm", door.friction_nm)?;
        positive("door.thickness_m", door.thickness_m)?;
        positive("door.handle_length_m", door.handle_length_m)?;
        positive("door.handle_radius_m", door.handle_radius_m)?;
        positive("door.handle_standoff_m", door.handle_standoff_m)?;
        if !(door.handle_from_hinge_m > 0.0 && door.handle_from_hinge_m < door.cabinet_size_m[0]) {
            return Err(bad(
                "door.handle_from_hinge_m",
                "must lie within the door's width".into(),
            ));
        }
        surface("door.cabinet_surface", &door.cabinet_surface)?;
        surface("door.surface", &door.surface)?;
        surface("door.handle_surface", &door.handle_surface)?;
        if !(0.0..=1.0).contains(&self.lighting.ambient) {
            return Err(bad(
                "lighting.ambient",
                format!("{} must lie in [0, 1]", self.lighting.ambient),
            ));
        }
        for (i, l) in self.lighting.lights.iter().enumerate() {
            finite(&format!("lighting.lights[{i}].direction"), &l.direction)?;
            if l.direction.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
                return Err(bad(
                    &format!("lighting.lights[{i}].direction"),
                    "must not be zero".into(),
                ));
            }
        }
        surface("lighting.floor", &self.lighting.floor)?;
        let unit_color = |key: &str, c: &[f64; 3]| {
            if c.iter().all(|v| (0.0..=1.0).contains(v)) {
                Ok(())
            } else {
                Err(bad(key, format!("{c:?}: components must lie in [0, 1]")))
            }
        };
        unit_color("lighting.background", &self.lighting.background)?;
        unit_color("button.led_off_color", &b.led_off_color)?;
        unit_color("button.led_on_color", &b.led_on_color)?;
        finite("button.led_center_in_world", &b.led_center_in_world)?;
        for (i, l) in self.lighting.lights.iter().enumerate() {
            if !(0.0..=MAX_LIGHT_INTENSITY).contains(&l.intensity) {
                return Err(bad(
                    &format!("lighting.lights[{i}].intensity"),
                    format!("{} must lie in [0, {MAX_LIGHT_INTENSITY}]", l.intensity),
                ));
            }
        }
        // Each object stands on the desk: its place within the desk's footprint (a little
        // beyond the edge for a front face or a handle). A drawer 3 m off the desk would
        // otherwise load and fail later as an unreachable start.
        let desk = &self.desk;
        let on_desk = |key: &str, p: &[f64; 3]| {
            let off = |axis: usize| (p[axis] - desk.top_center_in_world[axis]).abs() - desk.size_m[axis] / 2.0;
            if off(0) <= ON_DESK_MARGIN_M && off(1) <= ON_DESK_MARGIN_M {
                Ok(())
            } else {
                Err(bad(
                    key,
                    format!(
                        "{p:?} is off the desk (centre {:?}, size {:?} m)",
                        desk.top_center_in_world, desk.size_m
                    ),
                ))
            }
        };
        on_desk("drawer.front_center_in_world", &d.front_center_in_world)?;
        on_desk("button.top_center_in_world", &b.top_center_in_world)?;
        on_desk(
            "door.cabinet_bottom_center_in_world",
            &door.cabinet_bottom_center_in_world,
        )?;
        // The robot stands beside the desk, within the Panda's reach of it (0.855 m).
        let base = self.robot.base_pos_in_world;
        let gap =
            |axis: usize| ((base[axis] - desk.top_center_in_world[axis]).abs() - desk.size_m[axis] / 2.0).max(0.0);
        if gap(0).hypot(gap(1)) > MAX_BASE_TO_DESK_M {
            return Err(bad(
                "robot.base_pos_in_world",
                format!(
                    "{base:?} is {:.2} m from the desk; the arm reaches {MAX_BASE_TO_DESK_M} m at most",
                    gap(0).hypot(gap(1))
                ),
            ));
        }
        let w = &self.cameras.wrist;
        for (key, v) in [("cameras.wrist.width", w.width), ("cameras.wrist.height", w.height)] {
            if v == 0 || v > MAX_CAMERA_PX {
                return Err(bad(
                    key,
                    format!("{v}: image size must lie in 1..={MAX_CAMERA_PX} pixels"),
                ));
            }
        }
        finite("cameras.wrist.pos_in_hand", &w.pos_in_hand)?;
        finite("cameras.wrist.tilt_deg", &[w.tilt_deg])?;
        if !(w.fov_deg > 1.0 && w.fov_deg < 179.0) {
            return Err(bad(
                "cameras.wrist.fov_deg",
                format!("{} is not a field of view", w.fov_deg),
            ));
        }
        if !(w.near_m > 0.0 && w.far_m > w.near_m) {
            return Err(bad("cameras.wrist.far_m", "need 0 < near_m < far_m".into()));
        }
        let s = &self.cameras.static_cam;
        for (key, v) in [("cameras.static.width", s.width), ("cameras.static.height", s.height)] {
            if v == 0 || v > MAX_CAMERA_PX {
                return Err(bad(
                    key,
                    format!("{v}: image size must lie in 1..={MAX_CAMERA_PX} pixels"),
                ));
            }
        }
        if !(s.fov_deg > 1.0 && s.fov_deg < 179.0) {
            return Err(bad(
                "cameras.static.fov_deg",
                format!("{} is not a field of view", s.fov_deg),
            ));
        }
        finite("cameras.static.pos_in_world", &s.pos_in_world)?;
        finite("cameras.static.look_at_in_world", &s.look_at_in_world)?;
        let view: f64 = (0..3)
            .map(|i| (s.look_at_in_world[i] - s.pos_in_world[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if view < 1e-3 {
            return Err(bad(
                "cameras.static.look_at_in_world",
                format!(
                    "{:?} is where the camera stands: it must look at another point",
                    s.look_at_in_world
                ),
            ));
        }
        positive("cameras.static.far_m", s.far_m)?;
        for kind in SkillKind::ALL {
            let sk = self.skill(kind);
            finite(&format!("skills.{kind}.ref_point_offset_m"), &sk.ref_point_offset_m)?;
            finite(&format!("skills.{kind}.start_offset_m"), &sk.start_offset_m)?;
        }
        Ok(())
    }
}
