//! What a training job perceives: the image encoder's features and KEY's estimate at each
//! decision, KEY's labelled frames (ground truth in the source scene, pseudo-labels in a
//! target), and KEY's accuracy measured during evaluations.
use nalgebra::Vector3;
use tch::Tensor;

use crate::agent::{KeyAccuracy, Perception};
use crate::data::CheckpointTensor;
use crate::data::checkpoint::tensor;
use crate::env::{CameraFrame, CameraIntrinsics, Env, GroundTruthProbe, Observation};
use crate::error::{Error, Result};
use crate::math::turn_about_vertical;
use crate::nn::yaw::fold_half_turn;
use crate::nn::{
    Heatmap, ImageEncoder, KeypointDetector, KeypointPrediction, PseudoLabels, YawAverage, handle_yaw_rad,
};

/// Labelled wrist frames for KEY, a ring of fixed capacity.
pub(crate) struct FrameSet {
    pub(crate) capacity: usize,
    pub(crate) next: usize,
    pub(crate) frames: Vec<(CameraFrame, [f64; 3])>,
}

impl FrameSet {
    pub(crate) fn push(&mut self, f: CameraFrame, target: [f64; 3]) {
        if self.frames.len() < self.capacity {
            self.frames.push((f, target));
        } else {
            self.frames[self.next] = (f, target);
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// The frames as checkpoint tensors under `prefix`: the images and depths (most of a
    /// checkpoint's bytes) written from each frame's own buffer, the poses, labels and
    /// intrinsics as small tensors.
    pub(crate) fn checkpoint_tensors(&self, prefix: &str) -> Result<Vec<(String, CheckpointTensor<'_>)>> {
        let n = self.frames.len();
        let (rw, dw) = self
            .frames
            .first()
            .map_or((0, 0), |(f, _)| (f.rgb.len(), f.depth_m.len()));
        if let Some((f, _)) = self
            .frames
            .iter()
            .find(|(f, _)| f.rgb.len() != rw || f.depth_m.len() != dw)
        {
            return Err(Error::arg(
                "KEY frames",
                format!(
                    "differ in size ({} and {rw} rgb bytes, {} and {dw} depths): a frame set holds one camera's frames",
                    f.rgb.len(),
                    f.depth_m.len()
                ),
            ));
        }
        let pose: Vec<f64> = self.frames.iter().flat_map(|(f, _)| f.world_from_camera).collect();
        let target: Vec<f64> = self.frames.iter().flat_map(|(_, t)| *t).collect();
        let intr: Vec<f64> = self
            .frames
            .iter()
            .flat_map(|(f, _)| {
                let k = f.intrinsics;
                [k.width as f64, k.height as f64, k.fx, k.fy, k.cx, k.cy]
            })
            .collect();
        let small = |v: &[f64], cols: i64| CheckpointTensor::Tensor(Tensor::from_slice(v).view([n as i64, cols]));
        Ok(vec![
            (
                format!("{prefix}.rgb"),
                CheckpointTensor::Parts {
                    dtype: safetensors::Dtype::U8,
                    shape: vec![n, rw],
                    parts: self.frames.iter().map(|(f, _)| f.rgb.as_slice()).collect(),
                },
            ),
            (
                format!("{prefix}.depth"),
                CheckpointTensor::Parts {
                    dtype: safetensors::Dtype::F32,
                    shape: vec![n, dw],
                    parts: self
                        .frames
                        .iter()
                        .map(|(f, _)| bytemuck::cast_slice(f.depth_m.as_slice()))
                        .collect(),
                },
            ),
            (format!("{prefix}.pose"), small(&pose, 16)),
            (format!("{prefix}.target"), small(&target, 3)),
            (format!("{prefix}.intrinsics"), small(&intr, 6)),
            (
                format!("{prefix}.next"),
                CheckpointTensor::Tensor(Tensor::from_slice(&[self.next as i64])),
            ),
        ])
    }

    pub(crate) fn load(&mut self, prefix: &str, t: &std::collections::BTreeMap<String, Tensor>) -> Result<()> {
        let get = |name: &str| tensor(t, &format!("{prefix}.{name}"));
        let n = get("target")?.size()[0] as usize;
        if n > self.capacity {
            return Err(Error::arg(
                "checkpoint",
                format!("{n} KEY frames exceed the capacity {}", self.capacity),
            ));
        }
        let rgb: Vec<u8> = Vec::try_from(get("rgb")?.flatten(0, -1))?;
        let depth: Vec<f32> = Vec::try_from(get("depth")?.flatten(0, -1))?;
        let pose: Vec<f64> = Vec::try_from(get("pose")?.flatten(0, -1))?;
        let target: Vec<f64> = Vec::try_from(get("target")?.flatten(0, -1))?;
        let intr: Vec<f64> = Vec::try_from(get("intrinsics")?.flatten(0, -1))?;
        let next = get("next")?.int64_value(&[0]) as usize;
        if n > 0 && (rgb.len() % n != 0 || depth.len() % n != 0 || pose.len() != 16 * n || intr.len() != 6 * n) {
            return Err(Error::arg(
                "checkpoint",
                format!("KEY frame tensors under {prefix} disagree in size"),
            ));
        }
        let (rw, dw) = if n > 0 {
            (rgb.len() / n, depth.len() / n)
        } else {
            (0, 0)
        };
        self.frames.clear();
        for i in 0..n {
            let k = &intr[6 * i..6 * i + 6];
            let mut m = [0.0; 16];
            m.copy_from_slice(&pose[16 * i..16 * i + 16]);
            let f = CameraFrame {
                intrinsics: CameraIntrinsics {
                    width: k[0] as u32,
                    height: k[1] as u32,
                    fx: k[2],
                    fy: k[3],
                    cx: k[4],
                    cy: k[5],
                },
                world_from_camera: m,
                rgb: rgb[i * rw..(i + 1) * rw].to_vec(),
                depth_m: depth[i * dw..(i + 1) * dw].to_vec(),
            };
            self.frames
                .push((f, [target[3 * i], target[3 * i + 1], target[3 * i + 2]]));
        }
        self.next = if n < self.capacity { n } else { next % self.capacity };
        Ok(())
    }
}

/// What KEY saw in its latest frame, for a front-end to draw.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KeyView {
    pub prediction: Option<KeypointPrediction>,
    /// The episode's running average (where a KEY-grounded skill is anchored).
    pub running_average: Option<[f64; 3]>,
    pub heatmap: Option<Heatmap>,
    /// Whether the frame was of the approach (folded into the running average).
    pub observing: bool,
}

/// A shared view of KEY's latest prediction: the job writes it, a front-end reads it.
#[derive(Clone, Debug, Default)]
pub struct KeyWatch(std::sync::Arc<std::sync::Mutex<KeyView>>);

impl KeyWatch {
    pub fn latest(&self) -> KeyView {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    fn set(&self, v: KeyView) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = v;
    }

