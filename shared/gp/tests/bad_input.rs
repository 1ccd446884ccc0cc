//! Every kind of bad input gets a typed error and leaves the GP unchanged (checked by
//! comparing the serialised state before and after).

use gprl_gp::{ActionKernel, GpError, Matern52, OnlineGp, Sparsity, SquaredExp};

fn bytes(gp: &OnlineGp) -> Vec<u8> {
    bincode::serde::encode_to_vec(gp, bincode::config::standard()).expect("encode")
}

fn trained() -> OnlineGp {
    let kernel = SquaredExp::new(vec![0.5, 0.8], 1.0).unwrap();
    let mut gp = OnlineGp::new(
        kernel,
        0.05,
        Sparsity::Budget {
            max_basis: 10,
            novelty_tol: 1e-3,
        },
    );
    for i in 0..40 {
        let x = [(i as f64 * 0.77).sin(), (i as f64 * 0.31).cos()];
        gp.update(&x, x[0] + x[1]).unwrap();
    }
    gp
}

#[test]
fn malformed_points_and_targets_are_refused_without_change() {
    let mut gp = trained();
    let before = bytes(&gp);
    let cases: Vec<(Vec<f64>, f64, GpError)> = vec![
        (
            vec![0.1],
            1.0,
            GpError::DimensionMismatch {
                expected: 2,
                got: 1,
            },
        ),
        (
            vec![0.1, 0.2, 0.3],
            1.0,
            GpError::DimensionMismatch {
                expected: 2,
                got: 3,
            },
        ),
        (
            vec![f64::NAN, 0.2],
            1.0,
            GpError::NonFiniteInput {
                index: 0,
                value: f64::NAN,
            },
        ),
        (
            vec![0.1, f64::INFINITY],
            1.0,
            GpError::NonFiniteInput {
                index: 1,
                value: f64::INFINITY,
            },
        ),
        (vec![0.1, 0.2], f64::NAN, GpError::NonFiniteTarget(f64::NAN)),
        (
            vec![0.1, 0.2],
            f64::NEG_INFINITY,
            GpError::NonFiniteTarget(f64::NEG_INFINITY),
        ),
    ];
    for (x, y, want) in cases {
        let err = gp.update(&x, y).unwrap_err();
        // NaN != NaN, so compare the variant and the message.
        assert_eq!(
            std::mem::discriminant(&err),
            std::mem::discriminant(&want),
            "{err}"
        );
        assert_eq!(err.to_string(), want.to_string());
        assert_eq!(bytes(&gp), before, "state changed after {err}");
    }
    assert!(gp.try_predict(&[0.1]).is_err());
    assert!(gp.predict_many(&[0.1, 0.2, 0.3]).is_err());
    assert!(gp.refit(&[0.1, 0.2, 0.3], &[1.0]).is_err());
    assert!(gp.refit(&[0.1, f64::NAN], &[1.0]).is_err());
    assert!(gp.refit(&[], &[]).is_err());
    assert!(matches!(
        gp.scale_covariance(1.5),
        Err(GpError::InvalidForgetting(_))
    ));
    assert!(matches!(
        gp.scale_covariance(f64::NAN),
        Err(GpError::InvalidForgetting(_))
    ));
    assert!(gp.set_noise_var(0.0).is_err());
    assert!(gp.set_noise_var(-1.0).is_err());
    assert!(gp.set_prune_tol(1.0).is_err());
    assert_eq!(bytes(&gp), before);
}

#[test]
fn non_positive_hyperparameters_are_refused() {
    assert!(SquaredExp::new(vec![0.5, 0.0], 1.0).is_err());
    assert!(SquaredExp::new(vec![0.5, -1.0], 1.0).is_err());
    assert!(SquaredExp::new(vec![0.5, f64::NAN], 1.0).is_err());
    assert!(SquaredExp::new(vec![0.5], 0.0).is_err());
    assert!(SquaredExp::new(vec![0.5], f64::INFINITY).is_err());
    assert!(SquaredExp::new(vec![], 1.0).is_err());
    assert!(Matern52::new(vec![-0.5], 1.0).is_err());
    assert!(ActionKernel::continuous(vec![0.0]).is_err());
    assert!(ActionKernel::discrete(1.0).is_err());
    assert!(ActionKernel::discrete(-0.1).is_err());
    let kernel = SquaredExp::new(vec![1.0], 1.0).unwrap();
    for noise in [0.0, -0.1, f64::NAN] {
        assert!(matches!(
            OnlineGp::try_new(kernel.clone(), noise, Sparsity::Exact),
            Err(GpError::InvalidHyperparameter {
                name: "noise_var",
                ..
            })
        ));
        // `new` never panics: every update reports the error and nothing changes.
        let mut gp = OnlineGp::new(kernel.clone(), noise, Sparsity::Exact);
        assert!(gp.update(&[0.0], 1.0).is_err());
        assert_eq!(gp.basis_len(), 0);
    }
}

#[test]
fn zero_budget_and_bad_tolerance_are_refused() {
    let kernel = SquaredExp::new(vec![1.0], 1.0).unwrap();
    let zero = Sparsity::Budget {
        max_basis: 0,
        novelty_tol: 1e-3,
    };
    assert_eq!(
        OnlineGp::try_new(kernel.clone(), 0.1, zero).unwrap_err(),
        GpError::ZeroBudget
    );
    let mut gp = OnlineGp::new(kernel.clone(), 0.1, zero);
    assert_eq!(gp.update(&[0.0], 1.0).unwrap_err(), GpError::ZeroBudget);
    assert_eq!(gp.basis_len(), 0);
    for tol in [-1e-3, 1.0, f64::NAN] {
        let sparsity = Sparsity::Budget {
            max_basis: 5,
            novelty_tol: tol,
        };
        assert!(matches!(
            OnlineGp::try_new(kernel.clone(), 0.1, sparsity),
            Err(GpError::InvalidNoveltyTol(_))
        ));
    }
}
