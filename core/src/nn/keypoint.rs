//! The KEY agent: a keypoint detector that finds a skill's reference point in the wrist RGB-D
//! frame. A CNN gives heatmap logits; a spatial soft-argmax gives the pixel (u, v); the depth
//! image read under the heatmap gives z; the frame's intrinsics back-project the point into the
//! camera frame and its `world_from_camera` into the world; a second head gives the probability
//! that the point is in view.
use nalgebra::{Matrix4, Vector3, Vector4};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::data::checkpoint::RngState;
use crate::env::camera::CameraIntrinsics;
use crate::env::contract::CameraFrame;
use crate::error::{Error, Result};
use crate::nn::adam::{Adam, load_net_state, net_state_tensors};

/// The heatmap is this many times coarser than the image.
const STRIDE: i64 = 4;

/// Padding of the trunk's 3x3 convolutions (their output keeps the input's size per stride).
const TRUNK_PADDING: i64 = 1;

/// Settings of the detector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointConfig {
    /// Input image size (square images of this side; 84 for the wrist camera).
    pub image_size: usize,
    pub channels: Vec<usize>,
    pub lr: f64,
    /// Weight of the presence cross-entropy against the mean Euclidean distance (m).
    pub presence_weight: f64,
    /// Predictions below this presence are ignored by the running average.
    pub presence_threshold: f64,
    /// Predictions nearer the camera than this (m, predicted depth) are left out of the
    /// running average: measured on the drawer, views closer than 10 cm (the gripper at the
    /// handle) err by 10 px against 0.5-0.7 px from 15-30 cm.
    pub min_depth_m: f64,
    /// How the episode's confident predictions make the estimate.
    pub aggregate: KeypointAggregate,
    /// Occlusion augmentation: noise replaces the image beyond a border this many pixels
    /// (range) from the keypoint, on one random side.
    pub occlusion_border_px: [usize; 2],
    pub occlusion_prob: f64,
    /// Colour augmentation: each training image's RGB is scaled by a random brightness in
    /// [1 - j, 1 + j] and each channel by a gain in [1 - j/2, 1 + j/2] (0: off), so the
    /// detector keys on shape and depth more than on the source scene's colours.
    pub color_jitter: f64,
    /// Probability that a training image's RGB channels are also permuted at random, so a
    /// blue door in the source also looks like a red or green one.
    pub channel_shuffle_prob: f64,
    /// Probability that a training image's RGB also goes through a random colour mixing
    /// (each output channel a random blend of the three, plus an offset): new hues, inverted
    /// and washed-out colours, not only brighter or shuffled ones.
    pub color_mix_prob: f64,
    /// Probability that a training image's RGB is replaced by noise, its depth kept, so that
    /// the detector also learns to find the point from the geometry alone.
    pub rgb_dropout_prob: f64,
    /// Probability that a training image's surroundings get a random colour mixing while the
    /// object at the keypoint keeps its colour: the pixels whose point (from the depth) lies
    /// within `object_radius_m` of the keypoint across the desk and no lower than
    /// `object_below_m` under it are the object, the rest (desk, other objects, floor) is
    /// recoloured. A detector that keys on its object's colour (the button) then also finds
    /// it on a desk of that colour.
    pub background_mix_prob: f64,
    pub object_radius_m: f64,
    pub object_below_m: f64,
    /// The number format of the convolutional trunk (weights stay f32 either way).
    pub precision: KeypointPrecision,
    pub seed: u64,
}

impl Default for KeypointConfig {
    fn default() -> Self {
        KeypointConfig {
            image_size: 84,
            channels: vec![32, 32, 32],
            lr: 1e-3,
            presence_weight: 0.1,
            presence_threshold: 0.5,
            min_depth_m: 0.0,
            aggregate: KeypointAggregate::Mean,
            occlusion_border_px: [10, 20],
            occlusion_prob: 0.5,
            color_jitter: 0.3,
            channel_shuffle_prob: 0.0,
            color_mix_prob: 0.0,
            rgb_dropout_prob: 0.0,
            background_mix_prob: 0.0,
            object_radius_m: 0.035,
            object_below_m: 0.01,
            precision: KeypointPrecision::F32,
            seed: 0,
        }
    }
}

/// The number format KEY's convolutions compute in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KeypointPrecision {
    /// 32-bit floats throughout.
    #[default]
    F32,
    /// The trunk's convolutions in bfloat16 on f32 copies of the weights (so the optimiser
    /// keeps f32 weights); the heatmap head, soft-argmax, depth and losses stay f32. On a
    /// 2-core Xeon with AMX, libtorch (oneDNN) ran a training step 2.1x as fast as in f32
    /// (`kisgmm bench key`); a CPU without bfloat16 instructions emulates them, so check
    /// `kisgmm bench key` there first.
    Bf16,
    /// Bf16 where the device computes bfloat16 natively (a CUDA GPU; a CPU with AMX-BF16 or
    /// AVX512-BF16, read from Linux's CPU flags), f32 elsewhere. Emulated bfloat16 is slow:
    /// on a 2-core AMD EPYC without those instructions `kisgmm bench key` timed a training
    /// step at 445 ms in bf16 against 90 ms in f32 (inference 5.7 against 0.9 ms).
    Auto,
}

impl KeypointPrecision {
    /// The precision the trunk computes in on `device` (`Auto` resolved; the others as
    /// they are).
    pub fn resolve(self, device: Device) -> KeypointPrecision {
        match self {
            KeypointPrecision::Auto if device.is_cuda() || cpu_has_native_bf16() => KeypointPrecision::Bf16,
            KeypointPrecision::Auto => KeypointPrecision::F32,
            p => p,
        }
    }
}

/// Whether this CPU has bfloat16 arithmetic in hardware (AMX-BF16 or AVX512-BF16), from the
/// flags Linux lists; false where they cannot be read.
fn cpu_has_native_bf16() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|info| {
            info.lines()
                .find(|l| l.starts_with("flags"))
                .is_some_and(|l| l.split_whitespace().any(|f| f == "amx_bf16" || f == "avx512_bf16"))
        })
    })
}

/// How KEY's confident predictions over an episode make one estimate of the point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KeypointAggregate {
    /// Their mean (the paper's running average).
    #[default]
    Mean,
    /// Their per-axis median: one view whose depth was read off the background (measured:
    /// 4-8 cm off on the drawer's first, distant view) no longer drags the estimate away.
    Median,
}

/// KEY's heatmap over one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Heatmap {
    pub rows: usize,
    pub cols: usize,
    /// Pixels per cell along each axis.
    pub stride_px: usize,
    /// Probabilities, row-major, summing to 1.
    pub probs: Vec<f32>,
}

impl Heatmap {
    /// The heatmap spread over an image of `width` x `height` pixels, row-major: each pixel
    /// its cell's probability over the peak cell's (1 at the peak), 0 beyond the cells. What a
    /// front-end tints the image with.
    pub fn relative_per_pixel(&self, width: usize, height: usize) -> Vec<f32> {
        let peak = self.probs.iter().copied().fold(f32::MIN_POSITIVE, f32::max);
        let stride = self.stride_px.max(1);
        let mut out = vec![0f32; width * height];
        for v in 0..height {
            for u in 0..width {
                let (r, c) = (v / stride, u / stride);
                if r < self.rows && c < self.cols {
                    out[v * width + u] = self.probs[r * self.cols + c] / peak;
                }
            }
        }
        out
    }
}

/// One prediction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeypointPrediction {
    pub uv_px: [f64; 2],
    pub pos_in_camera: [f64; 3],
    pub pos_in_world: [f64; 3],
    pub presence: f64,
}

/// Pixel coordinate of the centre of heatmap cell `i` (pixel 0's centre is at 0).
fn cell_center_px(i: i64) -> f64 {
    (i * STRIDE) as f64 + (STRIDE as f64 - 1.0) / 2.0
}

/// Spatial soft-argmax of heatmap logits [B, H, W]: returns the probabilities [B, H, W] and
/// the expected pixel coordinates u [B] and v [B] in image pixels.
pub fn soft_argmax(logits: &Tensor) -> (Tensor, Tensor, Tensor) {
    let (b, h, w) = logits.size3().unwrap_or((0, 0, 0));
    let probs = logits.view([b, h * w]).softmax(-1, Kind::Float).view([b, h, w]);
    let device = logits.device();
    let us = Tensor::from_slice(&(0..w).map(|i| cell_center_px(i) as f32).collect::<Vec<_>>()).to_device(device);
    let vs = Tensor::from_slice(&(0..h).map(|i| cell_center_px(i) as f32).collect::<Vec<_>>()).to_device(device);
    let u = (probs.sum_dim_intlist(1, false, Kind::Float) * us.view([1, w])).sum_dim_intlist(-1, false, Kind::Float);
    let v = (probs.sum_dim_intlist(2, false, Kind::Float) * vs.view([1, h])).sum_dim_intlist(-1, false, Kind::Float);
    (probs, u, v)
}

