//! Full-covariance Gaussian mixtures fitted by expectation-maximisation.
//!
//! EM starts from k-means++ seeding refined by a few Lloyd iterations, runs several restarts
//! and keeps the best log-likelihood. The E-step works in log space (log-sum-exp). The
//! covariance floor is a weak inverse-Wishart prior: the M-step sets
//! `S_k = (scatter_k + lambda I) / N_k` with `lambda = cov_floor * n / K`, so a component
//! with a fair share of the data gets about `cov_floor` added to its variances, a starving
//! component widens instead of collapsing, and EM increases the penalised log-likelihood
//! `log p(X) - lambda/2 * sum_k tr(S_k^-1)` at every iteration (that is what `history` holds).
use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::linalg::{self, Dim, with_dim};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// A Gaussian mixture over `dim`-dimensional points: weights, means (k x dim, row-major) and
/// full covariances (k x dim x dim, row-major).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gmm {
    dim: usize,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
}

impl Gmm {
    /// A mixture from its parameters; checks sizes, finiteness, weights summing to one and
    /// positive-definite symmetric covariances.
    pub fn new(dim: usize, weights: Vec<f64>, means: Vec<f64>, covariances: Vec<f64>) -> Result<Self> {
        let k = weights.len();
        if dim == 0 || k == 0 {
            return Err(Error::arg("mixture", "needs at least one dimension and one component"));
        }
        if means.len() != k * dim || covariances.len() != k * dim * dim {
            return Err(Error::arg(
                "mixture",
                format!(
                    "{k} components of dimension {dim} need {} mean and {} covariance values, got {} and {}",
                    k * dim,
                    k * dim * dim,
                    means.len(),
                    covariances.len()
                ),
            ));
        }
        if weights.iter().chain(&means).chain(&covariances).any(|v| !v.is_finite()) {
            return Err(Error::arg("mixture", "parameters must be finite"));
        }
        let total: f64 = weights.iter().sum();
        if weights.iter().any(|&w| w < 0.0) || (total - 1.0).abs() > 1e-6 {
            return Err(Error::arg(
                "mixture",
                format!("weights must be >= 0 and sum to 1 (sum {total})"),
            ));
        }
        let mut l = vec![0.0; dim * dim];
        for c in 0..k {
            let s = &covariances[c * dim * dim..(c + 1) * dim * dim];
            for i in 0..dim {
                for j in 0..i {
                    let (a, b) = (s[i * dim + j], s[j * dim + i]);
                    if (a - b).abs() > 1e-9 * (1.0 + a.abs().max(b.abs())) {
                        return Err(Error::arg("mixture", format!("covariance {c} is not symmetric")));
                    }
                }
            }
            if !linalg::cholesky(s, dim, &mut l) {
                return Err(Error::arg(
                    "mixture",
                    format!("covariance {c} is not positive definite"),
                ));
            }
        }
        let weights = weights.iter().map(|w| w / total).collect();
        Ok(Gmm {
            dim,
            weights,
            means,
            covariances,
        })
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn n_components(&self) -> usize {
        self.weights.len()
    }

    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    pub fn mean(&self, k: usize) -> &[f64] {
        &self.means[k * self.dim..(k + 1) * self.dim]
    }

    pub fn covariance(&self, k: usize) -> &[f64] {
        let dd = self.dim * self.dim;
        &self.covariances[k * dd..(k + 1) * dd]
    }

    /// All means, row-major (k x dim).
    pub fn means(&self) -> &[f64] {
        &self.means
    }

    /// Mutable means, for refinement agents that shift them. Covariances stay untouched.
    pub fn means_mut(&mut self) -> &mut [f64] {
        &mut self.means
    }

    /// Number of free parameters: (K-1) weights, K*d means, K*d(d+1)/2 covariance entries.
    pub fn n_free_parameters(&self) -> usize {
        let (k, d) = (self.n_components(), self.dim);
        k - 1 + k * d + k * d * (d + 1) / 2
    }

    /// log p(x) for one point.
    pub fn log_pdf(&self, x: &[f64]) -> f64 {
        let pre = Precomputed::new(self).expect("a constructed Gmm has positive-definite covariances");
        let mut scratch = vec![0.0; self.n_components()];
        with_dim!(self.dim, d => pre.log_pdf_row(d, &self.means, x, &mut scratch))
    }

    /// Total log-likelihood of `data` (n x dim, row-major).
    pub fn log_likelihood(&self, data: &[f64]) -> Result<f64> {
        check_data(data, self.dim, 1)?;
        let pre =
            Precomputed::new(self).ok_or_else(|| Error::Numerical("covariance is not positive definite".into()))?;
        let mut scratch = vec![0.0; self.n_components()];
        Ok(with_dim!(self.dim, d => {
            data.chunks_exact(self.dim)
                .map(|x| pre.log_pdf_row(d, &self.means, x, &mut scratch))
                .sum::<f64>()
        }))
    }

    /// Bayesian information criterion on `data`: -2 log L + p ln n.
    pub fn bic(&self, data: &[f64]) -> Result<f64> {
        let n = data.len() / self.dim;
        Ok(bic(self.log_likelihood(data)?, self.n_free_parameters(), n))
    }

    /// `n` points drawn from the mixture (n x dim, row-major).
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Vec<f64> {
        let d = self.dim;
        let chol: Vec<Vec<f64>> = (0..self.n_components())
            .map(|c| {
                let mut l = vec![0.0; d * d];
                linalg::cholesky(self.covariance(c), d, &mut l);
                l
            })
            .collect();
        let mut out = Vec::with_capacity(n * d);
        let mut z = vec![0.0; d];
        for _ in 0..n {
            let u: f64 = rng.r#gen();
            let mut acc = 0.0;
            let mut c = self.n_components() - 1;
            for (i, w) in self.weights.iter().enumerate() {
                acc += w;
                if u < acc {
                    c = i;
                    break;
                }
            }
            for zi in z.iter_mut() {
                *zi = rng.sample(StandardNormal);
            }
            let l = &chol[c];
            for i in 0..d {
                let mut v = self.mean(c)[i];
                for j in 0..=i {
                    v += l[i * d + j] * z[j];
                }
                out.push(v);
            }
        }
        out
    }
}

pub(crate) fn bic(log_likelihood: f64, n_params: usize, n: usize) -> f64 {
    -2.0 * log_likelihood + n_params as f64 * (n as f64).ln()
}

fn check_data(data: &[f64], dim: usize, min_rows: usize) -> Result<usize> {
    if dim == 0 || data.len() % dim != 0 {
        return Err(Error::arg(
            "data",
            format!("{} values do not form rows of dimension {dim}", data.len()),
        ));
    }
    let n = data.len() / dim;
    if n < min_rows {
        return Err(Error::arg("data", format!("{n} rows, at least {min_rows} needed")));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::arg(
            "data",
            format!("row {} column {} is not finite", i / dim, i % dim),
        ));
    }
    Ok(n)
}

