//! Soft Actor-Critic on tch: a tanh-Gaussian actor, twin Q critics with Polyak-averaged
//! targets, an entropy temperature that is fixed or tuned to a target entropy, and a replay
//! buffer. Networks are built from a config; they run on CPU by default, CUDA when asked.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::data::checkpoint::{RngState, tensor};
use crate::error::{Error, Result};
use crate::nn::adam::{Adam, cpu_f32, load_var_tensors, var_tensors};

const LOG_STD_MIN: f64 = -20.0;
const LOG_STD_MAX: f64 = 2.0;
/// Added to the actor's log-std output: with the near-zero output layer the initial spread of
/// the pre-squash Gaussian is exp(-1.5), about 0.22.
const LOG_STD_OFFSET: f64 = -1.5;

/// The entropy temperature: fixed, or tuned so the policy's entropy tracks a target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "lowercase", deny_unknown_fields)]
pub enum AlphaConfig {
    Fixed {
        alpha: f64,
    },
    /// `target_entropy` defaults to -action_dim.
    Auto {
        initial: f64,
        target_entropy: Option<f64>,
        lr: f64,
    },
}

/// Settings of a SAC agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Hidden layer widths of the actor and of each critic.
    pub hidden: Vec<usize>,
    pub gamma: f64,
    /// Polyak factor of the target critics.
    pub tau: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub batch_size: usize,
    pub alpha: AlphaConfig,
    pub replay_capacity: usize,
    pub seed: u64,
    /// Weight of a penalty on the squared action in the actor's loss: it keeps the policy
    /// near action 0 (for SAC-GMM: the unrefined skill) where the critic has no evidence
    /// that moving away pays. 0 is plain SAC.
    pub action_penalty: f64,
    /// The largest return an episode can give (1 for a 0/1 success reward that ends the
    /// episode): critic targets are clipped to [0, max_return], which stops a critic from
    /// talking itself into values no episode can reach at actions it never saw. None
    /// leaves targets unclipped (rewards of any sign).
    pub max_return: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            obs_dim: 1,
            action_dim: 1,
            hidden: vec![256, 256],
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            batch_size: 256,
            alpha: AlphaConfig::Auto {
                initial: 0.1,
                target_entropy: None,
                lr: 3e-4,
            },
            replay_capacity: 100_000,
            seed: 0,
            action_penalty: 0.0,
            max_return: None,
        }
    }
}

/// The most transitions a replay buffer may hold: 1e6 transitions of a SAC-GMM agent
/// (observation about 40 floats, action about 20) take about 0.4 GB, the largest a config on
/// a workstation should ask for.
pub const MAX_REPLAY_CAPACITY: usize = 1_000_000;
/// The widest hidden layer and the largest batch a config may ask for.
pub const MAX_HIDDEN_WIDTH: usize = 8192;
pub const MAX_BATCH_SIZE: usize = 65_536;

impl SacConfig {
    /// Checks every setting; an error names its key (`replay_capacity`, `alpha.lr`).
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, p: String| Err(Error::setting(key, p));
        for (key, v) in [("obs_dim", self.obs_dim), ("action_dim", self.action_dim)] {
            if v == 0 || v > MAX_HIDDEN_WIDTH {
                return bad(key, format!("{v}: must lie in 1..={MAX_HIDDEN_WIDTH}"));
            }
        }
        if self.batch_size == 0 || self.batch_size > MAX_BATCH_SIZE {
            return bad(
                "batch_size",
                format!("{}: must lie in 1..={MAX_BATCH_SIZE}", self.batch_size),
            );
        }
        if self.replay_capacity == 0 || self.replay_capacity > MAX_REPLAY_CAPACITY {
            return bad(
                "replay_capacity",
                format!("{}: must lie in 1..={MAX_REPLAY_CAPACITY}", self.replay_capacity),
            );
        }
        if self.hidden.is_empty()
            || self.hidden.len() > 16
            || self.hidden.iter().any(|&h| h == 0 || h > MAX_HIDDEN_WIDTH)
        {
            return bad(
                "hidden",
                format!("{:?}: 1 to 16 layers, each 1..={MAX_HIDDEN_WIDTH} wide", self.hidden),
            );
        }
        for (key, v) in [("gamma", self.gamma), ("tau", self.tau)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("{v}: must lie in [0, 1]"));
            }
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        for (key, v) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr)] {
            if !positive(v) {
                return bad(key, format!("{v}: a learning rate must be positive and finite"));
            }
        }
        match &self.alpha {
            AlphaConfig::Fixed { alpha } if !positive(*alpha) => {
                return bad("alpha.alpha", format!("{alpha}: must be positive and finite"));
            }
            AlphaConfig::Auto {
                initial,
                target_entropy,
                lr,
            } => {
                if !positive(*initial) {
                    return bad("alpha.initial", format!("{initial}: must be positive and finite"));
                }
                if !positive(*lr) {
                    return bad("alpha.lr", format!("{lr}: a learning rate must be positive and finite"));
                }
                if matches!(target_entropy, Some(t) if !t.is_finite()) {
                    return bad("alpha.target_entropy", "must be finite".into());
                }
            }
            AlphaConfig::Fixed { .. } => {}
        }
        if !(self.action_penalty >= 0.0 && self.action_penalty.is_finite()) {
            return bad(
                "action_penalty",
                format!("{}: must be finite and not negative", self.action_penalty),
            );
        }
        if let Some(m) = self.max_return {
            if !positive(m) {
                return bad("max_return", format!("{m}: must be positive and finite"));
            }
        }
        Ok(())
    }
}

