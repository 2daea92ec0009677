//! Random scenes for generalisation studies: layouts drawn from a seed that vary what CALVIN's
//! scenes vary (where the drawer, button and cabinet are; the looks of the desk, drawer, door
//! and handles) and more (the lighting, the floor and sky, the desk's size), each checked to be
//! free of overlaps and workable by the scripted expert for every skill.
use std::path::{Path, PathBuf};

use kisgmm_core::{ResetOptions, SkillKind, random_layout_name};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{SimConfig, SimEnv};
use crate::error::{Error, Result};
use crate::layout::{Layout, LightLayout, Surface};
use crate::record::record_demo;

/// Expert episodes per skill a random layout must pass (every one succeeding, from a start
/// with the hand the right way round). With 3, a drawer 20 cm beside the robot passed while
/// some of its evaluation starts (3 cm noise) had no joint solution.
pub const EXPERT_CHECK_EPISODES: u64 = 10;
/// Candidates drawn per layout kept before the generator gives up.
const MAX_CANDIDATES_PER_LAYOUT: usize = 200;
/// Clearance between objects on the desk top (m), and around the door's swept area.
const CLEARANCE_M: f64 = 0.04;
/// How far the drawer's front stands out of the desk front (as in A-D).
const DRAWER_PROUD_M: f64 = 0.04;

/// Why candidates were thrown away while drawing layouts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// Objects overlapping on the desk (or the door sweeping over the button).
    pub overlap: usize,
    /// A skill the scripted expert could not do (or only with its hand turned half a turn).
    pub unreachable: [usize; 3],
}

/// `v` rounded to a thousandth (millimetres, for files people read).
fn thousandth(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// A draw in [lo, hi] rounded to a thousandth.
fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    thousandth(rng.gen_range(lo..=hi))
}

fn colour(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> [f64; 3] {
    [uniform(rng, lo, hi), uniform(rng, lo, hi), uniform(rng, lo, hi)]
}

fn pick<'a>(rng: &mut ChaCha8Rng, of: &[&'a str]) -> &'a str {
    of[rng.gen_range(0..of.len())]
}

fn surface(rng: &mut ChaCha8Rng, textures: &[&str], lo: f64, hi: f64) -> Surface {
    Surface {
        color: colour(rng, lo, hi),
        texture: pick(rng, textures).into(),
    }
}

/// An axis-aligned rectangle on the desk top: (x min, x max, y min, y max).
type Rect = [f64; 4];

fn overlaps(a: &Rect, b: &Rect, gap: f64) -> bool {
    a[0] < b[1] + gap && b[0] < a[1] + gap && a[2] < b[3] + gap && b[2] < a[3] + gap
}