    fn update(&self, f: impl FnOnce(&mut KeyView)) {
        f(&mut self.0.lock().unwrap_or_else(|e| e.into_inner()));
    }
}

/// Running KEY accuracy over evaluation frames.
#[derive(Default)]
pub(crate) struct KeyMetrics {
    err_sum: f64,
    err_n: usize,
    /// The running average's error at each observation (the anchor a KEY-grounded skill uses).
    anchor_err_sum: f64,
    anchor_n: usize,
    /// The episode's yaw estimate's error at each observation that had one.
    yaw_err_sum: f64,
    yaw_n: usize,
    presence_ok: usize,
    frames: usize,
}

impl KeyMetrics {
    /// What the evaluation measured of KEY.
    pub(crate) fn accuracy(&self) -> KeyAccuracy {
        KeyAccuracy {
            error_m: (self.err_n > 0).then(|| self.err_sum / self.err_n as f64),
            presence_accuracy: (self.frames > 0).then(|| self.presence_ok as f64 / self.frames as f64),
            anchor_error_m: (self.anchor_n > 0).then(|| self.anchor_err_sum / self.anchor_n as f64),
            yaw_error_rad: (self.yaw_n > 0).then(|| self.yaw_err_sum / self.yaw_n as f64),
        }
    }
}

/// The job's perception: the encoder's features, KEY's estimate, the frames it learns from.
pub(crate) struct JobPerception {
    pub(crate) encoder: Option<ImageEncoder>,
    pub(crate) key: Option<KeypointDetector>,
    pub(crate) frames: FrameSet,
    /// Store labelled frames (training episodes); else measure KEY (evaluation).
    pub(crate) learning: bool,
    /// Anchor the skill at KEY's running average.
    pub(crate) anchor_at_key: bool,
    /// Also read the handle's yaw from the depth around KEY's running average (a
    /// pose-anchored skill), and this episode's mean of it.
    pub(crate) anchor_pose: bool,
    pub(crate) yaw: YawAverage,
    /// KEY also predicts every this many control steps between decisions (0: only at them).
    pub(crate) observe_every_steps: usize,
    /// KEY observes only before this control step (0: always).
    pub(crate) observe_until_step: usize,
    pub(crate) metrics: KeyMetrics,
    /// In a target scene (no ground truth): the pseudo-labels, and this episode's frames
    /// waiting for the label its outcome decides.
    pub(crate) pseudo: Option<PseudoLabels>,
    pub(crate) pending: Vec<CameraFrame>,
    /// Ground truth for measuring KEY in a target scene (never for learning or acting).
    pub(crate) probe: Option<GroundTruthProbe>,
    /// Where a front-end watches KEY's latest prediction (live views only).
    pub(crate) watch: Option<KeyWatch>,
}

impl Perception for JobPerception {
    fn extra_dim(&self) -> usize {
        self.encoder.as_ref().map_or(0, |e| e.config().latent_dim) + if self.key.is_some() { 4 } else { 0 }
    }

