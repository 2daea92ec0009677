//! Adam with its state in plain named tensors, so a checkpoint can save and restore it
//! exactly (libtorch's optimiser state is not reachable through tch).
use std::collections::BTreeMap;

use tch::{Kind, Tensor, nn};

use crate::data::checkpoint::tensor;
use crate::error::{Error, Result};

/// Adam over the trainable variables of one variable store.
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Trainable variables by name, in name order.
    vars: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Per variable, where the CPU step keeps `v / c2` while libtorch takes its square root
    /// (made at the first step).
    scratch: Vec<Option<Tensor>>,
    steps: i64,
}

impl Adam {
    /// Adam (betas 0.9, 0.999, eps 1e-8) over every trainable variable of `vs`.
    pub fn new(vs: &nn::VarStore, lr: f64) -> Adam {
        let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        let vars: Vec<(String, Tensor)> = vars.into_iter().collect();
        let zeros = |t: &Tensor| t.zeros_like().detach();
        let m = vars.iter().map(|(_, t)| zeros(t)).collect();
        let v = vars.iter().map(|(_, t)| zeros(t)).collect();
        let scratch = vars.iter().map(|_| None).collect();
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            vars,
            m,
            v,
            scratch,
            steps: 0,
        }
    }

    /// Zeroes the gradients, back-propagates `loss` and takes one step; libtorch's errors
    /// are returned.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        for (_, t) in &mut self.vars {
            let mut g = t.grad();
            if g.defined() {
                g.f_zero_().map(drop)?;
            }
        }
        loss.f_backward()?;
        self.steps += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.steps as i32);
        let c2 = 1.0 - b2.powi(self.steps as i32);
        let k = AdamScalars::new(b1, b2, c1, c2, self.eps, self.lr);
        tch::no_grad(|| -> Result<()> {
            let moments = self.m.iter_mut().zip(self.v.iter_mut());
            for (((_, t), (m, v)), scratch) in self.vars.iter_mut().zip(moments).zip(self.scratch.iter_mut()) {
                let g = t.grad();
                if !g.defined() {
                    continue;
                }
                if fused_step(k, t, &g, m, v, scratch)? {
                    continue;
                }
                // In place, op for op what `m * b1 + g * (1 - b1)` and the rest computed out of
                // place (the same kernels, so the same values to the bit), without their
                // temporaries and the copies back into m and v.
                m.f_mul_scalar_(b1).map(drop)?;
                m.f_add_(&g.f_mul_scalar(1.0 - b1)?).map(drop)?;
                let mut g2 = g.f_square()?;
                g2.f_mul_scalar_(1.0 - b2).map(drop)?;
                v.f_mul_scalar_(b2).map(drop)?;
                v.f_add_(&g2).map(drop)?;
                let mut denom = v.f_div_scalar(c2)?;
                denom.f_sqrt_().map(drop)?;
                denom.f_add_scalar_(self.eps).map(drop)?;
                let mut step = m.f_div_scalar(c1)?;
                step.f_div_(&denom).map(drop)?;
                step.f_mul_scalar_(self.lr).map(drop)?;
                t.f_sub_(&step).map(drop)?;
            }
            Ok(())
        })
    }

    /// The state as named tensors (`{prefix}.m.{var}`, `{prefix}.v.{var}`, `{prefix}.steps`).
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.vars.len() + 1);
        for ((name, _), (m, v)) in self.vars.iter().zip(self.m.iter().zip(&self.v)) {
            out.push((format!("{prefix}.m.{name}"), m.shallow_clone()));
            out.push((format!("{prefix}.v.{name}"), v.shallow_clone()));
        }
        out.push((format!("{prefix}.steps"), Tensor::from_slice(&[self.steps])));
        out
    }

    /// Restores the state written by `state_tensors`; every entry must be there with the
    /// right shape.
    pub fn load_state_tensors(&mut self, prefix: &str, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        let mut ms = Vec::with_capacity(self.vars.len());
        let mut vs = Vec::with_capacity(self.vars.len());
        for ((name, _), (m, v)) in self.vars.iter().zip(self.m.iter().zip(&self.v)) {
            ms.push(tensor_like(tensors, &format!("{prefix}.m.{name}"), m)?);
            vs.push(tensor_like(tensors, &format!("{prefix}.v.{name}"), v)?);
        }
        let steps = tensor(tensors, &format!("{prefix}.steps"))?
            .to_kind(Kind::Int64)
            .int64_value(&[0]);
        tch::no_grad(|| {
            for (dst, src) in self.m.iter_mut().zip(&ms).chain(self.v.iter_mut().zip(&vs)) {
                dst.copy_(src);
            }
        });
        self.steps = steps;
        Ok(())
    }
}