/// z [B] read under the heatmap: the probability-weighted mean of `depth` [B, H, W].
pub fn depth_under(probs: &Tensor, depth: &Tensor) -> Tensor {
    (probs * depth).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float)
}

/// Camera-frame points [B, 3] from pixels and depths (pinhole back-projection).
pub fn back_project(u: &Tensor, v: &Tensor, z: &Tensor, k: &CameraIntrinsics) -> Tensor {
    let x = (u - k.cx) / k.fx * z;
    let y = (v - k.cy) / k.fy * z;
    Tensor::stack(&[x, y, z.shallow_clone()], -1)
}

/// A frame as planes R, G, B, depth (`[4 * H * W]`, each row-major): RGB in [0, 1] and depth
/// in metres. Built and augmented in plain memory, then handed to libtorch once per batch
/// (`ImageBatch`): made by tensor ops (a dozen per image), KEY's batches were much of the
/// small element-wise work that took about a quarter of a full Table 1 run's worker time in
/// `perf`; made here, that run took 26.4 instead of 33.4 minutes with the same cells. `u8 /
/// 255.0` is libtorch's division to the bit (every one of the 256 values checked).
fn frame_planes(frame: &CameraFrame) -> Result<Vec<f32>> {
    let (w, h) = (frame.intrinsics.width as usize, frame.intrinsics.height as usize);
    if frame.rgb.len() != w * h * 3 || frame.depth_m.len() != w * h {
        return Err(Error::arg(
            "camera frame",
            "rgb or depth does not match the intrinsics' size",
        ));
    }
    // Plane by plane into a buffer never zeroed, one pass per channel over the pixels, and
    // `push` below interleaving by whole pixels: measured (release, four interleaved pairs),
    // the planes and the batch of 32 frames took 643-825 us (the least of 300) where each
    // value was stored by index, 462-495 us this way, the same bits.
    let mut planes = Vec::with_capacity(4 * w * h);
    for c in 0..3 {
        planes.extend(frame.rgb.chunks_exact(3).map(|px| px[c] as f32 / 255.0));
    }
    planes.extend_from_slice(&frame.depth_m);
    Ok(planes)
}

/// Images as network input: [B, 4, H, W] on the device, stored channels-last (strides B: HWC,
/// C: 1, H: WC, W: C; libtorch's CPU convolutions run on that layout without reordering:
/// measured on one thread, a KEY training step on 32 frames took 75 ms from the default
/// layout), and the depth averaged over each heatmap cell [B, H/4, W/4], which KEY reads its z
/// from (libtorch's average pooling over the channels-last depth took 3% of a Table 1 run's
/// CPU time in `perf`).
pub(crate) struct ImageBatch {
    pub images: Tensor,
    pub cell_depth_m: Tensor,
}

/// Collects images of one size into an [`ImageBatch`].
struct ImageBatchBuilder {
    w: usize,
    h: usize,
    count: usize,
    channels_last: Vec<f32>,
    cell_depth_m: Vec<f32>,
}

impl ImageBatchBuilder {
    fn new(k: &CameraIntrinsics, capacity: usize) -> Result<Self> {
        let (w, h) = (k.width as usize, k.height as usize);
        if w < STRIDE as usize || h < STRIDE as usize {
            return Err(Error::arg(
                "camera frame",
                format!("is {w}x{h}, smaller than a heatmap cell ({STRIDE}x{STRIDE} pixels)"),
            ));
        }
        Ok(ImageBatchBuilder {
            w,
            h,
            count: 0,
            channels_last: Vec::with_capacity(capacity * 4 * w * h),
            cell_depth_m: Vec::with_capacity(capacity * (w / STRIDE as usize) * (h / STRIDE as usize)),
        })
    }

    /// Adds one image as `frame_planes` gives it (after any augmentation) for `frame`.
    fn push(&mut self, frame: &CameraFrame, planes: &[f32]) -> Result<()> {
        let (w, h) = (self.w, self.h);
        if frame.intrinsics.width as usize != w || frame.intrinsics.height as usize != h || planes.len() != 4 * w * h {
            return Err(Error::arg(
                "camera frame",
                format!(
                    "is {}x{}, the batch's first {w}x{h}",
                    frame.intrinsics.width, frame.intrinsics.height
                ),
            ));
        }
        let n = w * h;
        let start = self.channels_last.len();
        self.channels_last.resize(start + 4 * n, 0.0);
        let (r, rest) = planes.split_at(n);
        let (g, rest) = rest.split_at(n);
        let (b, depth) = rest.split_at(n);
        let pixels = self.channels_last[start..].chunks_exact_mut(4);
        for ((((px, &r), &g), &b), &d) in pixels.zip(r).zip(g).zip(b).zip(depth) {
            px.copy_from_slice(&[r, g, b, d]);
        }
        // avg_pool2d's order: the cell's sum from zero row by row, then one division.
        let depth = &planes[3 * n..];
        let cell = STRIDE as usize;
        for cv in 0..h / cell {
            for cu in 0..w / cell {
                let mut sum = 0f32;
                for dv in 0..cell {
                    for du in 0..cell {
                        sum += depth[(cv * cell + dv) * w + cu * cell + du];
                    }
                }
                self.cell_depth_m.push(sum / (cell * cell) as f32);
            }
        }
        self.count += 1;
        Ok(())
    }

    fn finish(self, device: Device) -> ImageBatch {
        let (b, w, h) = (self.count as i64, self.w as i64, self.h as i64);
        let cell = STRIDE as usize;
        let (ch, cw) = ((self.h / cell) as i64, (self.w / cell) as i64);
        ImageBatch {
            images: Tensor::from_slice(&self.channels_last)
                .view([b, h, w, 4])
                .permute([0, 3, 1, 2])
                .to_device(device),
            cell_depth_m: Tensor::from_slice(&self.cell_depth_m)
                .view([b, ch, cw])
                .to_device(device),
        }
    }
}

/// Frames, as they are, as one batch on `device`.
pub(crate) fn frames_batch(frames: &[&CameraFrame], device: Device) -> Result<ImageBatch> {
    let Some(first) = frames.first() else {
        return Err(Error::arg("camera frames", "none were given"));
    };
    let mut batch = ImageBatchBuilder::new(&first.intrinsics, frames.len())?;
    for f in frames {
        batch.push(f, &frame_planes(f)?)?;
    }
    Ok(batch.finish(device))
}

/// libtorch's `clamp(x, 0, 1)` for the finite values the augmentation makes (a zero of
/// either sign becomes +0, as its vectorised maximum gives).
fn clamp_unit(x: f32) -> f32 {
    if x > 0.0 { x.min(1.0) } else { 0.0 }
}

/// A colour mixing: out[r] = clamp(sum over c of m[r][c] * rgb[c] + offset[r], 0, 1).
#[derive(Clone, Copy, Debug, PartialEq)]
struct ColourMix {
    /// Row-major [3, 3].
    m: [f32; 9],
    offset: [f32; 3],
}

impl ColourMix {
    /// RGB planes `rgb` ([3 * n]) mixed into `out`. The sum in the order libtorch's einsum
    /// (a [3, 3] by [3, n] product) computes it on this machine's AMD EPYC, without fused
    /// multiply-adds: the same to the bit in a million products checked. (The einsum's BLAS
    /// kernel is chosen per CPU, and one that fuses rounds a mixed pixel about an ulp apart;
    /// this sum is the same on every CPU.)
    fn apply(&self, rgb: &[f32], out: &mut [f32], n: usize) {
        let (r0, rest) = rgb.split_at(n);
        let (r1, r2) = rest.split_at(n);
        for (r, plane) in out.chunks_exact_mut(n).take(3).enumerate() {
            let [m0, m1, m2] = [self.m[3 * r], self.m[3 * r + 1], self.m[3 * r + 2]];
            let offset = self.offset[r];
            for (i, o) in plane.iter_mut().enumerate() {
                let sum = m0 * r0[i] + m1 * r1[i] + m2 * r2[i];
                *o = clamp_unit(sum + offset);
            }
        }
    }
}

/// The colour augmentation of one image, drawn (see [`KeypointDetector::draw_jitter`]).
#[derive(Clone, Debug, PartialEq)]
struct ColourJitter {
    /// Output channel c is input channel `order[c]` times `gains[c]`, clamped to [0, 1].
    gains: [f32; 3],
    order: [usize; 3],
    mix: Option<ColourMix>,
    /// RGB dropout: noise [3 * H * W] replacing the RGB.
    noise: Option<Vec<f32>>,
}

impl ColourJitter {
    fn apply(&self, planes: &mut [f32], n: usize) {
        if let Some(noise) = &self.noise {
            planes[..3 * n].copy_from_slice(noise);
            return;
        }
        let rgb: Vec<f32> = planes[..3 * n].to_vec();
        for (c, plane) in planes.chunks_exact_mut(n).take(3).enumerate() {
            let from = &rgb[self.order[c] * n..(self.order[c] + 1) * n];
            let g = self.gains[c];
            for (o, &x) in plane.iter_mut().zip(from) {
                *o = clamp_unit(x * g);
            }
        }
        if let Some(mix) = &self.mix {
            let scaled = planes[..3 * n].to_vec();
            mix.apply(&scaled, &mut planes[..3 * n], n);
        }
    }
}

