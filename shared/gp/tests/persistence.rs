//! The whole GP state survives a bincode 2 round trip bit for bit.

mod common;

use common::{rng, smooth, uniform_points};
use gprl_gp::{ActionKernel, OnlineGp, Sparsity, SquaredExp, StateAction};
use serde::{de::DeserializeOwned, Serialize};

fn round_trip<T: Serialize + DeserializeOwned>(value: &T) -> T {
    let config = bincode::config::standard();
    let bytes = bincode::serde::encode_to_vec(value, config).expect("encode");
    let (back, read) = bincode::serde::decode_from_slice(&bytes, config).expect("decode");
    assert_eq!(read, bytes.len());
    back
}

#[test]
fn budget_gp_round_trip_gives_bit_identical_predictions_and_updates() {
    let mut r = rng(3);
    let kernel = SquaredExp::new(vec![0.5, 0.5, 1.0], 1.0).unwrap();
    let sparsity = Sparsity::Budget {
        max_basis: 40,
        novelty_tol: 1e-3,
    };
    let mut gp = OnlineGp::new(kernel, 0.01, sparsity);
    let xs = uniform_points(&mut r, 300, 3, -2.0, 2.0);
    for x in xs.chunks(3) {
        gp.update(x, smooth(x)).unwrap();
    }
    assert_eq!(gp.basis_len(), 40);
    let mut back = round_trip(&gp);
    assert_eq!(back.stats(), gp.stats());
    let test = uniform_points(&mut r, 50, 3, -2.0, 2.0);
    for x in test.chunks(3) {
        let (a, b) = (gp.predict(x), back.predict(x));
        assert_eq!(a.mean.to_bits(), b.mean.to_bits());
        assert_eq!(a.var.to_bits(), b.var.to_bits());
    }
    // The restored GP also keeps learning identically.
    for x in test.chunks(3) {
        gp.update(x, smooth(x)).unwrap();
        back.update(x, smooth(x)).unwrap();
    }
    for x in xs.chunks(3).take(20) {
        assert_eq!(gp.predict(x).mean.to_bits(), back.predict(x).mean.to_bits());
    }
}

#[test]
fn state_action_exact_gp_round_trip() {
    let kernel = StateAction::new(
        SquaredExp::new(vec![0.3, 0.4], 2.0).unwrap(),
        ActionKernel::discrete(0.25).unwrap(),
    );
    let mut gp = OnlineGp::new(kernel, 0.1, Sparsity::Exact);
    for i in 0..30 {
        let x = [
            (i as f64 * 0.1).sin(),
            (i as f64 * 0.3).cos(),
            (i % 3) as f64,
        ];
        gp.update(&x, x[0] - x[2]).unwrap();
    }
    let back = round_trip(&gp);
    let x = [0.2, 0.1, 1.0];
    assert_eq!(gp.predict(&x), back.predict(&x));
    assert_eq!(back.basis_len(), 30);
}

#[test]
fn corrupt_state_is_refused() {
    let kernel = SquaredExp::new(vec![1.0], 1.0).unwrap();
    let mut gp = OnlineGp::new(kernel, 0.1, Sparsity::Exact);
    gp.update(&[0.0], 1.0).unwrap();
    gp.update(&[1.0], 0.0).unwrap();
    let mut json = serde_json::to_value(&gp).unwrap();
    json["alpha"] = serde_json::json!([1.0]);
    let err = serde_json::from_value::<OnlineGp>(json).unwrap_err();
    assert!(err.to_string().contains("basis values"), "{err}");
    let mut json = serde_json::to_value(&gp).unwrap();
    json["kernel"]["lengthscales"] = serde_json::json!([-1.0]);
    assert!(serde_json::from_value::<OnlineGp>(json).is_err());
}

/// A GP's own states pass [`OnlineGp::check_state`] at every step (budget mode through
/// deletions and forgetting, exact mode); the same state with one number changed, as a
/// hostile checkpoint could hold it, does not.
#[test]
fn genuine_states_pass_their_invariants_and_tampered_ones_do_not() {
    let mut r = rng(11);
    let kernel = SquaredExp::new(vec![0.4, 0.6], 1.5).unwrap();
    let sparsity = Sparsity::Budget {
        max_basis: 25,
        novelty_tol: 1e-3,
    };
    let mut gp = OnlineGp::new(kernel.clone(), 0.01, sparsity);
    let mut exact = OnlineGp::new(kernel, 0.05, Sparsity::Exact);
    let xs = uniform_points(&mut r, 400, 2, -2.0, 2.0);
    for (i, x) in xs.chunks(2).enumerate() {
        if i % 3 == 0 {
            gp.update_forgetting(x, smooth(x), 0.99).unwrap();
        } else {
            gp.update(x, smooth(x)).unwrap();
        }
        gp.check_state()
            .unwrap_or_else(|e| panic!("update {i}: {e}"));
        if i < 60 {
            exact.update(x, smooth(x)).unwrap();
            exact
                .check_state()
                .unwrap_or_else(|e| panic!("exact {i}: {e}"));
        }
    }
    assert!(gp.stats().deletions > 0, "the budget was exceeded");
    let json = serde_json::to_value(&gp).unwrap();
    let tampered = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut json = json.clone();
        edit(&mut json);
        serde_json::from_value::<OnlineGp>(json)
            .expect("shapes still agree")
            .check_state()
            .expect_err("refused")
            .to_string()
    };
    let err = tampered(&|j| j["stats"]["updates"] = serde_json::json!(3));
    assert!(err.contains("updates"), "{err}");
    let err = tampered(&|j| {
        let reduced = j["stats"]["reduced_updates"].as_u64().expect("a counter");
        j["stats"]["full_updates"] = serde_json::json!(3);
        j["stats"]["updates"] = serde_json::json!(3 + reduced);
    });
    assert!(err.contains("full updates"), "{err}");
    // C's diagonal made hugely negative: a negative variance.
    let err = tampered(&|j| j["c_packed"][0] = serde_json::json!(-1e6));
    assert!(err.contains("variance"), "{err}");
    let err = tampered(&|j| j["q_packed"][3] = serde_json::json!(2.5));
    assert!(err.contains("inverse"), "{err}");
    let err = tampered(&|j| j["basis"][4] = serde_json::json!(1.75));
    assert!(err.contains("inverse"), "{err}");
}
