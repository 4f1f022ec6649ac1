use std::collections::BTreeMap;
use std::path::PathBuf;

use super::*;
use crate::dqn::{DqnConfig, Start};
use crate::{EpsilonSchedule, NoObserver, TrainObserver, TrainOutcome, resume, train};
use lfrl_sim::{ArenaSpec, SimConfig};

/// Saves the state after `at` steps and trains on, or (`stop`) stops the run there.
struct SaveAt {
    at: u64,
    stop: bool,
    path: PathBuf,
    /// Calls of stop_requested: one before every step.
    asked: u64,
    saved: Option<u64>,
}

impl SaveAt {
    fn new(at: u64, stop: bool, path: PathBuf) -> SaveAt {
        SaveAt { at, stop, path, asked: 0, saved: None }
    }
}

impl TrainObserver for SaveAt {
    fn stop_requested(&mut self) -> bool {
        self.asked += 1;
        self.stop && self.asked == self.at + 1
    }
    fn checkpoint_due(&mut self, steps_done: u64) -> bool {
        !self.stop && steps_done == self.at
    }
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint<'_>) {
        let extra = BTreeMap::from([("out".to_string(), "x.st".to_string())]);
        checkpoint.save(&self.path, &extra).unwrap();
        self.saved = Some(checkpoint.steps_done());
    }
}

fn request(arena: &str, start: Start, keep_states: usize, epsilon: Option<EpsilonSchedule>) -> TrainRequest {
    let dqn = DqnConfig {
        total_timesteps: 4_000,
        learning_starts: 400,
        target_network_frequency: 300,
        metrics_interval: 1_000,
        buffer_size: 2_500,
        keep_states,
        epsilon: epsilon.unwrap_or(DqnConfig::default().epsilon),
        ..DqnConfig::default()
    };
    let sim = SimConfig { laser_noise_std: 0.01, ..SimConfig::default() };
    TrainRequest { start, ..TrainRequest::new(ArenaSpec::builtin(arena).unwrap(), sim, dqn, 11) }
}

/// `request` with prioritized replay: the priorities and their largest are part of the state.
fn prioritized(mut request: TrainRequest) -> TrainRequest {
    request.dqn.prioritized = crate::PrioritizedConfig { alpha: 0.6, ..Default::default() };
    request
}

/// `request` with a dueling head: its value head's moments are part of the state.
fn dueling(mut request: TrainRequest) -> TrainRequest {
    request.dqn.dueling = true;
    request
}

/// `request` with a history of 3 observations: the history of the current input is part of
/// the state.
fn history(mut request: TrainRequest) -> TrainRequest {
    request.dqn.history = 3;
    request
}

/// `request` with a recurrent layer of 8 units and 3-step returns: both GRUs, their moments
/// and the acting state are part of the state.
fn recurrent(mut request: TrainRequest) -> TrainRequest {
    request.dqn.recurrent = crate::RecurrentConfig { units: 8, sequence: 4, burn_in: 2 };
    request.dqn.n_step = 3;
    request
}

fn assert_same(a: &TrainOutcome, b: &TrainOutcome, what: &str) {
    assert_eq!(a.model.to_bytes().unwrap(), b.model.to_bytes().unwrap(), "{what}: the model file");
    assert_eq!((a.episodes, a.env_steps, a.requirement_step), (b.episodes, b.env_steps, b.requirement_step), "{what}");
    assert_eq!(a.returns, b.returns, "{what}: the returns");
}

/// The test: resumed from step N, a run ends with the model, bit for bit, of the run
/// that never stopped; across the replay buffer wrapping, the target syncs, a feature
/// extractor, a parameter-transfer start, kept states, both epsilon schedules, prioritized
/// replay, a dueling head, a history of observations and a recurrent layer.
#[test]
fn a_resumed_run_ends_with_the_model_of_the_run_that_never_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let base = train(&request("env2", Start::Scratch, 0, None), &mut NoObserver).unwrap();
    let per_episode = Some(EpsilonSchedule::PerEpisode { start_e: 1.0, decay: 0.97, end_e: 0.05 });
    let cases = [
        ("env3 from scratch", request("env3", Start::Scratch, 200, None), 2_777, false),
        (
            "env4 on an extractor",
            request("env4", Start::Features { extractor: base.model.params.clone(), name: "b.st".into() }, 0, None),
            3_001,
            true,
        ),
        (
            "test3 from a model",
            request(
                "test3",
                Start::Params { model: Box::new(base.model.clone()), name: "b.st".into() },
                0,
                per_episode,
            ),
            2_900,
            false,
        ),
        ("env2 with prioritized replay", prioritized(request("env2", Start::Scratch, 0, None)), 3_333, true),
        ("env1 with a dueling head", dueling(request("env1", Start::Scratch, 0, None)), 3_100, true),
        ("env3 with a history of 3 and kept states", history(request("env3", Start::Scratch, 150, None)), 2_222, true),
        ("env2 with a recurrent layer", recurrent(request("env2", Start::Scratch, 0, None)), 2_600, true),
        ("env1 with a recurrent layer, not stopped", recurrent(request("env1", Start::Scratch, 0, None)), 2_050, false),
    ];
    for (what, request, at, stop) in cases {
        let straight = train(&request, &mut NoObserver).unwrap();
        let path = dir.path().join("run.state");
        let mut saver = SaveAt::new(at, stop, path.clone());
        let first = train(&request, &mut saver).unwrap();
        assert_eq!(saver.saved, Some(at), "{what}");
        assert_eq!(first.stopped, stop, "{what}");
        if stop {
            assert_eq!(first.env_steps, at, "{what}");
        } else {
            assert_same(&first, &straight, &format!("{what}, with a checkpoint taken"));
        }
        let state = TrainState::load(&path).unwrap();
        assert_eq!(state.steps_done(), at, "{what}");
        assert_eq!(state.extra::<BTreeMap<String, String>>().unwrap()["out"], "x.st");
        assert_eq!(state.request().dqn, request.dqn);
        assert_eq!(state.request().start.init_name(), request.start.init_name());
        assert_eq!(state.request().start.extractor_name(), request.start.extractor_name());
        let resumed = resume(state, &mut NoObserver).unwrap();
        assert!(!resumed.stopped);
        assert_same(&resumed, &straight, &format!("{what}, resumed from step {at}"));
    }
}