/// The occlusion of one image, drawn (see [`KeypointDetector::draw_occlusion`]): rows (or
/// columns) `start..start + len` of every channel become `noise`, in channel, row, column
/// order.
#[derive(Clone, Debug, PartialEq)]
struct Occlusion {
    rows: bool,
    start: usize,
    len: usize,
    noise: Vec<f32>,
}

impl Occlusion {
    fn apply(&self, planes: &mut [f32], w: usize, h: usize) {
        let mut noise = self.noise.iter();
        for plane in planes.chunks_exact_mut(w * h) {
            let (vs, us) = if self.rows {
                (self.start..self.start + self.len, 0..w)
            } else {
                (0..h, self.start..self.start + self.len)
            };
            for v in vs {
                for u in us.clone() {
                    if let Some(&x) = noise.next() {
                        plane[v * w + u] = x;
                    }
                }
            }
        }
    }
}

/// One training image's augmentation, drawn from the detector's generator in the order its
/// tensor version drew it (colour, background, occlusion), so that a seed trains as it did.
#[derive(Clone, Debug, PartialEq)]
struct Augmentation {
    jitter: Option<ColourJitter>,
    background: Option<ColourMix>,
    occlusion: Option<Occlusion>,
}

fn row_major_to_matrix(m: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_row_slice(m)
}

/// Labelled frames for training: the reference point's ground truth (or pseudo-label) in the
/// world per frame.
pub struct KeypointSample<'a> {
    pub frame: &'a CameraFrame,
    pub target_in_world: [f64; 3],
}

/// The detector.
pub struct KeypointDetector {
    cfg: KeypointConfig,
    /// `cfg.precision` resolved for the device (never `Auto`).
    trunk_precision: KeypointPrecision,
    device: Device,
    vs: nn::VarStore,
    /// Convolutions (each followed by a ReLU) and their strides.
    trunk: Vec<(nn::Conv2D, i64)>,
    heatmap: nn::Conv2D,
    presence: nn::Linear,
    opt: Adam,
    rng: ChaCha8Rng,
    /// This episode's confident predictions (world frame).
    accepted: Vec<Vector3<f64>>,
}

