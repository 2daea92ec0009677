//! Gaussian mixture regression: the distribution of the last dimensions of a mixture given
//! the first ones. For a skill, velocity given position:
//! `xdot = sum_k h_k(x) [mu_k^v + S_k^vx (S_k^xx)^-1 (x - mu_k^x)]`,
//! `h_k(x) = pi_k N(x | mu_k^x, S_k^xx) / sum_j pi_j N(x | mu_j^x, S_j^xx)`.
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::linalg;
use crate::skill::gmm::Gmm;

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Largest input and output dimension GMR queries handle without allocating.
const MAX_DIM: usize = 8;

/// The conditional distribution of the outputs at one input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conditional {
    pub mean: Vec<f64>,
    /// Row-major (out x out).
    pub covariance: Vec<f64>,
    /// h_k(x), the responsibility of each component at the input.
    pub weights: Vec<f64>,
}

#[derive(Clone, Debug)]
struct Component {
    /// log pi_k - log of the input marginal's normaliser.
    log_norm: f64,
    mu_in: Vec<f64>,
    /// Inverse Cholesky factor of S_k^xx.
    linv_in: Vec<f64>,
    mu_out: Vec<f64>,
    /// S_k^vx (S_k^xx)^-1, out x in.
    gain: Vec<f64>,
    /// S_k^vv - S_k^vx (S_k^xx)^-1 S_k^xv, out x out.
    cond_cov: Vec<f64>,
}

/// A mixture prepared for fast conditioning of its last `out_dim` dimensions on its first
/// `in_dim` ones. Queries do not allocate.
#[derive(Clone, Debug)]
pub struct Gmr {
    in_dim: usize,
    out_dim: usize,
    components: Vec<Component>,
}

impl Gmr {
    /// Prepares `gmm` to condition dimensions `in_dim..` on `0..in_dim`.
    pub fn new(gmm: &Gmm, in_dim: usize) -> Result<Self> {
        let d = gmm.dim();
        if in_dim == 0 || in_dim >= d || in_dim > MAX_DIM || d - in_dim > MAX_DIM {
            return Err(Error::arg(
                "GMR split",
                format!(
                    "cannot condition {} of {d} dimensions on {in_dim} (each side 1..={MAX_DIM})",
                    d.saturating_sub(in_dim)
                ),
            ));
        }
        let out_dim = d - in_dim;
        let mut components = Vec::with_capacity(gmm.n_components());
        for c in 0..gmm.n_components() {
            let s = gmm.covariance(c);
            let mu = gmm.mean(c);
            let block = |r0: usize, c0: usize, rows: usize, cols: usize| -> Vec<f64> {
                let mut b = Vec::with_capacity(rows * cols);
                for i in 0..rows {
                    for j in 0..cols {
                        b.push(s[(r0 + i) * d + c0 + j]);
                    }
                }
                b
            };
            let s_ii = block(0, 0, in_dim, in_dim);
            let s_oi = block(in_dim, 0, out_dim, in_dim);
            let s_io = block(0, in_dim, in_dim, out_dim);
            let s_oo = block(in_dim, in_dim, out_dim, out_dim);
            let mut l = vec![0.0; in_dim * in_dim];
            if !linalg::cholesky(&s_ii, in_dim, &mut l) {
                return Err(Error::Numerical(format!(
                    "input covariance of component {c} is not positive definite"
                )));
            }
            let mut linv_in = vec![0.0; in_dim * in_dim];
            linalg::invert_lower(&l, in_dim, &mut linv_in);
            let inv_ii = linalg::spd_inverse(&s_ii, in_dim)
                .ok_or_else(|| Error::Numerical(format!("input covariance of component {c} is singular")))?;
            let mut gain = vec![0.0; out_dim * in_dim];
            linalg::matmul(&s_oi, &inv_ii, out_dim, in_dim, in_dim, &mut gain);
            let mut reduce = vec![0.0; out_dim * out_dim];
            linalg::matmul(&gain, &s_io, out_dim, in_dim, out_dim, &mut reduce);
            let cond_cov = s_oo.iter().zip(&reduce).map(|(a, b)| a - b).collect();
            components.push(Component {
                log_norm: gmm.weights()[c].ln()
                    - 0.5 * (in_dim as f64 * LN_2PI + linalg::log_det_from_cholesky(&l, in_dim)),
                mu_in: mu[..in_dim].to_vec(),
                linv_in,
                mu_out: mu[in_dim..].to_vec(),
                gain,
                cond_cov,
            });
        }
        Ok(Gmr {
            in_dim,
            out_dim,
            components,
        })
    }

    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// log h_k(x) up to a shared constant, and the component's conditional mean at x.
    #[inline(always)]
    fn component_at(&self, c: &Component, x: &[f64], mean: &mut [f64; MAX_DIM]) -> f64 {
        let mut delta = [0.0f64; MAX_DIM];
        for j in 0..self.in_dim {
            delta[j] = x[j] - c.mu_in[j];
        }
        let q = match self.in_dim {
            3 => linalg::mahalanobis_sq(linalg::Fixed::<3>, &c.linv_in, &delta),
            n => linalg::mahalanobis_sq(linalg::Dynamic(n), &c.linv_in, &delta),
        };
        for i in 0..self.out_dim {
            let g = &c.gain[i * self.in_dim..(i + 1) * self.in_dim];
            let mut v = c.mu_out[i];
            for j in 0..self.in_dim {
                v += g[j] * delta[j];
            }
            mean[i] = v;
        }
        c.log_norm - 0.5 * q
    }