fn mlp(p: nn::Path, input: usize, hidden: &[usize], output: usize) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut last = input as i64;
    for (i, &h) in hidden.iter().enumerate() {
        seq = seq
            .add(nn::linear(&p / format!("l{i}"), last, h as i64, Default::default()))
            .add_fn(|x| x.relu());
        last = h as i64;
    }
    seq.add(nn::linear(&p / "out", last, output as i64, Default::default()))
}

/// Transitions, stored flat.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    action_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    dones: Vec<f32>,
}

/// A sampled batch, as tensors on the agent's device.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub dones: Tensor,
}

impl ReplayBuffer {
    pub fn new(obs_dim: usize, action_dim: usize, capacity: usize) -> Self {
        ReplayBuffer {
            obs_dim,
            action_dim,
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            actions: vec![0.0; capacity * action_dim],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            dones: vec![0.0; capacity],
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds a transition (the oldest goes when full). Refuses wrong sizes and non-finite values.
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], done: bool) -> Result<()> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim || action.len() != self.action_dim {
            return Err(Error::arg("transition", "observation or action has the wrong size"));
        }
        if !obs.iter().chain(action).chain(next_obs).all(|v| v.is_finite()) || !reward.is_finite() {
            return Err(Error::arg("transition", "values must be finite"));
        }
        let i = self.next;
        self.obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(obs);
        self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(next_obs);
        self.actions[i * self.action_dim..(i + 1) * self.action_dim].copy_from_slice(action);
        self.rewards[i] = reward;
        self.dones[i] = if done { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// The stored transitions as named tensors under `prefix`, for checkpoints.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let n = self.len as i64;
        let rows = |v: &[f32], w: usize| Tensor::from_slice(&v[..self.len * w]).view([n, w as i64]);
        vec![
            (format!("{prefix}.obs"), rows(&self.obs, self.obs_dim)),
            (format!("{prefix}.actions"), rows(&self.actions, self.action_dim)),
            (format!("{prefix}.rewards"), rows(&self.rewards, 1)),
            (format!("{prefix}.next_obs"), rows(&self.next_obs, self.obs_dim)),
            (format!("{prefix}.dones"), rows(&self.dones, 1)),
            (format!("{prefix}.next"), Tensor::from_slice(&[self.next as i64])),
        ]
    }

