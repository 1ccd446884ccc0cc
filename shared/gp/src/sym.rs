//! Symmetric matrices stored as their lower triangle, column-major, in a square buffer
//! with spare capacity, plus the few dense kernels the online update needs.
//!
//! Why not nalgebra here: an online update is a handful of O(m²) passes (two
//! matrix-vector products and a few rank-1 updates), and the generic code pays for
//! re-allocation on every growth, for both triangles, and for loops the compiler cannot
//! vectorise. Here the matrix grows into spare capacity, only the lower triangle is
//! touched (half the flops of a full rank-1 update), a deleted index is swap-removed in
//! O(m), and every inner loop runs over a contiguous column with independent
//! accumulators, so the compiler vectorises it.

use crate::simd::{axpy_dot, dispatch, dot_inline, MulAdd};

/// A symmetric n×n matrix; element (i, j) with i ≥ j lives at `data[i + j * cap]`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SymMatrix {
    n: usize,
    cap: usize,
    data: Vec<f64>,
}

impl SymMatrix {
    /// An empty matrix with room for `cap` rows and columns.
    pub fn with_capacity(cap: usize) -> Self {
        SymMatrix {
            n: 0,
            cap,
            data: vec![0.0; cap * cap],
        }
    }

    pub fn len(&self) -> usize {
        self.n
    }

    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        if i >= j {
            i + j * self.cap
        } else {
            j + i * self.cap
        }
    }

    /// Element (i, j) in either order.
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[self.idx(i, j)]
    }

    #[inline]
    pub fn set(&mut self, i: usize, j: usize, value: f64) {
        let k = self.idx(i, j);
        self.data[k] = value;
    }

    /// Column j on and below the diagonal: elements (j..n, j).
    #[inline]
    fn lower_col(&self, j: usize) -> &[f64] {
        &self.data[j + j * self.cap..self.n + j * self.cap]
    }

    /// Append a zero row and column, re-allocating (doubling) only when full.
    pub fn grow(&mut self) {
        if self.n == self.cap {
            let cap = (2 * self.cap).max(4);
            let mut data = vec![0.0; cap * cap];
            for j in 0..self.n {
                data[j + j * cap..self.n + j * cap].copy_from_slice(self.lower_col(j));
            }
            self.cap = cap;
            self.data = data;
        }
        let n = self.n;
        for j in 0..=n {
            let k = self.idx(n, j);
            self.data[k] = 0.0;
        }
        self.n += 1;
    }

    /// Drop the last row and column.
    pub fn pop(&mut self) {
        self.n -= 1;
    }

    /// Exchange indices a and b (a symmetric permutation), O(n).
    pub fn swap_indices(&mut self, a: usize, b: usize) {
        if a == b {
            return;
        }
        for i in 0..self.n {
            if i != a && i != b {
                let (ia, ib) = (self.idx(i, a), self.idx(i, b));
                self.data.swap(ia, ib);
            }
        }
        let (aa, bb) = (self.idx(a, a), self.idx(b, b));
        self.data.swap(aa, bb);
    }

    /// The whole column j into `out[..n]`, setting row and column j to zero, in one pass.
    pub fn take_column(&mut self, j: usize, out: &mut [f64]) {
        for (i, o) in out[..self.n].iter_mut().enumerate() {
            let k = self.idx(i, j);
            *o = self.data[k];
            self.data[k] = 0.0;
        }
    }

    /// A ← λA.
    pub fn scale(&mut self, lambda: f64) {
        let (n, cap) = (self.n, self.cap);
        for j in 0..n {
            for v in &mut self.data[j + j * cap..n + j * cap] {
                *v *= lambda;
            }
        }
    }

    /// y = A x (x and y of length n).
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        mul_vec(self.n, self.cap, &self.data, x, y)
    }

    /// ya = A x and yb = B x in one sweep over both matrices (when they have one
    /// shape, as C and Q in budget mode do):
    /// x is loaded once per column for both, and the loop overhead is shared.
    pub fn mul_vec_pair(a: &SymMatrix, b: &SymMatrix, x: &[f64], ya: &mut [f64], yb: &mut [f64]) {
        if a.n == b.n && a.cap == b.cap {
            mul_vec_pair(a.n, a.cap, &a.data, &b.data, x, ya, yb)
        } else {
            a.mul_vec(x, ya);
            b.mul_vec(x, yb);
        }
    }

    /// xᵀ A x.
    pub fn quad_form(&self, x: &[f64]) -> f64 {
        quad_form(self.n, self.cap, &self.data, x)
    }

    /// A ← A + Σₜ coefₜ vₜ vₜᵀ in one pass over the lower triangle (1 to 3 terms).
    pub fn add_outer<const K: usize>(&mut self, coef: [f64; K], vecs: [&[f64]; K]) {
        const { assert!(K >= 1 && K <= 3, "add_outer takes 1 to 3 terms") };
        for v in &vecs {
            assert!(
                v.len() >= self.n,
                "rank-k update vector shorter than the matrix"
            );
        }
        add_outer(self.n, self.cap, &mut self.data, &coef, &vecs)
    }

    /// The lower triangle packed column by column (n(n+1)/2 values).
    pub fn to_packed(&self) -> Vec<f64> {
        let mut packed = Vec::with_capacity(self.n * (self.n + 1) / 2);
        for j in 0..self.n {
            packed.extend_from_slice(self.lower_col(j));
        }
        packed
    }

    /// Rebuild from [`SymMatrix::to_packed`] output with room for `cap` rows.
    pub fn from_packed(n: usize, packed: &[f64], cap: usize) -> Option<Self> {
        if packed.len() != n * (n + 1) / 2 {
            return None;
        }
        let mut m = SymMatrix::with_capacity(cap.max(n));
        m.n = n;
        let mut offset = 0;
        for j in 0..n {
            let len = n - j;
            let start = j + j * m.cap;
            m.data[start..start + len].copy_from_slice(&packed[offset..offset + len]);
            offset += len;
        }
        Some(m)
    }

    /// Overwrite with the symmetric matrix `f(i, j)` (f called for i ≥ j) of size n.
    pub fn fill_from(&mut self, n: usize, mut f: impl FnMut(usize, usize) -> f64) {
        if n > self.cap {
            *self = SymMatrix::with_capacity(n);
        }
        self.n = n;
        for j in 0..n {
            for i in j..n {
                let k = i + j * self.cap;
                self.data[k] = f(i, j);
            }
        }
    }
}

