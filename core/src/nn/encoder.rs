//! The image encoder behind SAC's observation: a small convolutional autoencoder trained on
//! source-scene wrist RGB-D frames (no downloaded weights), whose bottleneck, squashed to
//! [-1, 1], is the image feature. The decoder reconstructs the frame at a quarter of its
//! resolution; only the encoder is used once training is done.
use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::env::contract::CameraFrame;
use crate::error::{Error, Result};
use crate::nn::adam::{Adam, load_net_state, net_state_tensors};
use crate::nn::keypoint::frames_batch;

/// Settings of the encoder and of its training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// Square input side (84 for the wrist camera; a multiple of 4).
    pub image_size: usize,
    pub latent_dim: usize,
    pub channels: [usize; 3],
    pub lr: f64,
    pub batch_size: usize,
    /// Gradient steps of the autoencoder before refinement starts.
    pub train_steps: usize,
    pub seed: u64,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        EncoderConfig {
            image_size: 84,
            latent_dim: 8,
            channels: [16, 32, 32],
            lr: 1e-3,
            batch_size: 32,
            train_steps: 300,
            seed: 0,
        }
    }
}

/// The autoencoder.
pub struct ImageEncoder {
    cfg: EncoderConfig,
    device: Device,
    vs: nn::VarStore,
    encoder: nn::Sequential,
    decoder: nn::Sequential,
    opt: Adam,
}

impl ImageEncoder {
    pub fn new(cfg: EncoderConfig, device: Device) -> Result<ImageEncoder> {
        if cfg.image_size % 4 != 0 || cfg.image_size == 0 || cfg.latent_dim == 0 || cfg.batch_size == 0 {
            return Err(Error::arg(
                "encoder config",
                "image_size must be a positive multiple of 4; latent_dim and batch_size positive",
            ));
        }
        let s = cfg.image_size as i64;
        // Three stride-2 convolutions: 84 -> 42 -> 21 -> 11.
        let side = ((s / 2) / 2 + 1) / 2;
        let [c0, c1, c2] = cfg.channels.map(|c| c as i64);
        let (vs, encoder, decoder) = crate::nn::torch::with_torch_seed(cfg.seed, || {
            let vs = nn::VarStore::new(device);
            let p = vs.root();
            let conv = |name: &str, i: i64, o: i64| {
                nn::conv2d(
                    &p / name,
                    i,
                    o,
                    3,
                    nn::ConvConfig {
                        stride: 2,
                        padding: 1,
                        ..Default::default()
                    },
                )
            };
            let flat = c2 * side * side;
            let encoder = nn::seq()
                .add(conv("enc0", 4, c0))
                .add_fn(|x| x.relu())
                .add(conv("enc1", c0, c1))
                .add_fn(|x| x.relu())
                .add(conv("enc2", c1, c2))
                .add_fn(|x| x.relu())
                .add_fn(|x| x.flatten(1, -1))
                .add(nn::linear(
                    &p / "enc_out",
                    flat,
                    cfg.latent_dim as i64,
                    Default::default(),
                ))
                .add_fn(|x| x.tanh());
            let q = s / 4;
            let decoder = nn::seq()
                .add(nn::linear(&p / "dec0", cfg.latent_dim as i64, 256, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(&p / "dec_out", 256, 4 * q * q, Default::default()));
            (vs, encoder, decoder)
        });
        let opt = Adam::new(&vs, cfg.lr);
        Ok(ImageEncoder {
            cfg,
            device,
            vs,
            encoder,
            decoder,
            opt,
        })
    }

    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    fn batch(&self, frames: &[&CameraFrame]) -> Result<Tensor> {
        for f in frames {
            if f.intrinsics.width as usize != self.cfg.image_size || f.intrinsics.height as usize != self.cfg.image_size
            {
                return Err(Error::arg(
                    "camera frame",
                    format!(
                        "is {}x{}, the encoder takes {s}x{s}",
                        f.intrinsics.width,
                        f.intrinsics.height,
                        s = self.cfg.image_size
                    ),
                ));
            }
        }
        Ok(frames_batch(frames, self.device)?.images)
    }

    /// The features of one frame, each in [-1, 1].
    pub fn encode(&self, frame: &CameraFrame) -> Result<Vec<f32>> {
        let x = self.batch(&[frame])?;
        let z = tch::no_grad(|| self.encoder.forward(&x));
        Ok(Vec::<f32>::try_from(z.to_device(Device::Cpu).flatten(0, -1))?)
    }

    /// Mean squared reconstruction error of the quarter-resolution frames.
    fn loss(&self, x: &Tensor) -> Tensor {
        let target = x.avg_pool2d([4, 4], [4, 4], [0, 0], false, true, None::<i64>);
        let recon = self.decoder.forward(&self.encoder.forward(x)).view_as(&target);
        (recon - target).square().mean(Kind::Float)
    }

    /// Trains on `frames` for the configured steps (batches drawn with a generator seeded
    /// from the config) and returns the reconstruction loss of the first and last batch.
    pub fn fit(&mut self, frames: &[&CameraFrame]) -> Result<(f64, f64)> {
        if frames.is_empty() {
            return Err(Error::arg("encoder training", "has no frames"));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ 0xe4c);
        let (mut first, mut last) = (f64::NAN, f64::NAN);
        for step in 0..self.cfg.train_steps {
            let pick: Vec<&CameraFrame> = (0..self.cfg.batch_size.min(frames.len()))
                .map(|_| frames[rng.gen_range(0..frames.len())])
                .collect();
            let x = self.batch(&pick)?;
            let loss = self.loss(&x);
            self.opt.backward_step(&loss)?;
            last = loss.double_value(&[]);
            if step == 0 {
                first = last;
            }
        }
        Ok((first, last))
    }

    /// Reconstruction loss on `frames` without training.
    pub fn eval_loss(&self, frames: &[&CameraFrame]) -> Result<f64> {
        let x = self.batch(frames)?;
        Ok(tch::no_grad(|| self.loss(&x)).double_value(&[]))
    }

    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        net_state_tensors(prefix, &self.vs, &self.opt)
    }