/// Per-component constants of the E-step: log(weight) - log normaliser, and the inverse
/// Cholesky factor of the covariance.
struct Precomputed {
    log_norm: Vec<f64>,
    linv: Vec<f64>,
    /// tr(S_k^-1) per component (for the covariance-floor prior).
    trace_precision: Vec<f64>,
}

impl Precomputed {
    fn new(g: &Gmm) -> Option<Self> {
        let (k, d) = (g.n_components(), g.dim);
        let mut pre = Precomputed {
            log_norm: vec![0.0; k],
            linv: vec![0.0; k * d * d],
            trace_precision: vec![0.0; k],
        };
        pre.update(g).then_some(pre)
    }

    fn update(&mut self, g: &Gmm) -> bool {
        let d = g.dim;
        let mut l = vec![0.0; d * d];
        for c in 0..g.n_components() {
            if !linalg::cholesky(g.covariance(c), d, &mut l) {
                return false;
            }
            let linv = &mut self.linv[c * d * d..(c + 1) * d * d];
            linalg::invert_lower(&l, d, linv);
            self.trace_precision[c] = linv.iter().map(|v| v * v).sum();
            self.log_norm[c] = g.weights[c].ln() - 0.5 * (d as f64 * LN_2PI + linalg::log_det_from_cholesky(&l, d));
        }
        true
    }

