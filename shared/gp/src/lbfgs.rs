//! A small L-BFGS minimiser (two-loop recursion, backtracking Armijo line search) for
//! the few-parameter smooth problems of hyperparameter fitting. Kept here rather than
//! pulled from an optimisation crate because the problem is tiny and the objective may
//! fail (a kernel matrix that is not positive definite), which the line search treats
//! as "too far" and backs off from.

/// Settings of [`minimize`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct LbfgsOptions {
    pub max_iters: usize,
    /// Stop when the largest gradient component is below this.
    pub grad_tol: f64,
    /// Stop when an iteration improves f by less than this (relative).
    pub f_tol: f64,
    /// Number of curvature pairs kept.
    pub memory: usize,
}

/// Outcome of [`minimize`].
#[derive(Clone, Debug)]
pub(crate) struct LbfgsResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub iters: usize,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimise f from x0; `f` returns the value and gradient, or None where undefined.
/// Returns None only if f is undefined at x0.
pub(crate) fn minimize(
    mut f: impl FnMut(&[f64]) -> Option<(f64, Vec<f64>)>,
    x0: &[f64],
    options: LbfgsOptions,
) -> Option<LbfgsResult> {
    let mut x = x0.to_vec();
    let (mut fx, mut g) = f(&x)?;
    let mut pairs: Vec<(Vec<f64>, Vec<f64>, f64)> = Vec::new(); // (s, y, 1/yᵀs)
    let mut iters = 0;
    while iters < options.max_iters {
        if g.iter().fold(0.0f64, |m, v| m.max(v.abs())) < options.grad_tol {
            break;
        }
        iters += 1;
        // Two-loop recursion: d = −H g.
        let mut d: Vec<f64> = g.iter().map(|v| -v).collect();
        let mut alphas = Vec::with_capacity(pairs.len());
        for (s, y, rho) in pairs.iter().rev() {
            let a = rho * dot(s, &d);
            for (di, yi) in d.iter_mut().zip(y) {
                *di -= a * yi;
            }
            alphas.push(a);
        }
        let gamma = match pairs.last() {
            Some((s, y, _)) => dot(s, y) / dot(y, y),
            None => 1.0 / g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0),
        };
        for di in d.iter_mut() {
            *di *= gamma;
        }
        for ((s, y, rho), a) in pairs.iter().zip(alphas.iter().rev()) {
            let b = rho * dot(y, &d);
            for (di, si) in d.iter_mut().zip(s) {
                *di += (a - b) * si;
            }
        }
        let mut slope = dot(&g, &d);
        if slope >= 0.0 {
            // Not a descent direction (curvature went bad): restart with steepest descent.
            pairs.clear();
            d = g.iter().map(|v| -v).collect();
            slope = -dot(&g, &g);
        }
        // Backtracking line search with the Armijo condition.
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..40 {
            let trial: Vec<f64> = x.iter().zip(&d).map(|(xi, di)| xi + step * di).collect();
            if let Some((ft, gt)) = f(&trial) {
                if ft.is_finite() && ft <= fx + 1e-4 * step * slope {
                    accepted = Some((trial, ft, gt));
                    break;
                }
            }
            step *= 0.5;
        }
        let Some((x_new, f_new, g_new)) = accepted else {
            break;
        };
        let s: Vec<f64> = x_new.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 {
            pairs.push((s, y, 1.0 / sy));
            if pairs.len() > options.memory {
                pairs.remove(0);
            }
        }
        let improvement = fx - f_new;
        x = x_new;
        fx = f_new;
        g = g_new;
        if improvement.abs() <= options.f_tol * fx.abs().max(1.0) {
            break;
        }
    }
    Some(LbfgsResult { x, f: fx, iters })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_the_rosenbrock_function() {
        let rosenbrock = |x: &[f64]| {
            let (a, b) = (x[0], x[1]);
            let f = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
            let g = vec![
                -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
                200.0 * (b - a * a),
            ];
            Some((f, g))
        };
        let options = LbfgsOptions {
            max_iters: 500,
            grad_tol: 1e-8,
            f_tol: 0.0,
            memory: 8,
        };
        let result = minimize(rosenbrock, &[-1.2, 1.0], options).unwrap();
        assert!((result.x[0] - 1.0).abs() < 1e-6, "{result:?}");
        assert!((result.x[1] - 1.0).abs() < 1e-6, "{result:?}");
    }

    #[test]
    fn backs_off_where_the_objective_is_undefined() {
        // f(x) = x − log x on x > 0 (undefined elsewhere), minimum at 1.
        let f = |x: &[f64]| (x[0] > 0.0).then(|| (x[0] - x[0].ln(), vec![1.0 - 1.0 / x[0]]));
        let options = LbfgsOptions {
            max_iters: 200,
            grad_tol: 1e-10,
            f_tol: 0.0,
            memory: 5,
        };
        let result = minimize(f, &[8.0], options).unwrap();
        assert!((result.x[0] - 1.0).abs() < 1e-6, "{result:?}");
        assert!(minimize(f, &[-1.0], options).is_none());
    }
}