/// One candidate drawn from `rng`, with `base`'s structure (sizes of the objects, cameras,
/// physics, skills): geometry checked for overlaps, reach not yet.
fn candidate(base: &Layout, rng: &mut ChaCha8Rng, name: String) -> Option<Layout> {
    let mut l = base.clone();
    l.name = name;
    l.description = "Random layout: objects placed, looks and lighting drawn at random.".into();
    // The desk: width and depth within 10 cm of A's; its front between 14 and 22 cm in front
    // of the world's origin (A: 18), its height kept (the robot's base stands at A's height).
    let width = uniform(rng, 0.80, 1.00);
    let depth = uniform(rng, 0.32, 0.42);
    let front_y = uniform(rng, -0.22, -0.14);
    let top_z = base.desk.top_center_in_world[2];
    l.desk.size_m = [width, depth, base.desk.size_m[2]];
    l.desk.top_center_in_world = [0.0, thousandth(front_y + depth / 2.0), top_z];
    let half_w = width / 2.0;
    // The drawer under the top, its front proud of the desk's.
    let dr_half_w = l.drawer.size_m[0] / 2.0;
    let drawer_x = uniform(rng, -half_w + dr_half_w + 0.02, half_w - dr_half_w - 0.02);
    let drawer_y = thousandth(front_y - DRAWER_PROUD_M);
    l.drawer.front_center_in_world = [drawer_x, drawer_y, base.drawer.front_center_in_world[2]];
    // The cabinet on the top, far enough back that its closed door's handle stays 1-8 cm
    // behind the desk's front edge. (Drawn 4-14 cm back, the cabinet's handle could stand out
    // over the edge, where the arm's links reaching down for the drawer touched it: the drawer
    // skill at the ground truth scored 96% in 30 trials in such a layout with the drawer
    // where A has it, 100% with the cabinet 13 cm further back.)
    let cs = l.door.cabinet_size_m;
    let d = &l.door;
    let handle_reach = d.thickness_m + 0.002 + d.handle_standoff_m + d.handle_radius_m;
    let cab_x = uniform(rng, -half_w + cs[0] / 2.0, half_w - cs[0] / 2.0);
    let cab_front = front_y + handle_reach + uniform(rng, 0.01, 0.08);
    let cab_center_y = thousandth(cab_front + cs[1] / 2.0);
    if cab_center_y + cs[1] / 2.0 > front_y + depth {
        return None;
    }
    l.door.cabinet_bottom_center_in_world = [cab_x, cab_center_y, top_z];
    // The button and its LED behind it.
    let led_back = base.button.led_center_in_world[1] - base.button.top_center_in_world[1];
    let r = l.button.radius_m;
    let bx = uniform(rng, -half_w + r + 0.03, half_w - r - 0.03);
    let by = uniform(rng, front_y + r + 0.03, front_y + depth - led_back - 0.03);
    l.button.top_center_in_world = [bx, by, base.button.top_center_in_world[2]];
    let by_led = thousandth(by + led_back);
    l.button.led_center_in_world = [bx, by_led, base.button.led_center_in_world[2]];
    // The button (and its LED) clear of the cabinet and of the area the door sweeps in
    // front of it (its width toward -y), with room for the hand around it.
    let button: Rect = [bx - r, bx + r, by - r, by + led_back + l.button.led_radius_m];
    let cabinet_and_swing: Rect = [
        cab_x - cs[0] / 2.0,
        cab_x + cs[0] / 2.0,
        cab_front - cs[0],
        cab_center_y + cs[1] / 2.0,
    ];
    if overlaps(&button, &cabinet_and_swing, CLEARANCE_M) {
        return None;
    }
    // Looks: CALVIN varies the desk's and the objects' colours and textures; here also the
    // handles, the floor, the sky and the lights.
    let woods = ["wood", "dark-wood", "light-wood", "marble", "plain", "checker"];
    l.desk.surface = surface(rng, &woods, 0.1, 0.9);
    l.drawer.surface = surface(rng, &["wood", "plain", "light-wood", "dark-wood"], 0.1, 0.9);
    l.drawer.handle_surface = surface(rng, &["plain"], 0.2, 0.95);
    l.door.cabinet_surface = surface(rng, &["marble", "plain", "wood"], 0.3, 0.95);
    l.door.surface = surface(rng, &["plain", "wood"], 0.1, 0.9);
    l.door.handle_surface = surface(rng, &["plain"], 0.2, 0.95);
    l.lighting.floor = surface(rng, &["checker", "plain"], 0.2, 0.7);
    l.lighting.background = colour(rng, 0.4, 0.9);
    l.lighting.ambient = uniform(rng, 0.2, 0.5);
    let lights = rng.gen_range(1..=2);
    l.lighting.lights = (0..lights)
        .map(|_| {
            let azimuth = uniform(rng, 0.0, std::f64::consts::TAU);
            let elevation = uniform(rng, 35f64.to_radians(), 80f64.to_radians());
            LightLayout {
                direction: [
                    thousandth(azimuth.cos() * elevation.cos()),
                    thousandth(azimuth.sin() * elevation.cos()),
                    thousandth(-elevation.sin()),
                ],
                intensity: uniform(rng, 0.5, 1.1) / lights as f64,
            }
        })
        .collect();
    Some(l)
}

/// Whether the scripted expert does `skill` in `layout` in every one of
/// [`EXPERT_CHECK_EPISODES`] episodes, each starting with the hand the right way round; if not,
/// why not.
pub fn expert_check(layout: &Layout, skill: SkillKind) -> Result<(), String> {
    let mut env = SimEnv::new(SimConfig::new(layout.clone(), skill)).map_err(|e| e.to_string())?;
    for seed in 0..EXPERT_CHECK_EPISODES {
        // A reset fails where no start pose is in reach.
        match record_demo(&mut env, seed, &ResetOptions::default()) {
            Err(e) => return Err(format!("{skill}, episode {seed}: {e}")),
            Ok(None) => return Err(format!("{skill}: the scripted expert failed episode {seed}")),
            Ok(Some(_)) if env.start_turned() => {
                return Err(format!(
                    "{skill}: the start of episode {seed} needs the hand turned half a turn"
                ));
            }
            Ok(Some(_)) => {}
        }
    }
    Ok(())
}

