//! [`ModelBuilder`]: model files made by hand, for tests, doctests and examples.

use rand::SeedableRng;

use crate::network::MlpParams;
use crate::obs::{ActionSpec, ObsSpec, action_spec, obs_spec};
use crate::provenance::Provenance;

use super::{ModelFile, ModelMeta};

/// Builds a [`ModelFile`] of the simulator's specs ([`obs_spec`] of the default
/// [`SimConfig`](lfrl_sim::SimConfig), [`action_spec`]) with random parameters, for tests and
/// examples; every setter changes one thing. Defaults: hidden widths `[64, 64]`, arena `env1`,
/// steps and seed 0, no lineage, no training facts, no states.
///
/// ```
/// use lfrl_rl::{ModelFile, Provenance, PrivateOrigin};
///
/// let model = ModelFile::builder()
///     .hidden(&[16])
///     .seed(3)
///     .provenance(Provenance::Private(PrivateOrigin::default()))
///     .reward_scale(0.01)
///     .build();
/// assert_eq!(model.params.sizes(), [28, 16, 5]);
/// assert_eq!(ModelFile::from_bytes(&model.to_bytes()?)?, model);
/// # Ok::<(), lfrl_rl::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct ModelBuilder {
    meta: ModelMeta,
    params: Option<MlpParams>,
    init_seed: Option<u64>,
    extractor: Option<MlpParams>,
    states: Vec<f32>,
}

impl ModelFile {
    /// A [`ModelBuilder`] of a model of the simulator's specs.
    pub fn builder() -> ModelBuilder {
        let meta = ModelMeta {
            arena: "env1".to_string(),
            ..ModelMeta::new(obs_spec(&lfrl_sim::SimConfig::default()), action_spec(), vec![64, 64])
        };
        ModelBuilder { meta, params: None, init_seed: None, extractor: None, states: Vec::new() }
    }
}

impl ModelBuilder {
    /// Hidden layer widths of the random network.
    pub fn hidden(mut self, hidden: &[usize]) -> ModelBuilder {
        self.meta.hidden = hidden.to_vec();
        self
    }

    /// The first `n` inputs of the simulator's (or, past 28, more of the same scale): a model
    /// that does not fit the simulator.
    pub fn n_inputs(mut self, n: usize) -> ModelBuilder {
        let obs = &mut self.meta.obs;
        let scale = obs.input_scale[0];
        obs.input_scale.resize(n, scale);
        obs.n_inputs = n;
        self
    }

    /// The observation spec.
    pub fn obs(mut self, obs: ObsSpec) -> ModelBuilder {
        self.meta.obs = obs;
        self
    }

    /// The action spec.
    pub fn actions(mut self, actions: ActionSpec) -> ModelBuilder {
        self.meta.actions = actions;
        self
    }

    /// The arena it was trained on.
    pub fn arena(mut self, arena: &str) -> ModelBuilder {
        self.meta.arena = arena.to_string();
        self
    }

    /// Environment steps of training.
    pub fn env_steps(mut self, steps: u64) -> ModelBuilder {
        self.meta.env_steps = steps;
        self
    }

    /// The recorded seed, which also seeds the random parameters (ChaCha8 seeded with it,
    /// [`MlpParams::new_random`]) unless [`ModelBuilder::init_seed`] says otherwise.
    pub fn seed(mut self, seed: u64) -> ModelBuilder {
        self.meta.seed = seed;
        self
    }

    /// The seed of the random parameters alone.
    pub fn init_seed(mut self, seed: u64) -> ModelBuilder {
        self.init_seed = Some(seed);
        self
    }

    /// The lineage.
    pub fn provenance(mut self, provenance: Provenance) -> ModelBuilder {
        self.meta.provenance = provenance;
        self
    }

    /// The `reward_scale` it was trained with.
    pub fn reward_scale(mut self, reward_scale: f32) -> ModelBuilder {
        self.meta.reward_scale = Some(reward_scale);
        self
    }

    /// The `gamma` it was trained with.
    pub fn gamma(mut self, gamma: f32) -> ModelBuilder {
        self.meta.gamma = Some(gamma);
        self
    }

    /// These parameters instead of random ones (the hidden widths become theirs).
    pub fn params(mut self, params: MlpParams) -> ModelBuilder {
        self.meta.hidden = params.hidden().to_vec();
        self.params = Some(params);
        self
    }

    /// An embedded feature extractor (the network then takes its outputs as inputs too).
    pub fn extractor(mut self, extractor: MlpParams) -> ModelBuilder {
        self.extractor = Some(extractor);
        self
    }

    /// Raw observations `[N, n_inputs]`, row by row.
    pub fn states(mut self, states: Vec<f32>) -> ModelBuilder {
        self.states = states;
        self
    }

    /// Any other change of the metadata.
    pub fn meta(mut self, change: impl FnOnce(&mut ModelMeta)) -> ModelBuilder {
        change(&mut self.meta);
        self
    }

    /// The model.
    pub fn build(self) -> ModelFile {
        let ModelBuilder { meta, params, init_seed, extractor, states } = self;
        let params = params.unwrap_or_else(|| {
            let n_actions = meta.actions.angular_velocities.len();
            let n_inputs = meta.obs.n_inputs + extractor.as_ref().map_or(0, |_| n_actions);
            let sizes = crate::network::layer_sizes(n_inputs, &meta.hidden, n_actions);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(init_seed.unwrap_or(meta.seed));
            MlpParams::new_random(&sizes, &mut rng)
        });
        ModelFile { params, extractor, recurrent: None, meta, states, state_labels: Vec::new() }
    }
}
