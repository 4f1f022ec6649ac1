//! Learning smoke tests: the real DQN on the real simulator, small seeded budgets, asserted outcomes.

use lfrl_rl::{
    DqnConfig, EvalConfig, EvalJob, ModelFile, NoObserver, Start, TrainRequest, evaluate, evaluate_parallel, train,
    train_parallel,
};
use lfrl_sim::{ArenaSpec, SimConfig};

fn request(arena: &str, steps: u64, seed: u64) -> TrainRequest {
    TrainRequest {
        arena: ArenaSpec::builtin(arena).expect("built-in arena"),
        sim: SimConfig::default(),
        dqn: DqnConfig { total_timesteps: steps, ..DqnConfig::default() },
        seed,
        start: Start::Scratch,
    }
}

fn eval(outcome: &lfrl_rl::TrainOutcome, request: &TrainRequest) -> lfrl_rl::EvalReport {
    let config = EvalConfig { episodes: 50, score_episodes: 10, seed: 0 };
    evaluate(&outcome.model, &request.arena, &request.sim, &config).unwrap()
}

#[test]
fn dqn_learns_env1() {
    let trained_request = request("env1", 40_000, 1);
    let trained = eval(&train(&trained_request, &mut NoObserver).unwrap(), &trained_request);
    assert!(trained.success_rate >= 0.9, "env1 after 40k steps: {trained:?}");
    assert!(trained.spl > 0.5, "successful paths should be reasonably short: {trained:?}");
    // An untrained network does much worse: learning, not luck.
    let untrained_request = request("env1", 1, 1);
    let untrained = eval(&train(&untrained_request, &mut NoObserver).unwrap(), &untrained_request);
    assert!(untrained.success_rate < 0.5, "untrained baseline: {untrained:?}");
}

/// `n_step = 3` changes the TD targets (another model from the same seed) and still learns.
#[test]
fn dqn_with_n_step_returns_learns_env1() {
    let one_step = request("env1", 30_000, 2);
    let n_step = TrainRequest { dqn: DqnConfig { n_step: 3, ..one_step.dqn.clone() }, ..one_step.clone() };
    let trained = train(&n_step, &mut NoObserver).unwrap();
    let report = eval(&trained, &n_step);
    assert!(report.success_rate >= 0.9, "env1 after 30k steps with 3-step returns: {report:?}");
    assert!(trained.requirement_step.is_some(), "the requirement met within 30k steps: {report:?}");
    assert_ne!(trained.model.params, train(&one_step, &mut NoObserver).unwrap().model.params);
}

/// `dueling = true` trains another model from the same seed, which still learns env1; its file
/// is a plain Q-network of the same layers, so it fuses and transfers as any other.
#[test]
fn dqn_with_a_dueling_head_learns_env1() {
    let plain = request("env1", 30_000, 2);
    let plain = TrainRequest { dqn: DqnConfig { n_step: 3, ..plain.dqn.clone() }, ..plain };
    let dueling = TrainRequest { dqn: DqnConfig { dueling: true, ..plain.dqn.clone() }, ..plain.clone() };
    let trained = train(&dueling, &mut NoObserver).unwrap();
    let report = eval(&trained, &dueling);
    assert!(report.success_rate >= 0.9, "env1 after 30k steps with a dueling head: {report:?}");
    let plain = train(&plain, &mut NoObserver).unwrap().model;
    assert_eq!(trained.model.params.sizes(), plain.params.sizes());
    assert_ne!(trained.model.params, plain.params);
}

/// `history = 2`: the network sees the last two observations (56 inputs), the model's spec says
/// so, and it still learns env1, evaluated by a policy that keeps the history.
#[test]
fn dqn_with_a_history_of_observations_learns_env1() {
    let base = request("env1", 30_000, 2);
    let request = TrainRequest { dqn: DqnConfig { history: 2, n_step: 3, ..base.dqn.clone() }, ..base };
    let trained = train(&request, &mut NoObserver).unwrap();
    assert_eq!(trained.model.meta.obs.history, 2);
    assert_eq!((trained.model.meta.obs.n_inputs, trained.model.params.n_inputs()), (56, 56));
    let report = eval(&trained, &request);
    assert!(report.success_rate >= 0.9, "env1 after 30k steps with a history of 2: {report:?}");
    // Its saved file reads back with the history.
    let back = ModelFile::from_bytes(&trained.model.to_bytes().unwrap()).unwrap();
    assert_eq!(back.meta.obs, trained.model.meta.obs);
}

