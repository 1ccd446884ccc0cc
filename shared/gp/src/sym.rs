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

use crate::simd::{axpy_dot, dispatch, dot_inline, Lanes, MulAdd};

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

    /// y = A x and the diagonal of A into `diag`, in one pass (x, y, diag of length n).
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64], diag: &mut [f64]) {
        mul_vec(self.n, self.cap, &self.data, x, y, diag)
    }

    /// xᵀ A x.
    pub fn quad_form(&self, x: &[f64]) -> f64 {
        quad_form(self.n, self.cap, &self.data, x)
    }

    /// A ← A + Σₜ coefₜ vₜ vₜᵀ in one pass over the lower triangle (1 to 3 terms).
    pub fn add_outer<const K: usize>(&mut self, coef: [f64; K], vecs: [&[f64]; K]) {
        self.scale_add_outer(1.0, coef, vecs)
    }

    /// A ← λA + Σₜ coefₜ vₜ vₜᵀ in one pass over the lower triangle (1 to 3 terms): a
    /// forgetting factor folded into the rank update costs one multiply per element
    /// instead of a pass of its own. λ = 1 gives exactly [`SymMatrix::add_outer`].
    pub fn scale_add_outer<const K: usize>(
        &mut self,
        lambda: f64,
        coef: [f64; K],
        vecs: [&[f64]; K],
    ) {
        const { assert!(K >= 1 && K <= 3, "add_outer takes 1 to 3 terms") };
        for v in &vecs {
            assert!(
                v.len() >= self.n,
                "rank-k update vector shorter than the matrix"
            );
        }
        add_outer(self.n, self.cap, &mut self.data, lambda, &coef, &vecs)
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

/// Columns the blocked kernels handle together: a row's x and y (or its update-vector
/// entries) are loaded once per block of columns instead of once per column, which is
/// what bounds the one-column loops (three loads and a store per two multiply-adds).
const BLOCK: usize = 4;
/// Lanes of the explicit accumulators: one AVX2 register.
const LANES: usize = 4;

dispatch! {
    fn mul_vec(n: usize, cap: usize, data: &[f64], x: &[f64], y: &mut [f64], diag: &mut [f64]) -> () = mul_vec_body
}

#[inline(always)]
fn mul_vec_body<F: Lanes>(
    n: usize,
    cap: usize,
    data: &[f64],
    x: &[f64],
    y: &mut [f64],
    diag: &mut [f64],
) {
    let (x, y, diag) = (&x[..n], &mut y[..n], &mut diag[..n]);
    y.fill(0.0);
    let blocked = n - n % BLOCK;
    for j0 in (0..blocked).step_by(BLOCK) {
        let cols: [&[f64]; BLOCK] =
            std::array::from_fn(|c| &data[(j0 + c) * cap..(j0 + c) * cap + n]);
        let xb: [f64; BLOCK] = std::array::from_fn(|c| x[j0 + c]);
        // The block's own small triangle, rows j0..j0 + BLOCK.
        for c in 0..BLOCK {
            let j = j0 + c;
            diag[j] = cols[c][j];
            y[j] = F::mul_add(cols[c][j], xb[c], y[j]);
            for r in j + 1..j0 + BLOCK {
                let a = cols[c][r];
                y[r] = F::mul_add(a, xb[c], y[r]);
                y[j] = F::mul_add(a, x[r], y[j]);
            }
        }
        // Below it, each element serves twice: as part of column j (y[i] += a·xⱼ) and,
        // by symmetry, of row j (y[j] += a·xᵢ).
        let start = j0 + BLOCK;
        let dots = panel_mul_vec::<F>(
            cols.map(|col| &col[start..]),
            xb,
            &mut y[start..],
            &x[start..],
        );
        for c in 0..BLOCK {
            y[j0 + c] += dots[c];
        }
    }
    for j in blocked..n {
        let col = &data[j + j * cap..n + j * cap];
        diag[j] = col[0];
        let below = axpy_dot::<F>(&col[1..], x[j], &mut y[j + 1..], &x[j + 1..]);
        y[j] += F::mul_add(col[0], x[j], below);
    }
}

/// The LANES values of `s` from `i` on, as an array (one range check, one vector load).
#[inline(always)]
fn lanes(s: &[f64], i: usize) -> &[f64; LANES] {
    s[i..i + LANES].try_into().expect("LANES values")
}

#[inline(always)]
fn lanes_mut(s: &mut [f64], i: usize) -> &mut [f64; LANES] {
    (&mut s[i..i + LANES]).try_into().expect("LANES values")
}

/// y += P·xb for a panel P of BLOCK columns (`cols`, as long as y), returning Pᵀx.
#[inline(always)]
fn panel_mul_vec<F: Lanes>(
    cols: [&[f64]; BLOCK],
    xb: [f64; BLOCK],
    y: &mut [f64],
    x: &[f64],
) -> [f64; BLOCK] {
    let len = y.len();
    let x = &x[..len];
    let cols = cols.map(|col| &col[..len]);
    let split = len - len % LANES;
    let xs = xb.map(F::splat);
    let mut acc = [F::splat(0.0); BLOCK];
    for i in (0..split).step_by(LANES) {
        let xi = F::load(lanes(x, i));
        let mut yi = F::load(lanes(y, i));
        for c in 0..BLOCK {
            let a = F::load(lanes(cols[c], i));
            yi = F::fma(a, xs[c], yi);
            acc[c] = F::fma(a, xi, acc[c]);
        }
        F::store(yi, lanes_mut(y, i));
    }
    let mut dots = acc.map(F::sum);
    for i in split..len {
        for c in 0..BLOCK {
            y[i] = F::mul_add(cols[c][i], xb[c], y[i]);
            dots[c] = F::mul_add(cols[c][i], x[i], dots[c]);
        }
    }
    dots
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
    fn add_outer(n: usize, cap: usize, data: &mut [f64], lambda: f64, coef: &[f64], vecs: &[&[f64]]) -> () = add_outer_body
}

#[inline(always)]
fn add_outer_body<F: Lanes>(
    n: usize,
    cap: usize,
    data: &mut [f64],
    lambda: f64,
    coef: &[f64],
    vecs: &[&[f64]],
) {
    // One instance per rank, so every inner loop is bounds-check free and vectorises.
    match (coef, vecs) {
        (&[c0], &[v0]) => rank_update::<F, 1>(n, cap, data, lambda, [c0], [v0]),
        (&[c0, c1], &[v0, v1]) => rank_update::<F, 2>(n, cap, data, lambda, [c0, c1], [v0, v1]),
        (&[c0, c1, c2], &[v0, v1, v2]) => {
            rank_update::<F, 3>(n, cap, data, lambda, [c0, c1, c2], [v0, v1, v2])
        }
        _ => unreachable!("add_outer takes 1 to 3 terms"),
    }
}

/// A ← λA + Σₜ coefₜ vₜ vₜᵀ on the lower triangle. Every element is computed as
/// ((λa + s₀v₀) + s₁v₁) + s₂v₂, in blocks of BLOCK columns or one by one alike.
#[inline(always)]
fn rank_update<F: Lanes, const K: usize>(
    n: usize,
    cap: usize,
    data: &mut [f64],
    lambda: f64,
    coef: [f64; K],
    vecs: [&[f64]; K],
) {
    let vecs = vecs.map(|v| &v[..n]);
    let element = |a: f64, s: &[f64; K], v: [f64; K]| {
        let mut a = lambda * a;
        for t in 0..K {
            a = F::mul_add(s[t], v[t], a);
        }
        a
    };
    let blocked = n - n % BLOCK;
    for j0 in (0..blocked).step_by(BLOCK) {
        // s[c][t] = coefₜ · vₜ[j0 + c]: the column factors of the block.
        let s: [[f64; K]; BLOCK] =
            std::array::from_fn(|c| std::array::from_fn(|t| coef[t] * vecs[t][j0 + c]));
        let mut columns = data[j0 * cap..(j0 + BLOCK) * cap].chunks_exact_mut(cap);
        let cols: [&mut [f64]; BLOCK] =
            std::array::from_fn(|_| columns.next().expect("BLOCK columns"));
        // The block's own small triangle, then the panel below it.
        for c in 0..BLOCK {
            for r in j0 + c..j0 + BLOCK {
                cols[c][r] = element(cols[c][r], &s[c], vecs.map(|v| v[r]));
            }
        }
        let start = j0 + BLOCK;
        let len = n - start;
        let v = vecs.map(|v| &v[start..]);
        let cols = cols.map(|col| &mut col[start..n]);
        let split = len - len % LANES;
        let lambda_v = F::splat(lambda);
        let sv: [[F::V; K]; BLOCK] = s.map(|sc| sc.map(F::splat));
        for i in (0..split).step_by(LANES) {
            let vi: [F::V; K] = std::array::from_fn(|t| F::load(lanes(v[t], i)));
            for c in 0..BLOCK {
                let col = lanes_mut(cols[c], i);
                let mut a = F::mul(lambda_v, F::load(col));
                for t in 0..K {
                    a = F::fma(sv[c][t], vi[t], a);
                }
                F::store(a, col);
            }
        }
        for i in split..len {
            for c in 0..BLOCK {
                cols[c][i] = element(cols[c][i], &s[c], v.map(|v| v[i]));
            }
        }
    }
    for j in blocked..n {
        let s: [f64; K] = std::array::from_fn(|t| coef[t] * vecs[t][j]);
        let col = &mut data[j + j * cap..n + j * cap];
        for (i, a) in (j..n).zip(col.iter_mut()) {
            *a = element(*a, &s, vecs.map(|v| v[i]));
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
        // Sizes around the column blocks and the lanes: blocked part, remainder, both.
        for n in 1..=14 {
            let m = sample(n);
            let d = dense(&m);
            let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let (mut y, mut diag) = (vec![0.0; n], vec![0.0; n]);
            m.mul_vec(&x, &mut y, &mut diag);
            for i in 0..n {
                let want: f64 = (0..n).map(|j| d[i][j] * x[j]).sum();
                assert!(
                    (y[i] - want).abs() < 1e-12,
                    "n {n} row {i}: {} vs {want}",
                    y[i]
                );
                assert_eq!(diag[i], d[i][i]);
            }
            let quad: f64 = (0..n).map(|i| x[i] * y[i]).sum();
            assert!((m.quad_form(&x) - quad).abs() < 1e-11);
        }
    }

    #[test]
    fn scaled_rank_updates_match_dense_at_every_size() {
        for n in 1..=14 {
            let mut m = sample(n);
            let before = dense(&m);
            let u: Vec<f64> = (0..n).map(|i| i as f64 - 2.0).collect();
            let v: Vec<f64> = (0..n).map(|i| (i as f64).cos()).collect();
            let w: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).sin()).collect();
            m.scale_add_outer(0.9, [0.5, -2.0, 0.25], [&u, &v, &w]);
            for i in 0..n {
                for j in 0..n {
                    let want = 0.9 * before[i][j] + 0.5 * u[i] * u[j] - 2.0 * v[i] * v[j]
                        + 0.25 * w[i] * w[j];
                    assert!((m.get(i, j) - want).abs() < 1e-12, "n {n} ({i}, {j})");
                }
            }
            // λ = 1 is add_outer, bit for bit.
            let (mut a, mut b) = (sample(n), sample(n));
            a.scale_add_outer(1.0, [0.5], [&u]);
            b.add_outer([0.5], [&u]);
            assert_eq!(a, b);
        }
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
