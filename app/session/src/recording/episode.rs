//! A scene that records its episodes: [`RecordedEnv`] wraps the job's env and logs, at the
//! reset and after every step of the episodes it is asked to keep, what the scene and the
//! job's watches show.
use std::sync::{Arc, Mutex};

use kisgmm_core::{
    Action, CameraFrame, Decision, DecisionWatch, Env, KeyView, KeyWatch, KeypointPrediction, Observation,
    RefPointSource, ResetOptions, Skill, StepResult,
};
use kisgmm_sims::{PartShape, ScenePart, SimEnv};

use crate::overlay::skill_overlay;
use crate::recording::{Recording, RefPointKind, f3, paths};

/// What a recording needs of a scene beyond the env contract.
pub trait SceneView {
    /// Its solids now (none for a scene that cannot say, such as the real robot's).
    fn scene_parts(&self) -> Vec<ScenePart>;
    /// The simulated time of the episode.
    fn sim_time_secs(&self) -> f64;
    /// What the observations' reference point is: a simulation's ground truth, or the point
    /// an operator marked on the robot (which knows no ground truth).
    fn ref_point_kind(&self) -> RefPointKind {
        RefPointKind::GroundTruth
    }
}

impl SceneView for SimEnv {
    fn scene_parts(&self) -> Vec<ScenePart> {
        SimEnv::scene_parts(self)
    }

    fn sim_time_secs(&self) -> f64 {
        self.time_secs()
    }
}

/// The training episode the next resets belong to, set by the job's events (None: the
/// rollouts now are not kept, such as an evaluation's or the encoder's frame collection).
#[derive(Clone, Debug, Default)]
pub(crate) struct EpisodeClock(Arc<Mutex<Option<usize>>>);