    /// Refills an empty buffer of the same sizes from what `state_tensors` saved.
    pub fn load_state_tensors(&mut self, prefix: &str, t: &BTreeMap<String, Tensor>) -> Result<()> {
        let bad = |p: String| Error::arg("checkpoint", p);
        let get = |name: &str, width: usize| -> Result<Vec<f32>> {
            let key = format!("{prefix}.{name}");
            let x = tensor(t, &key)?;
            let size = x.size();
            if size.len() != 2 || size[1] != width as i64 || size[0] as usize > self.capacity {
                return Err(bad(format!("tensor {key} has shape {size:?}")));
            }
            Ok(Vec::<f32>::try_from(x.to_kind(tch::Kind::Float).flatten(0, -1))?)
        };
        let obs = get("obs", self.obs_dim)?;
        let len = obs.len() / self.obs_dim;
        let parts = [
            get("actions", self.action_dim)?,
            get("rewards", 1)?,
            get("next_obs", self.obs_dim)?,
            get("dones", 1)?,
        ];
        let widths = [self.action_dim, 1, self.obs_dim, 1];
        if parts.iter().zip(widths).any(|(p, w)| p.len() != len * w) {
            return Err(bad(format!("replay tensors under {prefix} disagree in length")));
        }
        let key = format!("{prefix}.next");
        let next = tensor(t, &key)?.int64_value(&[0]);
        if next < 0 || next as usize >= self.capacity.max(1) || (len < self.capacity && next as usize != len) {
            return Err(bad(format!(
                "tensor {key} = {next} does not fit {len} stored transitions"
            )));
        }
        self.obs[..obs.len()].copy_from_slice(&obs);
        self.actions[..parts[0].len()].copy_from_slice(&parts[0]);
        self.rewards[..len].copy_from_slice(&parts[1]);
        self.next_obs[..parts[2].len()].copy_from_slice(&parts[2]);
        self.dones[..len].copy_from_slice(&parts[3]);
        self.len = len;
        self.next = next as usize;
        Ok(())
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut impl Rng, device: Device) -> Batch {
        let idx: Vec<usize> = (0..n).map(|_| rng.gen_range(0..self.len.max(1))).collect();
        let gather = |src: &[f32], width: usize| -> Tensor {
            let mut v = Vec::with_capacity(n * width);
            for &i in &idx {
                v.extend_from_slice(&src[i * width..(i + 1) * width]);
            }
            Tensor::from_slice(&v).view([n as i64, width as i64]).to_device(device)
        };
        Batch {
            obs: gather(&self.obs, self.obs_dim),
            actions: gather(&self.actions, self.action_dim),
            rewards: gather(&self.rewards, 1),
            next_obs: gather(&self.next_obs, self.obs_dim),
            dones: gather(&self.dones, 1),
        }
    }
}

/// `dst = dst * (1 - tau) + src * tau` over plain memory, element by element what the
/// tensor ops compute (two float32 products and their sum, each rounded once), in one pass
/// instead of three ops and a copy per variable.
fn polyak_f32(tau: f64, dst: &mut [f32], src: &[f32]) {
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = *d * keep + s * take;
    }
}

/// Losses and temperature of one update.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacLosses {
    pub critic: f64,
    pub actor: f64,
    pub alpha: f64,
    pub entropy: f64,
}

/// A SAC agent.
pub struct Sac {
    cfg: SacConfig,
    device: Device,
    actor_vs: nn::VarStore,
    actor: nn::Sequential,
    critic_vs: nn::VarStore,
    q1: nn::Sequential,
    q2: nn::Sequential,
    target_vs: nn::VarStore,
    q1_target: nn::Sequential,
    q2_target: nn::Sequential,
    log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Option<Adam>,
    alpha_vs: nn::VarStore,
    target_entropy: f64,
    rng: ChaCha8Rng,
}

