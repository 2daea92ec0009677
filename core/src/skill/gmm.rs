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
use crate::math::linalg::{self, Dim, with_dim};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// A Gaussian mixture over `dim`-dimensional points: weights, means (k x dim, row-major) and
/// full covariances (k x dim x dim, row-major). Deserialising goes through [`Gmm::new`], so a
/// mixture read from a file is checked before anything indexes into it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GmmParts")]
pub struct Gmm {
    dim: usize,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
}

/// A mixture's fields as a file holds them, before they are checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GmmParts {
    dim: usize,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
}

impl TryFrom<GmmParts> for Gmm {
    type Error = Error;

    fn try_from(p: GmmParts) -> Result<Gmm> {
        Gmm::new(p.dim, p.weights, p.means, p.covariances)
    }
}

/// The largest state dimension a mixture may have (a skill's is 3 or 6; the limit keeps a
/// file's `dim` from sizing the arrays it is checked against).
pub const MAX_GMM_DIM: usize = 64;

impl Gmm {
    /// A mixture from its parameters; checks sizes, finiteness, weights summing to one and
    /// positive-definite symmetric covariances.
    pub fn new(dim: usize, weights: Vec<f64>, means: Vec<f64>, covariances: Vec<f64>) -> Result<Self> {
        let k = weights.len();
        if dim == 0 || k == 0 {
            return Err(Error::arg("mixture", "needs at least one dimension and one component"));
        }
        if dim > MAX_GMM_DIM {
            return Err(Error::arg(
                "mixture",
                format!("dimension {dim} is above the limit of {MAX_GMM_DIM}"),
            ));
        }
        // dim <= 64, so k * dim * dim overflows only for k beyond any file's length.
        if Some(means.len()) != k.checked_mul(dim) || Some(covariances.len()) != k.checked_mul(dim * dim) {
            return Err(Error::arg(
                "mixture",
                format!(
                    "{k} components of dimension {dim} need {} mean and {} covariance values, got {} and {}",
                    k.saturating_mul(dim),
                    k.saturating_mul(dim * dim),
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
        // Renormalise only what rounding cannot explain, so saved mixtures load bit-identical.
        let weights = if (total - 1.0).abs() > 1e-12 {
            weights.iter().map(|w| w / total).collect()
        } else {
            weights
        };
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

    /// log p(x): writes log(w_k N(x | k)) for every k into `out` (scratch of length k) and
    /// returns their log-sum-exp.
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
    /// Independent k-means++ starts; the best log-likelihood wins.
    pub restarts: usize,
    /// EM iterations each start runs before only the best one continues (short-run EM);
    /// 0 runs every start to convergence.
    pub short_run_iters: usize,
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
            short_run_iters: 10,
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
    with_dim!(dim, d => fit_k_best_isa(d, data, n, k, cfg))
        .ok_or_else(|| Error::Numerical(format!("EM with {k} components failed in every restart")))
}

/// [`fit_k_impl`] compiled for AVX2 where the CPU has it (the same operations in the same
/// order, so bit-identical results, on wider vectors), else for the baseline instructions.
fn fit_k_best_isa<D: Dim>(d: D, data: &[f64], n: usize, k: usize, cfg: &EmConfig) -> Option<GmmFit> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { fit_k_avx2(d, data, n, k, cfg) };
        }
    }
    fit_k_impl(d, data, n, k, cfg)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fit_k_avx2<D: Dim>(d: D, data: &[f64], n: usize, k: usize, cfg: &EmConfig) -> Option<GmmFit> {
    fit_k_impl(d, data, n, k, cfg)
}

/// Restarts from independent k-means++ starts. With `short_run_iters > 0` each start runs
/// that many EM iterations and only the best one continues to convergence (short-run EM);
/// otherwise every start runs to convergence. The best log-likelihood wins either way.
#[inline(always)]
fn fit_k_impl<D: Dim>(d: D, data: &[f64], n: usize, k: usize, cfg: &EmConfig) -> Option<GmmFit> {
    let mut runs: Vec<(usize, EmRun)> = (0..cfg.restarts)
        .filter_map(|restart| {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            rng.set_stream(restart as u64 + 1);
            EmRun::start(d, data, n, k, cfg, &mut rng).map(|r| (restart, r))
        })
        .collect();
    let short = cfg.restarts > 1 && cfg.short_run_iters > 0;
    let budget = if short { cfg.short_run_iters } else { cfg.max_iter };
    for (_, run) in runs.iter_mut() {
        run.advance(d, budget, cfg);
    }
    let best = runs
        .into_iter()
        .filter(|(_, r)| !r.failed)
        .max_by(|a, b| a.1.log_likelihood.total_cmp(&b.1.log_likelihood));
    let (restart, mut run) = best?;
    run.advance(d, cfg.max_iter, cfg);
    if run.failed {
        return None;
    }
    Some(run.finish(n, restart))
}

/// The state of one EM run, resumable so that short runs can be continued.
struct EmRun {
    gmm: Gmm,
    pre: Precomputed,
    ws: Workspace,
    lambda: f64,
    history: Vec<f64>,
    log_likelihood: f64,
    /// M-steps done.
    iterations: usize,
    /// The last E-step's moments wait for their M-step.
    pending_m_step: bool,
    done: bool,
    converged: bool,
    failed: bool,
}

impl EmRun {
    #[inline(always)]
    fn start<D: Dim>(d: D, data: &[f64], n: usize, k: usize, cfg: &EmConfig, rng: &mut ChaCha8Rng) -> Option<Self> {
        let dim = d.n();
        let lambda = cfg.cov_floor * n as f64 / k as f64;
        let labels = kmeans(data, n, dim, k, cfg.kmeans_iters, rng);
        let gmm = init_from_labels(data, n, dim, k, &labels, lambda);
        let pre = Precomputed::new(&gmm)?;
        Some(EmRun {
            gmm,
            pre,
            ws: Workspace::new(data, n, dim, k),
            lambda,
            history: Vec::new(),
            log_likelihood: f64::NEG_INFINITY,
            iterations: 0,
            pending_m_step: false,
            done: false,
            converged: false,
            failed: false,
        })
    }

    /// Runs EM until it converges, fails, reaches `max_iter` or has done `until` M-steps.
    /// It always stops right after an E-step, so `gmm` and `log_likelihood` agree.
    #[inline(always)]
    fn advance<D: Dim>(&mut self, d: D, until: usize, cfg: &EmConfig) {
        let n = self.ws.n as f64;
        while !self.done {
            if self.pending_m_step {
                if self.iterations >= until {
                    return;
                }
                self.ws.m_step(self.lambda, &mut self.gmm);
                self.pending_m_step = false;
                self.iterations += 1;
                if !self.pre.update(&self.gmm) {
                    self.failed = true;
                    self.done = true;
                    return;
                }
            }
            let ll = self.ws.e_step(d, &self.pre, &self.gmm.means);
            if !ll.is_finite() {
                self.failed = true;
                self.done = true;
                return;
            }
            self.log_likelihood = ll;
            let penalty: f64 = self.pre.trace_precision.iter().sum::<f64>() * 0.5 * self.lambda;
            let objective = (ll - penalty) / n;
            let prev = self.history.last().copied().unwrap_or(f64::NEG_INFINITY);
            self.history.push(objective);
            if (objective - prev).abs() < cfg.tol {
                self.converged = true;
                self.done = true;
            } else if self.iterations >= cfg.max_iter {
                self.done = true;
            } else {
                self.pending_m_step = true;
            }
        }
    }

    fn finish(self, n: usize, restart: usize) -> GmmFit {
        let EmRun {
            mut gmm,
            log_likelihood,
            history,
            iterations,
            converged,
            ..
        } = self;
        let dim = gmm.dim;
        let k = gmm.n_components();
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
        GmmFit {
            gmm,
            log_likelihood,
            mean_log_likelihood: log_likelihood / n as f64,
            bic,
            history,
            iterations,
            converged,
            restart,
            bic_by_k: Vec::new(),
        }
    }
}

/// exp(x) for x <= 0 without branches, so loops over it vectorise: Cody-Waite reduction to
/// |r| <= ln2/2 and a degree-12 Taylor polynomial (relative error below 1e-15). Inputs below
/// -708 give about 3e-308 (a responsibility of zero for every purpose).
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238_2e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // Adding 1.5 * 2^52 rounds to an integer held in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-708.0, 0.0);
    let t = x * LOG2E + ROUND;
    let k = t - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 479_001_600.0;
    for c in [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    let ki = t.to_bits().wrapping_sub(ROUND.to_bits()) as i64;
    p * f64::from_bits(((ki + 1023) as u64) << 52)
}

/// Lanes of the reductions below: independent accumulators keep the adders busy (and let the
/// loops vectorise); the summation order differs from a plain fold.
const LANES: usize = 8;

#[inline(always)]
fn sum_lanes(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; LANES];
    let chunks = a.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] += c[l];
        }
    }
    acc.iter().sum::<f64>() + rest.iter().sum::<f64>()
}