    /// Conditional mean of the outputs at `x`, written into `out`. Allocation-free: one pass
    /// over the components with a running log-sum-exp.
    pub fn mean_into(&self, x: &[f64], out: &mut [f64]) {
        debug_assert_eq!(x.len(), self.in_dim);
        debug_assert_eq!(out.len(), self.out_dim);
        let mut acc = [0.0f64; MAX_DIM];
        let mut mean_k = [0.0f64; MAX_DIM];
        let mut max = f64::NEG_INFINITY;
        let mut total = 0.0;
        for c in &self.components {
            let lw = self.component_at(c, x, &mut mean_k);
            if lw > max {
                // Rescale what was accumulated to the new maximum.
                let scale = if max == f64::NEG_INFINITY {
                    0.0
                } else {
                    (max - lw).exp()
                };
                total *= scale;
                acc[..self.out_dim].iter_mut().for_each(|a| *a *= scale);
                max = lw;
            }
            let w = (lw - max).exp();
            total += w;
            for i in 0..self.out_dim {
                acc[i] += w * mean_k[i];
            }
        }
        for i in 0..self.out_dim {
            out[i] = if total > 0.0 { acc[i] / total } else { 0.0 };
        }
    }

    /// The full conditional distribution at `x`: mean, covariance (moment-matched over the
    /// components) and the components' responsibilities.
    pub fn conditional(&self, x: &[f64]) -> Conditional {
        let (o, k) = (self.out_dim, self.components.len());
        let mut means = vec![[0.0f64; MAX_DIM]; k];
        let mut logw = vec![0.0; k];
        for (c, comp) in self.components.iter().enumerate() {
            logw[c] = self.component_at(comp, x, &mut means[c]);
        }
        let max = logw.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut weights: Vec<f64> = logw.iter().map(|l| (l - max).exp()).collect();
        let total: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= total);
        let mut mean = vec![0.0; o];
        for (w, m) in weights.iter().zip(&means) {
            for i in 0..o {
                mean[i] += w * m[i];
            }
        }
        // Cov = sum_k h_k (S_k + m_k m_k') - m m'
        let mut covariance = vec![0.0; o * o];
        for ((w, m), comp) in weights.iter().zip(&means).zip(&self.components) {
            for i in 0..o {
                for j in 0..o {
                    covariance[i * o + j] += w * (comp.cond_cov[i * o + j] + (m[i] - mean[i]) * (m[j] - mean[j]));
                }
            }
        }
        Conditional {
            mean,
            covariance,
            weights,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_gaussian_conditional_matches_closed_form() {
        // 1-D input, 1-D output: mean mu_y + s_xy/s_xx (x - mu_x); var s_yy - s_xy^2/s_xx.
        let g = Gmm::new(2, vec![1.0], vec![1.0, 2.0], vec![2.0, 0.8, 0.8, 1.0]).unwrap();
        let gmr = Gmr::new(&g, 1).unwrap();
        let c = gmr.conditional(&[3.0]);
        assert!((c.mean[0] - (2.0 + 0.4 * 2.0)).abs() < 1e-12);
        assert!((c.covariance[0] - (1.0 - 0.64 / 2.0)).abs() < 1e-12);
        let mut m = [0.0];
        gmr.mean_into(&[3.0], &mut m);
        assert!((m[0] - c.mean[0]).abs() < 1e-12);
    }

    #[test]
    fn far_from_every_component_stays_finite() {
        let g = Gmm::new(
            2,
            vec![0.5, 0.5],
            vec![0.0, 1.0, 10.0, -1.0],
            vec![0.01, 0.0, 0.0, 1.0, 0.01, 0.0, 0.0, 1.0],
        )
        .unwrap();
        let gmr = Gmr::new(&g, 1).unwrap();
        let mut m = [0.0];
        gmr.mean_into(&[1e4], &mut m);
        assert!(m[0].is_finite());
        assert!((m[0] + 1.0).abs() < 1e-9, "the nearer component wins: {}", m[0]);
        gmr.mean_into(&[-1e4], &mut m);
        assert!((m[0] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_split() {
        let g = Gmm::new(2, vec![1.0], vec![0.0, 0.0], vec![1.0, 0.0, 0.0, 1.0]).unwrap();
        assert!(Gmr::new(&g, 0).is_err());
        assert!(Gmr::new(&g, 2).is_err());
    }
}
