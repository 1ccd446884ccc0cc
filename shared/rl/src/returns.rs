//! Returns over an episode's rewards: the discounted return-to-go, and the m-step return
//! bootstrapped from a value estimate (the paper's eq. 5).
//!
//! Both work on a reward slice that may be a finished episode or the part of one seen so
//! far; `terminated` says whether the episode ended in a terminal state after its last
//! reward (no value beyond it) or not (truncated, or still running: the last state still
//! has a value to bootstrap from).

/// `G_t = Σ_{i ≥ t} γ^{i−t} r_i` for every step `t`, without bootstrapping.
pub fn returns_to_go(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut returns = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for (t, &r) in rewards.iter().enumerate().rev() {
        acc = r + gamma * acc;
        returns[t] = acc;
    }
    returns
}

/// The m-step return from step `t`:
/// `Q^m_t = Σ_{i<m} γ^i r_{t+i} + γ^m V(t+m)`, where `value_of_state(k)` is the value
/// estimate of the state before step `k` (`k == rewards.len()` is the last state).
///
/// Near the end the sum stops at the last reward: the bootstrap is then from the last
/// state, `γ^{H−t} V(H)`, or nothing if the episode `terminated` there. `m = 0` is the
/// estimate `V(t)` itself; `m ≥ H` with a terminated episode is the Monte-Carlo return.
pub fn m_step_return(
    rewards: &[f64],
    terminated: bool,
    t: usize,
    m: usize,
    gamma: f64,
    mut value_of_state: impl FnMut(usize) -> f64,
) -> f64 {
    let horizon = rewards.len();
    assert!(
        t <= horizon,
        "step {t} beyond an episode of {horizon} steps"
    );
    let end = (t + m).min(horizon);
    let mut discount = 1.0;
    let mut total = 0.0;
    for &r in &rewards[t..end] {
        total += discount * r;
        discount *= gamma;
    }
    if end < horizon || !terminated {
        total += discount * value_of_state(end);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn return_to_go_discounts_backwards() {
        let g = returns_to_go(&[1.0, 2.0, 4.0], 0.5);
        assert_eq!(g, vec![1.0 + 0.5 * 2.0 + 0.25 * 4.0, 2.0 + 0.5 * 4.0, 4.0]);
        assert!(returns_to_go(&[], 0.9).is_empty());
    }

    /// A hand-made episode: rewards −1, −1, −1, +10; state values V(k) = 100 + k.
    const REWARDS: [f64; 4] = [-1.0, -1.0, -1.0, 10.0];
    fn value(k: usize) -> f64 {
        100.0 + k as f64
    }

    #[test]
    fn one_step_is_the_td_target() {
        let q = m_step_return(&REWARDS, true, 1, 1, 0.9, value);
        assert_eq!(q, -1.0 + 0.9 * 102.0);
    }

    #[test]
    fn m_steps_sum_rewards_then_bootstrap() {
        let q = m_step_return(&REWARDS, true, 0, 3, 0.5, value);
        assert_eq!(q, -1.0 - 0.5 - 0.25 + 0.125 * 103.0);
    }

    #[test]
    fn terminal_end_does_not_bootstrap() {
        // From t = 2 with m = 5 the window runs past the end: r_2 + γ r_3, no value.
        let q = m_step_return(&REWARDS, true, 2, 5, 0.5, value);
        assert_eq!(q, -1.0 + 0.5 * 10.0);
        // m exactly reaching the terminal state: still no value.
        let q = m_step_return(&REWARDS, true, 1, 3, 0.5, value);
        assert_eq!(q, -1.0 - 0.5 + 0.25 * 10.0);
        // m ≥ H on a terminated episode is the Monte-Carlo return.
        let mc = m_step_return(&REWARDS, true, 0, 100, 0.5, |_| panic!("no bootstrap"));
        assert_eq!(mc, returns_to_go(&REWARDS, 0.5)[0]);
    }

    #[test]
    fn truncated_end_bootstraps_from_the_last_state() {
        let q = m_step_return(&REWARDS, false, 2, 5, 0.5, value);
        assert_eq!(q, -1.0 + 0.5 * 10.0 + 0.25 * 104.0);
    }

    #[test]
    fn zero_steps_is_the_estimate_itself() {
        assert_eq!(m_step_return(&REWARDS, true, 2, 0, 0.9, value), 102.0);
    }
}
