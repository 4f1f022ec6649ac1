use super::*;
use rand::SeedableRng;

/// The loss `Σ_t≥from Σ c[t] ⊙ h[t]` of an unroll whose inputs, first state and resets are
/// fixed by `setup`.
fn loss_of(params: &GruParams, unroll: &mut GruUnroll, c: &[f32], from: usize) -> f64 {
    unroll.forward(params);
    let start = from * unroll.rows * unroll.units;
    unroll.h[start..].iter().zip(&c[start..]).map(|(&h, &c)| f64::from(h) * f64::from(c)).sum()
}

fn setup(steps: usize, rows: usize, n_in: usize, units: usize) -> (GruParams, GruUnroll, Vec<f32>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let params = GruParams::new_random(n_in, units, &mut rng);
    let mut unroll = GruUnroll::new(n_in, units, steps, rows);
    unroll.x.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    unroll.h0.iter_mut().for_each(|h| *h = rng.random_range(-0.5..0.5));
    unroll.carry[2 * rows + 1] = 0.0; // sequence 1 starts an episode at step 2
    let c = (0..steps * rows * units).map(|_| rng.random_range(-1.0..1.0)).collect();
    (params, unroll, c)
}

#[test]
fn backpropagation_through_time_matches_finite_differences() {
    let (steps, rows, n_in, units, from) = (5, 3, 4, 3, 0);
    let (params, mut unroll, c) = setup(steps, rows, n_in, units);
    unroll.forward(&params);
    let start = from * rows * units;
    unroll.d_h.fill(0.0);
    unroll.d_h[start..].copy_from_slice(&c[start..]);
    unroll.backward(&params, from);
    let grads = unroll.grads.clone();
    let eps = 1e-2f32;
    let mut worst = 0.0f64;
    for tensor in 0..4 {
        for i in 0..params.tensors()[tensor].len() {
            let mut plus = params.clone();
            plus.tensors_mut()[tensor][i] += eps;
            let mut minus = params.clone();
            minus.tensors_mut()[tensor][i] -= eps;
            let numeric = (loss_of(&plus, &mut unroll, &c, from) - loss_of(&minus, &mut unroll, &c, from))
                / (2.0 * f64::from(eps));
            let analytic = f64::from(grads.tensors()[tensor][i]);
            worst = worst.max((numeric - analytic).abs() / (1.0 + numeric.abs()));
        }
    }
    assert!(worst < 2e-3, "analytic and numeric gradients differ by {worst}");
}

#[test]
fn no_gradient_reaches_the_burn_in() {
    let (steps, rows, n_in, units) = (4, 2, 3, 2);
    let (params, mut unroll, _) = setup(steps, rows, n_in, units);
    unroll.forward(&params);
    unroll.d_h.fill(1.0);
    unroll.backward(&params, steps);
    assert!(unroll.grads.tensors().iter().all(|g| g.iter().all(|&v| v == 0.0)), "nothing is trained");
}

#[test]
fn a_step_follows_the_gru_equations() {
    // One input, one unit, by hand: gi = w_i x + b_i, gh = w_h h + b_h per gate.
    let params =
        GruParams::new(1, 1, [vec![0.5, -1.0, 2.0], vec![0.3, 0.2, -0.4], vec![0.1, 0.0, -0.2], vec![0.0, 0.5, 0.1]])
            .unwrap();
    let (x, h) = (0.8f64, -0.6f64);
    let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
    let r = sig(0.5 * x + 0.1 + 0.3 * h);
    let z = sig(-x + 0.0 + 0.2 * h + 0.5);
    let n = (2.0 * x - 0.2 + r * (-0.4 * h + 0.1)).tanh();
    let expected = (1.0 - z) * n + z * h;
    let mut state = GruState::new(1);
    state.set_state(&[h as f32]);
    let got = state.step(&params, &[x as f32])[0];
    assert!((f64::from(got) - expected).abs() < 1e-6, "{got} against {expected}");
    state.reset();
    assert_eq!(state.state(), &[0.0]);
}

#[test]
fn acting_state_and_unroll_agree() {
    let (steps, rows, n_in, units) = (6, 1, 5, 4);
    let (params, mut unroll, _) = setup(steps, rows, n_in, units);
    unroll.carry.fill(1.0);
    unroll.forward(&params);
    let mut state = GruState::new(units);
    state.set_state(&unroll.h0);
    for t in 0..steps {
        let h = state.step(&params, &unroll.x[t * n_in..(t + 1) * n_in]).to_vec();
        for (a, b) in h.iter().zip(unroll.state_at(t)) {
            assert!((a - b).abs() < 1e-5, "step {t}: {a} against {b}");
        }
    }
}

#[test]
fn the_rational_tanh_is_within_a_few_ulp() {
    let mut worst = 0.0f64;
    for i in -20_000..=20_000 {
        let x = i as f32 * 5e-4; // [-10, 10]
        let error = (f64::from(tanh(x)) - f64::from(x).tanh()).abs();
        worst = worst.max(error);
    }
    assert!(worst < 1e-6, "largest error {worst}");
    assert_eq!((tanh(50.0), tanh(-50.0), tanh(0.0)), (1.0, -1.0, 0.0));
    assert!((f64::from(sigmoid(1.5)) - 1.0 / (1.0 + (-1.5f64).exp())).abs() < 1e-6);
}

#[test]
fn a_tensor_of_the_wrong_size_is_refused() {
    let error = GruParams::new(2, 3, [vec![0.0; 18], vec![0.0; 10], vec![0.0; 9], vec![0.0; 9]]).unwrap_err();
    assert_eq!(error, "weight_hh holds 10 values, [9, 3] needs 27");
}
