//! Small dense linear algebra on row-major flat slices, written for the sizes a skill uses
//! (d <= 8). `Dim` lets the hot loops see the dimension as a constant where it is known.

/// A matrix dimension: a compile-time constant (loops unroll) or a run-time value.
pub(crate) trait Dim: Copy {
    fn n(self) -> usize;
}

#[derive(Clone, Copy)]
pub(crate) struct Fixed<const N: usize>;

impl<const N: usize> Dim for Fixed<N> {
    #[inline(always)]
    fn n(self) -> usize {
        N
    }
}

#[derive(Clone, Copy)]
pub(crate) struct Dynamic(pub usize);

impl Dim for Dynamic {
    #[inline(always)]
    fn n(self) -> usize {
        self.0
    }
}

/// Calls `$body` with `$d` bound to the best `Dim` for the run-time dimension `$n`.
macro_rules! with_dim {
    ($n:expr, $d:ident => $body:expr) => {
        match $n {
            1 => {
                let $d = $crate::math::linalg::Fixed::<1>;
                $body
            }
            2 => {
                let $d = $crate::math::linalg::Fixed::<2>;
                $body
            }
            3 => {
                let $d = $crate::math::linalg::Fixed::<3>;
                $body
            }
            4 => {
                let $d = $crate::math::linalg::Fixed::<4>;
                $body
            }
            6 => {
                let $d = $crate::math::linalg::Fixed::<6>;
                $body
            }
            n => {
                let $d = $crate::math::linalg::Dynamic(n);
                $body
            }
        }
    };
}
pub(crate) use with_dim;

/// Lower Cholesky factor `l` of the symmetric matrix `a` (d x d). False if `a` is not
/// positive definite (or not finite).
pub(crate) fn cholesky(a: &[f64], d: usize, l: &mut [f64]) -> bool {
    l[..d * d].fill(0.0);
    for i in 0..d {
        for j in 0..=i {
            let mut s = a[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            if i == j {
                if !(s > 0.0) || !s.is_finite() {
                    return false;
                }
                l[i * d + i] = s.sqrt();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    true
}

/// Inverse of the lower-triangular `l` (d x d), itself lower triangular.
pub(crate) fn invert_lower(l: &[f64], d: usize, out: &mut [f64]) {
    out[..d * d].fill(0.0);
    for i in 0..d {
        out[i * d + i] = 1.0 / l[i * d + i];
        for j in 0..i {
            let mut s = 0.0;
            for k in j..i {
                s -= l[i * d + k] * out[k * d + j];
            }
            out[i * d + j] = s / l[i * d + i];
        }
    }
}

/// log |A| from its Cholesky factor.
pub(crate) fn log_det_from_cholesky(l: &[f64], d: usize) -> f64 {
    (0..d).map(|i| l[i * d + i].ln()).sum::<f64>() * 2.0
}

/// Squared norm of `linv * delta`, i.e. the Mahalanobis distance delta' A^-1 delta when
/// `linv` is the inverse Cholesky factor of A.
#[inline(always)]
pub(crate) fn mahalanobis_sq<D: Dim>(d: D, linv: &[f64], delta: &[f64]) -> f64 {
    let n = d.n();
    let mut q = 0.0;
    for i in 0..n {
        let row = &linv[i * n..i * n + i + 1];
        let mut z = 0.0;
        for k in 0..=i {
            z += row[k] * delta[k];
        }
        q += z * z;
    }
    q
}

/// `out = a * b` for a (r x m) and b (m x c).
pub(crate) fn matmul(a: &[f64], b: &[f64], r: usize, m: usize, c: usize, out: &mut [f64]) {
    for i in 0..r {
        for j in 0..c {
            let mut s = 0.0;
            for k in 0..m {
                s += a[i * m + k] * b[k * c + j];
            }
            out[i * c + j] = s;
        }
    }
}

/// Inverse of a symmetric positive-definite matrix through its Cholesky factor.
pub(crate) fn spd_inverse(a: &[f64], d: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; d * d];
    if !cholesky(a, d, &mut l) {
        return None;
    }
    let mut linv = vec![0.0; d * d];
    invert_lower(&l, d, &mut linv);
    // A^-1 = L^-T L^-1
    let mut inv = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            let mut s = 0.0;
            for k in i.max(j)..d {
                s += linv[k * d + i] * linv[k * d + j];
            }
            inv[i * d + j] = s;
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: [f64; 9] = [4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];

    #[test]
    fn cholesky_reconstructs_matrix() {
        let mut l = [0.0; 9];
        assert!(cholesky(&A, 3, &mut l));
        let mut lt = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                lt[i * 3 + j] = l[j * 3 + i];
            }
        }
        let mut back = [0.0; 9];
        matmul(&l, &lt, 3, 3, 3, &mut back);
        for (x, y) in back.iter().zip(A.iter()) {
            assert!((x - y).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_indefinite_matrix() {
        let mut l = [0.0; 4];
        assert!(!cholesky(&[1.0, 2.0, 2.0, 1.0], 2, &mut l));
        assert!(!cholesky(&[f64::NAN, 0.0, 0.0, 1.0], 2, &mut l));
    }

    #[test]
    fn inverse_and_mahalanobis_agree() {
        let inv = spd_inverse(&A, 3).unwrap();
        let mut prod = [0.0; 9];
        matmul(&A, &inv, 3, 3, 3, &mut prod);
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((prod[i * 3 + j] - want).abs() < 1e-12);
            }
        }
        let mut l = [0.0; 9];
        cholesky(&A, 3, &mut l);
        let mut linv = [0.0; 9];
        invert_lower(&l, 3, &mut linv);
        let delta = [0.3, -1.0, 2.0];
        let mut direct = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                direct += delta[i] * inv[i * 3 + j] * delta[j];
            }
        }
        assert!((mahalanobis_sq(Fixed::<3>, &linv, &delta) - direct).abs() < 1e-12);
        assert!((mahalanobis_sq(Dynamic(3), &linv, &delta) - direct).abs() < 1e-12);
        let logdet = log_det_from_cholesky(&l, 3);
        let det = 4.0 * (5.0 * 3.0 - 1.0) - 2.0 * (2.0 * 3.0 - 0.6) + 0.6 * (2.0 - 5.0 * 0.6);
        assert!((logdet - f64::ln(det)).abs() < 1e-12);
    }
}