    /// Writes log(w_k N(x | k)) for every k into `out` and returns their log-sum-exp.
    #[inline(always)]
    fn log_pdf_row<D: Dim>(&self, d: D, means: &[f64], x: &[f64], out: &mut [f64]) -> f64 {
        let n = d.n();
        let mut delta = [0.0f64; 16];
        let mut heap;
        let delta: &mut [f64] = if n <= 16 {
            &mut delta[..n]
        } else {
            heap = vec![0.0; n];
            &mut heap
        };
        let mut max = f64::NEG_INFINITY;
        for (c, o) in out.iter_mut().enumerate() {
            let mu = &means[c * n..(c + 1) * n];
            for j in 0..n {
                delta[j] = x[j] - mu[j];
            }
            let q = linalg::mahalanobis_sq(d, &self.linv[c * n * n..(c + 1) * n * n], delta);
            *o = self.log_norm[c] - 0.5 * q;
            max = max.max(*o);
        }
        if max == f64::NEG_INFINITY {
            return max;
        }
        max + out.iter().map(|v| (v - max).exp()).sum::<f64>().ln()
    }
}

/// How many components to fit: a given number, or the BIC-best in a range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Components {
    Fixed(usize),
    Bic { min: usize, max: usize },
}

impl Components {
    /// The BIC search over 1..=8 components.
    pub const AUTO: Components = Components::Bic { min: 1, max: 8 };

    fn range(self) -> std::ops::RangeInclusive<usize> {
        match self {
            Components::Fixed(k) => k..=k,
            Components::Bic { min, max } => min..=max,
        }
    }
}

impl fmt::Display for Components {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Components::Fixed(k) => write!(f, "{k}"),
            Components::Bic { min, max } => write!(f, "auto:{min}-{max}"),
        }
    }
}

impl FromStr for Components {
    type Err = Error;

    /// `3`, `auto` (BIC over 1-8) or `auto:MIN-MAX`.
    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::arg(
                "components",
                format!("`{s}`: expected a number, `auto` or `auto:MIN-MAX`"),
            )
        };
        if s == "auto" {
            return Ok(Components::AUTO);
        }
        if let Some(r) = s.strip_prefix("auto:") {
            let (a, b) = r.split_once('-').ok_or_else(bad)?;
            let (min, max) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
            if min == 0 || min > max {
                return Err(bad());
            }
            return Ok(Components::Bic { min, max });
        }
        match s.parse::<usize>() {
            Ok(k) if k > 0 => Ok(Components::Fixed(k)),
            _ => Err(bad()),
        }
    }
}

impl Serialize for Components {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Components {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            N(usize),
            S(String),
        }
        match Raw::deserialize(d)? {
            Raw::N(k) => Components::from_str(&k.to_string()),
            Raw::S(s) => Components::from_str(&s),
        }
        .map_err(serde::de::Error::custom)
    }
}

/// Settings of the EM fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmConfig {
    /// Independent k-means++ starts; the best final log-likelihood wins.
    pub restarts: usize,
    pub max_iter: usize,
    /// Stop when the mean (per-sample) penalised log-likelihood changes by less than this.
    pub tol: f64,
    /// Variance added to each component's covariance (see the module documentation).
    pub cov_floor: f64,
    /// Lloyd iterations after k-means++ seeding.
    pub kmeans_iters: usize,
    pub seed: u64,
}

impl Default for EmConfig {
    fn default() -> Self {
        EmConfig {
            restarts: 3,
            max_iter: 200,
            tol: 1e-4,
            cov_floor: 1e-6,
            kmeans_iters: 10,
            seed: 0,
        }
    }
}

impl EmConfig {
    pub fn validate(&self) -> Result<()> {
        if self.restarts == 0 || self.max_iter == 0 {
            return Err(Error::arg("EM config", "restarts and max_iter must be at least 1"));
        }
        if !(self.tol >= 0.0) || !(self.cov_floor > 0.0) || !self.cov_floor.is_finite() {
            return Err(Error::arg("EM config", "tol must be >= 0 and cov_floor > 0"));
        }
        Ok(())
    }
}