/// A CPU float32 tensor's elements as a mutable slice (None for any other tensor: on a GPU,
/// in another kind or not contiguous, where the tensor ops run instead).
///
/// # Safety
/// Nothing else may read or write the tensor's storage while the slice lives, and the tensor
/// must not be resized meanwhile.
pub(crate) unsafe fn cpu_f32<'a>(t: &'a Tensor) -> Option<&'a mut [f32]> {
    if !is_cpu_f32(t) {
        return None;
    }
    let n = t.numel();
    let ptr = t.data_ptr() as *mut f32;
    if n == 0 || ptr.is_null() {
        return None;
    }
    // SAFETY: a contiguous CPU float tensor of n elements stores them at `ptr`, and the
    // caller keeps every other access away while the slice lives.
    Some(unsafe { std::slice::from_raw_parts_mut(ptr, n) })
}

/// `cpu_f32` of three tensors checked beforehand.
///
/// # Safety
/// As for `cpu_f32`, and the three must be distinct tensors.
unsafe fn three_slices<'a>(ts: [&'a Tensor; 3]) -> Result<[&'a mut [f32]; 3]> {
    // SAFETY: the caller's promise.
    match ts.map(|x| unsafe { cpu_f32(x) }) {
        [Some(a), Some(b), Some(c)] => Ok([a, b, c]),
        _ => Err(Error::arg("Adam step", "a tensor left the CPU during the step")),
    }
}

/// Whether `t` is a defined, contiguous float32 tensor on the CPU.
fn is_cpu_f32(t: &Tensor) -> bool {
    t.defined() && t.device() == tch::Device::Cpu && t.kind() == Kind::Float && t.is_contiguous()
}

/// Whether no two of the pointers are the same (slices of distinct tensors).
fn distinct(ptrs: &[*const f32]) -> bool {
    ptrs.iter()
        .enumerate()
        .all(|(i, p)| ptrs[i + 1..].iter().all(|q| q != p))
}

/// Adam's constants as float32, as libtorch converts a double scalar for a float tensor.
#[derive(Clone, Copy)]
struct AdamScalars {
    b1: f32,
    one_minus_b1: f32,
    b2: f32,
    one_minus_b2: f32,
    c1: f32,
    c2: f32,
    eps: f32,
    lr: f32,
}

impl AdamScalars {
    fn new(b1: f64, b2: f64, c1: f64, c2: f64, eps: f64, lr: f64) -> Self {
        AdamScalars {
            b1: b1 as f32,
            one_minus_b1: (1.0 - b1) as f32,
            b2: b2 as f32,
            one_minus_b2: (1.0 - b2) as f32,
            c1: c1 as f32,
            c2: c2 as f32,
            eps: eps as f32,
            lr: lr as f32,
        }
    }
}

