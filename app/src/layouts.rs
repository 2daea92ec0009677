//! `kisgmm layouts random|map`: random scenes for generalisation studies, and a map of a
//! skill's success at the ground truth over where its object stands on the desk.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use kisgmm_core::{RefPointSource, ResetOptions, SkillKind, write_png};
use kisgmm_session::{EvaluateSpec, JobOutcome, JobSpec, PolicySpec};
use kisgmm_sims::{Layout, SimWorkbench, expert_check, random_layouts, write_layouts};

use crate::follow::follow;

#[derive(Subcommand)]
pub enum Command {
    /// Draw random layouts (object places, desk size, colours, textures, lighting), each
    /// checked free of overlaps and workable by the scripted expert for every skill.
    Random {
        #[arg(long)]
        seed: u64,
        #[arg(long, default_value_t = 20)]
        count: usize,
        /// The scene whose structure (robot, object sizes, cameras) the layouts keep.
        #[arg(long, default_value = "A")]
        base: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Success of a skill at the ground truth over a grid of places of its object (x across
    /// the desk, y toward and away from the robot): map.png, map.csv and map.md in OUT.
    Map {
        #[arg(long)]
        skill: SkillKind,
        /// The GMM skill file.
        #[arg(long)]
        skill_file: PathBuf,
        #[arg(long, default_value = "A")]
        scene: String,
        #[arg(long, default_value_t = 20)]
        trials: usize,
        /// Grid spacing across the desk (m).
        #[arg(long, default_value_t = 0.1)]
        step_m: f64,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Random { seed, count, base, out } => random(seed, count, &base, &out),
        Command::Map {
            skill,
            skill_file,
            scene,
            trials,
            step_m,
            out,
        } => map(skill, &skill_file, &scene, trials, step_m, &out),
    }
}

fn random(seed: u64, count: usize, base: &str, out: &Path) -> Result<()> {
    anyhow::ensure!(
        (1..=kisgmm_core::MAX_RANDOM_LAYOUTS).contains(&count),
        "--count {count} must lie in 1..={}",
        kisgmm_core::MAX_RANDOM_LAYOUTS
    );
    let base_layout = SimWorkbench::default().layout(base)?;
    let t = std::time::Instant::now();
    let (layouts, rejected) = random_layouts(&base_layout, seed, count, &mut |i, l| {
        eprintln!("  {} ({} of {count})", l.name, i + 1);
    })?;
    let header = format!("# Random layout: `kisgmm layouts random --seed {seed}` from scene {base}'s structure.");
    let paths = write_layouts(&layouts, out, &header)?;
    println!(
        "{} layouts of seed {seed} in {} ({:.0} s); candidates thrown away: {} for overlaps, {} / {} / {} with the drawer / button / door out of the expert's reach",
        paths.len(),
        out.display(),
        t.elapsed().as_secs_f64(),
        rejected.overlap,
        rejected.unreachable[0],
        rejected.unreachable[1],
        rejected.unreachable[2]
    );
    Ok(())
}

/// `layout` with `skill`'s object moved by `dx` across the desk and `dy` away from the robot
/// (the drawer, set in the desk's front, moves with the whole desk), and the other objects on
/// the desk top moved to its far side where they would be in the way.
fn moved(layout: &Layout, skill: SkillKind, dx: f64, dy: f64) -> Layout {
    let mut l = layout.clone();
    let shift = |p: &mut [f64; 3], dx: f64, dy: f64| {
        p[0] += dx;
        p[1] += dy;
    };
    let half_w = l.desk.size_m[0] / 2.0;
    match skill {
        SkillKind::Drawer => {
            shift(&mut l.desk.top_center_in_world, 0.0, dy);
            shift(&mut l.drawer.front_center_in_world, dx, dy);
            shift(&mut l.button.top_center_in_world, 0.0, dy);
            shift(&mut l.button.led_center_in_world, 0.0, dy);
            shift(&mut l.door.cabinet_bottom_center_in_world, 0.0, dy);
        }
        SkillKind::Button => {
            shift(&mut l.button.top_center_in_world, dx, dy);
            shift(&mut l.button.led_center_in_world, dx, dy);
            let x = l.button.top_center_in_world[0];
            let far = -x.signum() * (half_w - l.door.cabinet_size_m[0] / 2.0);
            l.door.cabinet_bottom_center_in_world[0] = far;
        }
        SkillKind::Door => {
            shift(&mut l.door.cabinet_bottom_center_in_world, dx, dy);
            let x = l.door.cabinet_bottom_center_in_world[0];
            let far = -x.signum() * (half_w - 0.05);
            l.button.led_center_in_world[0] = far;
            l.button.top_center_in_world[0] = far;
        }
    }
    l.name = format!("{}-{skill}-{dx:+.2}-{dy:+.2}", layout.name);
    l
}

fn map(skill: SkillKind, skill_file: &Path, scene: &str, trials: usize, step_m: f64, out: &Path) -> Result<()> {
    anyhow::ensure!(
        (1..=kisgmm_core::MAX_TRIALS).contains(&trials),
        "--trials {trials} must lie in 1..={}",
        kisgmm_core::MAX_TRIALS
    );
    anyhow::ensure!(
        step_m >= 0.02 && step_m.is_finite(),
        "--step-m {step_m} must be at least 0.02 m"
    );
    // A skill file of another skill would fail every cell's evaluation: refuse it at once.
    let fitted = kisgmm_core::Skill::load(skill_file)?;
    anyhow::ensure!(
        fitted.name() == skill.name(),
        "{} is a {} skill, not a {skill} skill",
        skill_file.display(),
        fitted.name()
    );
    let base = SimWorkbench::default().layout(scene)?;
    let anchor_x = match skill {
        SkillKind::Drawer => base.drawer.front_center_in_world[0],
        SkillKind::Button => base.button.top_center_in_world[0],
        SkillKind::Door => base.door.cabinet_bottom_center_in_world[0],
    };
    let half_w = base.desk.size_m[0] / 2.0;
    let room = match skill {
        SkillKind::Drawer => base.drawer.size_m[0] / 2.0,
        SkillKind::Button => base.button.radius_m + 0.03,
        SkillKind::Door => base.door.cabinet_size_m[0] / 2.0,
    };
    let n = ((2.0 * (half_w - room)) / step_m).floor() as usize + 1;
    let xs: Vec<f64> = (0..n).map(|i| (i as f64 - (n - 1) as f64 / 2.0) * step_m).collect();
    let dys = [-0.08, -0.04, 0.0, 0.04, 0.08];
    let cells_dir = out.join("layouts");
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("cannot create {}", cells_dir.display()))?;
    let mut rows: Vec<Vec<Option<f64>>> = Vec::new();
    let mut csv = String::from("x_m,dy_m,workable,success_rate,why\n");
    for &dy in &dys {
        let mut row = Vec::new();
        for &x in &xs {
            let layout = moved(&base, skill, x - anchor_x, dy);
            let path = write_layouts(
                std::slice::from_ref(&layout),
                &cells_dir,
                "# A cell of `kisgmm layouts map`.",
            )?
            .remove(0);
            match expert_check(&layout, skill) {
                Err(why) => {
                    eprintln!("x {x:+.2} dy {dy:+.2}: not workable ({why})");
                    csv.push_str(&format!("{x:.3},{dy:.3},false,,\"{}\"\n", why.replace('"', "'")));
                    row.push(None);
                }
                Ok(()) => {
                    let spec = JobSpec::Evaluate(EvaluateSpec {
                        scene: path.display().to_string(),
                        skill: Some(skill),
                        policy: PolicySpec::Gmm {
                            skill_file: skill_file.to_path_buf(),
                            ref_point: RefPointSource::GroundTruth,
                        },
                        anchoring: kisgmm_core::Anchoring::Point,
                        trials,
                        seed: 0,
                        options: ResetOptions::default(),
                        watch: None,
                        rerun: None,
                    });
                    match follow(spec, &mut |_, _| {}) {
                        Ok(JobOutcome::Evaluated { report, .. }) => {
                            eprintln!("x {x:+.2} dy {dy:+.2}: {:.0}%", report.success_rate * 100.0);
                            csv.push_str(&format!("{x:.3},{dy:.3},true,{:.4},\n", report.success_rate));
                            row.push(Some(report.success_rate));
                        }
                        Ok(_) => anyhow::bail!("the evaluation gave no report"),
                        // Some evaluation starts out of the arm's reach (the expert's were not).
                        Err(e) => {
                            eprintln!("x {x:+.2} dy {dy:+.2}: not workable ({e:#})");
                            csv.push_str(&format!(
                                "{x:.3},{dy:.3},false,,\"{}\"\n",
                                format!("{e:#}").replace('"', "'")
                            ));
                            row.push(None);
                        }
                    }
                }
            }
        }
        rows.push(row);
    }
    let mut md = format!(
        "# {skill} at the ground truth over the desk of scene {scene}\n\n`{}`, {trials} trials per cell; \
         x is the object's place across the desk, dy how far it (for the drawer: the desk) is moved away \
         from the robot; `-`: the scripted expert cannot do the task there.\n\n| dy / x |",
        skill_file.display()
    );
    for x in &xs {
        md.push_str(&format!(" {x:+.2} |"));
    }
    md.push_str(&format!("\n|---|{}\n", "---|".repeat(xs.len())));
    for (dy, row) in dys.iter().zip(&rows).rev() {
        md.push_str(&format!("| {dy:+.2} |"));
        for v in row {
            md.push_str(&v.map_or(" - |".to_string(), |v| format!(" {:.0} |", v * 100.0)));
        }
        md.push('\n');
    }
    let workable: Vec<f64> = rows.iter().flatten().flatten().copied().collect();
    let (mean, _) = kisgmm_core::mean_std(&workable);
    md.push_str(&format!(
        "\nMean over the {} workable cells: {:.0}%; worst {:.0}%.\n",
        workable.len(),
        mean * 100.0,
        workable.iter().copied().fold(1.0, f64::min) * 100.0
    ));
    kisgmm_core::write_bytes_atomic(&out.join("map.csv"), csv.as_bytes())?;
    kisgmm_core::write_bytes_atomic(&out.join("map.md"), md.as_bytes())?;
    let (w, h, rgb) = map_image(&rows);
    write_png(&out.join("map.png"), w, h, &rgb)?;
    print!("{md}");
    Ok(())
}

/// The map as a picture: one square per cell, seen from above with the robot at the bottom,
/// from red (0%) through yellow to green (100%), grey where the task cannot be done, and the
/// success in tenths as bars inside each square (ten bars: 100%).
fn map_image(rows: &[Vec<Option<f64>>]) -> (u32, u32, Vec<u8>) {
    const CELL: usize = 48;
    let cols = rows.first().map_or(0, Vec::len);
    let (w, h) = (cols * CELL, rows.len() * CELL);
    let mut rgb = vec![255u8; w * h * 3];
    for (r, row) in rows.iter().enumerate() {
        // The row farthest from the robot at the top.
        let top = (rows.len() - 1 - r) * CELL;
        for (c, v) in row.iter().enumerate() {
            let colour = match v {
                None => [150, 150, 150],
                Some(s) => {
                    let s = s.clamp(0.0, 1.0);
                    let red = if s < 0.5 { 1.0 } else { 2.0 * (1.0 - s) };
                    let green = if s < 0.5 { 2.0 * s } else { 1.0 };
                    [(red * 220.0) as u8, (green * 200.0) as u8, 40]
                }
            };
            let tenths = v.map_or(0, |s| (s * 10.0).round() as usize);
            for y in 1..CELL - 1 {
                for x in 1..CELL - 1 {
                    let bar = x >= 4 && x < 4 + tenths * 4 && x % 4 != 3 && (CELL - 10..CELL - 4).contains(&y);
                    let p = ((top + y) * w + c * CELL + x) * 3;
                    rgb[p..p + 3].copy_from_slice(if bar { &[20, 20, 20] } else { &colour });
                }
            }
        }
    }
    (w as u32, h as u32, rgb)
}