/// The metrics reports after a resume are those of the run that never stopped (but for the
/// steps per second): the state keeps the sums of the interval the stop cut in two.
#[test]
fn a_resumed_run_reports_the_metrics_of_the_run_that_never_stopped() {
    #[derive(Default)]
    struct Reports(Vec<crate::MetricsReport>);
    impl TrainObserver for Reports {
        fn on_metrics(&mut self, report: &crate::MetricsReport) {
            self.0.push(report.clone());
        }
    }
    let numbers = |r: &crate::MetricsReport| {
        let floats = [r.td_loss, r.q_values, r.td_error_abs, r.grad_norm, r.mean_abs_q, r.epsilon, r.mean_return];
        (r.global_step, r.episodes, floats.map(f32::to_bits))
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.state");
    let request = request("env2", Start::Scratch, 0, None);
    let mut straight = Reports::default();
    train(&request, &mut straight).unwrap();
    train(&request, &mut SaveAt::new(2_500, true, path.clone())).unwrap();
    let mut resumed = Reports::default();
    resume(TrainState::load(&path).unwrap(), &mut resumed).unwrap();
    let after: Vec<_> = straight.0.iter().filter(|r| r.global_step > 2_500).map(numbers).collect();
    assert_eq!(after.len(), 2);
    assert!(after.iter().all(|(_, _, floats)| floats.iter().all(|&x| f32::from_bits(x).is_finite())));
    assert_eq!(resumed.0.iter().map(numbers).collect::<Vec<_>>(), after);
}

#[test]
fn files_that_are_not_a_training_state_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.state");
    let request = request("env1", Start::Scratch, 0, None);
    train(&request, &mut SaveAt::new(1_500, true, path.clone())).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let load = |bytes: &[u8]| {
        let file = dir.path().join("other.state");
        std::fs::write(&file, bytes).unwrap();
        TrainState::load(&file).unwrap_err().to_string()
    };
    let truncated = load(&bytes[..bytes.len() - 100]);
    assert!(truncated.contains("other.state: not a valid safetensors file"), "{truncated}");
    let model = train(&request, &mut NoObserver).unwrap().model.to_bytes().unwrap();
    let err = load(&model);
    assert!(
        err.ends_with("this is a model file, not a training state (a run folder's checkpoints/<run>.state is one)"),
        "{err}"
    );
    let err = load(b"[dqn]\ngamma = 0.9\n");
    assert!(err.contains("not a valid safetensors file"), "{err}");
    let key = b"\"format_version\":\"3\"";
    let at = bytes.windows(key.len()).position(|w| w == key).expect("the version entry");
    let mut newer = bytes.clone();
    newer[at + key.len() - 2] = b'9';
    let err = load(&newer);
    assert!(err.contains("format_version is 9; this build reads version 3"), "{err}");
    // A state of the version before its entries were named is refused, naming the version.
    let mut older = bytes.clone();
    older[at + key.len() - 2] = b'1';
    let err = load(&older);
    assert!(err.contains("format_version is 1") && err.contains("rerun the training"), "{err}");
    older[at + key.len() - 2] = b'2';
    let err = load(&older);
    assert!(err.contains("format_version is 2, which carries no checksum"), "{err}");
    // A flipped byte in the data section.
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 1;
    let err = load(&flipped);
    assert!(err.contains("its data does not match its checksum"), "{err}");
    let missing = TrainState::load(&dir.path().join("none.state")).unwrap_err().to_string();
    assert!(missing.starts_with("cannot read training state"), "{missing}");
}