impl Sac {
    /// A new agent on `device`, its networks initialised from `cfg.seed`.
    pub fn new(cfg: SacConfig, device: Device) -> Result<Sac> {
        cfg.validate()?;
        let (o, a) = (cfg.obs_dim, cfg.action_dim);
        let (actor_vs, actor, critic_vs, q1, q2, mut target_vs, q1_target, q2_target) =
            crate::nn::torch::with_torch_seed(cfg.seed, || {
                let actor_vs = nn::VarStore::new(device);
                let actor = mlp(actor_vs.root() / "actor", o, &cfg.hidden, 2 * a);
                let critic_vs = nn::VarStore::new(device);
                let q1 = mlp(critic_vs.root() / "q1", o + a, &cfg.hidden, 1);
                let q2 = mlp(critic_vs.root() / "q2", o + a, &cfg.hidden, 1);
                // The actor's output layer starts near zero: the initial policy is the mean
                // action 0 (for SAC-GMM: the unrefined skill) with a moderate spread.
                let shrunk = tch::no_grad(|| -> Result<()> {
                    for (name, mut t) in actor_vs.variables() {
                        if name.starts_with("actor.out") {
                            t.f_mul_(&Tensor::from(0.01)).map(drop)?;
                        }
                    }
                    Ok(())
                });
                let target_vs = nn::VarStore::new(device);
                let q1_target = mlp(target_vs.root() / "q1", o + a, &cfg.hidden, 1);
                let q2_target = mlp(target_vs.root() / "q2", o + a, &cfg.hidden, 1);
                shrunk.map(|()| (actor_vs, actor, critic_vs, q1, q2, target_vs, q1_target, q2_target))
            })?;
        target_vs.copy(&critic_vs)?;
        target_vs.freeze();
        let alpha_vs = nn::VarStore::new(device);
        let (initial, target_entropy, alpha_lr) = match cfg.alpha {
            AlphaConfig::Fixed { alpha } => (alpha, -(a as f64), None),
            AlphaConfig::Auto {
                initial,
                target_entropy,
                lr,
            } => (initial, target_entropy.unwrap_or(-(a as f64)), Some(lr)),
        };
        if !(initial > 0.0) {
            return Err(Error::arg("SAC config", "alpha must be positive"));
        }
        let log_alpha = alpha_vs.root().var("log_alpha", &[1], nn::Init::Const(initial.ln()));
        let actor_opt = Adam::new(&actor_vs, cfg.actor_lr);
        let critic_opt = Adam::new(&critic_vs, cfg.critic_lr);
        let alpha_opt = alpha_lr.map(|lr| Adam::new(&alpha_vs, lr));
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5ac);
        Ok(Sac {
            cfg,
            device,
            actor_vs,
            actor,
            critic_vs,
            q1,
            q2,
            target_vs,
            q1_target,
            q2_target,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            alpha_vs,
            target_entropy,
            rng,
        })
    }

    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    pub fn device(&self) -> Device {
        self.device
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }

    /// Standard normal noise of `shape` from the agent's own generator (not libtorch's
    /// global one), so runs are reproducible whatever else is running.
    fn noise(&mut self, rows: i64, cols: i64) -> Tensor {
        let v: Vec<f32> = (0..rows * cols)
            .map(|_| self.rng.sample(rand_distr::StandardNormal))
            .collect();
        Tensor::from_slice(&v).view([rows, cols]).to_device(self.device)
    }

    /// Squashed action and its log-probability (reparameterised), with noise `eps`.
    fn sample_action(&self, obs: &Tensor, eps: &Tensor) -> (Tensor, Tensor) {
        let out = self.actor.forward(obs);
        let parts = out.chunk(2, -1);
        let (mean, log_std) = (&parts[0], (&parts[1] + LOG_STD_OFFSET).clamp(LOG_STD_MIN, LOG_STD_MAX));
        let std = log_std.exp();
        let u = mean + &std * eps;
        let a = u.tanh();
        let gauss: Tensor = eps.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let squash: Tensor = (a.square() * -1.0 + 1.0 + 1e-6).log();
        let log_prob = gauss.sum_dim_intlist(-1, true, Kind::Float) - squash.sum_dim_intlist(-1, true, Kind::Float);
        (a, log_prob)
    }

    /// An action in [-1, 1]^action_dim: the mean's tanh when `deterministic`, else a sample.
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Vec<f32>> {
        let t = self.obs_tensor(obs)?;
        // Drawn in both modes, so the generator's stream does not depend on the mode.
        let eps = self.noise(1, self.cfg.action_dim as i64);
        let a = tch::no_grad(|| {
            if deterministic {
                self.mean_action(&t)
            } else {
                self.sample_action(&t, &eps).0
            }
        });
        Ok(Vec::<f32>::try_from(a.to_device(Device::Cpu).flatten(0, -1))?)
    }

    /// The deterministic action (the mean's tanh) without touching the noise generator.
    pub fn deterministic_action(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let t = self.obs_tensor(obs)?;
        let a = tch::no_grad(|| self.mean_action(&t));
        Ok(Vec::<f32>::try_from(a.to_device(Device::Cpu).flatten(0, -1))?)
    }

    /// One observation as a [1, obs_dim] tensor on the agent's device; refuses a wrong size
    /// or non-finite values.
    fn obs_tensor(&self, obs: &[f32]) -> Result<Tensor> {
        if obs.len() != self.cfg.obs_dim || !obs.iter().all(|v| v.is_finite()) {
            return Err(Error::arg(
                "observation",
                format!("expected {} finite values", self.cfg.obs_dim),
            ));
        }
        Ok(Tensor::from_slice(obs)
            .view([1, obs.len() as i64])
            .to_device(self.device))
    }

    fn mean_action(&self, obs: &Tensor) -> Tensor {
        self.actor.forward(obs).chunk(2, -1)[0].tanh()
    }

    fn q(net: &nn::Sequential, obs: &Tensor, actions: &Tensor) -> Tensor {
        net.forward(&Tensor::cat(&[obs, actions], -1))
    }

    /// One gradient step of the critics, the actor and the temperature on a batch sampled
    /// from `buffer`, then the Polyak update of the target critics.
    pub fn update(&mut self, buffer: &ReplayBuffer) -> Result<SacLosses> {
        if buffer.is_empty() {
            return Err(Error::arg("replay buffer", "is empty"));
        }
        let b = buffer.sample(self.cfg.batch_size, &mut self.rng, self.device);
        let alpha = self.log_alpha.exp().detach();
        let (n, ad) = (self.cfg.batch_size as i64, self.cfg.action_dim as i64);
        let (eps_next, eps_now) = (self.noise(n, ad), self.noise(n, ad));
        let target = tch::no_grad(|| {
            let (a2, logp2) = self.sample_action(&b.next_obs, &eps_next);
            let q = Self::q(&self.q1_target, &b.next_obs, &a2).min_other(&Self::q(&self.q2_target, &b.next_obs, &a2));
            let t: Tensor = &b.rewards + (1.0 - &b.dones) * self.cfg.gamma * (q - &alpha * logp2);
            match self.cfg.max_return {
                Some(max) => t.clamp(0.0, max),
                None => t,
            }
        });
        let critic_loss = (Self::q(&self.q1, &b.obs, &b.actions) - &target)
            .square()
            .mean(Kind::Float)
            + (Self::q(&self.q2, &b.obs, &b.actions) - &target)
                .square()
                .mean(Kind::Float);
        self.critic_opt.backward_step(&critic_loss)?;

        // The actor's loss goes through the critics, but only for their input's gradient:
        // frozen, they get no weight gradients, which nothing read (the next critic step
        // zeroes them) and which took about a ninth of an update's multiply-adds (10 of 91
        // million, counted for the drawer's agent: batch 64, two 256-wide layers).
        self.critic_vs.freeze();
        let actor_step = (|| -> Result<(Tensor, Tensor)> {
            let (a, logp) = self.sample_action(&b.obs, &eps_now);
            let q = Self::q(&self.q1, &b.obs, &a).min_other(&Self::q(&self.q2, &b.obs, &a));
            let mut actor_loss = (&alpha * &logp - q).mean(Kind::Float);
            if self.cfg.action_penalty > 0.0 {
                actor_loss = actor_loss
                    + a.square().sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float) * self.cfg.action_penalty;
            }
            self.actor_opt.backward_step(&actor_loss)?;
            Ok((actor_loss, logp))
        })();
        self.critic_vs.unfreeze();
        let (actor_loss, logp) = actor_step?;

        let entropy = -logp.mean(Kind::Float).double_value(&[]);
        if let Some(opt) = &mut self.alpha_opt {
            let alpha_loss = -(&self.log_alpha * (logp.detach() + self.target_entropy)).mean(Kind::Float);
            opt.backward_step(&alpha_loss)?;
        }
        let tau = self.cfg.tau;
        tch::no_grad(|| {
            let src = self.critic_vs.variables();
            for (name, mut t) in self.target_vs.variables() {
                let Some(s) = src.get(&name) else { continue };
                let apart = t.data_ptr() != s.data_ptr() && t.numel() == s.numel();
                // SAFETY: a target critic's variable and the critic's are distinct tensors
                // (checked just above) of two variable stores, neither used elsewhere during
                // the update.
                if apart && let (Some(dst), Some(src)) = unsafe { (cpu_f32(&t), cpu_f32(s)) } {
                    polyak_f32(tau, dst, src);
                } else {
                    t.copy_(&(&t * (1.0 - tau) + s * tau));
                }
            }
        });
        Ok(SacLosses {
            critic: critic_loss.double_value(&[]),
            actor: actor_loss.double_value(&[]),
            alpha: self.alpha(),
            entropy,
        })
    }

    /// Everything a checkpoint needs to continue exactly: the networks, the temperature and
    /// the optimiser states as named tensors under `prefix`.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        out.extend(var_tensors(&format!("{prefix}.actor"), &self.actor_vs));
        out.extend(var_tensors(&format!("{prefix}.critic"), &self.critic_vs));
        out.extend(var_tensors(&format!("{prefix}.critic_target"), &self.target_vs));
        out.extend(var_tensors(&format!("{prefix}.alpha"), &self.alpha_vs));
        out.extend(self.actor_opt.state_tensors(&format!("{prefix}.actor_opt")));
        out.extend(self.critic_opt.state_tensors(&format!("{prefix}.critic_opt")));
        if let Some(opt) = &self.alpha_opt {
            out.extend(opt.state_tensors(&format!("{prefix}.alpha_opt")));
        }
        out
    }

    /// Restores what `state_tensors` saved (the agent must have been built from the same
    /// config).
    pub fn load_state_tensors(&mut self, prefix: &str, t: &BTreeMap<String, Tensor>) -> Result<()> {
        load_var_tensors(&format!("{prefix}.actor"), &self.actor_vs, t)?;
        load_var_tensors(&format!("{prefix}.critic"), &self.critic_vs, t)?;
        load_var_tensors(&format!("{prefix}.critic_target"), &self.target_vs, t)?;
        load_var_tensors(&format!("{prefix}.alpha"), &self.alpha_vs, t)?;
        self.actor_opt.load_state_tensors(&format!("{prefix}.actor_opt"), t)?;
        self.critic_opt.load_state_tensors(&format!("{prefix}.critic_opt"), t)?;
        if let Some(opt) = &mut self.alpha_opt {
            opt.load_state_tensors(&format!("{prefix}.alpha_opt"), t)?;
        }
        Ok(())
    }

    /// The agent's noise generator, for checkpoints.
    pub fn rng_state(&self) -> RngState {
        RngState::of(&self.rng)
    }

    pub fn set_rng_state(&mut self, s: &RngState) {
        self.rng = s.restore();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The target critics' update over plain memory must be the tensor expression it
    /// replaced to the bit, or trained jobs would change.
    #[test]
    fn the_polyak_update_in_plain_memory_is_the_tensor_expression_to_the_bit() {
        let n = 100_000;
        let dst: Vec<f32> = (0..n)
            .map(|i| ((i as f64 * 0.754_877_666).fract() as f32 - 0.5) * 0.2)
            .collect();
        let src: Vec<f32> = (0..n)
            .map(|i| ((i as f64 * 0.569_840_291).fract() as f32 - 0.5) * 0.2)
            .collect();
        for tau in [0.005, 0.01, 0.3] {
            let (t, s) = (Tensor::from_slice(&dst), Tensor::from_slice(&src));
            let want: Vec<f32> = Vec::try_from(&t * (1.0 - tau) + &s * tau).unwrap();
            let mut got = dst.clone();
            polyak_f32(tau, &mut got, &src);
            let differ = got
                .iter()
                .zip(&want)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "tau {tau}: {differ} of {n} values differ");
        }
    }

    /// A one-step bandit with a known optimum: reward -(a - 0.4)^2, the observation carries
    /// no information. SAC must put its deterministic action near 0.4.
    #[test]
    fn sac_learns_a_bandit_with_a_known_optimum() {
        let cfg = SacConfig {
            obs_dim: 1,
            action_dim: 1,
            hidden: vec![32, 32],
            batch_size: 64,
            actor_lr: 3e-3,
            critic_lr: 3e-3,
            alpha: AlphaConfig::Fixed { alpha: 0.005 },
            replay_capacity: 5000,
            seed: 1,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(cfg, Device::Cpu).unwrap();
        let mut buf = ReplayBuffer::new(1, 1, 5000);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for step in 0..1500 {
            let a = if step < 200 {
                vec![rng.gen_range(-1.0..1.0)]
            } else {
                sac.act(&[0.0], false).unwrap()
            };
            let r = -(a[0] - 0.4).powi(2);
            buf.push(&[0.0], &a, r, &[0.0], true).unwrap();
            if step >= 200 {
                sac.update(&buf).unwrap();
            }
        }
        let a = sac.act(&[0.0], true).unwrap()[0];
        assert!((a - 0.4).abs() < 0.1, "deterministic action {a}, optimum 0.4");
    }

    #[test]
    fn auto_temperature_moves_toward_the_target_entropy() {
        let cfg = SacConfig {
            hidden: vec![16],
            batch_size: 16,
            alpha: AlphaConfig::Auto {
                initial: 1.0,
                target_entropy: Some(-5.0),
                lr: 0.05,
            },
            ..SacConfig::default()
        };
        let mut sac = Sac::new(cfg, Device::Cpu).unwrap();
        let mut buf = ReplayBuffer::new(1, 1, 100);
        for i in 0..50 {
            buf.push(&[i as f32 / 50.0], &[0.0], 0.0, &[0.0], true).unwrap();
        }
        let before = sac.alpha();
        for _ in 0..50 {
            sac.update(&buf).unwrap();
        }
        // The policy's entropy is far above -5, so alpha must fall.
        assert!(sac.alpha() < before * 0.5, "alpha {before} -> {}", sac.alpha());
    }

    #[test]
    fn replay_buffer_wraps_and_refuses_bad_transitions() {
        let mut buf = ReplayBuffer::new(2, 1, 3);
        for i in 0..5 {
            buf.push(&[i as f32, 0.0], &[0.5], i as f32, &[0.0, 1.0], false)
                .unwrap();
        }
        assert_eq!(buf.len(), 3);
        assert_eq!(buf.rewards, vec![3.0, 4.0, 2.0]);
        assert!(buf.push(&[f32::NAN, 0.0], &[0.5], 0.0, &[0.0, 0.0], false).is_err());
        assert!(buf.push(&[0.0], &[0.5], 0.0, &[0.0, 0.0], false).is_err());
        let b = buf.sample(8, &mut ChaCha8Rng::seed_from_u64(0), Device::Cpu);
        assert_eq!(b.obs.size(), vec![8, 2]);
        assert_eq!(b.actions.size(), vec![8, 1]);
    }

    /// The actor step freezes the critics while its loss goes through them; they must come out
    /// of it trainable, or the critics would stop learning after the first update.
    #[test]
    fn the_critics_keep_learning_after_the_actor_steps_through_them() {
        let cfg = SacConfig {
            hidden: vec![8],
            batch_size: 16,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(cfg, Device::Cpu).unwrap();
        let mut buf = ReplayBuffer::new(1, 1, 64);
        for i in 0..64 {
            buf.push(&[i as f32 / 64.0], &[0.1], (i % 3) as f32, &[0.0], i % 5 == 0)
                .unwrap();
        }
        let critics = |sac: &Sac| -> Vec<(String, Vec<f32>)> {
            let mut v: Vec<_> = sac
                .critic_vs
                .variables()
                .into_iter()
                .map(|(name, t)| (name, Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()))
                .collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        for _ in 0..3 {
            let before = critics(&sac);
            sac.update(&buf).unwrap();
            for (name, t) in sac.critic_vs.variables() {
                assert!(t.requires_grad(), "critic variable {name} left frozen");
            }
            for ((name, b), (_, a)) in before.iter().zip(critics(&sac)) {
                assert_ne!(b, &a, "critic variable {name} did not move in an update");
            }
        }
    }

    #[test]
    fn same_seed_same_actions() {
        let cfg = SacConfig {
            hidden: vec![8],
            ..SacConfig::default()
        };
        let run = |cfg: &SacConfig| {
            let mut sac = Sac::new(cfg.clone(), Device::Cpu).unwrap();
            let mut buf = ReplayBuffer::new(1, 1, 64);
            for i in 0..64 {
                buf.push(&[i as f32 / 64.0], &[0.1], (i % 3) as f32, &[0.0], i % 5 == 0)
                    .unwrap();
            }
            for _ in 0..5 {
                sac.update(&buf).unwrap();
            }
            (sac.act(&[0.3], true).unwrap(), sac.act(&[0.3], false).unwrap())
        };
        assert_eq!(run(&cfg), run(&cfg));
    }
}