dispatch! {
    fn mul_vec(n: usize, cap: usize, data: &[f64], x: &[f64], y: &mut [f64]) -> () = mul_vec_body
}

#[inline(always)]
fn mul_vec_body<F: MulAdd>(n: usize, cap: usize, data: &[f64], x: &[f64], y: &mut [f64]) {
    let (x, y) = (&x[..n], &mut y[..n]);
    y.fill(0.0);
    for j in 0..n {
        let col = &data[j + j * cap..n + j * cap];
        let xj = x[j];
        // Below the diagonal the column serves twice: as column j (y[i] += a·xⱼ)
        // and, by symmetry, as row j (y[j] += a·xᵢ).
        let below = axpy_dot::<F>(&col[1..], xj, &mut y[j + 1..], &x[j + 1..]);
        y[j] += F::mul_add(col[0], xj, below);
    }
}

dispatch! {
    fn mul_vec_pair(n: usize, cap: usize, a: &[f64], b: &[f64], x: &[f64], ya: &mut [f64], yb: &mut [f64]) -> () = mul_vec_pair_body
}

#[inline(always)]
fn mul_vec_pair_body<F: MulAdd>(
    n: usize,
    cap: usize,
    a: &[f64],
    b: &[f64],
    x: &[f64],
    ya: &mut [f64],
    yb: &mut [f64],
) {
    let (x, ya, yb) = (&x[..n], &mut ya[..n], &mut yb[..n]);
    ya.fill(0.0);
    yb.fill(0.0);
    for j in 0..n {
        let ca = &a[j + j * cap..n + j * cap];
        let cb = &b[j + j * cap..n + j * cap];
        let xj = x[j];
        let below_a = axpy_dot::<F>(&ca[1..], xj, &mut ya[j + 1..], &x[j + 1..]);
        let below_b = axpy_dot::<F>(&cb[1..], xj, &mut yb[j + 1..], &x[j + 1..]);
        ya[j] += F::mul_add(ca[0], xj, below_a);
        yb[j] += F::mul_add(cb[0], xj, below_b);
    }
}

dispatch! {
    fn quad_form(n: usize, cap: usize, data: &[f64], x: &[f64]) -> f64 = quad_form_body
}

/// xᵀAx = Σⱼ Aⱼⱼxⱼ² + 2 xᵀw with w = (strict lower triangle)·x, built column by column
/// as streaming multiply-adds: no per-column reduction, so no dependency chains.
#[inline(always)]
fn quad_form_body<F: MulAdd>(n: usize, cap: usize, data: &[f64], x: &[f64]) -> f64 {
    let x = &x[..n];
    let mut w = [0.0; 512];
    let mut heap;
    let w: &mut [f64] = if n <= w.len() {
        &mut w[..n]
    } else {
        heap = vec![0.0; n];
        &mut heap
    };
    let mut diagonal = 0.0;
    for j in 0..n {
        let col = &data[j + j * cap..n + j * cap];
        let xj = x[j];
        diagonal = F::mul_add(col[0] * xj, xj, diagonal);
        for (wi, a) in w[j + 1..].iter_mut().zip(&col[1..]) {
            *wi = F::mul_add(xj, *a, *wi);
        }
    }
    F::mul_add(2.0, dot_inline::<F>(w, x), diagonal)
}