/// `count` random layouts of `seed` built on `base` (A's structure), each free of overlaps
/// and workable by the scripted expert for every skill, named by `kisgmm_core::random_layout_name`. The same
/// seed gives the same layouts. `on_layout` hears of each one kept.
pub fn random_layouts(
    base: &Layout,
    seed: u64,
    count: usize,
    on_layout: &mut dyn FnMut(usize, &Layout),
) -> Result<(Vec<Layout>, Rejections)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(count);
    let mut rejected = Rejections::default();
    while out.len() < count {
        let mut tries = 0;
        let mut last = String::from("overlapping objects");
        let layout = loop {
            tries += 1;
            if tries > MAX_CANDIDATES_PER_LAYOUT {
                return Err(Error::Scene(format!(
                    "no workable random layout in {MAX_CANDIDATES_PER_LAYOUT} candidates (seed {seed}, layout {}); the last: {last}",
                    out.len()
                )));
            }
            let Some(l) = candidate(base, &mut rng, random_layout_name(seed, out.len())) else {
                rejected.overlap += 1;
                continue;
            };
            let failed = SkillKind::ALL
                .into_iter()
                .enumerate()
                .find_map(|(k, skill)| expert_check(&l, skill).err().map(|why| (k, why)));
            match failed {
                Some((k, why)) => {
                    rejected.unreachable[k] += 1;
                    last = why;
                }
                None => break l,
            }
        };
        on_layout(out.len(), &layout);
        out.push(layout);
    }
    Ok((out, rejected))
}

/// Writes `layouts` into `dir` as `<name>.toml` (atomically), each file validated by reading
/// it back; returns the paths.
pub fn write_layouts(layouts: &[Layout], dir: &Path, header: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths = Vec::new();
    for l in layouts {
        let path = dir.join(format!("{}.toml", l.name));
        let body = toml::to_string(l).map_err(|e| Error::Scene(format!("cannot write layout {}: {e}", l.name)))?;
        let text = format!("{header}\n{body}");
        Layout::parse(&text, &path)?;
        kisgmm_core::write_bytes_atomic(&path, text.as_bytes())?;
        paths.push(path);
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_layouts_are_reproducible_valid_and_workable() {
        let base = Layout::load_scene("A").unwrap();
        let (a, _) = random_layouts(&base, 7, 2, &mut |_, _| {}).unwrap();
        let (b, _) = random_layouts(&base, 7, 2, &mut |_, _| {}).unwrap();
        assert_eq!(a, b);
        assert_ne!(a[0], a[1]);
        let (c, _) = random_layouts(&base, 8, 1, &mut |_, _| {}).unwrap();
        assert_ne!(a[0], c[0]);
        let dir = tempfile::tempdir().unwrap();
        let paths = write_layouts(&a, dir.path(), "# test").unwrap();
        for (p, l) in paths.iter().zip(&a) {
            let back = Layout::load(p).unwrap();
            assert_eq!(&back, l);
            for skill in SkillKind::ALL {
                assert_eq!(expert_check(&back, skill), Ok(()), "{}", l.name);
            }
        }
        assert_eq!(a[1].name, "R7-01");
    }

    #[test]
    fn a_layout_with_the_drawer_beside_the_robot_is_not_workable() {
        // Found while mapping the desk: with the drawer at x -0.2 the drawer skill's start
        // (10 cm toward the robot and to its left) lies inside the arm's base.
        let mut l = Layout::load_scene("A").unwrap();
        l.drawer.front_center_in_world[0] = -0.2;
        assert!(expert_check(&l, SkillKind::Drawer).is_err());
        assert_eq!(
            expert_check(&Layout::load_scene("A").unwrap(), SkillKind::Drawer),
            Ok(())
        );
    }
}
