//! `[dqn.transfer]`: each setting's effect on a seeded run that starts from a trained model.

use lfrl_rl::{
    DqnConfig, EpsilonSchedule, GreedyPolicy, ModelFile, NoObserver, Start, TrainObserver, TrainRequest,
    TransferConfig, resume, train,
};
use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, Observation, SimConfig, Step};

/// A briefly trained env1 model: the prior.
fn prior() -> ModelFile {
    let dqn = DqnConfig { total_timesteps: 3_000, learning_starts: 500, ..DqnConfig::default() };
    let request = TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), dqn, 3);
    train(&request, &mut NoObserver).unwrap().model
}

/// A run of `steps` in env2 from `prior`, exploring at random (epsilon 1) unless the prior acts.
fn request(prior: &ModelFile, steps: u64, transfer: TransferConfig) -> TrainRequest {
    let dqn = DqnConfig {
        total_timesteps: steps,
        learning_starts: 200,
        epsilon: EpsilonSchedule::Linear { start_e: 1.0, end_e: 1.0, exploration_fraction: 0.1 },
        transfer,
        ..DqnConfig::default()
    };
    TrainRequest {
        start: Start::Params { model: Box::new(prior.clone()), name: "prior.st".into() },
        ..TrainRequest::new(ArenaSpec::builtin("env2").unwrap(), SimConfig::default(), dqn, 8)
    }
}

/// Per episode, per step: whether the action taken was the prior's greedy action.
struct PriorActions {
    policy: GreedyPolicy,
    before: Option<Observation>,
    episodes: Vec<Vec<bool>>,
}

impl PriorActions {
    fn new(prior: &ModelFile) -> PriorActions {
        PriorActions { policy: GreedyPolicy::new(prior), before: None, episodes: Vec::new() }
    }

    /// The share of steps `range` of every episode long enough that were the prior's.
    fn share(&self, range: std::ops::Range<usize>) -> f64 {
        let picked: Vec<bool> =
            self.episodes.iter().filter(|e| e.len() >= range.end).flat_map(|e| e[range.clone()].to_vec()).collect();
        assert!(!picked.is_empty(), "no episode of {} steps", range.end);
        picked.iter().filter(|&&p| p).count() as f64 / picked.len() as f64
    }
}

impl TrainObserver for PriorActions {
    fn records_episode(&mut self, _episode: u64) -> bool {
        true
    }
    fn on_reset(&mut self, env: &Env) {
        self.before = Some(*env.observation());
        self.episodes.push(Vec::new());
    }
    fn on_step(&mut self, env: &Env, action: usize, _q: Option<&[f32; N_ACTIONS]>, _epsilon: f32, _step: &Step) {
        let before = self.before.take().expect("a step after a reset");
        let prior = self.policy.act(&before);
        self.episodes.last_mut().unwrap().push(prior == action);
        self.before = Some(*env.observation());
    }
}

#[test]
fn jump_start_runs_first_steps_are_the_priors_actions() {
    let prior = prior();
    let transfer = TransferConfig { jumpstart_steps: 20, jumpstart_stages: 1_000, ..TransferConfig::default() };
    let mut seen = PriorActions::new(&prior);
    train(&request(&prior, 3_000, transfer), &mut seen).unwrap();
    assert!(seen.episodes.len() > 5, "{} episodes", seen.episodes.len());
    // The prior drives the first 20 steps of each episode (the curriculum shortens h by 1/1000
    // of 20 steps per stage, which rounds to 20 for the first 50 stages)...
    assert_eq!(seen.share(0..19), 1.0);
    // ... and a random policy (epsilon 1) takes the prior's action about 1 time in 5 after them.
    let after = seen.share(25..40);
    assert!(after < 0.5, "after the jump-start the prior's actions are {after:.2} of the steps");
}

#[test]
fn warm_up_steps_are_the_priors_actions_and_learning_waits_for_them() {
    let prior = prior();
    let transfer = TransferConfig { prefill_steps: 1_000, ..TransferConfig::default() };
    let mut seen = PriorActions::new(&prior);
    let warmed = train(&request(&prior, 1_000, transfer.clone()), &mut seen).unwrap();
    let all: Vec<bool> = seen.episodes.concat();
    assert_eq!(all.len(), 1_000);
    assert!(all.iter().all(|&p| p), "every warm-up step is the prior's greedy action");
    // No update during the warm-up: the model is the prior, unchanged.
    assert_eq!(warmed.model.params, prior.params);
    let plain = train(&request(&prior, 1_000, TransferConfig::default()), &mut NoObserver).unwrap();
    assert_ne!(plain.model.params, prior.params, "without the warm-up, updates start at step 200");
}