    fn begin_episode(&mut self) {
        if let Some(k) = &mut self.key {
            k.reset_average();
        }
        self.yaw = YawAverage::default();
        self.pending.clear();
    }

    fn anchor_yaw_rad(&self) -> Option<f64> {
        if self.anchor_at_key && self.anchor_pose {
            self.yaw.mean()
        } else {
            None
        }
    }

    fn end_episode(&mut self, success: bool) -> Result<()> {
        let (true, Some(pseudo), Some(key)) = (self.learning, &mut self.pseudo, &self.key) else {
            return Ok(());
        };
        if let Some(label) = pseudo.end_episode(success, key.running_average()) {
            for f in self.pending.drain(..) {
                self.frames.push(f, [label.x, label.y, label.z]);
            }
        }
        self.pending.clear();
        Ok(())
    }

    fn decision(
        &mut self,
        env: &mut dyn Env,
        obs: &Observation,
        step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)> {
        if self.encoder.is_none() && self.key.is_none() {
            return Ok((Vec::new(), None));
        }
        let frame = env
            .wrist_frame()?
            .ok_or_else(|| Error::arg("environment", "has no wrist camera, which image features and KEY need"))?;
        let mut extra = match &self.encoder {
            Some(e) => e.encode(&frame)?,
            None => Vec::new(),
        };
        let mut anchor = None;
        if let Some(pred) = self.observe_key(&frame, obs, approaching(self.observe_until_step, step))? {
            let est = self
                .key
                .as_ref()
                .and_then(|k| k.running_average())
                .unwrap_or_else(|| Vector3::from(obs.ee_pos_in_world));
            // In the skill's frame, like the first three features: turned back by the yaw
            // where the skill is pose-anchored (the world's axes, exactly, otherwise).
            let d = turn_about_vertical(
                Vector3::from(obs.ee_pos_in_world) - est,
                -self.anchor_yaw_rad().unwrap_or(0.0),
            );
            for i in 0..3 {
                extra.push(d[i] as f32);
            }
            extra.push(pred.presence as f32);
            anchor = self.key_anchor();
        }
        Ok((extra, anchor))
    }