/// The result of an EM fit.
#[derive(Clone, Debug)]
pub struct GmmFit {
    pub gmm: Gmm,
    /// Total log-likelihood of the training data under `gmm`.
    pub log_likelihood: f64,
    pub mean_log_likelihood: f64,
    pub bic: f64,
    /// Mean penalised log-likelihood before each M-step of the kept restart; non-decreasing.
    pub history: Vec<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Which restart was kept.
    pub restart: usize,
    /// BIC of each number of components tried (one entry for a fixed K).
    pub bic_by_k: Vec<(usize, f64)>,
}

/// Fits a mixture to `data` (n x dim, row-major), choosing the number of components as asked.
pub fn fit_gmm(data: &[f64], dim: usize, components: Components, cfg: &EmConfig) -> Result<GmmFit> {
    fit_gmm_with_progress(data, dim, components, cfg, &mut |_, _| {})
}

/// As [`fit_gmm`], calling `progress(k, bic)` after each number of components is fitted.
pub fn fit_gmm_with_progress(
    data: &[f64],
    dim: usize,
    components: Components,
    cfg: &EmConfig,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<GmmFit> {
    cfg.validate()?;
    let range = components.range();
    let n = check_data(data, dim, *range.end().max(&2))?;
    let mut best: Option<GmmFit> = None;
    let mut scores = Vec::new();
    for k in range {
        let fit = fit_k(data, n, dim, k, cfg)?;
        progress(k, fit.bic);
        scores.push((k, fit.bic));
        if best.as_ref().is_none_or(|b| fit.bic < b.bic) {
            best = Some(fit);
        }
    }
    let mut best = best.ok_or_else(|| Error::arg("components", "empty range"))?;
    best.bic_by_k = scores;
    Ok(best)
}

fn fit_k(data: &[f64], n: usize, dim: usize, k: usize, cfg: &EmConfig) -> Result<GmmFit> {
    let mut best: Option<GmmFit> = None;
    for restart in 0..cfg.restarts {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        rng.set_stream(restart as u64 + 1);
        let fit = with_dim!(dim, d => em_once(d, data, n, k, cfg, &mut rng));
        let Some(mut fit) = fit else { continue };
        fit.restart = restart;
        if best.as_ref().is_none_or(|b| fit.log_likelihood > b.log_likelihood) {
            best = Some(fit);
        }
    }
    best.ok_or_else(|| Error::Numerical(format!("EM with {k} components failed in every restart")))
}

/// One EM run from a k-means++ start. None if it broke down numerically.
fn em_once<D: Dim>(d: D, data: &[f64], n: usize, k: usize, cfg: &EmConfig, rng: &mut ChaCha8Rng) -> Option<GmmFit> {
    let dim = d.n();
    let lambda = cfg.cov_floor * n as f64 / k as f64;
    let labels = kmeans(data, n, dim, k, cfg.kmeans_iters, rng);
    let mut resp = vec![0.0; n * k];
    for (i, &c) in labels.iter().enumerate() {
        resp[i * k + c] = 1.0;
    }
    let mut gmm = Gmm {
        dim,
        weights: vec![1.0 / k as f64; k],
        means: vec![0.0; k * dim],
        covariances: vec![0.0; k * dim * dim],
    };
    m_step(d, data, n, k, &resp, lambda, &mut gmm);
    let mut pre = Precomputed::new(&gmm)?;
    let mut history = Vec::new();
    let mut prev = f64::NEG_INFINITY;
    let mut converged = false;
    let mut log_likelihood;
    let mut iterations = 0;
    loop {
        // E-step: log-likelihood of the current parameters and the responsibilities.
        log_likelihood = 0.0;
        for (x, row) in data.chunks_exact(dim).zip(resp.chunks_exact_mut(k)) {
            let lse = pre.log_pdf_row(d, &gmm.means, x, row);
            log_likelihood += lse;
            for r in row.iter_mut() {
                *r = (*r - lse).exp();
            }
        }
        if !log_likelihood.is_finite() {
            return None;
        }
        let penalty: f64 = pre.trace_precision.iter().sum::<f64>() * 0.5 * lambda;
        let objective = (log_likelihood - penalty) / n as f64;
        history.push(objective);
        if (objective - prev).abs() < cfg.tol {
            converged = true;
            break;
        }
        if iterations == cfg.max_iter {
            break;
        }
        prev = objective;
        m_step(d, data, n, k, &resp, lambda, &mut gmm);
        if !pre.update(&gmm) {
            return None;
        }
        iterations += 1;
    }
    // Components that lost all their data are dropped.
    let keep: Vec<usize> = (0..k).filter(|&c| gmm.weights[c] > 1e-12).collect();
    if keep.len() < k {
        gmm = Gmm {
            dim,
            weights: keep.iter().map(|&c| gmm.weights[c]).collect(),
            means: keep.iter().flat_map(|&c| gmm.mean(c).to_vec()).collect(),
            covariances: keep.iter().flat_map(|&c| gmm.covariance(c).to_vec()).collect(),
        };
        let total: f64 = gmm.weights.iter().sum();
        gmm.weights.iter_mut().for_each(|w| *w /= total);
    }
    let bic = bic(log_likelihood, gmm.n_free_parameters(), n);
    Some(GmmFit {
        gmm,
        log_likelihood,
        mean_log_likelihood: log_likelihood / n as f64,
        bic,
        history,
        iterations,
        converged,
        restart: 0,
        bic_by_k: Vec::new(),
    })
}

/// M-step from responsibilities `resp` (n x k).
fn m_step<D: Dim>(d: D, data: &[f64], n: usize, k: usize, resp: &[f64], lambda: f64, g: &mut Gmm) {
    let dim = d.n();
    let mut nk = vec![0.0; k];
    let mut sums = vec![0.0; k * dim];
    for (x, row) in data.chunks_exact(dim).zip(resp.chunks_exact(k)) {
        for c in 0..k {
            let r = row[c];
            nk[c] += r;
            let s = &mut sums[c * dim..(c + 1) * dim];
            for j in 0..dim {
                s[j] += r * x[j];
            }
        }
    }
    let mut scatter = vec![0.0; k * dim * dim];
    let mut delta = vec![0.0; dim];
    let alive: Vec<bool> = nk.iter().map(|&v| v > 1e-10).collect();
    for c in 0..k {
        if alive[c] {
            for j in 0..dim {
                g.means[c * dim + j] = sums[c * dim + j] / nk[c];
            }
        }
    }
    for (x, row) in data.chunks_exact(dim).zip(resp.chunks_exact(k)) {
        for c in 0..k {
            if !alive[c] {
                continue;
            }
            let r = row[c];
            let mu = &g.means[c * dim..(c + 1) * dim];
            for j in 0..dim {
                delta[j] = x[j] - mu[j];
            }
            let s = &mut scatter[c * dim * dim..(c + 1) * dim * dim];
            for i in 0..dim {
                let ri = r * delta[i];
                for j in 0..=i {
                    s[i * dim + j] += ri * delta[j];
                }
            }
        }
    }
    for c in 0..k {
        g.weights[c] = nk[c] / n as f64;
        if !alive[c] {
            // A dead component keeps its last shape; its weight (about 0) retires it.
            continue;
        }
        let s = &scatter[c * dim * dim..(c + 1) * dim * dim];
        let cov = &mut g.covariances[c * dim * dim..(c + 1) * dim * dim];
        for i in 0..dim {
            for j in 0..=i {
                let mut v = s[i * dim + j];
                if i == j {
                    v += lambda;
                }
                v /= nk[c];
                cov[i * dim + j] = v;
                cov[j * dim + i] = v;
            }
        }
    }
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means++ seeding and Lloyd refinement; returns a label per row, every cluster non-empty.
fn kmeans(data: &[f64], n: usize, dim: usize, k: usize, iters: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let row = |i: usize| &data[i * dim..(i + 1) * dim];
    let mut centers = Vec::with_capacity(k * dim);
    centers.extend_from_slice(row(rng.gen_range(0..n)));
    let mut d2: Vec<f64> = (0..n).map(|i| sq_dist(row(i), &centers[..dim])).collect();
    for _ in 1..k {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 {
            let mut u = rng.r#gen::<f64>() * total;
            let mut pick = n - 1;
            for (i, v) in d2.iter().enumerate() {
                if u < *v {
                    pick = i;
                    break;
                }
                u -= v;
            }
            pick
        } else {
            rng.gen_range(0..n)
        };
        let c = centers.len() / dim;
        centers.extend_from_slice(row(pick));
        for (i, v) in d2.iter_mut().enumerate() {
            *v = v.min(sq_dist(row(i), &centers[c * dim..(c + 1) * dim]));
        }
    }
    let mut labels = vec![0usize; n];
    for it in 0..=iters {
        let mut changed = false;
        for (i, label) in labels.iter_mut().enumerate() {
            let x = row(i);
            let best = (0..k)
                .min_by(|&a, &b| {
                    sq_dist(x, &centers[a * dim..(a + 1) * dim])
                        .total_cmp(&sq_dist(x, &centers[b * dim..(b + 1) * dim]))
                })
                .unwrap_or(0);
            if *label != best {
                changed = true;
                *label = best;
            }
        }
        // Empty clusters take the point farthest from its own center.
        let mut counts = vec![0usize; k];
        labels.iter().for_each(|&l| counts[l] += 1);
        for c in 0..k {
            if counts[c] == 0 {
                let far = (0..n).filter(|&i| counts[labels[i]] > 1).max_by(|&a, &b| {
                    let da = sq_dist(row(a), &centers[labels[a] * dim..(labels[a] + 1) * dim]);
                    let db = sq_dist(row(b), &centers[labels[b] * dim..(labels[b] + 1) * dim]);
                    da.total_cmp(&db)
                });
                if let Some(i) = far {
                    counts[labels[i]] -= 1;
                    labels[i] = c;
                    counts[c] = 1;
                    changed = true;
                }
            }
        }
        if it == iters || (!changed && it > 0) {
            break;
        }
        centers.fill(0.0);
        for (i, &l) in labels.iter().enumerate() {
            for j in 0..dim {
                centers[l * dim + j] += data[i * dim + j];
            }
        }
        for c in 0..k {
            for j in 0..dim {
                centers[c * dim + j] /= counts[c].max(1) as f64;
            }
        }
    }
    labels
}

#[cfg(test)]
mod tests {
    use super::*;

    fn known_mixture() -> Gmm {
        Gmm::new(
            2,
            vec![0.5, 0.3, 0.2],
            vec![0.0, 0.0, 5.0, 5.0, -5.0, 4.0],
            vec![1.0, 0.3, 0.3, 0.5, 0.6, -0.2, -0.2, 0.4, 0.3, 0.0, 0.0, 1.2],
        )
        .unwrap()
    }

    /// Pairs each true component with the fitted one whose mean is nearest.
    fn matched(truth: &Gmm, fit: &Gmm) -> Vec<usize> {
        (0..truth.n_components())
            .map(|c| {
                (0..fit.n_components())
                    .min_by(|&a, &b| {
                        sq_dist(truth.mean(c), fit.mean(a)).total_cmp(&sq_dist(truth.mean(c), fit.mean(b)))
                    })
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn em_recovers_known_three_component_mixture() {
        let truth = known_mixture();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let data = truth.sample(4000, &mut rng);
        let fit = fit_gmm(&data, 2, Components::Fixed(3), &EmConfig::default()).unwrap();
        let m = matched(&truth, &fit.gmm);
        let mut seen = m.clone();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 3, "each true component has its own fitted one");
        for (c, &f) in m.iter().enumerate() {
            assert!((truth.weights()[c] - fit.gmm.weights()[f]).abs() < 0.03);
            assert!(sq_dist(truth.mean(c), fit.gmm.mean(f)).sqrt() < 0.1);
            for (a, b) in truth.covariance(c).iter().zip(fit.gmm.covariance(f)) {
                assert!((a - b).abs() < 0.12, "covariance {c}: {a} vs {b}");
            }
        }
        let true_ll = truth.log_likelihood(&data).unwrap();
        assert!(
            fit.log_likelihood >= true_ll - 1e-6 * true_ll.abs(),
            "ML fit beats the truth on its sample"
        );
    }

    #[test]
    fn log_likelihood_never_decreases_between_iterations() {
        let truth = known_mixture();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let data = truth.sample(1500, &mut rng);
        for seed in 0..5 {
            let cfg = EmConfig {
                tol: 0.0,
                max_iter: 150,
                restarts: 1,
                seed,
                ..EmConfig::default()
            };
            for k in [2, 3, 5] {
                let fit = fit_gmm(&data, 2, Components::Fixed(k), &cfg).unwrap();
                assert!(fit.history.len() > 10);
                for w in fit.history.windows(2) {
                    assert!(
                        w[1] >= w[0] - 1e-12 * w[0].abs(),
                        "seed {seed} k {k}: {} then {}",
                        w[0],
                        w[1]
                    );
                }
            }
        }
    }

    #[test]
    fn bic_picks_true_number_of_components_on_separated_data() {
        let truth = known_mixture();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let data = truth.sample(1200, &mut rng);
        let fit = fit_gmm(&data, 2, Components::Bic { min: 1, max: 6 }, &EmConfig::default()).unwrap();
        assert_eq!(fit.gmm.n_components(), 3, "scores {:?}", fit.bic_by_k);
        assert_eq!(fit.bic_by_k.len(), 6);
    }

    #[test]
    fn same_seed_same_fit() {
        let truth = known_mixture();
        let data = truth.sample(500, &mut ChaCha8Rng::seed_from_u64(1));
        let a = fit_gmm(&data, 2, Components::Fixed(3), &EmConfig::default()).unwrap();
        let b = fit_gmm(&data, 2, Components::Fixed(3), &EmConfig::default()).unwrap();
        assert_eq!(a.gmm, b.gmm);
        assert_eq!(a.history, b.history);
    }

    #[test]
    fn log_pdf_matches_closed_form_for_one_gaussian() {
        let g = Gmm::new(2, vec![1.0], vec![1.0, -1.0], vec![2.0, 0.0, 0.0, 0.5]).unwrap();
        let x = [2.0, 0.0];
        let want = -LN_2PI - 0.5 * (2.0f64 * 0.5).ln() - 0.5 * (1.0 / 2.0 + 1.0 / 0.5);
        assert!((g.log_pdf(&x) - want).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_parameters_and_data() {
        assert!(Gmm::new(1, vec![0.5, 0.4], vec![0.0, 1.0], vec![1.0, 1.0]).is_err());
        assert!(Gmm::new(1, vec![1.0], vec![0.0], vec![-1.0]).is_err());
        assert!(Gmm::new(2, vec![1.0], vec![0.0, 0.0], vec![1.0, 0.5, 0.4, 1.0]).is_err());
        let err = fit_gmm(
            &[0.0, f64::NAN, 1.0, 2.0],
            2,
            Components::Fixed(1),
            &EmConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("row 0 column 1"), "{err}");
        assert!(fit_gmm(&[0.0; 5], 2, Components::Fixed(1), &EmConfig::default()).is_err());
        assert!(fit_gmm(&[0.0; 4], 2, Components::Fixed(3), &EmConfig::default()).is_err());
    }

    #[test]
    fn components_parse() {
        assert_eq!("3".parse::<Components>().unwrap(), Components::Fixed(3));
        assert_eq!("auto".parse::<Components>().unwrap(), Components::AUTO);
        assert_eq!(
            "auto:2-5".parse::<Components>().unwrap(),
            Components::Bic { min: 2, max: 5 }
        );
        assert!("0".parse::<Components>().is_err());
        assert!("auto:5-2".parse::<Components>().is_err());
        assert!("many".parse::<Components>().is_err());
    }
}