#[test]
fn kickstarting_keeps_the_priors_policy_and_its_weight_reaches_zero() {
    let prior = prior();
    let kick = TransferConfig { kickstart_weight: 5.0, kickstart_steps: 1_500, ..TransferConfig::default() };
    assert_eq!(kick.kickstart_weight_at(1_500), 0.0);
    // Agreement with the prior's greedy actions on the states it visits.
    let agreement = |model: &ModelFile| {
        let mut seen = PriorActions::new(&prior);
        let mut policy = GreedyPolicy::new(model);
        let mut env = Env::new(ArenaSpec::builtin("env2").unwrap(), SimConfig::default()).unwrap();
        let (mut same, mut total) = (0, 0);
        env.reset(Some(5));
        for _ in 0..2_000 {
            let obs = *env.observation();
            let action = seen.policy.act(&obs);
            same += usize::from(policy.act(&obs) == action);
            total += 1;
            let step = env.step(action);
            if step.terminated || step.truncated {
                env.reset(None);
            }
        }
        seen.episodes.clear();
        same as f64 / total as f64
    };
    let kicked = train(&request(&prior, 1_500, kick.clone()), &mut NoObserver).unwrap();
    let plain = train(&request(&prior, 1_500, TransferConfig::default()), &mut NoObserver).unwrap();
    let (kicked_agree, plain_agree) = (agreement(&kicked.model), agreement(&plain.model));
    assert!(
        kicked_agree > plain_agree + 0.2,
        "kickstarted {kicked_agree:.3} vs plain {plain_agree:.3} agreement with the prior"
    );
    // After the weight reaches 0, the loss is the TD loss alone: a run past kickstart_steps
    // goes on as a plain run would from the same state (the models differ, but both train).
    let longer = train(&request(&prior, 2_500, kick), &mut NoObserver).unwrap();
    assert_ne!(longer.model.params, kicked.model.params);
}

#[test]
fn a_held_target_and_a_warmed_up_learning_rate_change_the_run_and_resume_bit_for_bit() {
    let prior = prior();
    let plain = train(&request(&prior, 1_500, TransferConfig::default()), &mut NoObserver).unwrap();
    for transfer in [
        TransferConfig { target_hold_steps: 1_200, ..TransferConfig::default() },
        TransferConfig { lr_warmup_steps: 1_000, lr_warmup_start: 0.0, ..TransferConfig::default() },
        TransferConfig { head_only_steps: 1_000, ..TransferConfig::default() },
        TransferConfig {
            jumpstart_steps: 30,
            jumpstart_stages: 2,
            kickstart_weight: 1.0,
            kickstart_steps: 800,
            ..TransferConfig::default()
        },
    ] {
        let request = request(&prior, 1_500, transfer.clone());
        let whole = train(&request, &mut NoObserver).unwrap();
        assert_ne!(whole.model.params, plain.model.params, "{transfer:?} changes the run");

        // Stopped at step 700 and resumed: the same model.
        struct StopAt(std::path::PathBuf, u64);
        impl TrainObserver for StopAt {
            fn stop_requested(&mut self) -> bool {
                self.1 += 1;
                self.1 > 700
            }
            fn on_checkpoint(&mut self, checkpoint: &lfrl_rl::Checkpoint<'_>) {
                checkpoint.save(&self.0, &()).unwrap();
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.state");
        train(&request, &mut StopAt(path.clone(), 0)).unwrap();
        let state = lfrl_rl::TrainState::load(&path).unwrap();
        let resumed = resume(state, &mut NoObserver).unwrap();
        assert_eq!(resumed.model.params, whole.model.params, "{transfer:?} resumes bit for bit");
    }
}

#[test]
fn head_only_steps_move_the_output_layer_alone_then_every_layer() {
    let prior = prior();
    let out = prior.params.n_layers() - 1;
    // learning_starts is 200: the first 1,000 updates' steps train the output layer alone.
    let transfer = TransferConfig { head_only_steps: 1_000, ..TransferConfig::default() };
    let probed = train(&request(&prior, 1_100, transfer.clone()), &mut NoObserver).unwrap().model.params;
    for l in 0..out {
        assert_eq!(probed.weights(l), prior.params.weights(l), "hidden layer {l}'s weights stay the prior's");
        assert_eq!(probed.biases(l), prior.params.biases(l), "hidden layer {l}'s biases stay the prior's");
    }
    assert_ne!(probed.weights(out), prior.params.weights(out), "the output layer learns");
    // After them every layer learns, on the moments gathered meanwhile: a different model from
    // the one a plain run makes.
    let thawed = train(&request(&prior, 1_600, transfer), &mut NoObserver).unwrap().model.params;
    let plain = train(&request(&prior, 1_600, TransferConfig::default()), &mut NoObserver).unwrap().model.params;
    for l in 0..out {
        assert_ne!(thawed.weights(l), prior.params.weights(l), "hidden layer {l} learns after the probe");
    }
    assert_ne!(thawed, plain);
}