/// One Adam step over plain memory for a CPU float32 variable, element by element what the
/// tensor ops of `backward_step` compute, in two passes and one libtorch op instead of
/// fourteen ops over the tensors. Each multiply, add and divide is float32 rounded once, as
/// libtorch's kernels round them (Rust fuses no multiply-add). The square root stays
/// libtorch's: where it is built with MKL it takes VML's, which rounds about one float in six
/// otherwise than a correctly rounded square root (a million values checked). Returns
/// false, having done nothing, for any other tensor (on a GPU, say), where the tensor ops run.
fn fused_step(
    k: AdamScalars,
    t: &Tensor,
    g: &Tensor,
    m: &Tensor,
    v: &Tensor,
    scratch: &mut Option<Tensor>,
) -> Result<bool> {
    // Checked before the scratch is made: a variable the tensor ops step (on a GPU, say)
    // gets none, where it would only take memory.
    let n = t.numel();
    if ![t, g, m, v].iter().all(|x| is_cpu_f32(x) && x.numel() == n) {
        return Ok(false);
    }
    let denom = match scratch {
        Some(d) => d,
        None => scratch.insert(v.f_empty_like()?),
    };
    let all = [t, g, m, v, &*denom];
    if !is_cpu_f32(denom) || !distinct(&all.map(|x| x.data_ptr() as *const f32)) {
        return Ok(false);
    }
    // SAFETY: the five tensors are distinct (the variable, its gradient, the two moments and
    // the scratch this optimiser allocated), each a contiguous CPU float tensor of n
    // elements, and nothing else touches them during the step; each pass's slices end
    // before the next libtorch op on them. The gradient is only read.
    let Some(g) = (unsafe { cpu_f32(g) }) else {
        return Ok(false);
    };
    let [m_s, v_s, d_s] = unsafe { three_slices([m, v, &*denom]) }?;
    for (((&g, m), v), d) in g.iter().zip(m_s.iter_mut()).zip(v_s.iter_mut()).zip(d_s.iter_mut()) {
        *m = *m * k.b1 + g * k.one_minus_b1;
        *v = *v * k.b2 + (g * g) * k.one_minus_b2;
        *d = *v / k.c2;
    }
    denom.f_sqrt_().map(drop)?;
    // SAFETY: as above.
    let [t_s, m_s, d_s] = unsafe { three_slices([t, m, &*denom]) }?;
    for ((t, &m), &d) in t_s.iter_mut().zip(m_s.iter()).zip(d_s.iter()) {
        *t -= ((m / k.c1) / (d + k.eps)) * k.lr;
    }
    Ok(true)
}

/// The tensor `key`, which must have the shape of `like`, in `like`'s kind and device.
fn tensor_like(tensors: &BTreeMap<String, Tensor>, key: &str, like: &Tensor) -> Result<Tensor> {
    let t = tensor(tensors, key)?;
    if t.size() != like.size() {
        return Err(Error::arg(
            "checkpoint",
            format!("tensor {key} has shape {:?}, expected {:?}", t.size(), like.size()),
        ));
    }
    Ok(t.to_kind(like.kind()).to_device(like.device()))
}

/// The variables of `vs` as named tensors under `prefix`.
pub fn var_tensors(prefix: &str, vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    vars.into_iter()
        .map(|(k, t)| (format!("{prefix}.{k}"), t.detach().shallow_clone()))
        .collect()
}

/// Copies the tensors saved by `var_tensors` back into `vs`; every variable must be there
/// with its shape.
pub fn load_var_tensors(prefix: &str, vs: &nn::VarStore, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
    let mut pairs = Vec::new();
    for (name, t) in vs.variables() {
        let src = tensor_like(tensors, &format!("{prefix}.{name}"), &t)?;
        pairs.push((t, src));
    }
    tch::no_grad(|| {
        for (mut dst, src) in pairs {
            dst.copy_(&src);
        }
    });
    Ok(())
}

/// A network's weights (`{prefix}.net.*`) and its optimiser's state (`{prefix}.opt.*`).
pub fn net_state_tensors(prefix: &str, vs: &nn::VarStore, opt: &Adam) -> Vec<(String, Tensor)> {
    let mut out = var_tensors(&format!("{prefix}.net"), vs);
    out.extend(opt.state_tensors(&format!("{prefix}.opt")));
    out
}

