//! Faults, end to end with real processes: a simulator that emits NaN, a launcher killed
//! with SIGKILL, configuration errors. Each run has its own output directory and run id;
//! the `Launch` guard kills and reaps whatever is left when a test ends.

mod common;

use std::time::Duration;

use common::*;

#[test]
fn a_simulator_emitting_nan_leads_to_dropped_counted_episodes_and_finite_parameters() {
    let scratch = Scratch::new("nan");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("nan");
    // Every 300th step of each simulator reports a NaN reward: most episodes (20-100 steps)
    // arrive clean, a few carry the NaN, so the run still reaches its target.
    let launch = Launch::start_with_env(
        &preset,
        &out,
        &["--workers", "2", "--steps", "20"],
        &[("GPRL_FAULT_NAN_EVERY", "300")],
    );
    let (status, stderr) = launch.finish(Duration::from_secs(120));
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    let summary = summary(&out);
    let dropped = count(&summary, "dropped_episodes");
    assert!(dropped > 0, "no episode was dropped: {summary}");
    assert!(
        stderr.contains("refused episode") && stderr.contains("non-finite"),
        "the reason is not logged: {stderr}"
    );
    // Accounting: everything published arrived; what was refused is what was dropped.
    assert_eq!(
        count(&summary, "episodes_published"),
        count(&summary, "episodes_received"),
        "{summary}"
    );
    assert_eq!(
        stderr.matches("refused episode").count() as u64,
        dropped,
        "{summary}"
    );
    assert_eq!(count(&summary, "gradient_steps"), 20);
    let parameters = parameters(&out);
    assert!(!parameters.is_empty());
    assert!(
        parameters.iter().all(|p| p.is_finite()),
        "a non-finite parameter was learned: {parameters:?}"
    );
    assert!(summary["eval_mean_return"]
        .as_f64()
        .is_some_and(f64::is_finite));
}
