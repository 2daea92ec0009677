//! Recording scripted demonstrations into the dataset format.
use kisgmm_core::{
    CameraIntrinsics, CancelToken, DatasetInfo, DatasetWriter, Demo, Env, Observation, RecordSummary, ResetOptions,
    WristFrames,
};

use crate::env::SimEnv;
use crate::error::{Error, Result};
use crate::expert::ScriptedExpert;

/// The dataset header for demos recorded in `env`'s scene; `images` adds the wrist camera.
pub fn dataset_info(env: &SimEnv, images: bool) -> DatasetInfo {
    let cfg = env.config();
    let w = &cfg.layout.cameras.wrist;
    DatasetInfo {
        skill: cfg.skill.name().into(),
        scene: cfg.layout.name.clone(),
        control_hz: cfg.control_hz,
        robot: "panda".into(),
        camera: images.then(|| CameraIntrinsics::from_fov(w.width, w.height, w.fov_deg)),
    }
}

/// Runs the scripted expert for one episode and returns the demo if it succeeded; it goes
/// on for the expert's [`ScriptedExpert::steps_after_success`] after the success (within the
/// step limit).
/// With `options.render` the wrist RGB-D frames are recorded too.
pub fn record_demo(env: &mut SimEnv, seed: u64, options: &ResetOptions) -> Result<Option<Demo>> {
    let first = env.reset(seed, options)?;
    let mut expert = ScriptedExpert::turned(
        env.config().skill,
        &env.config().layout,
        env.ground_truth_ref_point(),
        env.ground_truth_yaw_rad(),
    );
    let dt = 1.0 / env.control_hz();
    let mut observations: Vec<Observation> = vec![first];
    let mut succeeded_at = None;
    for step in 0..env.max_steps() {
        let r = env.step(&expert.act_observed(&observations[observations.len() - 1]))?;
        observations.push(r.observation);
        if r.success && succeeded_at.is_none() {
            succeeded_at = Some(step);
        }
        let tail_done = succeeded_at.is_some_and(|s| step >= s + expert.steps_after_success());
        if tail_done || (r.done && !r.success) {
            break;
        }
    }
    if succeeded_at.is_none() {
        return Ok(None);
    }
    let r = env.ground_truth_ref_point();
    Ok(Some(demo_from_observations(&observations, dt, [r.x, r.y, r.z])))
}

/// The demo of an episode's observations (with the wrist frames where they carry them),
/// anchored at `ref_point_in_world`.
pub fn demo_from_observations(observations: &[Observation], dt_secs: f64, ref_point_in_world: [f64; 3]) -> Demo {
    let n = observations.len();
    let frames: Vec<_> = observations.iter().filter_map(|o| o.wrist.as_ref()).collect();
    // Frames only where every step has one (the dataset's arrays are per step).
    let wrist = (frames.len() == n && n > 0).then(|| {
        let k = frames[0].intrinsics;
        WristFrames {
            height: k.height as usize,
            width: k.width as usize,
            rgb: frames.iter().flat_map(|f| f.rgb.iter().copied()).collect(),
            depth_m: frames.iter().flat_map(|f| f.depth_m.iter().copied()).collect(),
            world_from_camera: frames.iter().map(|f| f.world_from_camera).collect(),
        }
    });
    Demo {
        t_secs: (0..n).map(|i| i as f64 * dt_secs).collect(),
        ee_pos_in_world: observations.iter().map(|o| o.ee_pos_in_world).collect(),
        ee_quat_in_world: observations.iter().map(|o| o.ee_quat_in_world).collect(),
        gripper_width_m: observations.iter().map(|o| o.gripper_width_m).collect(),
        n_joints: observations.first().map_or(7, |o| o.joint_pos_rad.len()),
        joint_pos_rad: observations
            .iter()
            .flat_map(|o| o.joint_pos_rad.iter().copied())
            .collect(),
        ref_point_in_world,
        wrist,
    }
}

/// The first episode seed [`record_until`] records into `writer` from: `base_seed` for a new
/// dataset; for one recorded before, one past its last episode (or `base_seed` if that is
/// higher), so that appending never records an episode twice. A dataset that keeps no
/// episode seeds (from an older kisgmm) goes on at `base_seed` plus its demo count.
pub fn first_episode_seed(writer: &DatasetWriter, base_seed: u64) -> u64 {
    match writer.next_episode_seed() {
        Some(next) => next.max(base_seed),
        None => base_seed.saturating_add(writer.len() as u64),
    }
}

/// Records scripted-expert demos into `writer` until it holds `target` demos, skipping the
/// episodes the expert fails. Episode seeds go up from [`first_episode_seed`]`(writer,
/// base_seed)`; each demo's is kept in the dataset. `on_demo` is called after each demo
/// written (a progress bar, say). More than ten failures per missing demo (at least ten) end
/// it with an error, and a raised `cancel` with `Cancelled` before the next episode; the
/// demos written until then stay in the dataset.
pub fn record_until(
    env: &mut SimEnv,
    writer: &mut DatasetWriter,
    target: usize,
    base_seed: u64,
    options: &ResetOptions,
    cancel: &CancelToken,
    on_demo: &mut dyn FnMut(&RecordSummary),
) -> Result<RecordSummary> {
    let max_failures = 10 * target.saturating_sub(writer.len()).max(1);
    let first_seed = first_episode_seed(writer, base_seed);
    let mut summary = RecordSummary {
        recorded: 0,
        failures: 0,
        first_seed,
        next_seed: first_seed,
        in_dataset: writer.len(),
    };
    while writer.len() < target {
        cancel.check()?;
        if summary.failures > max_failures {
            let cfg = env.config();
            return Err(Error::Scene(format!(
                "the scripted {} expert failed {} times in scene {}; is the layout reachable?",
                cfg.skill, summary.failures, cfg.layout.name
            )));
        }
        let seed = summary.next_seed;
        // The seed after this one must exist: a manifest's next_episode_seed at u64::MAX
        // would otherwise wrap and re-record episode 0 on every append.
        let next = seed.checked_add(1).ok_or_else(|| {
            Error::Scene(format!(
                "episode seed {seed} is the last one: the dataset's `next_episode_seed` leaves no new seed to record; start a new dataset or a lower --seed"
            ))
        })?;
        let demo = record_demo(env, seed, options)?;
        summary.next_seed = next;
        match demo {
            Some(demo) => {
                writer.append_episode(&demo, seed)?;
                summary.recorded += 1;
                summary.in_dataset = writer.len();
                on_demo(&summary);
            }
            None => summary.failures += 1,
        }
    }
    Ok(summary)
}