impl KeypointDetector {
    pub fn new(cfg: KeypointConfig, device: Device) -> Result<Self> {
        if cfg.image_size % STRIDE as usize != 0 || cfg.channels.len() < 2 {
            return Err(Error::arg(
                "keypoint config",
                "image_size must be a multiple of 4 and two or more conv layers",
            ));
        }
        let (vs, trunk, heatmap, presence) = crate::nn::torch::with_torch_seed(cfg.seed, || {
            let vs = nn::VarStore::new(device);
            let p = vs.root();
            let mut trunk = Vec::with_capacity(cfg.channels.len());
            let mut last = 4i64;
            for (i, &c) in cfg.channels.iter().enumerate() {
                // The first two layers halve the resolution each: a stride-4 heatmap.
                let stride = if i < 2 { 2 } else { 1 };
                let conv = nn::conv2d(
                    &p / format!("conv{i}"),
                    last,
                    c as i64,
                    3,
                    nn::ConvConfig {
                        stride,
                        padding: TRUNK_PADDING,
                        ..Default::default()
                    },
                );
                trunk.push((conv, stride));
                last = c as i64;
            }
            let heatmap = nn::conv2d(&p / "heatmap", last, 1, 1, Default::default());
            let presence = nn::linear(&p / "presence", 2 * last + 2, 1, Default::default());
            (vs, trunk, heatmap, presence)
        });
        let opt = Adam::new(&vs, cfg.lr);
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6e7);
        Ok(KeypointDetector {
            trunk_precision: cfg.precision.resolve(device),
            cfg,
            device,
            vs,
            trunk,
            heatmap,
            presence,
            opt,
            rng,
            accepted: Vec::new(),
        })
    }

    pub fn config(&self) -> &KeypointConfig {
        &self.cfg
    }

    /// What the trunk computes in on this device (the config's precision, `Auto` resolved).
    pub fn trunk_precision(&self) -> KeypointPrecision {
        self.trunk_precision
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The trunk's features [B, C, S/4, S/4] (f32) of images [B, 4, S, S].
    fn features(&self, x: &Tensor) -> Tensor {
        match self.trunk_precision {
            // Each ReLU in place: a convolution's backward needs its input and weights, not
            // its output, so no second activation is allocated (the same values).
            KeypointPrecision::F32 | KeypointPrecision::Auto => {
                self.trunk.iter().fold(x.shallow_clone(), |h, (conv, _)| {
                    let mut y = h.apply(conv);
                    let _ = y.relu_();
                    y
                })
            }
            KeypointPrecision::Bf16 => {
                let bf = Kind::BFloat16;
                self.trunk
                    .iter()
                    .fold(x.to_kind(bf), |h, (conv, stride)| {
                        let bias = conv.bs.as_ref().map(|b| b.to_kind(bf));
                        let pad = [TRUNK_PADDING, TRUNK_PADDING];
                        let mut y = h.conv2d(&conv.ws.to_kind(bf), bias, [*stride, *stride], pad, [1, 1], 1);
                        let _ = y.relu_();
                        y
                    })
                    .to_kind(Kind::Float)
            }
        }
    }

    /// Camera-frame points [B, 3], presence logits [B] and pixels u [B], v [B] for images
    /// [B, 4, S, S]. Presence sees the trunk's features pooled by mean and by max, and how far
    /// the soft-argmax lies from the image centre (a point the heatmap puts at the border is
    /// often just outside it).
    fn predict_camera(&self, x: &ImageBatch, k: &CameraIntrinsics) -> (Tensor, Tensor, Tensor, Tensor) {
        let f = self.features(&x.images);
        let logits = self.heatmap.forward(&f).squeeze_dim(1);
        let (probs, u, v) = soft_argmax(&logits);
        let s = self.cfg.image_size as f64;
        let off_centre = Tensor::stack(&[(&u / s - 0.5).abs(), (&v / s - 0.5).abs()], -1).detach();
        let pooled = Tensor::cat(
            &[
                f.mean_dim([2i64, 3].as_slice(), false, Kind::Float),
                f.amax([2i64, 3].as_slice(), false),
                off_centre,
            ],
            -1,
        );
        let presence = self.presence.forward(&pooled).squeeze_dim(-1);
        let z = depth_under(&probs, &x.cell_depth_m);
        (back_project(&u, &v, &z, k), presence, u, v)
    }

    /// KEY's heatmap over `frame`: the soft-argmax probabilities, one per cell of
    /// `stride_px` x `stride_px` pixels, row-major (a front-end draws it over the image).
    pub fn heatmap(&self, frame: &CameraFrame) -> Result<Heatmap> {
        let x = frames_batch(&[frame], self.device)?;
        let probs = tch::no_grad(|| {
            let logits = self.heatmap.forward(&self.features(&x.images)).squeeze_dim(1);
            soft_argmax(&logits).0
        });
        let size = probs.size();
        let (rows, cols) = (size[1] as usize, size[2] as usize);
        Ok(Heatmap {
            rows,
            cols,
            stride_px: STRIDE as usize,
            probs: Vec::try_from(probs.to_device(Device::Cpu).flatten(0, -1))?,
        })
    }

    /// Predicts the keypoint in each frame.
    pub fn predict(&self, frames: &[&CameraFrame]) -> Result<Vec<KeypointPrediction>> {
        let Some(first) = frames.first() else {
            return Ok(Vec::new());
        };
        let k = first.intrinsics;
        let x = frames_batch(frames, self.device)?;
        let (p, presence, u, v) = tch::no_grad(|| self.predict_camera(&x, &k));
        let p: Vec<f32> = Vec::try_from(p.to_device(Device::Cpu).flatten(0, -1))?;
        let pr: Vec<f32> = Vec::try_from(presence.sigmoid().to_device(Device::Cpu))?;
        let u: Vec<f32> = Vec::try_from(u.to_device(Device::Cpu))?;
        let v: Vec<f32> = Vec::try_from(v.to_device(Device::Cpu))?;
        Ok(frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let c = Vector4::new(p[3 * i] as f64, p[3 * i + 1] as f64, p[3 * i + 2] as f64, 1.0);
                let w = row_major_to_matrix(&f.world_from_camera) * c;
                KeypointPrediction {
                    uv_px: [u[i] as f64, v[i] as f64],
                    pos_in_camera: [c.x, c.y, c.z],
                    pos_in_world: [w.x, w.y, w.z],
                    presence: pr[i] as f64,
                }
            })
            .collect())
    }

    /// Whether a world point projects into the frame with at least `margin_px` to spare, and
    /// its camera-frame position.
    pub(crate) fn in_view(frame: &CameraFrame, p_in_world: &[f64; 3], margin_px: f64) -> (bool, Vector3<f64>) {
        let inv = row_major_to_matrix(&frame.world_from_camera)
            .try_inverse()
            .unwrap_or_else(Matrix4::identity);
        let c = inv * Vector4::new(p_in_world[0], p_in_world[1], p_in_world[2], 1.0);
        let p = Vector3::new(c.x, c.y, c.z);
        let k = frame.intrinsics;
        let visible = k.project([p.x, p.y, p.z]).is_some_and(|(uv, _)| {
            uv[0] >= margin_px
                && uv[1] >= margin_px
                && uv[0] <= k.width as f64 - 1.0 - margin_px
                && uv[1] <= k.height as f64 - 1.0 - margin_px
        });
        (visible, p)
    }

    /// Occlusion augmentation, drawn for a `w` x `h` image whose keypoint is at `uv` (None:
    /// not in view, no occlusion): beyond a border 10-20 px from the keypoint on one side, the
    /// image becomes uniform noise (the keypoint stays visible).
    fn draw_occlusion(&mut self, w: usize, h: usize, uv: Option<[f64; 2]>) -> Option<Occlusion> {
        let uv = uv?;
        if self.rng.r#gen::<f64>() >= self.cfg.occlusion_prob {
            return None;
        }
        let s = self.cfg.image_size as i64;
        let border = self
            .rng
            .gen_range(self.cfg.occlusion_border_px[0]..=self.cfg.occlusion_border_px[1]) as i64;
        let side = self.rng.gen_range(0..4);
        let (u, v) = (uv[0].round() as i64, uv[1].round() as i64);
        let (rows, start, len) = match side {
            0 => (true, (v + border + 1).clamp(0, s), s - (v + border + 1).clamp(0, s)),
            1 => (true, 0, (v - border).clamp(0, s)),
            2 => (false, (u + border + 1).clamp(0, s), s - (u + border + 1).clamp(0, s)),
            _ => (false, 0, (u - border).clamp(0, s)),
        };
        // Within the image when it is not `image_size` square (the detector is trained on
        // its camera's frames, which are).
        let (along, across) = if rows { (h, w) } else { (w, h) };
        let start = (start.max(0) as usize).min(along);
        let len = (len.max(0) as usize).min(along - start);
        if len == 0 {
            return None;
        }
        let noise = (0..4 * len * across).map(|_| self.rng.r#gen::<f32>()).collect();
        Some(Occlusion {
            rows,
            start,
            len,
            noise,
        })
    }

    /// A random colour mixing: rows of non-negative or negative blends (an inverted channel),
    /// each normalised to a gain of about one, and an offset keeping the result in range.
    fn draw_colour_mix(&mut self) -> ColourMix {
        let mut mix = ColourMix {
            m: [0.0; 9],
            offset: [0.0; 3],
        };
        for r in 0..3 {
            let w: Vec<f32> = (0..3).map(|_| self.rng.gen_range(0.0f32..1.0)).collect();
            let sum: f32 = w.iter().sum::<f32>().max(1e-3);
            let invert = self.rng.r#gen::<f64>() < 0.25;
            for c in 0..3 {
                mix.m[r * 3 + c] = if invert { -w[c] / sum } else { w[c] / sum };
            }
            mix.offset[r] = if invert { 1.0 } else { self.rng.gen_range(-0.2f32..0.2) };
        }
        mix
    }

    /// The object's pixels in a frame [S * S], 1 where the pixel's point (back-projected from
    /// the depth into the world) lies within `object_radius_m` of `target_in_world` across the
    /// desk (x, y) and at most `object_below_m` below it: the object's own top and sides, with
    /// its real outline as the border, not a disc a detector could learn to find.
    fn object_mask(&self, frame: &CameraFrame, target_in_world: &[f64; 3]) -> Vec<f32> {
        let k = frame.intrinsics;
        let world_from_camera = row_major_to_matrix(&frame.world_from_camera);
        let (w, h) = (k.width as usize, k.height as usize);
        let r2 = self.cfg.object_radius_m.powi(2);
        let floor_z = target_in_world[2] - self.cfg.object_below_m;
        let mut mask = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let z = frame.depth_m[v * w + u] as f64;
                if !(z.is_finite() && z > 0.0) {
                    continue;
                }
                let c = k.back_project([u as f64, v as f64], z);
                let p = world_from_camera * Vector4::new(c[0], c[1], c[2], 1.0);
                let d2 = (p.x - target_in_world[0]).powi(2) + (p.y - target_in_world[1]).powi(2);
                if d2 <= r2 && p.z >= floor_z {
                    mask[v * w + u] = 1.0;
                }
            }
        }
        mask
    }

    /// Background recolouring, drawn: outside the object's pixels the RGB goes through a
    /// random colour mixing (see `background_mix_prob`).
    fn draw_background(&mut self) -> Option<ColourMix> {
        // No draw from the generator when it is off: configs without it train as before.
        if self.cfg.background_mix_prob <= 0.0 || self.rng.r#gen::<f64>() >= self.cfg.background_mix_prob {
            return None;
        }
        Some(self.draw_colour_mix())
    }

    /// Colour augmentation (RGB only; depth is left alone), drawn for an image of `n` pixels.
    fn draw_jitter(&mut self, n: usize) -> Option<ColourJitter> {
        let j = self.cfg.color_jitter as f32;
        if j <= 0.0 {
            return None;
        }
        let brightness = 1.0 + self.rng.gen_range(-j..=j);
        let mut gains = [0f32; 3];
        for g in &mut gains {
            *g = brightness * (1.0 + self.rng.gen_range(-j / 2.0..=j / 2.0));
        }
        let mut order = [0usize, 1, 2];
        if self.cfg.channel_shuffle_prob > 0.0 && self.rng.r#gen::<f64>() < self.cfg.channel_shuffle_prob {
            order.shuffle(&mut self.rng);
        }
        let mix = (self.cfg.color_mix_prob > 0.0 && self.rng.r#gen::<f64>() < self.cfg.color_mix_prob)
            .then(|| self.draw_colour_mix());
        let dropout = self.cfg.rgb_dropout_prob > 0.0 && self.rng.r#gen::<f64>() < self.cfg.rgb_dropout_prob;
        let noise = dropout.then(|| (0..3 * n).map(|_| self.rng.r#gen::<f32>()).collect());
        Some(ColourJitter {
            gains,
            order,
            mix,
            noise,
        })
    }

    /// The whole augmentation of one training image of `frame`'s size.
    fn draw_augmentation(&mut self, frame: &CameraFrame, uv: Option<[f64; 2]>) -> Augmentation {
        let (w, h) = (frame.intrinsics.width as usize, frame.intrinsics.height as usize);
        Augmentation {
            jitter: self.draw_jitter(w * h),
            background: self.draw_background(),
            occlusion: self.draw_occlusion(w, h, uv),
        }
    }

    /// Applies `aug` to `frame`'s planes (see `frame_planes`); `target_in_world` is the
    /// keypoint, whose object keeps its colour under the background recolouring.
    fn augment(&self, aug: &Augmentation, planes: &mut [f32], frame: &CameraFrame, target_in_world: &[f64; 3]) {
        let (w, h) = (frame.intrinsics.width as usize, frame.intrinsics.height as usize);
        let n = w * h;
        if let Some(j) = &aug.jitter {
            j.apply(planes, n);
        }
        if let Some(mix) = &aug.background {
            let mask = self.object_mask(frame, target_in_world);
            let mut mixed = vec![0f32; 3 * n];
            mix.apply(&planes[..3 * n], &mut mixed, n);
            for (plane, mixed) in planes.chunks_exact_mut(n).zip(mixed.chunks_exact(n)) {
                for ((o, &m), &object) in plane.iter_mut().zip(mixed).zip(&mask) {
                    if object == 0.0 {
                        *o = m;
                    }
                }
            }
        }
        if let Some(o) = &aug.occlusion {
            o.apply(planes, w, h);
        }
    }

    /// One gradient step: mean Euclidean distance (m, camera frame) over the frames where the
    /// point is in view (5 px margin), plus the presence cross-entropy. Returns the loss.
    pub fn train_step(&mut self, samples: &[KeypointSample<'_>], augment: bool) -> Result<f64> {
        let Some(first) = samples.first() else {
            return Err(Error::arg("keypoint batch", "is empty"));
        };
        let k = first.frame.intrinsics;
        let mut batch = ImageBatchBuilder::new(&k, samples.len())?;
        let (mut targets, mut visible) = (Vec::new(), Vec::new());
        for s in samples {
            let (vis, p) = Self::in_view(s.frame, &s.target_in_world, 5.0);
            let mut planes = frame_planes(s.frame)?;
            if augment {
                let uv = k.project([p.x, p.y, p.z]).map(|(uv, _)| uv).filter(|_| vis);
                let aug = self.draw_augmentation(s.frame, uv);
                self.augment(&aug, &mut planes, s.frame, &s.target_in_world);
            }
            batch.push(s.frame, &planes)?;
            targets.extend_from_slice(&[p.x as f32, p.y as f32, p.z as f32]);
            visible.push(if vis { 1.0f32 } else { 0.0 });
        }
        let x = batch.finish(self.device);
        let n = samples.len() as i64;
        let target = Tensor::from_slice(&targets).view([n, 3]).to_device(self.device);
        let vis = Tensor::from_slice(&visible).to_device(self.device);
        let (p, presence, _, _) = self.predict_camera(&x, &k);
        let dist = ((p - target).square().sum_dim_intlist(-1, false, Kind::Float) + 1e-12).sqrt();
        let n_vis = vis.sum(Kind::Float).clamp_min(1.0);
        let ed = (dist * &vis).sum(Kind::Float) / n_vis;
        let bce = presence.binary_cross_entropy_with_logits::<Tensor>(&vis, None, None, tch::Reduction::Mean);
        let loss = ed + bce * self.cfg.presence_weight;
        self.opt.backward_step(&loss)?;
        Ok(loss.double_value(&[]))
    }

    /// Adds a prediction to the running average if its presence clears the threshold, and
    /// returns the current average (None until one has).
    pub fn observe(&mut self, p: &KeypointPrediction) -> Option<Vector3<f64>> {
        let x = Vector3::from(p.pos_in_world);
        if p.presence >= self.cfg.presence_threshold
            && p.pos_in_camera[2] >= self.cfg.min_depth_m
            && x.iter().all(|c| c.is_finite())
        {
            self.accepted.push(x);
        }
        self.running_average()
    }

    /// The estimate from this episode's confident predictions (their mean or median).
    pub fn running_average(&self) -> Option<Vector3<f64>> {
        let n = self.accepted.len();
        if n == 0 {
            return None;
        }
        Some(match self.cfg.aggregate {
            KeypointAggregate::Mean => self.accepted.iter().sum::<Vector3<f64>>() / n as f64,
            KeypointAggregate::Median => Vector3::from_fn(|i, _| {
                let mut v: Vec<f64> = self.accepted.iter().map(|p| p[i]).collect();
                v.sort_by(f64::total_cmp);
                if n % 2 == 1 {
                    v[n / 2]
                } else {
                    (v[n / 2 - 1] + v[n / 2]) / 2.0
                }
            }),
        })
    }

    /// The weights and optimiser state as named tensors under `prefix`, for checkpoints.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        net_state_tensors(prefix, &self.vs, &self.opt)
    }

    /// Restores what `state_tensors` saved.
    pub fn load_state_tensors(&mut self, prefix: &str, t: &BTreeMap<String, Tensor>) -> Result<()> {
        load_net_state(prefix, &self.vs, &mut self.opt, t)
    }

    pub fn rng_state(&self) -> RngState {
        RngState::of(&self.rng)
    }

    pub fn set_rng_state(&mut self, s: &RngState) {
        self.rng = s.restore();
    }

    /// Forgets the running average (at the start of an episode).
    pub fn reset_average(&mut self) {
        self.accepted.clear();
    }
}

/// KEY's label in a target scene, which has no ground truth: the mean of the detector's
/// per-episode running averages over the last `window` successful episodes (a success says
/// the skill was grounded well enough, so its estimate is a trustworthy label).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PseudoLabels {
    window: usize,
    /// Oldest first.
    recent: std::collections::VecDeque<[f64; 3]>,
}

