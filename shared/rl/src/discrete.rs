//! Discrete actions travel as their index in an `f64`; these helpers turn them back and
//! pick the best of a few action values.

/// The most actions a Discrete space may have in a snapshot or checkpoint that came from
/// outside: an actor scores every action at every step, so a claimed count is bounded
/// before anything is allocated for it.
pub const MAX_ACTIONS: usize = 1 << 16;

/// The index of a discrete action sent as an `f64`, clamped into `0..n`. Learners only
/// send valid indices; input from outside is checked before it reaches an environment.
pub fn action_index(action: f64, n: usize) -> usize {
    action.round().clamp(0.0, n.saturating_sub(1) as f64) as usize
}

/// The index of the largest value, ties to the lowest index (as MATLAB's `max`).
pub fn argmax(values: &[f64]) -> usize {
    (1..values.len()).fold(0, |best, a| if values[a] > values[best] { a } else { best })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_round_and_clamp() {
        assert_eq!(action_index(2.0, 3), 2);
        assert_eq!(action_index(0.6, 3), 1);
        assert_eq!(action_index(-4.0, 3), 0);
        assert_eq!(action_index(7.0, 3), 2);
    }

    #[test]
    fn argmax_prefers_the_first_of_equals() {
        assert_eq!(argmax(&[0.0, 0.0, 0.0]), 0);
        assert_eq!(argmax(&[-1.0, 0.0, 0.0]), 1);
        assert_eq!(argmax(&[-1.0, -2.0, 3.0]), 2);
    }
}
