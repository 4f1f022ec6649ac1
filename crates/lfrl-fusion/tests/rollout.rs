//! On-policy distillation (`rollout_steps`): the new model drives in its inputs' built-in
//! arenas and learns their labels there.

use lfrl_fusion::{Error, FusionConfig, FusionInput, Method, NoObserver, fuse, fuse_with_threads};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{
    DqnConfig, FitReport, GreedyPolicy, ModelFile, PrivateOrigin, Provenance, SharedOrigin, Start, StateArena,
    TrainRequest, train,
};
use lfrl_sim::{ArenaSpec, Env, SimConfig};
use rand::SeedableRng;

/// A private `28 -> 32 -> 32 -> 5` of random parameters of `seed`, "trained" in `arena`.
fn private(arena: &str, seed: u64) -> ModelFile {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut params = MlpParams::new_random(&[28, 32, 32, 5], &mut rng);
    let last = params.n_layers() - 1;
    params.weights_mut(last).iter_mut().for_each(|w| *w *= 8.0);
    // One offset for every action, so the greedy action depends on the observation.
    params.biases_mut(last).iter_mut().for_each(|b| *b = 3.0);
    ModelFile::builder()
        .params(params)
        .arena(arena)
        .env_steps(1000)
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .reward_scale(0.01)
        .build()
}

fn input(name: &str, model: ModelFile) -> FusionInput {
    FusionInput::new(name, model)
}

fn small() -> FusionConfig {
    FusionConfig { samples: 2000, max_epochs: 20, patience: 0, seed: 3, ..FusionConfig::default() }
}

/// The share of `steps` steps of `driver` driving greedily in `arena` (training-style episodes
/// from seed 1000) where `teacher` would take the same action.
fn agreement_where_it_drives(driver: &ModelFile, teacher: &ModelFile, arena: &str, steps: usize) -> f64 {
    let sim = SimConfig { random_first_goal: true, ..SimConfig::default() };
    let mut env = Env::new(ArenaSpec::builtin(arena).unwrap(), sim).unwrap();
    let (mut driver, mut teacher) = (GreedyPolicy::new(driver), GreedyPolicy::new(teacher));
    let mut observation = *env.reset(Some(1000));
    let (mut same, mut episode) = (0usize, 1000u64);
    for _ in 0..steps {
        let action = driver.act(&observation);
        same += usize::from(action == teacher.act(&observation));
        let step = env.step(action);
        observation = if step.terminated || step.truncated {
            episode += 1;
            *env.reset(Some(episode))
        } else {
            *env.observation()
        };
    }
    same as f64 / steps as f64
}

/// A private trained `steps` steps in `arena`: its greedy actions follow the scan and the goal.
fn trained(arena: &str, steps: u64) -> ModelFile {
    let request = TrainRequest {
        arena: ArenaSpec::builtin(arena).unwrap(),
        sim: SimConfig::default(),
        dqn: DqnConfig { total_timesteps: steps, ..DqnConfig::default() },
        seed: 1,
        start: Start::Scratch,
    };
    train(&request, &mut lfrl_rl::NoObserver).unwrap().model
}

#[test]
fn rollouts_teach_the_student_its_teacher_s_actions_where_it_drives() {
    let teacher = trained("env1", 6000);
    let inputs = [input("env1.st", teacher.clone())];
    let plain = fuse(&inputs, None, &small(), &mut NoObserver).unwrap();
    assert_eq!(plain.report.rollout_samples, 0);
    assert!(plain.report.rollout_arenas.is_empty());
    let config = FusionConfig { rollout_steps: 3000, rollout_rounds: 2, ..small() };
    let rolled = fuse(&inputs, None, &config, &mut NoObserver).unwrap();
    let report = &rolled.report;
    assert_eq!(report.rollout_arenas, ["env1"]);
    assert_eq!(report.rollout_samples, 6000, "two rounds of 3000 steps in one arena");
    assert_eq!(report.epochs, 20, "the rounds take no epochs of their own");
    let before = agreement_where_it_drives(&plain.model, &teacher, "env1", 3000);
    let after = agreement_where_it_drives(&rolled.model, &teacher, "env1", 3000);
    eprintln!("agreement with the teacher where the student drives: {before:.3} -> {after:.3}");
    assert!(after >= before + 0.05, "{before:.3} -> {after:.3}");
    // Recorded in the model's fusion config.
    let entries = rolled.model.meta.provenance.entries();
    let recorded: serde_json::Value = serde_json::from_str(&entries["fusion_config"]).unwrap();
    assert_eq!(recorded["rollout_steps"], 3000);
    assert_eq!(recorded["rollout_rounds"], 2);
    let plain_entries = plain.model.meta.provenance.entries();
    assert!(
        !plain_entries["fusion_config"].contains("rollout"),
        "left out when off: {}",
        plain_entries["fusion_config"]
    );
}

/// A shared model whose states came from `arenas`.
fn shared_of(arenas: &[&str]) -> FusionInput {
    let mut model = private("fused", 21);
    let per_arena = 20;
    model.states = vec![0.5f32; per_arena * arenas.len() * 28];
    for row in model.states.chunks_exact_mut(28) {
        row[24] = 0.1; // heading
        row[25] = 1.0; // goal distance
        row[27] = 0.0; // index of the min range
    }
    model.meta.state_arenas = arenas.iter().map(|a| StateArena { arena: a.to_string(), states: per_arena }).collect();
    model.meta.provenance = Provenance::Shared(SharedOrigin {
        tensor_sha256: None,
        generation: 1,
        inputs: Vec::new(),
        fusion_config: "{}".to_string(),
        fit: FitReport { r2: 0.0, mse: 0.0, action_agreement: 0.0, mean_regret: 0.0 },
    });
    input("shared-1G.st", model)
}