impl PseudoLabels {
    pub fn new(window: usize) -> Self {
        PseudoLabels {
            window: window.max(1),
            recent: Default::default(),
        }
    }

    /// Records an episode's outcome with the detector's running average at its end, and
    /// returns the label now in force (None until a successful episode had an estimate).
    pub fn end_episode(&mut self, success: bool, average: Option<Vector3<f64>>) -> Option<Vector3<f64>> {
        if let (true, Some(a)) = (success, average) {
            if self.recent.len() == self.window {
                self.recent.pop_front();
            }
            self.recent.push_back([a.x, a.y, a.z]);
        }
        self.label()
    }

    pub fn label(&self) -> Option<Vector3<f64>> {
        if self.recent.is_empty() {
            return None;
        }
        let sum = self.recent.iter().fold(Vector3::zeros(), |s, p| s + Vector3::from(*p));
        Some(sum / self.recent.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pseudo_labels_average_the_last_three_successful_episodes() {
        let mut p = PseudoLabels::new(3);
        let v = |x: f64| Some(Vector3::new(x, 2.0 * x, -x));
        // Failures and successes without an estimate give no label.
        assert_eq!(p.end_episode(false, v(1.0)), None);
        assert_eq!(p.end_episode(true, None), None);
        assert_eq!(p.end_episode(true, v(1.0)), v(1.0));
        // A failure changes nothing.
        assert_eq!(p.end_episode(false, v(100.0)), v(1.0));
        assert_eq!(p.end_episode(true, v(3.0)), v(2.0));
        assert_eq!(p.end_episode(true, v(5.0)), v(3.0));
        // The fourth success pushes the first out: mean of 3, 5, 8.
        assert_eq!(
            p.end_episode(true, v(8.0)),
            Some(Vector3::new(16.0 / 3.0, 32.0 / 3.0, -16.0 / 3.0))
        );
        assert_eq!(p.end_episode(false, None), p.label());
        let json = serde_json::to_string(&p).unwrap();
        assert_eq!(serde_json::from_str::<PseudoLabels>(&json).unwrap(), p);
    }

    #[test]
    fn soft_argmax_and_back_projection_give_the_exact_point() {
        // A heatmap peaked at cell (row 5, col 12) of 21 x 21, a constant depth of 0.6 m.
        let mut logits = vec![-1e4f32; 21 * 21];
        logits[5 * 21 + 12] = 0.0;
        let logits = Tensor::from_slice(&logits).view([1, 21, 21]);
        let (probs, u, v) = soft_argmax(&logits);
        let (u, v) = (u.double_value(&[0]), v.double_value(&[0]));
        assert!(
            (u - cell_center_px(12)).abs() < 1e-4 && (v - cell_center_px(5)).abs() < 1e-4,
            "{u} {v}"
        );
        let depth = Tensor::full([1, 21, 21], 0.6, (Kind::Float, Device::Cpu));
        let z = depth_under(&probs, &depth);
        let k = CameraIntrinsics::from_fov(84, 84, 75.0);
        let p = back_project(
            &Tensor::from_slice(&[u as f32]),
            &Tensor::from_slice(&[v as f32]),
            &z,
            &k,
        );
        let p: Vec<f32> = Vec::try_from(p.flatten(0, -1)).unwrap();
        let want = k.back_project([u, v], 0.6);
        for i in 0..3 {
            assert!((p[i] as f64 - want[i]).abs() < 1e-5, "{p:?} vs {want:?}");
        }
        // Two equal peaks: the soft-argmax is their midpoint, z the mean of their depths.
        let mut logits = vec![-1e4f32; 21 * 21];
        logits[3 * 21 + 4] = 0.0;
        logits[3 * 21 + 10] = 0.0;
        let (probs, u, _) = soft_argmax(&Tensor::from_slice(&logits).view([1, 21, 21]));
        assert!((u.double_value(&[0]) - cell_center_px(7)).abs() < 1e-4);
        let mut d = vec![1.0f32; 21 * 21];
        d[3 * 21 + 4] = 0.4;
        d[3 * 21 + 10] = 0.8;
        let z = depth_under(&probs, &Tensor::from_slice(&d).view([1, 21, 21]));
        assert!((z.double_value(&[0]) - 0.6).abs() < 1e-5);
    }

    /// Frames of a bright square on a dark, flat scene 0.5 m away; the keypoint is the square's
    /// centre.
    fn synthetic(n: usize, seed: u64) -> (Vec<CameraFrame>, Vec<[f64; 3]>) {
        let k = CameraIntrinsics::from_fov(84, 84, 75.0);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut frames = Vec::new();
        let mut targets = Vec::new();
        for _ in 0..n {
            let (cu, cv) = (rng.gen_range(15..69) as usize, rng.gen_range(15..69) as usize);
            let mut rgb = vec![20u8; 84 * 84 * 3];
            for v in cv - 3..=cv + 3 {
                for u in cu - 3..=cu + 3 {
                    for c in 0..3 {
                        rgb[(v * 84 + u) * 3 + c] = 230;
                    }
                }
            }
            frames.push(CameraFrame {
                intrinsics: k,
                world_from_camera: [
                    1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                ],
                rgb,
                depth_m: vec![0.5; 84 * 84],
            });
            targets.push(k.back_project([cu as f64, cv as f64], 0.5));
        }
        (frames, targets)
    }

    #[test]
    fn key_loss_falls_on_a_fixed_batch() {
        loss_falls_on_a_fixed_batch(KeypointPrecision::F32);
    }

    #[test]
    fn key_loss_falls_on_a_fixed_batch_with_a_bf16_trunk() {
        loss_falls_on_a_fixed_batch(KeypointPrecision::Bf16);
    }

    #[test]
    fn auto_precision_is_bf16_only_where_the_device_computes_it_natively() {
        assert_eq!(KeypointPrecision::F32.resolve(Device::Cpu), KeypointPrecision::F32);
        assert_eq!(KeypointPrecision::Bf16.resolve(Device::Cpu), KeypointPrecision::Bf16);
        assert_eq!(
            KeypointPrecision::Auto.resolve(Device::Cuda(0)),
            KeypointPrecision::Bf16
        );
        let expected = if cpu_has_native_bf16() {
            KeypointPrecision::Bf16
        } else {
            KeypointPrecision::F32
        };
        assert_eq!(KeypointPrecision::Auto.resolve(Device::Cpu), expected);
        let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        assert_eq!(
            cpu_has_native_bf16(),
            flags.contains(" amx_bf16") || flags.contains(" avx512_bf16"),
            "the flags line decides"
        );
        let key = KeypointDetector::new(
            KeypointConfig {
                precision: KeypointPrecision::Auto,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        assert_eq!(key.trunk_precision(), expected);
        assert_eq!(
            key.config().precision,
            KeypointPrecision::Auto,
            "the config stays as given"
        );
        let parsed: KeypointPrecision = serde_json::from_str("\"auto\"").unwrap();
        assert_eq!(parsed, KeypointPrecision::Auto);
    }

    /// The trunk takes each ReLU in place; its features and the weights' gradients must be
    /// what the out-of-place ReLU gives, to the bit, in both precisions.
    #[test]
    fn the_trunk_with_its_relus_in_place_gives_the_out_of_place_values_and_gradients() {
        let (frames, _) = synthetic(8, 3);
        let refs: Vec<&CameraFrame> = frames.iter().collect();
        let x = frames_batch(&refs, Device::Cpu).unwrap().images;
        for precision in [KeypointPrecision::F32, KeypointPrecision::Bf16] {
            let cfg = KeypointConfig {
                channels: vec![8, 8, 8],
                precision,
                ..KeypointConfig::default()
            };
            let key = KeypointDetector::new(cfg, Device::Cpu).unwrap();
            let kind = match precision {
                KeypointPrecision::Bf16 => Kind::BFloat16,
                _ => Kind::Float,
            };
            let reference = key
                .trunk
                .iter()
                .fold(x.to_kind(kind), |h, (conv, stride)| {
                    let bias = conv.bs.as_ref().map(|b| b.to_kind(kind));
                    let pad = [TRUNK_PADDING, TRUNK_PADDING];
                    h.conv2d(&conv.ws.to_kind(kind), bias, [*stride, *stride], pad, [1, 1], 1)
                        .relu()
                })
                .to_kind(Kind::Float);
            let bits = |t: &Tensor| -> Vec<u32> {
                Vec::<f32>::try_from(t.flatten(0, -1))
                    .unwrap()
                    .iter()
                    .map(|v| v.to_bits())
                    .collect()
            };
            let grads = |f: &Tensor| -> Vec<Vec<u32>> {
                // A loss that weighs every feature differently, so each gradient is its own.
                let w = Tensor::arange(f.numel() as i64, (Kind::Float, Device::Cpu)).view(f.size().as_slice()) / 1000.0;
                let vars: Vec<Tensor> = key
                    .trunk
                    .iter()
                    .flat_map(|(c, _)| [c.ws.shallow_clone(), c.bs.as_ref().unwrap().shallow_clone()])
                    .collect();
                Tensor::run_backward(&[(f * w).sin().sum(Kind::Float)], &vars, false, false)
                    .iter()
                    .map(bits)
                    .collect()
            };
            let in_place = key.features(&x);
            assert_eq!(bits(&in_place), bits(&reference), "{precision:?} features");
            for (i, (a, b)) in grads(&in_place).iter().zip(&grads(&reference)).enumerate() {
                assert_eq!(a, b, "{precision:?} gradient {i}");
            }
        }
    }

    #[test]
    fn a_bf16_trunk_predicts_what_the_f32_trunk_does_with_the_same_weights() {
        let (frames, targets) = synthetic(16, 5);
        let cfg = KeypointConfig {
            channels: vec![16, 16, 16],
            lr: 3e-3,
            ..KeypointConfig::default()
        };
        let mut f32_key = KeypointDetector::new(cfg.clone(), Device::Cpu).unwrap();
        let samples = labelled(&frames, &targets);
        for _ in 0..100 {
            f32_key.train_step(&samples, false).unwrap();
        }
        let mut bf16_key = KeypointDetector::new(
            KeypointConfig {
                precision: KeypointPrecision::Bf16,
                ..cfg
            },
            Device::Cpu,
        )
        .unwrap();
        let saved: BTreeMap<String, Tensor> = f32_key.state_tensors("key").into_iter().collect();
        bf16_key.load_state_tensors("key", &saved).unwrap();
        let refs: Vec<&CameraFrame> = frames.iter().collect();
        let (a, b) = (f32_key.predict(&refs).unwrap(), bf16_key.predict(&refs).unwrap());
        for (a, b) in a.iter().zip(&b) {
            let du = (a.uv_px[0] - b.uv_px[0]).hypot(a.uv_px[1] - b.uv_px[1]);
            assert!(du < 0.5, "f32 {:?} against bf16 {:?}", a.uv_px, b.uv_px);
            assert!(
                (a.presence - b.presence).abs() < 0.05,
                "presence {} against {}",
                a.presence,
                b.presence
            );
        }
    }

    /// Each frame with its keypoint, as a training batch.
    fn labelled<'a>(frames: &'a [CameraFrame], targets: &[[f64; 3]]) -> Vec<KeypointSample<'a>> {
        frames
            .iter()
            .zip(targets)
            .map(|(frame, t)| KeypointSample {
                frame,
                target_in_world: *t,
            })
            .collect()
    }

    fn loss_falls_on_a_fixed_batch(precision: KeypointPrecision) {
        let (frames, targets) = synthetic(16, 3);
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![16, 16, 16],
                lr: 3e-3,
                precision,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let samples = labelled(&frames, &targets);
        let first = key.train_step(&samples, false).unwrap();
        let mut last = first;
        for _ in 0..150 {
            last = key.train_step(&samples, false).unwrap();
        }
        assert!(last < 0.4 * first, "loss {first} -> {last}");
        let preds = key.predict(&frames.iter().collect::<Vec<_>>()).unwrap();
        let err: f64 = preds
            .iter()
            .zip(&targets)
            .map(|(p, t)| (Vector3::from(p.pos_in_world) - Vector3::from(*t)).norm())
            .sum::<f64>()
            / preds.len() as f64;
        assert!(err < 0.02, "mean 3-D error {err} m on the training frames");
    }

    #[test]
    fn channel_shuffle_permutes_rgb_and_leaves_depth_alone() {
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                color_jitter: 1e-6,
                channel_shuffle_prob: 1.0,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let mut seen = std::collections::HashSet::new();
        for _ in 0..40 {
            // Channel c holds 0.1 * (c + 1); depth 0.7 (2 x 2 pixels).
            let mut x: Vec<f32> = [0.1f32, 0.2, 0.3, 0.7].iter().flat_map(|&v| [v; 4]).collect();
            key.draw_jitter(4).unwrap().apply(&mut x, 4);
            let v: Vec<f32> = (0..4).map(|c| x[c * 4 + 3]).collect();
            assert!((v[3] - 0.7).abs() < 1e-6, "depth changed: {v:?}");
            let mut rgb: Vec<i32> = v[..3].iter().map(|a| (a * 10.0).round() as i32).collect();
            seen.insert(rgb.clone());
            rgb.sort();
            assert_eq!(rgb, vec![1, 2, 3], "not a permutation: {v:?}");
        }
        assert!(seen.len() >= 4, "only {} orders in 40 draws", seen.len());
    }

    /// What the batch and the augmentation were as libtorch ops (the frame to a tensor, the
    /// stack made channels-last, the depth pooled; gains, clamps, einsum mixing, masked blend
    /// and noise copied into a narrowed region), kept as the reference the plain-memory
    /// version must give to the bit (the colour mixing where the CPU's BLAS sums it unfused,
    /// see `einsum_sums_unfused`): KEY trains on those values, and Table 1's cells are
    /// compared with runs of the tensor version.
    mod tensor_reference {
        use super::*;

        pub fn frame_tensor(frame: &CameraFrame) -> Tensor {
            let (w, h) = (frame.intrinsics.width as i64, frame.intrinsics.height as i64);
            let rgb = Tensor::from_slice(&frame.rgb)
                .view([h, w, 3])
                .permute([2, 0, 1])
                .to_kind(Kind::Float)
                / 255.0;
            let depth = Tensor::from_slice(&frame.depth_m).view([1, h, w]);
            Tensor::cat(&[rgb, depth], 0)
        }

        pub fn batch(frames: &[&CameraFrame]) -> (Tensor, Tensor) {
            let ts: Vec<Tensor> = frames.iter().map(|f| frame_tensor(f)).collect();
            let x = Tensor::stack(&ts, 0)
                .permute([0, 2, 3, 1])
                .contiguous()
                .permute([0, 3, 1, 2]);
            let depth = x
                .narrow(1, 3, 1)
                .avg_pool2d([STRIDE, STRIDE], [STRIDE, STRIDE], [0, 0], false, true, None::<i64>)
                .squeeze_dim(1);
            (x, depth)
        }

        fn mix(m: &ColourMix, rgb: &Tensor) -> Tensor {
            let mt = Tensor::from_slice(&m.m).view([3, 3]);
            let offset = Tensor::from_slice(&m.offset).view([1, 3, 1, 1]);
            (Tensor::einsum("rc,bcij->brij", &[&mt, rgb], None::<i64>) + offset).clamp(0.0, 1.0)
        }

        /// `aug` applied to `x` [1, 4, H, W].
        pub fn augment(
            key: &KeypointDetector,
            aug: &Augmentation,
            x: &mut Tensor,
            frame: &CameraFrame,
            target: &[f64; 3],
        ) {
            let (w, h) = (frame.intrinsics.width as i64, frame.intrinsics.height as i64);
            tch::no_grad(|| {
                if let Some(j) = &aug.jitter {
                    let gains = Tensor::from_slice(&j.gains).view([1, 3, 1, 1]);
                    let order = Tensor::from_slice(&j.order.map(|c| c as i64));
                    let mut rgb = x.narrow(1, 0, 3);
                    let mut scaled = if j.order == [0, 1, 2] {
                        &rgb * gains
                    } else {
                        rgb.index_select(1, &order) * gains
                    }
                    .clamp(0.0, 1.0);
                    if let Some(m) = &j.mix {
                        scaled = mix(m, &scaled);
                    }
                    if let Some(noise) = &j.noise {
                        scaled = Tensor::from_slice(noise).view([1, 3, h, w]);
                    }
                    rgb.copy_(&scaled);
                }
                if let Some(m) = &aug.background {
                    let mask = Tensor::from_slice(&key.object_mask(frame, target)).view([1, 1, h, w]);
                    let mut rgb = x.narrow(1, 0, 3);
                    let out = &rgb * &mask + mix(m, &rgb) * (1.0 - &mask);
                    rgb.copy_(&out);
                }
                if let Some(o) = &aug.occlusion {
                    let mut region = x.narrow(if o.rows { 2 } else { 3 }, o.start as i64, o.len as i64);
                    let noise = Tensor::from_slice(&o.noise).view(region.size().as_slice());
                    region.copy_(&noise);
                }
            });
        }
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.contiguous().flatten(0, -1)).unwrap()
    }

    /// Whether libtorch's einsum sums the colour mixing's three products without fused
    /// multiply-adds on this CPU, as `ColourMix::apply` does. Its product goes to the BLAS,
    /// whose kernel is chosen per CPU: on this machine's AMD EPYC it does (1,058,400 products
    /// checked); a BLAS that fuses rounds a mixed pixel differently by about an ulp.
    fn einsum_sums_unfused() -> bool {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mix = ColourMix {
            m: std::array::from_fn(|_| rng.gen_range(-1.0f32..1.0)),
            offset: [0.0; 3],
        };
        let n = 84 * 84;
        let rgb: Vec<f32> = (0..3 * n).map(|_| rng.r#gen()).collect();
        let t = Tensor::einsum(
            "rc,bcij->brij",
            &[
                &Tensor::from_slice(&mix.m).view([3, 3]),
                &Tensor::from_slice(&rgb).view([1, 3, 84, 84]),
            ],
            None::<i64>,
        );
        let want = values(&t);
        let (r0, r1, r2) = (&rgb[..n], &rgb[n..2 * n], &rgb[2 * n..]);
        (0..3).all(|r| {
            (0..n).all(|i| {
                let [m0, m1, m2] = [mix.m[3 * r], mix.m[3 * r + 1], mix.m[3 * r + 2]];
                (m0 * r0[i] + m1 * r1[i] + m2 * r2[i]).to_bits() == want[r * n + i].to_bits()
            })
        })
    }

    /// `got` is `want` to the bit, or, where `exact` is false, within 1e-6 (values in [0, 1]).
    fn assert_same(got: &[f32], want: &[f32], exact: bool, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            if exact {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "{what}: value {i} is {a}, the tensor ops' {b}"
                );
            } else {
                assert!((a - b).abs() <= 1e-6, "{what}: value {i} is {a}, the tensor ops' {b}");
            }
        }
    }