dispatch! {
    fn add_outer(n: usize, cap: usize, data: &mut [f64], coef: &[f64], vecs: &[&[f64]]) -> () = add_outer_body
}

#[inline(always)]
fn add_outer_body<F: MulAdd>(
    n: usize,
    cap: usize,
    data: &mut [f64],
    coef: &[f64],
    vecs: &[&[f64]],
) {
    // One explicit zip per rank, so every inner loop is bounds-check free and vectorises.
    for j in 0..n {
        let col = &mut data[j + j * cap..n + j * cap];
        match (coef, vecs) {
            ([c0], [v0]) => {
                let s0 = c0 * v0[j];
                for (a, x0) in col.iter_mut().zip(&v0[j..n]) {
                    *a = F::mul_add(s0, *x0, *a);
                }
            }
            ([c0, c1], [v0, v1]) => {
                let (s0, s1) = (c0 * v0[j], c1 * v1[j]);
                for ((a, x0), x1) in col.iter_mut().zip(&v0[j..n]).zip(&v1[j..n]) {
                    *a = F::mul_add(s1, *x1, F::mul_add(s0, *x0, *a));
                }
            }
            ([c0, c1, c2], [v0, v1, v2]) => {
                let (s0, s1, s2) = (c0 * v0[j], c1 * v1[j], c2 * v2[j]);
                for (((a, x0), x1), x2) in
                    col.iter_mut().zip(&v0[j..n]).zip(&v1[j..n]).zip(&v2[j..n])
                {
                    *a = F::mul_add(s2, *x2, F::mul_add(s1, *x1, F::mul_add(s0, *x0, *a)));
                }
            }
            _ => unreachable!("add_outer takes 1 to 3 terms"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(m: &SymMatrix) -> Vec<Vec<f64>> {
        (0..m.len())
            .map(|i| (0..m.len()).map(|j| m.get(i, j)).collect())
            .collect()
    }

    fn sample(n: usize) -> SymMatrix {
        let mut m = SymMatrix::with_capacity(2);
        for _ in 0..n {
            m.grow();
        }
        for i in 0..n {
            for j in 0..=i {
                m.set(i, j, ((i * 7 + j * 3) % 11) as f64 - 5.0 + 0.1 * i as f64);
            }
        }
        m
    }

    #[test]
    fn growth_keeps_values_and_mul_vec_matches_dense() {
        let m = sample(9);
        let d = dense(&m);
        let x: Vec<f64> = (0..9).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut y = vec![0.0; 9];
        m.mul_vec(&x, &mut y);
        for i in 0..9 {
            let want: f64 = (0..9).map(|j| d[i][j] * x[j]).sum();
            assert!((y[i] - want).abs() < 1e-12, "row {i}: {} vs {want}", y[i]);
        }
        let quad: f64 = (0..9).map(|i| x[i] * y[i]).sum();
        assert!((m.quad_form(&x) - quad).abs() < 1e-11);
    }

    #[test]
    fn rank_updates_swap_and_packing() {
        let mut m = sample(7);
        let before = dense(&m);
        let u: Vec<f64> = (0..7).map(|i| i as f64 - 2.0).collect();
        let v: Vec<f64> = (0..7).map(|i| (i as f64).cos()).collect();
        m.add_outer([0.5, -2.0], [&u, &v]);
        for i in 0..7 {
            for j in 0..7 {
                let want = before[i][j] + 0.5 * u[i] * u[j] - 2.0 * v[i] * v[j];
                assert!((m.get(i, j) - want).abs() < 1e-12);
            }
        }
        let d = dense(&m);
        m.swap_indices(1, 5);
        let perm = |i: usize| match i {
            1 => 5,
            5 => 1,
            i => i,
        };
        for i in 0..7 {
            for j in 0..7 {
                assert_eq!(m.get(i, j), d[perm(i)][perm(j)]);
            }
        }
        let back = SymMatrix::from_packed(7, &m.to_packed(), 3).expect("packed size");
        assert_eq!(dense(&back), dense(&m));
        assert!(SymMatrix::from_packed(7, &[0.0; 5], 7).is_none());
    }
}