/// Dot product with [`LANES`] accumulators.
#[inline(always)]
fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let rest: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f64>() + rest
}

/// Rows per block of the fused EM pass: a block's columns, differences and
/// responsibilities stay in the L1 cache.
const BLOCK: usize = 256;

/// Buffers of one EM run. The data is stored column-major (one column per dimension) so the
/// loops over rows vectorise, and each iteration is one pass over blocks of rows that does
/// the E-step and accumulates the M-step's moments at once.
struct Workspace {
    n: usize,
    k: usize,
    dim: usize,
    /// The data, one column per dimension (dim x n).
    cols: Vec<f64>,
    /// x - mu_c for every component and dimension of the block (k x dim x BLOCK).
    delta: Vec<f64>,
    z: Vec<f64>,
    q: Vec<f64>,
    /// Log-terms, then responsibilities, of the block (k x BLOCK).
    resp: Vec<f64>,
    weighted: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    /// Moments around each component's current mean: sum r, sum r d, sum r d d'.
    nk: Vec<f64>,
    first: Vec<f64>,
    second: Vec<f64>,
}

impl Workspace {
    fn new(data: &[f64], n: usize, dim: usize, k: usize) -> Self {
        let mut cols = vec![0.0; dim * n];
        for (i, x) in data.chunks_exact(dim).enumerate() {
            for j in 0..dim {
                cols[j * n + i] = x[j];
            }
        }
        Workspace {
            n,
            k,
            dim,
            cols,
            delta: vec![0.0; k * dim * BLOCK],
            z: vec![0.0; BLOCK],
            q: vec![0.0; BLOCK],
            resp: vec![0.0; k * BLOCK],
            weighted: vec![0.0; BLOCK],
            max: vec![0.0; BLOCK],
            sum: vec![0.0; BLOCK],
            nk: vec![0.0; k],
            first: vec![0.0; k * dim],
            second: vec![0.0; k * dim * dim],
        }
    }