/// Restores what `net_state_tensors` saved.
pub fn load_net_state(prefix: &str, vs: &nn::VarStore, opt: &mut Adam, t: &BTreeMap<String, Tensor>) -> Result<()> {
    load_var_tensors(&format!("{prefix}.net"), vs, t)?;
    opt.load_state_tensors(&format!("{prefix}.opt"), t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// The step was written out of place (`m.copy_(m * b1 + g * (1 - b1))` and so on); the
    /// CPU step over plain memory (`fused_step`) must give its values to the bit, or trained
    /// jobs would change. (It fails with Rust's correctly rounded square root in place of
    /// libtorch's.)
    #[test]
    fn an_adam_step_in_place_is_the_out_of_place_formula_to_the_bit() {
        let make = || {
            let vs = nn::VarStore::new(Device::Cpu);
            let init: Vec<f32> = (0..4096).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
            let x = vs.root().var_copy("x", &Tensor::from_slice(&init));
            (vs, x)
        };
        let target: Vec<f32> = (0..4096).map(|i| ((i * 53 % 89) as f32 / 30.0) - 1.5).collect();
        let target = Tensor::from_slice(&target);
        let loss = |x: &Tensor, step: usize| ((x - &target).square() * (1.0 + step as f64 / 7.0)).sum(Kind::Float);
        let (vs, x) = make();
        let mut opt = Adam::new(&vs, 3e-3);
        let (_vs_ref, x_ref) = make();
        let (mut m, mut v) = (x_ref.zeros_like(), x_ref.zeros_like());
        let (b1, b2, eps, lr) = (0.9f64, 0.999f64, 1e-8, 3e-3);
        for step in 1..=50 {
            opt.backward_step(&loss(&x, step)).unwrap();
            let mut g = x_ref.grad();
            if g.defined() {
                let _ = g.zero_();
            }
            loss(&x_ref, step).backward();
            tch::no_grad(|| {
                let g = x_ref.grad();
                let (c1, c2) = (1.0 - b1.powi(step as i32), 1.0 - b2.powi(step as i32));
                m.copy_(&(&m * b1 + &g * (1.0 - b1)));
                v.copy_(&(&v * b2 + g.square() * (1.0 - b2)));
                let update = (&m / c1) / ((&v / c2).sqrt() + eps) * lr;
                let _ = x_ref.shallow_clone().g_sub_(&update);
            });
        }
        assert!(x.equal(&x_ref), "the weights differ");
        assert!(opt.m[0].equal(&m) && opt.v[0].equal(&v), "the moments differ");
    }

    #[test]
    fn adam_minimises_a_quadratic_and_its_state_round_trips() {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[2], nn::Init::Const(3.0));
        let mut opt = Adam::new(&vs, 0.1);
        for _ in 0..300 {
            let loss = (&x - Tensor::from_slice(&[1.0f32, -2.0])).square().sum(Kind::Float);
            opt.backward_step(&loss).unwrap();
        }
        let got: Vec<f32> = Vec::try_from(x.detach()).unwrap();
        assert!((got[0] - 1.0).abs() < 1e-2 && (got[1] + 2.0).abs() < 1e-2, "{got:?}");

        let saved: BTreeMap<String, Tensor> = opt.state_tensors("opt").into_iter().collect();
        let vs2 = nn::VarStore::new(Device::Cpu);
        let _x2 = vs2.root().var("x", &[2], nn::Init::Const(0.0));
        let mut opt2 = Adam::new(&vs2, 0.1);
        opt2.load_state_tensors("opt", &saved).unwrap();
        assert_eq!(opt2.steps, 300);
        assert!(opt2.m[0].equal(&opt.m[0]) && opt2.v[0].equal(&opt.v[0]));
        assert!(opt2.load_state_tensors("other", &saved).is_err());
    }
}
