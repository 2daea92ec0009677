//! A dataset whole in one recording: every demo as its own episode, step by step, with its
//! hand, joints and wrist frames, and the reference points (the demos' and a marked one).
use std::path::Path;

use kisgmm_core::{CameraFrame, CameraIntrinsics, Demo, DemoDataset};

use crate::error::Result;
use crate::recording::episode::log_camera;
use crate::recording::{Recording, RecordingKind, RefPointKind, RerunSink, f3, paths};

/// Every demo of the dataset in `dir` into `sink`; returns how many went in.
pub fn export_dataset(dir: &Path, sink: &RerunSink) -> Result<usize> {
    let d = DemoDataset::load(dir)?;
    let rec = Recording::open(sink, &format!("dataset {}", dir.display()), RecordingKind::Episodes)?;
    rec.text(&format!(
        "{} demos of {} in {} at {} Hz ({})",
        d.demos.len(),
        d.info.skill,
        d.info.scene,
        d.info.control_hz,
        d.info.robot
    ));
    if let Some(m) = &d.marked_ref_point {
        rec.ref_point(RefPointKind::Marked, m.pos_in_world);
    }
    for (i, demo) in d.demos.iter().enumerate() {
        log_demo(&rec, i, demo, d.info.camera);
    }
    rec.finish()?;
    Ok(d.demos.len())
}

/// Demo `index`: its steps on the `frame`, `episode`, `step` and `sim_time` timelines.
fn log_demo(rec: &Recording, index: usize, demo: &Demo, camera: Option<CameraIntrinsics>) {
    let mut trail: Vec<[f32; 3]> = Vec::with_capacity(demo.len());
    for t in 0..demo.len() {
        rec.at_step(index, t, demo.t_secs[t]);
        if t == 0 {
            rec.ref_point(RefPointKind::Demos, demo.ref_point_in_world);
        }
        let p = f3(demo.ee_pos_in_world[t]);
        trail.push(p);
        rec.log(
            paths::HAND,
            &rerun::Points3D::new([p])
                .with_radii([0.01])
                .with_colors([rerun::Color::from_rgb(250, 235, 90)]),
        );
        rec.log(
            paths::TRAJECTORY,
            &rerun::LineStrips3D::new([trail.clone()]).with_colors([rerun::Color::from_rgb(250, 235, 90)]),
        );
        let n = demo.n_joints;
        for (j, q) in demo.joint_pos_rad[t * n..(t + 1) * n].iter().enumerate() {
            rec.scalar(format!("{}/{}", paths::JOINTS, j + 1), *q);
        }
        rec.scalar(format!("{}/gripper_width_m", paths::JOINTS), demo.gripper_width_m[t]);
        if let (Some(w), Some(intrinsics)) = (&demo.wrist, camera) {
            let (h, wd) = (w.height, w.width);
            log_camera(
                rec,
                &CameraFrame {
                    intrinsics,
                    world_from_camera: w.world_from_camera[t],
                    rgb: w.rgb[t * h * wd * 3..(t + 1) * h * wd * 3].to_vec(),
                    depth_m: w.depth_m[t * h * wd..(t + 1) * h * wd].to_vec(),
                },
                t == 0,
            );
        }
    }
}
