//! A model file's Q-function on raw observations: input scaling, the optional frozen feature
//! extractor or recurrent layer, the network. What evaluation, rollouts and knowledge fusion
//! call.

use crate::model_file::ModelFile;
use crate::network::{ForwardScratch, GruParams, GruState, MlpParams, forward};
use crate::obs::ObsScaler;

/// A frozen network whose outputs are appended to the (scaled) observation: the feature
/// extractor of the paper's Fig. 5.
///
/// `append` turns `[batch, n_obs]` rows into `[batch, n_obs + n_features]` rows. Never allocates
/// after construction.
#[derive(Clone, Debug)]
pub struct FeatureExtractor {
    params: MlpParams,
    scratch: ForwardScratch,
    /// `[max_batch, n_features]`.
    features: Vec<f32>,
    max_batch: usize,
}

impl FeatureExtractor {
    /// An extractor running `params` on up to `max_batch` rows at once.
    pub fn new(params: MlpParams, max_batch: usize) -> FeatureExtractor {
        let max_batch = max_batch.max(1);
        FeatureExtractor {
            scratch: ForwardScratch::new(params.sizes(), max_batch),
            features: vec![0.0; max_batch * params.n_outputs()],
            params,
            max_batch,
        }
    }

    /// The extractor's parameters.
    pub fn params(&self) -> &MlpParams {
        &self.params
    }

    /// Inputs it takes (the observation size).
    pub fn n_inputs(&self) -> usize {
        self.params.n_inputs()
    }

    /// Features it appends.
    pub fn n_features(&self) -> usize {
        self.params.n_outputs()
    }

    /// `out[b] = [obs[b], extractor(obs[b])]` for `batch` rows.
    ///
    /// # Panics
    /// If `batch` exceeds `max_batch` or the slices are shorter than `batch` rows.
    pub fn append(&mut self, obs: &[f32], batch: usize, out: &mut [f32]) {
        assert!(batch <= self.max_batch, "feature extractor built for {} rows, got {batch}", self.max_batch);
        let (n_obs, n_features) = (self.n_inputs(), self.n_features());
        let features = &mut self.features[..batch * n_features];
        forward(&self.params, obs, batch, &mut self.scratch, features);
        let rows = out
            .chunks_exact_mut(n_obs + n_features)
            .zip(obs.chunks_exact(n_obs))
            .zip(features.chunks_exact(n_features));
        for ((row, o), f) in rows.take(batch) {
            row[..n_obs].copy_from_slice(o);
            row[n_obs..].copy_from_slice(f);
        }
    }
}

/// The Q-values a model file gives for raw observations, in batches.
///
/// Scales the observation with the file's `input_scale`, runs the embedded feature extractor if
/// there is one, then the network. Never allocates after construction; deterministic.
///
/// A model with a recurrent layer has a state: each call steps it on one observation (a batch
/// of 1), and [`QFunction::start_episode`] zeroes it.
#[derive(Clone, Debug)]
pub struct QFunction {
    params: MlpParams,
    extractor: Option<FeatureExtractor>,
    scaler: ObsScaler,
    n_obs: usize,
    max_batch: usize,
    /// `[max_batch, n_obs]`.
    scaled: Vec<f32>,
    /// `[max_batch, n_obs + n_features]` (empty without an extractor), or `[n_obs + units]`
    /// with a recurrent layer.
    augmented: Vec<f32>,
    /// The recurrent layer and its state.
    recurrence: Option<(GruParams, GruState)>,
    scratch: ForwardScratch,
}

impl QFunction {
    /// The Q-function of a loaded model, for up to `max_batch` observations at once.
    pub fn new(model: &ModelFile, max_batch: usize) -> QFunction {
        let max_batch = max_batch.max(1);
        let n_obs = model.meta.obs.n_inputs;
        let extractor = model.extractor.clone().map(|e| FeatureExtractor::new(e, max_batch));
        let recurrence = model.recurrent.clone().map(|gru| {
            let state = GruState::new(gru.units());
            (gru, state)
        });
        let augmented = match (&extractor, &recurrence) {
            (Some(e), _) => vec![0.0; max_batch * (n_obs + e.n_features())],
            (None, Some((gru, _))) => vec![0.0; n_obs + gru.units()],
            (None, None) => Vec::new(),
        };
        QFunction {
            scratch: ForwardScratch::new(model.params.sizes(), max_batch),
            params: model.params.clone(),
            extractor,
            scaler: ObsScaler::new(&model.meta.obs),
            n_obs,
            max_batch,
            scaled: vec![0.0; max_batch * n_obs],
            augmented,
            recurrence,
        }
    }

    /// Whether the model has a recurrent layer, whose state [`QFunction::q_values`] steps.
    pub fn is_recurrent(&self) -> bool {
        self.recurrence.is_some()
    }

    /// An episode starts: a recurrent layer's state goes back to zero (nothing otherwise).
    pub fn start_episode(&mut self) {
        if let Some((_, state)) = &mut self.recurrence {
            state.reset();
        }
    }

    /// Raw observation size.
    pub fn n_inputs(&self) -> usize {
        self.n_obs
    }

    /// Number of actions (Q-values per observation).
    pub fn n_actions(&self) -> usize {
        self.params.n_outputs()
    }

    /// Largest batch [`QFunction::q_values`] takes.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Q-values of raw observations `obs` `[batch, n_obs]` into `q` `[batch, n_actions]`.
    ///
    /// # Panics
    /// If `batch` exceeds `max_batch` or the slices are shorter than `batch` rows, or the model
    /// is recurrent and `batch` is not 1.
    pub fn q_values(&mut self, obs: &[f32], batch: usize, q: &mut [f32]) {
        assert!(batch <= self.max_batch, "QFunction built for {} rows, got {batch}", self.max_batch);
        assert!(obs.len() >= batch * self.n_obs, "obs holds {} values, {batch} rows need more", obs.len());
        let n = self.n_obs;
        for (raw, scaled) in obs.chunks_exact(n).zip(self.scaled.chunks_exact_mut(n)).take(batch) {
            self.scaler.scale(raw, scaled);
        }
        let input = match (&mut self.extractor, &mut self.recurrence) {
            (Some(extractor), _) => {
                extractor.append(&self.scaled, batch, &mut self.augmented);
                &self.augmented[..]
            }
            (None, Some((gru, state))) => {
                assert_eq!(batch, 1, "a recurrent model steps one observation at a time");
                self.augmented[..n].copy_from_slice(&self.scaled[..n]);
                self.augmented[n..].copy_from_slice(state.step(gru, &self.scaled[..n]));
                &self.augmented[..]
            }
            (None, None) => &self.scaled[..],
        };
        forward(&self.params, input, batch, &mut self.scratch, q);
    }
}