    fn between_decisions(&mut self, env: &mut dyn Env, obs: &Observation, step: usize) -> Result<Option<Vector3<f64>>> {
        if self.key.is_none()
            || self.observe_every_steps == 0
            || step % self.observe_every_steps != 0
            || !approaching(self.observe_until_step, step)
        {
            return Ok(None);
        }
        let Some(frame) = env.wrist_frame()? else {
            return Ok(None);
        };
        self.observe_key(&frame, obs, true)?;
        Ok(self.key_anchor())
    }
}

impl JobPerception {
    /// KEY's prediction in `frame`. While `approaching`, it is folded into the running
    /// average and the frame is kept for learning, or KEY is measured against the ground
    /// truth (evaluation).
    fn observe_key(
        &mut self,
        frame: &CameraFrame,
        obs: &Observation,
        approaching: bool,
    ) -> Result<Option<KeypointPrediction>> {
        let Some(key) = &mut self.key else {
            return Ok(None);
        };
        let pred = key.predict(&[frame])?[0];
        if let Some(w) = &self.watch {
            w.set(KeyView {
                prediction: Some(pred),
                running_average: key.running_average().map(|v| [v.x, v.y, v.z]),
                heatmap: Some(key.heatmap(frame)?),
                observing: approaching,
            });
        }
        if !approaching {
            return Ok(Some(pred));
        }
        let avg = key.observe(&pred);
        if let (Some(w), Some(a)) = (&self.watch, avg) {
            w.update(|v| v.running_average = Some([a.x, a.y, a.z]));
        }
        if let (true, Some(a)) = (self.anchor_pose, avg) {
            if let Some(y) = handle_yaw_rad(frame, &a) {
                self.yaw.push(y);
            }
        }
        if self.learning {
            // In a target scene frames wait for a pseudo-label, even where an env would
            // offer its ground truth.
            match (&self.pseudo, obs.ref_point_in_world) {
                (Some(_), _) => self.pending.push(frame.clone()),
                (None, Some(gt)) => self.frames.push(frame.clone(), gt),
                (None, None) => {}
            }
        } else if let Some(gt) = obs
            .ref_point_in_world
            .or_else(|| self.probe.as_ref().and_then(|p| p.latest()))
        {
            let (visible, _) = KeypointDetector::in_view(frame, &gt, 5.0);
            let m = &mut self.metrics;
            m.frames += 1;
            m.presence_ok += ((pred.presence >= key.config().presence_threshold) == visible) as usize;
            if visible {
                m.err_sum += (Vector3::from(pred.pos_in_world) - Vector3::from(gt)).norm();
                m.err_n += 1;
            }
            if let Some(a) = avg {
                m.anchor_err_sum += (a - Vector3::from(gt)).norm();
                m.anchor_n += 1;
            }
            let gt_yaw = obs
                .ref_yaw_rad
                .or_else(|| self.probe.as_ref().and_then(|p| p.latest_yaw_rad()));
            if let (true, Some(est), Some(truth)) = (self.anchor_pose, self.yaw.mean(), gt_yaw) {
                // Axes: a half turn apart is no error.
                m.yaw_err_sum += fold_half_turn(est - truth).abs();
                m.yaw_n += 1;
            }
        }
        Ok(Some(pred))
    }

    /// Where a KEY-grounded skill is anchored now: KEY's running average, else the
    /// pseudo-label (in a target scene), else None (the demos' reference point stays).
    fn key_anchor(&self) -> Option<Vector3<f64>> {
        if !self.anchor_at_key {
            return None;
        }
        self.key
            .as_ref()
            .and_then(|k| k.running_average())
            .or_else(|| self.pseudo.as_ref().and_then(|p| p.label()))
    }
}

/// Whether KEY still observes at control step `step` (`until` 0: always).
pub(crate) fn approaching(until: usize, step: usize) -> bool {
    until == 0 || step < until
}

/// Collects the frames at decision points (and labels those of the approach for KEY) while
/// giving zeros as features: the unrefined skill's rollouts before the encoder exists.
pub(crate) struct FrameCollector<'a> {
    pub(crate) dim: usize,
    pub(crate) frames: &'a mut Vec<CameraFrame>,
    pub(crate) labelled: &'a mut FrameSet,
    pub(crate) store_labels: bool,
    pub(crate) label_until_step: usize,
}

impl Perception for FrameCollector<'_> {
    fn extra_dim(&self) -> usize {
        self.dim
    }

    fn decision(
        &mut self,
        env: &mut dyn Env,
        obs: &Observation,
        step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)> {
        if let Some(f) = env.wrist_frame()? {
            let label = self.store_labels && approaching(self.label_until_step, step);
            if let (true, Some(gt)) = (label, obs.ref_point_in_world) {
                self.labelled.push(f.clone(), gt);
            }
            self.frames.push(f);
        }
        Ok((vec![0.0; self.dim], None))
    }
}