impl EpisodeClock {
    pub fn set(&self, episode: Option<usize>) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = episode;
    }

    fn get(&self) -> Option<usize> {
        *self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Which resets start an episode that is kept.
pub(crate) enum Episodes {
    /// Every `every`-th reset from the first (an evaluation's trials, counted from 0).
    Trials { every: usize, next: usize },
    /// The first `count` resets (an experiment cell's first trials).
    First { count: usize, next: usize },
    /// What the clock says.
    Clock(EpisodeClock),
}

/// What the env knows of the skill it is driven by.
pub(crate) enum Driver {
    /// A GMM skill, anchored by this source (its components are drawn at each reset).
    Skill(Skill, RefPointSource),
    /// A SAC-GMM agent: its decisions, and KEY's view where it has KEY.
    Agent { decisions: DecisionWatch, key: KeyWatch },
}

/// The episode being kept.
struct Open {
    episode: usize,
    step: usize,
    trail: Vec<[f32; 3]>,
    truth: Option<[f64; 3]>,
    hand: [f64; 3],
    /// A decision's segment in progress (its reward is logged when it ends).
    segment: bool,
    ended: bool,
    last_key: Option<KeypointPrediction>,
    last_anchor: Option<[f64; 3]>,
    /// The wrist camera's resolution (KEY's heatmap is drawn over its image).
    wrist_px: Option<[u32; 2]>,
}

/// An env recording its episodes (the jobs' own, or any simulated scene's: a benchmark's).
pub struct RecordedEnv<E> {
    inner: E,
    rec: Recording,
    episodes: Episodes,
    driver: Option<Driver>,
    scene_logged: bool,
    /// The pose each moving part was last logged at (a part at rest is not logged again: the
    /// viewer shows the latest pose; this halves the parts logged per step of a drawer
    /// episode).
    poses: Vec<Option<([f32; 3], [f32; 4])>>,
    open: Option<Open>,
}

fn quat(q: [f64; 4]) -> rerun::Quaternion {
    rerun::Quaternion::from_xyzw([q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32])
}

fn color(c: [f32; 3]) -> rerun::Color {
    // Linear RGB to sRGB bytes.
    let u = |x: f32| (x.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8;
    rerun::Color::from_rgb(u(c[0]), u(c[1]), u(c[2]))
}

fn part_path(p: &ScenePart) -> String {
    format!("{}/{}", paths::SCENE, p.name)
}

impl<E: Env + SceneView> RecordedEnv<E> {
    /// `inner` recording into `rec` the steps of every `every`-th episode from the first.
    pub fn new(inner: E, rec: Recording, every: usize) -> RecordedEnv<E> {
        RecordedEnv::with(inner, rec, Episodes::Trials { every, next: 0 }, None)
    }

    /// The scene it records.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    pub(crate) fn with(inner: E, rec: Recording, episodes: Episodes, driver: Option<Driver>) -> RecordedEnv<E> {
        RecordedEnv {
            inner,
            rec,
            episodes,
            driver,
            scene_logged: false,
            poses: Vec::new(),
            open: None,
        }
    }

    /// The scene's solids: every shape once (with the pose of those that never move), the
    /// moving ones' poses now.
    fn log_scene(&mut self) {
        // The viewer draws its own ground, and frames its 3-D view on what is logged: the
        // simulation's 6 m floor would shrink the desk to a speck.
        let parts = self.inner.scene_parts();
        self.poses.resize(parts.len(), None);
        for (i, p) in parts.iter().enumerate().filter(|(_, p)| !p.name.starts_with("floor/")) {
            let q = p.quat_in_world;
            let now = (f3(p.pos_in_world), [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32]);
            if self.scene_logged && (!p.moving || self.poses[i] == Some(now)) {
                continue;
            }
            let path = part_path(p);
            let pose = rerun::Transform3D::from_translation_rotation(now.0, rerun::Quaternion::from_xyzw(now.1));
            if !self.scene_logged {
                log_shape(&self.rec, &path, p);
                if !p.moving {
                    self.rec.log_static(path.as_str(), &pose);
                    continue;
                }
            }
            self.rec.log(path.as_str(), &pose);
            self.poses[i] = Some(now);
        }
        self.scene_logged = true;
    }

    /// One step of the kept episode: the timelines, the scene, the hand, the camera, KEY.
    fn log_step(&mut self, obs: &Observation) -> kisgmm_core::Result<()> {
        let Some(open) = &mut self.open else { return Ok(()) };
        self.rec.at_step(open.episode, open.step, self.inner.sim_time_secs());
        let hand = f3(obs.ee_pos_in_world);
        open.hand = obs.ee_pos_in_world;
        open.trail.push(hand);
        self.rec.log(
            paths::HAND,
            &rerun::Points3D::new([hand])
                .with_radii([0.01])
                .with_colors([rerun::Color::from_rgb(250, 235, 90)]),
        );
        self.rec.log(
            paths::TRAJECTORY,
            &rerun::LineStrips3D::new([open.trail.clone()]).with_colors([rerun::Color::from_rgb(250, 235, 90)]),
        );
        self.log_scene();
        let rendered;
        let wrist = match &obs.wrist {
            Some(f) => Some(f),
            None => {
                rendered = self.inner.wrist_frame()?;
                rendered.as_ref()
            }
        };
        if let (Some(f), Some(open)) = (wrist, &mut self.open) {
            // The intrinsics do not change within an episode: the pinhole goes in once.
            let first = open.wrist_px.is_none();
            open.wrist_px = Some([f.intrinsics.width, f.intrinsics.height]);
            log_camera(&self.rec, f, first);
        }
        self.log_key();
        Ok(())
    }

    /// KEY's view where it changed since the last step: its estimate and presence, its
    /// error against the ground truth, the running average, the heatmap over the camera's
    /// image.
    fn log_key(&mut self) {
        let Some(Driver::Agent { key, .. }) = &self.driver else {
            return;
        };
        let view: KeyView = key.latest();
        let Some(open) = &mut self.open else { return };
        if let Some(p) = view.prediction.filter(|p| open.last_key != Some(*p)) {
            open.last_key = Some(p);
            self.rec.scalar(paths::KEY_PRESENCE, p.presence);
            if let Some(t) = open.truth {
                let e = (0..3).map(|i| (p.pos_in_world[i] - t[i]).powi(2)).sum::<f64>().sqrt();
                self.rec.scalar(paths::KEY_ERROR, e);
            }
            self.rec.log(
                format!("{}/key_estimate", paths::REF_POINT),
                &rerun::Points3D::new([f3(p.pos_in_world)])
                    .with_radii([0.006])
                    .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
            );
            if let (Some(h), Some([w, hh])) = (&view.heatmap, open.wrist_px) {
                log_heatmap(&self.rec, h, w, hh);
            }
        }
        if let Some(a) = view.running_average.filter(|a| open.last_anchor != Some(*a)) {
            open.last_anchor = Some(a);
            self.rec.ref_point(RefPointKind::Key, a);
        }
    }

    /// The decisions the agent took since the last step, at the steps they were taken.
    fn log_decisions(&mut self) {
        let Some(Driver::Agent { decisions, .. }) = &self.driver else {
            return;
        };
        let taken = decisions.take();
        let Some(open) = &mut self.open else { return };
        for d in taken {
            if open.segment {
                // Sparse: a segment ends without reward unless the episode ends in success.
                self.rec.scalar(paths::SAC_REWARD, 0.0);
            }
            open.segment = true;
            log_decision(&self.rec, &d, open.hand);
        }
    }

    /// The kept episode's end: its outcome, the last segment's reward.
    fn end_episode(&mut self, success: bool) {
        let Some(open) = &mut self.open else { return };
        if open.ended {
            return;
        }
        open.ended = true;
        let r = if success { 1.0 } else { 0.0 };
        if open.segment {
            self.rec.scalar(paths::SAC_REWARD, r);
            open.segment = false;
        }
        self.rec.scalar(paths::EPISODE_SUCCESS, r);
        self.rec.text(&format!(
            "episode {}: {} after {} steps",
            open.episode,
            if success { "success" } else { "no success" },
            open.step
        ));
    }
}

impl<E: Env + SceneView> Env for RecordedEnv<E> {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<Observation> {
        self.end_episode(false);
        let obs = self.inner.reset(seed, options)?;
        let episode = match &mut self.episodes {
            Episodes::Trials { every, next } => {
                let n = *next;
                *next += 1;
                (n % (*every).max(1) == 0).then_some(n)
            }
            Episodes::First { count, next } => {
                let n = *next;
                *next += 1;
                (n < *count).then_some(n)
            }
            Episodes::Clock(c) => c.get(),
        };
        // KEY's view still shows the last episode until the agent's first decision.
        let stale = match &self.driver {
            Some(Driver::Agent { key, .. }) => key.latest(),
            _ => KeyView::default(),
        };
        self.open = episode.map(|episode| Open {
            episode,
            step: 0,
            trail: Vec::new(),
            truth: obs.ref_point_in_world,
            hand: obs.ee_pos_in_world,
            segment: false,
            ended: false,
            last_key: stale.prediction,
            last_anchor: stale.running_average,
            wrist_px: None,
        });
        // Every kept episode starts with every part's pose.
        self.poses.iter_mut().for_each(|p| *p = None);
        if self.open.is_none() {
            // Decisions of rollouts that are not kept are dropped as they come.
            if let Some(Driver::Agent { decisions, .. }) = &self.driver {
                decisions.take();
            }
            return Ok(obs);
        }
        self.log_step(&obs)?;
        if let Some(t) = obs.ref_point_in_world {
            self.rec.ref_point(self.inner.ref_point_kind(), t);
        }
        if let Some(Driver::Skill(skill, source)) = &self.driver {
            let demos = skill.ref_point_in_world();
            let demos = [demos.x, demos.y, demos.z];
            self.rec.ref_point(RefPointKind::Demos, demos);
            let anchor = match source {
                RefPointSource::GroundTruth => obs.ref_point_in_world.unwrap_or(demos),
                RefPointSource::Demo => demos,
            };
            log_skill(&self.rec, skill, anchor, obs.ee_pos_in_world);
        }
        Ok(obs)
    }

    fn step(&mut self, action: &Action) -> kisgmm_core::Result<StepResult> {
        // What the agent decided and KEY saw at the last observation goes in at its step.
        self.log_decisions();
        self.log_key();
        let r = self.inner.step(action)?;
        if let Some(open) = &mut self.open {
            open.step += 1;
            self.log_step(&r.observation)?;
            if r.success || r.done {
                self.end_episode(r.success);
            }
        }
        Ok(r)
    }

    fn control_hz(&self) -> f64 {
        self.inner.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.inner.max_steps()
    }

    fn wrist_frame(&mut self) -> kisgmm_core::Result<Option<CameraFrame>> {
        self.inner.wrist_frame()
    }
}

impl<E> Drop for RecordedEnv<E> {
    fn drop(&mut self) {
        // An episode cut short (a cancel, an error) still says so.
        if let Some(open) = &self.open
            && !open.ended
        {
            self.rec
                .text(&format!("episode {}: stopped after {} steps", open.episode, open.step));
        }
    }
}

fn log_shape(rec: &Recording, path: &str, p: &ScenePart) {
    let c = color(p.color);
    match p.shape {
        PartShape::Box { half_size_m } => rec.log_static(
            path,
            &rerun::Boxes3D::from_half_sizes([f3(half_size_m)])
                .with_colors([c])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
        PartShape::Cylinder {
            half_height_m,
            radius_m,
        } => rec.log_static(
            path,
            &rerun::Cylinders3D::from_lengths_and_radii([2.0 * half_height_m as f32], [radius_m as f32])
                .with_colors([c])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
        PartShape::Ball { radius_m } => rec.log_static(
            path,
            &rerun::Ellipsoids3D::from_radii([radius_m as f32])
                .with_colors([c])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
        PartShape::Capsule { length_m, radius_m } => rec.log_static(
            path,
            &rerun::Capsules3D::from_lengths_and_radii([length_m as f32], [radius_m as f32])
                .with_colors([c])
                .with_fill_mode(rerun::FillMode::Solid),
        ),
    }
}

/// A camera frame under `world/wrist`: its pose, RGB and depth, and with `pinhole` its
/// pinhole (so the images sit in the 3-D view).
pub(crate) fn log_camera(rec: &Recording, frame: &CameraFrame, pinhole: bool) {
    let m = &frame.world_from_camera;
    let col = |j: usize| [m[j] as f32, m[4 + j] as f32, m[8 + j] as f32];
    rec.log(
        paths::WRIST,
        &rerun::Transform3D::from_translation_mat3x3(
            [m[3] as f32, m[7] as f32, m[11] as f32],
            rerun::datatypes::Mat3x3::from([col(0), col(1), col(2)]),
        ),
    );
    let k = frame.intrinsics;
    if pinhole {
        rec.log(
            paths::WRIST,
            &rerun::Pinhole::from_focal_length_and_resolution(
                [k.fx as f32, k.fy as f32],
                [k.width as f32, k.height as f32],
            )
            .with_principal_point([k.cx as f32, k.cy as f32])
            .with_image_plane_distance(0.08),
        );
    }
    rec.log(
        paths::WRIST_RGB,
        &rerun::Image::from_rgb24(frame.rgb.clone(), [k.width, k.height]),
    );
    // Millimetres in u16: half the bytes of f32 metres, finer than the renderer's own depth.
    let mut bytes = Vec::with_capacity(frame.depth_m.len() * 2);
    for d in &frame.depth_m {
        let mm = (d * 1000.0).round().clamp(0.0, 65535.0) as u16;
        bytes.extend_from_slice(&mm.to_le_bytes());
    }
    rec.log(
        paths::WRIST_DEPTH,
        &rerun::DepthImage::from_data_type_and_bytes(bytes, [k.width, k.height], rerun::ChannelDatatype::U16)
            .with_meter(1000.0),
    );
}

/// KEY's heatmap over the camera's image (each cell `stride_px` wide), brighter where it
/// puts the point, half transparent.
fn log_heatmap(rec: &Recording, h: &kisgmm_core::Heatmap, width: u32, height: u32) {
    let px: Vec<u8> = h
        .relative_per_pixel(width as usize, height as usize)
        .iter()
        .map(|p| (p * 255.0).round() as u8)
        .collect();
    rec.log(paths::KEY_HEATMAP, &rerun::Image::from_l8(px.clone(), [width, height]));
    rec.log(
        format!("{}/key_heatmap", paths::WRIST),
        &rerun::Image::from_l8(px, [width, height])
            .with_opacity(0.5)
            .with_draw_order(1.0),
    );
}

/// A skill anchored at `anchor`: its components' one-sigma ellipsoids and its velocity field
/// around the hand.
fn log_skill(rec: &Recording, skill: &Skill, anchor: [f64; 3], hand: [f64; 3]) {
    let o = skill_overlay(skill, anchor, hand);
    rec.log(
        paths::SKILL_COMPONENTS,
        &rerun::Ellipsoids3D::from_centers_and_half_sizes(
            o.ellipsoids.iter().map(|e| f3(e.centre_in_world)),
            o.ellipsoids.iter().map(|e| f3(e.half_sizes_m)),
        )
        .with_quaternions(o.ellipsoids.iter().map(|e| quat(e.quat_in_world)))
        .with_colors(
            o.ellipsoids
                .iter()
                .map(|e| rerun::Color::from_unmultiplied_rgba(120, 220, 255, (60.0 + 195.0 * e.weight.sqrt()) as u8)),
        ),
    );
    let (origins, vectors): (Vec<[f32; 3]>, Vec<[f32; 3]>) = o
        .arrows
        .iter()
        .map(|(a, b)| (f3(*a), f3([b[0] - a[0], b[1] - a[1], b[2] - a[2]])))
        .unzip();
    rec.log(
        paths::SKILL_FIELD,
        &rerun::Arrows3D::from_vectors(vectors)
            .with_origins(origins)
            .with_colors([rerun::Color::from_rgb(200, 200, 200)]),
    );
}

/// A SAC-GMM decision: the refined skill, arrows from each component's initial mean to its
/// refined one, the largest move, a line in the log.
fn log_decision(rec: &Recording, d: &Decision, hand: [f64; 3]) {
    let x = d.skill.ref_point_in_world();
    let anchor = [x.x, x.y, x.z];
    log_skill(rec, &d.skill, anchor, hand);
    let g = d.skill.gmm();
    let (mut origins, mut vectors) = (Vec::new(), Vec::new());
    let mut largest = 0.0f64;
    for (k, delta) in d.mean_deltas.iter().enumerate().take(g.n_components()) {
        let m = g.mean(k);
        let end = [anchor[0] + m[0], anchor[1] + m[1], anchor[2] + m[2]];
        let v = [delta[0], delta[1], delta[2]];
        largest = largest.max(v.iter().map(|x| x * x).sum::<f64>().sqrt());
        origins.push(f3([end[0] - v[0], end[1] - v[1], end[2] - v[2]]));
        vectors.push(f3(v));
    }
    rec.log(
        paths::SAC_MEAN_DELTAS,
        &rerun::Arrows3D::from_vectors(vectors)
            .with_origins(origins)
            .with_colors([rerun::Color::from_rgb(255, 90, 90)]),
    );
    rec.scalar(paths::SAC_DELTA_NORM, largest);
    let action: Vec<String> = d.action.iter().map(|a| format!("{a:+.2}")).collect();
    rec.log(
        paths::SAC_DECISIONS,
        &rerun::TextLog::new(format!(
            "decision {} at step {}: largest mean move {:.1} mm; action [{}]",
            d.index,
            d.step,
            largest * 1000.0,
            action.join(" ")
        )),
    );
}