/// With `failures`, the second round gives the arena where the student crashed more in the
/// first the larger share of the same total; `equal` keeps every arena's steps.
#[test]
fn failure_shares_send_the_second_round_where_the_student_crashed() {
    // A trained env1 private drives env1 well; a random env3 one crashes there.
    let inputs = [input("env1.st", trained("env1", 6000)), input("env3.st", private("env3", 5))];
    let equal = FusionConfig { rollout_steps: 1000, rollout_rounds: 2, ..small() };
    let plain = fuse(&inputs, None, &equal, &mut NoObserver).unwrap().report;
    assert_eq!(plain.rollout_arenas, ["env1", "env3"]);
    assert_eq!(plain.rollout_arena_steps, [[1000, 1000], [1000, 1000]]);
    let config = FusionConfig { rollout_shares: lfrl_fusion::RolloutShares::Failures, ..equal };
    let outcome = fuse(&inputs, None, &config, &mut NoObserver).unwrap();
    let report = &outcome.report;
    let [first, second] = [&report.rollout_collisions[0], &report.rollout_collisions[1]];
    eprintln!("collisions {first:?} then {second:?}, steps {:?}", report.rollout_arena_steps);
    assert_eq!(report.rollout_collisions.len(), 2, "a row a round");
    assert!(first[1] > first[0], "the student crashes more in env3: {first:?}");
    let steps = &report.rollout_arena_steps;
    assert_eq!(steps[0], [1000, 1000], "the first round is equal");
    assert!(steps[1][1] > steps[1][0] && steps[1][0] >= 250, "{steps:?}");
    assert_eq!(steps[1].iter().sum::<usize>(), 2000, "the same total");
    assert_eq!(report.rollout_samples, plain.rollout_samples);
    let recorded = &outcome.model.meta.provenance.entries()["fusion_config"];
    assert!(recorded.contains(r#""rollout_shares":"failures""#), "{recorded}");
}

#[test]
fn the_arenas_are_the_privates_then_the_shared_model_s_and_only_built_in_ones() {
    let privates = [input("a.st", private("env2", 1)), input("b.st", private("my-floor", 2))];
    let shared = shared_of(&["env1", "env2", "somewhere"]);
    let config = FusionConfig { rollout_steps: 200, ..small() };
    let outcome = fuse(&privates, Some(&shared), &config, &mut NoObserver).unwrap();
    assert_eq!(outcome.report.rollout_arenas, ["env2", "env1"], "no simulator for my-floor or somewhere");
    assert_eq!(outcome.report.rollout_samples, 400);
    // The same bytes whatever the thread count, rollouts included.
    let again = fuse_with_threads(&privates, Some(&shared), &config, 1, &mut NoObserver).unwrap();
    assert_eq!(outcome.model.to_bytes().unwrap(), again.model.to_bytes().unwrap());
    let other = FusionConfig { seed: 4, ..config };
    let other = fuse(&privates, Some(&shared), &other, &mut NoObserver).unwrap();
    assert_ne!(outcome.model.params, other.model.params, "another seed, other rollouts");
}

#[test]
fn bad_rollout_settings_are_refused_naming_the_field() {
    let inputs = [input("env1.st", private("env1", 1))];
    let cases = [
        (FusionConfig { rollout_steps: 100, method: Method::Fedavg, ..small() }, "rollout_steps"),
        (FusionConfig { rollout_steps: 100, rollout_rounds: 0, ..small() }, "rollout_rounds"),
        (FusionConfig { rollout_steps: 20_000_000, ..small() }, "rollout_steps"),
    ];
    for (config, field) in cases {
        match fuse(&inputs, None, &config, &mut NoObserver) {
            Err(Error::InvalidConfig { field: got, reason }) => assert_eq!(got, field, "{reason}"),
            other => panic!("{field}: expected a refusal, got {:?}", other.map(|o| o.report)),
        }
    }
}

/// `epoch_rows` holds every epoch at that many rows while the rounds add rows, and the model
/// records it; the report counts the steps.
#[test]
fn epoch_rows_keep_the_steps_while_the_rounds_add_rows() {
    let inputs = [input("env1.st", private("env1", 1)), input("env2.st", private("env2", 2))];
    let grown = FusionConfig { rollout_steps: 300, rollout_rounds: 2, ..small() };
    let all = fuse(&inputs, None, &grown, &mut NoObserver).unwrap().report;
    // 1,800 training rows, then 540 more after each of epochs 6 and 13 (90% of 600 states).
    let rows = |epoch: usize| 1800 + 540 * usize::from(epoch > 6) + 540 * usize::from(epoch > 13);
    assert_eq!(all.steps, (1..=20).map(|e| rows(e).div_ceil(64)).sum::<usize>(), "{all:?}");
    let capped = FusionConfig { epoch_rows: 1000, ..grown };
    let outcome = fuse(&inputs, None, &capped, &mut NoObserver).unwrap();
    assert_eq!(outcome.report.steps, 20 * 1000usize.div_ceil(64));
    assert_eq!(outcome.report.rollout_samples, all.rollout_samples, "the same rounds");
    let recorded = &outcome.model.meta.provenance.entries()["fusion_config"];
    assert!(recorded.contains(r#""epoch_rows":1000"#), "{recorded}");
}
