use super::*;
use crate::network::OptimizerConfig;

fn config_error(config: &DqnConfig) -> String {
    config.validate().unwrap_err().to_string()
}

/// Regression: `--hidden 100000,100000` passed validation and aborted the process with
/// "memory allocation of 40000000000 bytes failed".
#[test]
fn networks_above_the_parameter_cap_are_refused() {
    let config = DqnConfig { hidden: vec![100_000, 100_000], ..DqnConfig::default() };
    let err = config_error(&config);
    assert_eq!(
        err,
        "invalid config: hidden sizes [100000, 100000] make a network of 10,003,500,005 parameters \
         (28 inputs, 5 outputs); the most is 50,000,000"
    );
    let err = config_error(&DqnConfig { hidden: vec![usize::MAX, usize::MAX], ..DqnConfig::default() });
    assert!(err.contains("parameters (28 inputs, 5 outputs); the most is 50,000,000"), "{err}");
    // 28 -> 4096 -> 4096 -> 5: 16.9M parameters, allowed.
    DqnConfig { hidden: vec![4096, 4096], ..DqnConfig::default() }.validate().unwrap();

    // With a feature extractor the network has 33 inputs, which train() counts: [7053, 7053]
    // makes 49,991,669 parameters from 28 inputs and 50,026,934 from 33.
    let config = DqnConfig { hidden: vec![7053, 7053], ..DqnConfig::default() };
    config.validate().unwrap();
    let mut request = TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), config, 1);
    let extractor = MlpParams::new_random(&[OBS_DIM, 8, N_ACTIONS], &mut ChaCha8Rng::seed_from_u64(1));
    request.start = Start::Features { extractor, name: "extractor.st".into() };
    let err = train(&request, &mut NoObserver).expect_err("refused").to_string();
    assert_eq!(
        err,
        "invalid config: hidden sizes [7053, 7053] make a network of 50,026,934 parameters \
         (33 inputs, 5 outputs); the most is 50,000,000"
    );
}

/// Regression: a learning rate of 1e6 trained to Q-values of 1e21 with no warning.
#[test]
fn diverging_metrics_are_told_apart_from_sane_ones() {
    let report = |td_loss: f32, mean_abs_q: f32| MetricsReport {
        global_step: 5000,
        td_loss,
        q_values: 1.0,
        td_error_abs: 0.5,
        grad_norm: 0.1,
        sps: 1.0,
        epsilon: 0.1,
        mean_return: 0.0,
        episodes: 3,
        mean_abs_q,
    };
    assert_eq!(report(0.5, 2.0).divergence(), None);
    assert_eq!(report(f32::NAN, f32::NAN).divergence(), None, "no update yet");
    assert_eq!(report(f32::INFINITY, 2.0).divergence().unwrap(), "the TD loss is inf at step 5000");
    assert_eq!(
        report(1e30, 1e21).divergence().unwrap(),
        "the mean |Q| is 1e21 at step 5000 (sane values stay below 1e6)"
    );
    assert!(report(0.5, f32::INFINITY).divergence().is_some());

    let dqn = DqnConfig {
        total_timesteps: 2000,
        learning_starts: 100,
        metrics_interval: 1000,
        optimizer: OptimizerConfig { learning_rate: 1e6, ..OptimizerConfig::default() },
        ..DqnConfig::default()
    };
    struct Last(Vec<MetricsReport>);
    impl TrainObserver for Last {
        fn on_metrics(&mut self, report: &MetricsReport) {
            self.0.push(report.clone());
        }
    }
    let mut last = Last(Vec::new());
    let request = TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), dqn, 1);
    train(&request, &mut last).unwrap();
    assert!(last.0.iter().any(|r| r.divergence().is_some()), "{:?}", last.0);
    let sane =
        DqnConfig { total_timesteps: 2000, learning_starts: 100, metrics_interval: 1000, ..DqnConfig::default() };
    let mut last = Last(Vec::new());
    train(&TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), sane, 1), &mut last).unwrap();
    assert!(last.0.iter().all(|r| r.divergence().is_none() && r.mean_abs_q.is_finite()), "{:?}", last.0);
}

#[test]
fn linear_schedule_matches_cleanrl() {
    assert_eq!(linear_schedule(1.0, 0.05, 100.0, 0.0), 1.0);
    assert!((linear_schedule(1.0, 0.05, 100.0, 50.0) - 0.525).abs() < 1e-6);
    assert_eq!(linear_schedule(1.0, 0.05, 100.0, 1000.0), 0.05);
}

#[test]
fn soft_sync_blends_and_hard_sync_copies() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = MlpParams::new_random(&[3, 4, 2], &mut rng);
    let mut t = MlpParams::new_random(&[3, 4, 2], &mut rng);
    let before = t.weights(0)[0];
    sync_target(&mut t, &a, 0.5);
    assert!((t.weights(0)[0] - 0.5 * (before + a.weights(0)[0])).abs() < 1e-6);
    sync_target(&mut t, &a, 1.0);
    assert_eq!(t, a);
}