    /// One pass over the data under the current parameters: returns the total
    /// log-likelihood (log-sum-exp per row) and leaves the responsibility-weighted moments
    /// for [`Workspace::m_step`].
    #[inline(always)]
    fn e_step<D: Dim>(&mut self, d: D, pre: &Precomputed, means: &[f64]) -> f64 {
        let (n, k, dim) = (self.n, self.k, d.n());
        self.nk.fill(0.0);
        self.first.fill(0.0);
        self.second.fill(0.0);
        let mut total = 0.0;
        let mut start = 0;
        while start < n {
            let b = BLOCK.min(n - start);
            for c in 0..k {
                let mu = &means[c * dim..(c + 1) * dim];
                for j in 0..dim {
                    let col = &self.cols[j * n + start..j * n + start + b];
                    let out = &mut self.delta[(c * dim + j) * BLOCK..(c * dim + j) * BLOCK + b];
                    let m = mu[j];
                    out.iter_mut().zip(col).for_each(|(o, x)| *o = x - m);
                }
                let linv = &pre.linv[c * dim * dim..(c + 1) * dim * dim];
                let q = &mut self.q[..b];
                q.fill(0.0);
                for i in 0..dim {
                    let z = &mut self.z[..b];
                    z.fill(0.0);
                    for kk in 0..=i {
                        let l = linv[i * dim + kk];
                        let col = &self.delta[(c * dim + kk) * BLOCK..(c * dim + kk) * BLOCK + b];
                        z.iter_mut().zip(col).for_each(|(z, x)| *z += l * x);
                    }
                    q.iter_mut().zip(z.iter()).for_each(|(q, z)| *q += z * z);
                }
                let ln = pre.log_norm[c];
                let out = &mut self.resp[c * BLOCK..c * BLOCK + b];
                out.iter_mut().zip(q.iter()).for_each(|(o, q)| *o = ln - 0.5 * q);
            }
            let max = &mut self.max[..b];
            max.copy_from_slice(&self.resp[..b]);
            for c in 1..k {
                let col = &self.resp[c * BLOCK..c * BLOCK + b];
                max.iter_mut().zip(col).for_each(|(m, v)| *m = m.max(*v));
            }
            let sum = &mut self.sum[..b];
            sum.fill(0.0);
            for c in 0..k {
                let col = &mut self.resp[c * BLOCK..c * BLOCK + b];
                for ((v, m), s) in col.iter_mut().zip(max.iter()).zip(sum.iter_mut()) {
                    *v = exp_nonpositive(*v - m);
                    *s += *v;
                }
            }
            for c in 0..k {
                let col = &mut self.resp[c * BLOCK..c * BLOCK + b];
                col.iter_mut().zip(sum.iter()).for_each(|(v, s)| *v /= s);
            }
            // Each sum lies in [1, k]; their product over a block cannot overflow for k < 2^16.
            total += max.iter().sum::<f64>() + sum.iter().product::<f64>().ln();
            // Moments for the M-step, around each component's current mean.
            for c in 0..k {
                let r = &self.resp[c * BLOCK..c * BLOCK + b];
                self.nk[c] += sum_lanes(r);
                for i in 0..dim {
                    let di = &self.delta[(c * dim + i) * BLOCK..(c * dim + i) * BLOCK + b];
                    let w = &mut self.weighted[..b];
                    w.iter_mut().zip(r).zip(di).for_each(|((w, r), x)| *w = r * x);
                    self.first[c * dim + i] += sum_lanes(w);
                    for j in 0..=i {
                        let dj = &self.delta[(c * dim + j) * BLOCK..(c * dim + j) * BLOCK + b];
                        self.second[(c * dim + i) * dim + j] += dot_lanes(w, dj);
                    }
                }
            }
            start += b;
        }
        total
    }