    pub fn load_state_tensors(&mut self, prefix: &str, t: &BTreeMap<String, Tensor>) -> Result<()> {
        load_net_state(prefix, &self.vs, &mut self.opt, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::camera::CameraIntrinsics;

    fn frame(shift: usize) -> CameraFrame {
        let s = 84usize;
        let mut rgb = vec![0u8; s * s * 3];
        let mut depth = vec![0.5f32; s * s];
        for v in 0..s {
            for u in 0..s {
                let on = (u + shift) % 28 < 14;
                rgb[(v * s + u) * 3] = if on { 220 } else { 30 };
                depth[v * s + u] = if on { 0.4 } else { 0.6 };
            }
        }
        CameraFrame {
            intrinsics: CameraIntrinsics::from_fov(84, 84, 75.0),
            world_from_camera: [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.],
            rgb,
            depth_m: depth,
        }
    }

    #[test]
    fn autoencoder_loss_falls_and_features_are_bounded() {
        let frames: Vec<CameraFrame> = (0..8).map(|i| frame(i * 3)).collect();
        let refs: Vec<&CameraFrame> = frames.iter().collect();
        let cfg = EncoderConfig {
            train_steps: 60,
            batch_size: 8,
            ..EncoderConfig::default()
        };
        let mut enc = ImageEncoder::new(cfg, Device::Cpu).unwrap();
        let before = enc.eval_loss(&refs).unwrap();
        enc.fit(&refs).unwrap();
        let after = enc.eval_loss(&refs).unwrap();
        assert!(after < 0.5 * before, "loss {before} -> {after}");
        let z = enc.encode(&frames[0]).unwrap();
        assert_eq!(z.len(), 8);
        assert!(z.iter().all(|v| v.abs() <= 1.0));
    }
}