/// `[dqn.recurrent] units = 32`: a GRU in front of the network, trained on sequences with a
/// burn-in and 3-step returns, learns env1; the network takes the observation and the GRU's
/// state (28 + 32 inputs), the file keeps the layer, and its greedy policy (which steps the
/// state) reaches the goals. Two runs of the same seed give the same model.
#[test]
fn dqn_with_a_recurrent_layer_learns_env1() {
    let base = request("env1", 30_000, 1);
    let recurrent = lfrl_rl::RecurrentConfig { units: 32, ..Default::default() };
    let request = TrainRequest { dqn: DqnConfig { recurrent, n_step: 3, ..base.dqn.clone() }, ..base };
    let trained = train(&request, &mut NoObserver).unwrap();
    let gru = trained.model.recurrent.as_ref().expect("the model keeps its recurrent layer");
    assert_eq!((gru.n_inputs(), gru.units(), trained.model.params.n_inputs()), (28, 32, 60));
    let report = eval(&trained, &request);
    assert!(report.success_rate >= 0.9, "env1 after 30k steps with a recurrent layer: {report:?}");
    let back = ModelFile::from_bytes(&trained.model.to_bytes().unwrap()).unwrap();
    assert_eq!(back, trained.model, "the file reads back with its layer");
    let config = EvalConfig { episodes: 50, score_episodes: 10, seed: 0 };
    assert_eq!(evaluate(&back, &request.arena, &request.sim, &config).unwrap(), report);
    let again = train(
        &TrainRequest { dqn: DqnConfig { total_timesteps: 3_000, ..request.dqn.clone() }, ..request.clone() },
        &mut NoObserver,
    )
    .unwrap();
    let again2 = train(
        &TrainRequest { dqn: DqnConfig { total_timesteps: 3_000, ..request.dqn.clone() }, ..request },
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(again.model.to_bytes().unwrap(), again2.model.to_bytes().unwrap(), "same seed, same bits");
}

#[test]
fn training_is_deterministic_alone_and_in_parallel() {
    let a = request("env2", 4_000, 5);
    let b = request("env3", 4_000, 6);
    let alone_a = train(&a, &mut NoObserver).unwrap();
    let alone_a2 = train(&a, &mut NoObserver).unwrap();
    assert_eq!(alone_a.model.params, alone_a2.model.params, "same seed, same model");
    assert_eq!(alone_a.returns, alone_a2.returns);
    let both = train_parallel(&[a.clone(), b.clone()], &mut [NoObserver, NoObserver], 2).unwrap();
    let mut both = both.into_iter();
    let par_a = both.next().unwrap().unwrap();
    let par_b = both.next().unwrap().unwrap();
    assert_eq!(par_a.model.params, alone_a.model.params, "parallel training gives the model training alone gives");
    let alone_b = train(&b, &mut NoObserver).unwrap();
    assert_eq!(par_b.model.params, alone_b.model.params);
    let other = train(&request("env2", 4_000, 99), &mut NoObserver).unwrap();
    assert_ne!(other.model.params, alone_a.model.params, "the seed matters");
}

#[test]
fn parallel_evaluation_gives_what_each_evaluation_gives_alone() {
    let r = request("env1", 3_000, 2);
    let model = train(&r, &mut NoObserver).unwrap().model;
    let config = EvalConfig { episodes: 8, score_episodes: 3, seed: 4 };
    let arenas: Vec<ArenaSpec> = ["env1", "env2", "test1"].iter().map(|n| ArenaSpec::builtin(n).unwrap()).collect();
    let jobs: Vec<EvalJob> =
        arenas.iter().map(|arena| EvalJob { model: &model, arena, sim: &r.sim, config: &config }).collect();
    let alone: Vec<lfrl_rl::EvalReport> =
        arenas.iter().map(|arena| evaluate(&model, arena, &r.sim, &config).unwrap()).collect();
    for threads in [1, 2, 3] {
        let parallel: Vec<lfrl_rl::EvalReport> =
            evaluate_parallel(&jobs, threads).unwrap().into_iter().map(Result::unwrap).collect();
        assert_eq!(parallel, alone, "{threads} threads");
    }
    assert_eq!(alone[2].env, "test1");
    // A model that does not fit the simulator is an error of its job, not a panic.
    let short_laser = SimConfig { laser_range: 2.0, ..SimConfig::default() };
    let job = EvalJob { model: &model, arena: &arenas[0], sim: &short_laser, config: &config };
    let err = evaluate_parallel(&[job], 1).unwrap().remove(0).unwrap_err().to_string();
    assert!(err.contains("laser range"), "{err}");
}

#[test]
fn init_with_wrong_shape_is_refused() {
    let mut r = request("env1", 10, 1);
    let outcome = train(&r, &mut NoObserver).unwrap();
    r.dqn.hidden = vec![32];
    r.start = Start::Params { model: Box::new(outcome.model), name: "env1.st".into() };
    let err = train(&r, &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("[28, 64, 64, 5]") && err.contains("[28, 32, 5]"), "{err}");
}

#[test]
fn evaluation_of_zero_episodes_is_refused() {
    let r = request("env1", 10, 1);
    let outcome = train(&r, &mut NoObserver).unwrap();
    for (episodes, score_episodes) in [(0, 1), (1, 0)] {
        let config = EvalConfig { episodes, score_episodes, seed: 0 };
        let err = evaluate(&outcome.model, &r.arena, &r.sim, &config).unwrap_err().to_string();
        assert!(err.contains("episodes must be at least 1, got 0"), "{err}");
    }
}

/// Feature-extractor transfer (the paper's Fig. 5): the frozen model's Q-values are appended to
/// the inputs, the file embeds the extractor, and the model evaluates the same after a reload.
#[test]
fn feature_extractor_model_learns_and_evaluates_the_same_after_save_load() {
    let prior_request = request("env1", 30_000, 3);
    let prior = train(&prior_request, &mut NoObserver).unwrap().model;

    let mut r = request("env2", 40_000, 4);
    r.start = Start::Features { extractor: prior.params.clone(), name: "env1.st".into() };
    let outcome = train(&r, &mut NoObserver).unwrap();
    let model = &outcome.model;
    assert_eq!(model.extractor.as_ref(), Some(&prior.params), "the file embeds the frozen extractor unchanged");
    assert_eq!(model.params.sizes(), [28 + 5, 64, 64, 5]);
    assert_eq!(model.meta.provenance.private().unwrap().features.as_deref(), Some("env1.st"));
    let before = eval(&outcome, &r);
    assert!(before.success_rate >= 0.8, "env2 with env1 features after 40k steps: {before:?}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("features.st");
    model.save(&path).unwrap();
    let loaded = lfrl_rl::ModelFile::load(&path).unwrap();
    assert_eq!(&loaded, model);
    let config = EvalConfig { episodes: 50, score_episodes: 10, seed: 0 };
    let after = evaluate(&loaded, &r.arena, &r.sim, &config).unwrap();
    assert_eq!(
        (after.success_rate, after.spl, after.mean_score),
        (before.success_rate, before.spl, before.mean_score),
        "same model, same evaluation"
    );

    let mut bad = request("env2", 10, 4);
    bad.start = Start::Features { extractor: lfrl_rl::network::MlpParams::zeros(&[26, 8, 5]), name: "bad.st".into() };
    let err = train(&bad, &mut NoObserver).unwrap_err().to_string();
    assert!(
        err.contains("feature extractor must map the 28 observation values to 5") && err.contains("[26, 8, 5]"),
        "{err}"
    );
}

/// Parameter transfer starts from the given parameters: with no update yet, the output is the input.
#[test]
fn parameter_transfer_starts_from_the_given_parameters() {
    let prior = train(&request("env1", 2_000, 3), &mut NoObserver).unwrap().model;
    let mut r = request("env3", 500, 8); // fewer steps than learning_starts: no update
    r.start = Start::Params { model: Box::new(prior.clone()), name: "env1.st".into() };
    let outcome = train(&r, &mut NoObserver).unwrap();
    assert_eq!(outcome.model.params, prior.params);
    let origin = outcome.model.meta.provenance.private().unwrap();
    assert_eq!(origin.init.as_deref(), Some("env1.st"));
    assert_eq!(origin.features, None, "a plain network brings no extractor");
}

/// Logs `start` and `episode` events of one run into a shared list.
struct EventLog {
    run: usize,
    events: std::sync::Arc<std::sync::Mutex<Vec<(usize, &'static str)>>>,
}

impl lfrl_rl::TrainObserver for EventLog {
    fn on_start(&mut self) {
        self.events.lock().unwrap().push((self.run, "start"));
    }
    fn on_episode_end(&mut self, _report: &lfrl_rl::EpisodeReport) {
        self.events.lock().unwrap().push((self.run, "episode"));
    }
}

#[test]
fn a_queued_run_starts_when_its_turn_comes() {
    // Two runs on one thread: the second starts (and its wall clock with it) after the first.
    let events = std::sync::Arc::default();
    let mut observers: Vec<EventLog> =
        (0..2).map(|run| EventLog { run, events: std::sync::Arc::clone(&events) }).collect();
    let results = train_parallel(&[request("env1", 1_500, 1), request("env2", 1_500, 2)], &mut observers, 1).unwrap();
    assert!(results.iter().all(Result::is_ok));
    let events = events.lock().unwrap();
    assert_eq!(events.iter().filter(|e| e.1 == "start").count(), 2, "one start per run: {events:?}");
    let first_of = |run| events.iter().position(|e| e.0 == run).unwrap();
    let last_of = |run| events.iter().rposition(|e| e.0 == run).unwrap();
    let (first, second) = if events[0].0 == 0 { (0, 1) } else { (1, 0) };
    assert_eq!(events[first_of(first)].1, "start");
    assert_eq!(events[first_of(second)].1, "start");
    assert!(first_of(second) > last_of(first), "the queued run starts after the first ends: {events:?}");
}

/// The kept states come from a stream of their own: the weights are bit-identical with and
/// without them, the file without them is what it was, and the states are observations the
/// environment gave (28 values, ranges within the laser's reach).
#[test]
fn keeping_states_does_not_change_training() {
    let plain_request = request("env2", 3_000, 4);
    let mut keeping = request("env2", 3_000, 4);
    keeping.dqn.keep_states = 500;
    let plain = train(&plain_request, &mut NoObserver).unwrap().model;
    let kept = train(&keeping, &mut NoObserver).unwrap().model;
    assert_eq!(kept.params, plain.params, "bit-identical weights");
    assert!(plain.states.is_empty());
    assert_eq!((kept.n_states(), kept.states.len()), (500, 500 * lfrl_sim::OBS_DIM));
    for row in kept.state_rows() {
        assert!(row[..24].iter().all(|&r| (0.0..=3.5).contains(&r)), "{row:?}");
        assert!(row[24].abs() <= 3.15 && row[27] >= 0.0 && row[27] <= 23.0, "{row:?}");
    }
    let mut distinct: Vec<Vec<u32>> = kept.state_rows().map(|r| r.iter().map(|v| v.to_bits()).collect()).collect();
    distinct.sort();
    distinct.dedup();
    assert!(distinct.len() > 450, "drawn without replacement: {} distinct of 500", distinct.len());
    let again = train(&keeping, &mut NoObserver).unwrap().model;
    assert_eq!(again.states, kept.states, "seeded");
    // More than the buffer holds: every transition's state once.
    let mut all = request("env1", 300, 4);
    all.dqn.keep_states = 10_000;
    assert_eq!(train(&all, &mut NoObserver).unwrap().model.n_states(), 300);
    // Saved and loaded: states intact, the weights' tensors unchanged.
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = (dir.path().join("with.st"), dir.path().join("without.st"));
    kept.save(&with).unwrap();
    plain.save(&without).unwrap();
    assert_eq!(ModelFile::load(&with).unwrap(), kept);
    let (with, without) = (std::fs::read(&with).unwrap(), std::fs::read(&without).unwrap());
    assert_eq!(with.len() - without.len(), 500 * 28 * 4 + header_growth(&with, &without));
}

/// Bytes the `states` entry adds to the header.
fn header_growth(with: &[u8], without: &[u8]) -> usize {
    let header = |b: &[u8]| u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    header(with) - header(without)
}

/// The waypoint mode in the office: the same learner, the planner's waypoint as its goal inputs,
/// reaches the goals behind the walls and scores well above the same run on the goal's own
/// heading and distance (measured: 2,681 against 1,240 at 100k steps, seed 2).
#[test]
fn the_waypoint_mode_learns_the_office_better() {
    let plain = request("office", 100_000, 2);
    let waypoints = TrainRequest { sim: SimConfig { waypoints: true, ..SimConfig::default() }, ..plain.clone() };
    let config = EvalConfig { episodes: 50, score_episodes: 20, seed: 0 };
    let report = |request: &TrainRequest| {
        let trained = train(request, &mut NoObserver).unwrap();
        assert_eq!(trained.model.meta.obs.is_waypoints(), request.sim.waypoints);
        evaluate(&trained.model, &request.arena, &request.sim, &config).unwrap()
    };
    let (planned, direct) = (report(&waypoints), report(&plain));
    assert!(planned.success_rate >= 0.8, "waypoint mode: {planned:?}");
    assert!(
        planned.mean_score >= 1.3 * direct.mean_score,
        "waypoint mode {} against {}: {planned:?} {direct:?}",
        planned.mean_score,
        direct.mean_score
    );
}