    #[test]
    fn augmented_batches_in_plain_memory_are_the_tensor_ops_values_to_the_bit() {
        // Every augmentation the configs use, each in about half the images (dropout in a fifth).
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                color_jitter: 0.6,
                channel_shuffle_prob: 0.5,
                color_mix_prob: 0.5,
                rgb_dropout_prob: 0.2,
                background_mix_prob: 0.5,
                occlusion_prob: 0.5,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let k = CameraIntrinsics::from_fov(84, 84, 75.0);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut seen = [0usize; 6];
        // Everything but the colour mixing is exact IEEE arithmetic in a fixed order, the same
        // on every CPU; the mixing is libtorch's to the bit where its BLAS does not fuse.
        let exact = einsum_sums_unfused();
        if !exact {
            eprintln!("this CPU's BLAS fuses the colour mixing's sum: mixed pixels compared within 1e-6");
        }
        for _ in 0..8 {
            // Looking down from 0.5 m on a desk with a 5 x 5 pixel block 1.5 cm high, random
            // colours, and pixels where nothing was hit.
            let mut frames = Vec::new();
            let mut targets = Vec::new();
            for _ in 0..8 {
                let (bu, bv) = (rng.gen_range(10..70usize), rng.gen_range(10..70usize));
                let rgb: Vec<u8> = (0..84 * 84 * 3).map(|_| rng.r#gen()).collect();
                let depth_m: Vec<f32> = (0..84 * 84)
                    .map(|i| {
                        let (u, v) = (i % 84, i / 84);
                        if (bu..bu + 5).contains(&u) && (bv..bv + 5).contains(&v) {
                            0.485
                        } else if rng.gen_bool(0.05) {
                            0.0
                        } else {
                            0.5 + rng.gen_range(-0.01f32..0.01)
                        }
                    })
                    .collect();
                let c = k.back_project([bu as f64 + 2.0, bv as f64 + 2.0], 0.485);
                targets.push([c[0], -c[1], 0.5 - c[2]]);
                frames.push(CameraFrame {
                    intrinsics: k,
                    world_from_camera: [
                        1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.5, 0.0, 0.0, 0.0, 1.0,
                    ],
                    rgb,
                    depth_m,
                });
            }
            let refs: Vec<&CameraFrame> = frames.iter().collect();
            let mut plain = ImageBatchBuilder::new(&k, frames.len()).unwrap();
            let mut reference = Vec::new();
            for (frame, target) in frames.iter().zip(&targets) {
                let uv = [rng.gen_range(0.0..84.0), rng.gen_range(0.0..84.0)];
                let aug = key.draw_augmentation(frame, Some(uv));
                let j = aug.jitter.as_ref().unwrap();
                for (i, hit) in [
                    j.order != [0, 1, 2],
                    j.mix.is_some(),
                    j.noise.is_some(),
                    aug.background.is_some(),
                    aug.occlusion.is_some(),
                    true,
                ]
                .into_iter()
                .enumerate()
                {
                    seen[i] += hit as usize;
                }
                let mut planes = frame_planes(frame).unwrap();
                key.augment(&aug, &mut planes, frame, target);
                plain.push(frame, &planes).unwrap();
                let mut x = tensor_reference::frame_tensor(frame).unsqueeze(0);
                tensor_reference::augment(&key, &aug, &mut x, frame, target);
                let mixed = aug.background.is_some() || aug.jitter.as_ref().is_some_and(|j| j.mix.is_some());
                assert_same(&planes, &values(&x), exact || !mixed, &format!("{aug:?}"));
                reference.push(x.squeeze_dim(0));
            }
            let plain = plain.finish(Device::Cpu);
            let x = Tensor::stack(&reference, 0)
                .permute([0, 2, 3, 1])
                .contiguous()
                .permute([0, 3, 1, 2]);
            assert_eq!(plain.images.stride(), x.stride(), "channels-last as before");
            assert_same(&values(&plain.images), &values(&x), exact, "the batch");
            let depth = x
                .narrow(1, 3, 1)
                .avg_pool2d([STRIDE, STRIDE], [STRIDE, STRIDE], [0, 0], false, true, None::<i64>)
                .squeeze_dim(1);
            assert_same(&values(&plain.cell_depth_m), &values(&depth), true, "the cells' depth");
            // Unaugmented, as `predict` sees them.
            let (want_x, want_depth) = tensor_reference::batch(&refs);
            let got = frames_batch(&refs, Device::Cpu).unwrap();
            assert_eq!(got.images.stride(), want_x.stride());
            assert_same(&values(&got.images), &values(&want_x), true, "the frames");
            assert_same(
                &values(&got.cell_depth_m),
                &values(&want_depth),
                true,
                "their cells' depth",
            );
        }
        // Each kind of augmentation was exercised.
        assert!(seen[..5].iter().all(|&n| n >= 5), "{seen:?} of {}", seen[5]);
    }

    #[test]
    fn a_batch_refuses_frames_of_another_size() {
        let (mut frames, _) = synthetic(2, 1);
        frames[1].intrinsics = CameraIntrinsics::from_fov(42, 42, 75.0);
        frames[1].rgb.truncate(42 * 42 * 3);
        frames[1].depth_m.truncate(42 * 42);
        let refs: Vec<&CameraFrame> = frames.iter().collect();
        let err = frames_batch(&refs, Device::Cpu).err().expect("an error");
        assert!(err.to_string().contains("42x42, the batch's first 84x84"), "{err}");
    }

    /// The button's KEY keyed on its blue and lost it on blue desks: the surroundings change
    /// colour, the object and the depth do not.
    #[test]
    fn background_recolouring_keeps_the_object_and_changes_the_rest() {
        let k = CameraIntrinsics::from_fov(84, 84, 75.0);
        // Looking straight down from 0.5 m over a desk at z = 0; a 1.5 cm high block of 5 x 5
        // pixels in the middle.
        let mut rgb = vec![60u8; 84 * 84 * 3];
        let mut depth_m = vec![0.5f32; 84 * 84];
        let block = |u: usize, v: usize| (40..=44).contains(&u) && (40..=44).contains(&v);
        for v in 0..84 {
            for u in 0..84 {
                if block(u, v) {
                    depth_m[v * 84 + u] = 0.485;
                    rgb[(v * 84 + u) * 3..(v * 84 + u) * 3 + 3].copy_from_slice(&[40, 90, 190]);
                }
            }
        }
        let frame = CameraFrame {
            intrinsics: k,
            world_from_camera: [
                1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.5, 0.0, 0.0, 0.0, 1.0,
            ],
            rgb,
            depth_m,
        };
        let c = k.back_project([42.0, 42.0], 0.485);
        let top_in_world = [c[0], -c[1], 0.5 - c[2]];
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                background_mix_prob: 1.0,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let mask = key.object_mask(&frame, &top_in_world);
        for v in 0..84 {
            for u in 0..84 {
                assert_eq!(mask[v * 84 + u] > 0.5, block(u, v), "pixel ({u}, {v})");
            }
        }
        let original = frame_planes(&frame).unwrap();
        let n = 84 * 84;
        let mut desk_colours = std::collections::HashSet::new();
        for _ in 0..10 {
            let mut x = original.clone();
            let aug = Augmentation {
                jitter: None,
                background: key.draw_background(),
                occlusion: None,
            };
            assert!(aug.background.is_some());
            key.augment(&aug, &mut x, &frame, &top_in_world);
            assert_eq!(x[3 * n..], original[3 * n..], "the depth changed");
            for c in 0..3 {
                for v in 40..45 {
                    for u in 40..45 {
                        let i = c * n + v * 84 + u;
                        assert_eq!(x[i], original[i], "the object's colour changed at ({u}, {v})");
                    }
                }
            }
            let desk: Vec<i64> = (0..3)
                .map(|c| (x[c * n + 10 * 84 + 10] * 20.0).round() as i64)
                .collect();
            desk_colours.insert(desk);
        }
        assert!(
            desk_colours.len() >= 8,
            "{} desk colours in 10 recolourings",
            desk_colours.len()
        );
    }

    #[test]
    fn colour_mixing_and_rgb_dropout_change_the_colours_and_keep_the_depth() {
        let image = || {
            // A dark left half and a bright right half; depth 0.7 everywhere.
            let mut v = vec![0f32; 4 * 8 * 8];
            for c in 0..3 {
                for i in 0..8 {
                    for j in 0..8 {
                        v[c * 64 + i * 8 + j] = if j < 4 { 0.2 } else { 0.8 };
                    }
                }
            }
            v[3 * 64..].fill(0.7);
            v
        };
        let detector = |mix: f64, dropout: f64| {
            KeypointDetector::new(
                KeypointConfig {
                    channels: vec![4, 4],
                    color_jitter: 1e-6,
                    color_mix_prob: mix,
                    rgb_dropout_prob: dropout,
                    ..KeypointConfig::default()
                },
                Device::Cpu,
            )
            .unwrap()
        };
        let (mut mixing, mut dropping) = (detector(1.0, 0.0), detector(0.0, 1.0));
        let mut hues = std::collections::HashSet::new();
        for _ in 0..20 {
            let original = image();
            for (key, name) in [(&mut mixing, "mix"), (&mut dropping, "dropout")] {
                let mut x = image();
                key.draw_jitter(64).unwrap().apply(&mut x, 64);
                assert_eq!(x[3 * 64..], original[3 * 64..], "{name} changed the depth");
                let rgb_change = x[..3 * 64]
                    .iter()
                    .zip(&original)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(rgb_change > 1e-3, "{name} left the colours as they were");
                assert!(
                    x[..3 * 64].iter().all(|v| (0.0..=1.0).contains(v)),
                    "{name}: colours out of [0, 1]"
                );
                if name == "mix" {
                    // The bright half's colour after mixing (row 0, column 7), in tenths.
                    let c: Vec<i64> = (0..3).map(|c| (x[c * 64 + 7] * 10.0).round() as i64).collect();
                    hues.insert(c);
                }
            }
        }
        assert!(hues.len() >= 10, "only {} colours in 20 mixes", hues.len());
    }

    #[test]
    fn occlusion_keeps_the_keypoint_and_noises_one_side() {
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                occlusion_prob: 1.0,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        for _ in 0..20 {
            let mut x = vec![0f32; 4 * 84 * 84];
            key.draw_occlusion(84, 84, Some([40.0, 44.0]))
                .unwrap()
                .apply(&mut x, 84, 84);
            // Nothing within 10 px of the keypoint changes, in any channel; something beyond does.
            for c in 0..4 {
                for v in 44 - 10..=44 + 10 {
                    for u in 40 - 10..=40 + 10 {
                        assert_eq!(x[c * 84 * 84 + v * 84 + u], 0.0, "channel {c} ({u}, {v})");
                    }
                }
            }
            assert!(x.iter().any(|&v| v != 0.0));
        }
        // Without a visible keypoint nothing is occluded.
        assert_eq!(key.draw_occlusion(84, 84, None), None);
    }

    #[test]
    fn running_average_ignores_absent_predictions() {
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let p = |x: f64, presence: f64| KeypointPrediction {
            uv_px: [0.0; 2],
            pos_in_camera: [0.0; 3],
            pos_in_world: [x, 0.0, 0.0],
            presence,
        };
        assert_eq!(key.observe(&p(5.0, 0.1)), None);
        assert_eq!(key.observe(&p(1.0, 0.9)).unwrap().x, 1.0);
        assert_eq!(key.observe(&p(3.0, 0.8)).unwrap().x, 2.0);
        assert_eq!(key.observe(&p(100.0, 0.2)).unwrap().x, 2.0);
        key.reset_average();
        assert_eq!(key.observe(&p(7.0, 0.2)), None);
    }

    #[test]
    fn running_average_leaves_out_close_and_non_finite_predictions() {
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                min_depth_m: 0.12,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let p = |x: f64, z: f64| KeypointPrediction {
            uv_px: [0.0; 2],
            pos_in_camera: [0.0, 0.0, z],
            pos_in_world: [x, 0.0, 0.0],
            presence: 0.9,
        };
        assert_eq!(key.observe(&p(1.0, 0.08)), None);
        assert_eq!(key.observe(&p(2.0, 0.2)).unwrap().x, 2.0);
        assert_eq!(key.observe(&p(50.0, 0.11)).unwrap().x, 2.0);
        assert_eq!(key.observe(&p(f64::NAN, 0.2)).unwrap().x, 2.0);
        assert_eq!(key.observe(&p(4.0, 0.3)).unwrap().x, 3.0);
    }

    #[test]
    fn the_median_aggregate_ignores_one_outlying_view() {
        let mut key = KeypointDetector::new(
            KeypointConfig {
                channels: vec![4, 4],
                aggregate: KeypointAggregate::Median,
                ..KeypointConfig::default()
            },
            Device::Cpu,
        )
        .unwrap();
        let p = |x: f64, y: f64| KeypointPrediction {
            uv_px: [0.0; 2],
            pos_in_camera: [0.0, 0.0, 0.2],
            pos_in_world: [x, y, 0.0],
            presence: 0.9,
        };
        key.observe(&p(0.08, 1.0));
        key.observe(&p(0.0, 2.0));
        let m = key.observe(&p(0.002, 3.0)).unwrap();
        assert_eq!((m.x, m.y), (0.002, 2.0));
        // An even count takes the middle two's mean.
        let m = key.observe(&p(0.004, 4.0)).unwrap();
        assert_eq!((m.x, m.y), (0.003, 2.5));
    }
}
