//! Returns computed from an episode's rewards: the discounted return-to-go and the m-step
//! return bootstrapped from a value estimate (paper eq. 5 and §3.2).

/// G_t = Σ_{i ≥ 0} γⁱ r_{t+i} for every step t of an episode (nothing after its end).
pub fn discounted_returns(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut returns = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for t in (0..rewards.len()).rev() {
        acc = rewards[t] + gamma * acc;
        returns[t] = acc;
    }
    returns
}

/// The m-step returns Q^m_t = Σ_{i<k} γⁱ r_{t+i} + γᵏ b_{t+k} with k = min(m, H − t), for
/// every step t of an episode of H steps.
///
/// `bootstrap` holds H + 1 values: `bootstrap[j]` is the estimate at step j (e.g. the
/// model's Q(s_j, a_j)), and `bootstrap[H]` the value after the last step (0 when the
/// episode terminated, or when, as in the paper, nothing counts beyond the horizon).
/// So m = 0 gives the model's own estimates and m ≥ H the Monte-Carlo return plus the
/// discounted end value.
pub fn m_step_returns(rewards: &[f64], gamma: f64, m: usize, bootstrap: &[f64]) -> Vec<f64> {
    let horizon = rewards.len();
    assert_eq!(
        bootstrap.len(),
        horizon + 1,
        "bootstrap needs one value per step plus the end"
    );
    (0..horizon)
        .map(|t| {
            let k = m.min(horizon - t);
            let mut discount = 1.0;
            let mut sum = 0.0;
            for &reward in &rewards[t..t + k] {
                sum += discount * reward;
                discount *= gamma;
            }
            sum + discount * bootstrap[t + k]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn return_to_go_by_hand() {
        let g = discounted_returns(&[1.0, 2.0, 3.0], 0.5);
        assert_eq!(g, vec![1.0 + 0.5 * 2.0 + 0.25 * 3.0, 2.0 + 0.5 * 3.0, 3.0]);
        assert!(discounted_returns(&[], 0.9).is_empty());
    }

    #[test]
    fn m_step_returns_by_hand() {
        let rewards = [1.0, 2.0, 3.0];
        let bootstrap = [10.0, 20.0, 30.0, 40.0];
        let gamma = 0.5;
        // m = 0: the bootstrap values themselves.
        assert_eq!(
            m_step_returns(&rewards, gamma, 0, &bootstrap),
            vec![10.0, 20.0, 30.0]
        );
        // m = 1: one reward, then the next estimate; the last step uses the end value.
        assert_eq!(
            m_step_returns(&rewards, gamma, 1, &bootstrap),
            vec![1.0 + 0.5 * 20.0, 2.0 + 0.5 * 30.0, 3.0 + 0.5 * 40.0]
        );
        // m ≥ H: the return-to-go plus the discounted end value; with end value 0, Monte Carlo.
        let mc = m_step_returns(&rewards, gamma, 3, &[10.0, 20.0, 30.0, 0.0]);
        assert_eq!(mc, discounted_returns(&rewards, gamma));
        assert_eq!(
            m_step_returns(&rewards, gamma, 99, &[10.0, 20.0, 30.0, 0.0]),
            mc
        );
    }
}