    /// M-step from the moments of the last pass: the new mean is the old one plus the mean
    /// difference m, the scatter around it is the shifted second moment minus N m m'.
    fn m_step(&self, lambda: f64, g: &mut Gmm) {
        let (n, k, dim) = (self.n, self.k, self.dim);
        let dd = dim * dim;
        for c in 0..k {
            let nk = self.nk[c];
            g.weights[c] = nk / n as f64;
            if nk <= 1e-10 {
                // A dead component keeps its last shape; its weight (about 0) retires it.
                continue;
            }
            let m: Vec<f64> = self.first[c * dim..(c + 1) * dim].iter().map(|v| v / nk).collect();
            let s = &self.second[c * dd..(c + 1) * dd];
            let cov = &mut g.covariances[c * dd..(c + 1) * dd];
            for i in 0..dim {
                for j in 0..=i {
                    let mut v = s[i * dim + j] - nk * m[i] * m[j];
                    if i == j {
                        v += lambda;
                    }
                    v /= nk;
                    cov[i * dim + j] = v;
                    cov[j * dim + i] = v;
                }
            }
            for j in 0..dim {
                g.means[c * dim + j] += m[j];
            }
        }
    }
}

/// Parameters from a hard assignment of rows to components (the k-means start).
fn init_from_labels(data: &[f64], n: usize, dim: usize, k: usize, labels: &[usize], lambda: f64) -> Gmm {
    let mut counts = vec![0.0; k];
    let mut means = vec![0.0; k * dim];
    for (x, &c) in data.chunks_exact(dim).zip(labels) {
        counts[c] += 1.0;
        for j in 0..dim {
            means[c * dim + j] += x[j];
        }
    }
    for c in 0..k {
        for j in 0..dim {
            means[c * dim + j] /= f64::max(counts[c], 1.0);
        }
    }
    let mut covariances = vec![0.0; k * dim * dim];
    for (x, &c) in data.chunks_exact(dim).zip(labels) {
        let mu = &means[c * dim..(c + 1) * dim];
        let cov = &mut covariances[c * dim * dim..(c + 1) * dim * dim];
        for i in 0..dim {
            for j in 0..dim {
                cov[i * dim + j] += (x[i] - mu[i]) * (x[j] - mu[j]);
            }
        }
    }
    for c in 0..k {
        let cov = &mut covariances[c * dim * dim..(c + 1) * dim * dim];
        for i in 0..dim {
            cov[i * dim + i] += lambda;
        }
        cov.iter_mut().for_each(|v| *v /= f64::max(counts[c], 1.0));
    }
    Gmm {
        dim,
        weights: counts.iter().map(|c| c / n as f64).collect(),
        means,
        covariances,
    }
}

#[inline(always)]
fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means++ seeding and Lloyd refinement; returns a label per row, every cluster non-empty.
#[inline(always)]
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
    fn fast_exp_matches_std_exp() {
        let mut worst: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -(i as f64) * 0.0035;
            let (a, b) = (exp_nonpositive(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 2e-15, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert!(exp_nonpositive(-1e6) < 1e-300 && exp_nonpositive(-1e6) >= 0.0);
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
