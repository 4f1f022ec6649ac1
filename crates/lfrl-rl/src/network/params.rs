//! [`MlpParams`]: the parameters of a network, always consistent with its layer widths, and the
//! names of its tensors.

use rand::Rng;

use crate::Error;
use crate::tensors::{Persist, TensorError, TensorReader, TensorWriter};

/// Parameters in PyTorch layout: layer `l`'s weights are `[out, in]` row-major, its biases `[out]`.
///
/// Layer `l` maps `sizes[l]` inputs to `sizes[l + 1]` outputs; every layer but the last is followed
/// by a ReLU. Every value has the vector lengths its sizes imply ([`MlpParams::new`] checks; the
/// accessors hand out slices, which cannot change length).
#[derive(Clone, Debug, PartialEq)]
pub struct MlpParams {
    /// Layer widths `[n_in, h1, .., n_out]`; at least two entries, all positive.
    pub(super) sizes: Vec<usize>,
    /// `weights[l]`: `[sizes[l + 1], sizes[l]]`, row-major.
    pub(super) weights: Vec<Vec<f32>>,
    /// `biases[l]`: `[sizes[l + 1]]`.
    pub(super) biases: Vec<Vec<f32>>,
}

/// Name and shape of one tensor of an [`MlpParams`], as model files store it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// `{prefix}layers.{2l}.weight` or `{prefix}layers.{2l}.bias` (PyTorch's names for
    /// `nn.Sequential(Linear, ReLU, Linear, ..)` stored as `layers`).
    pub name: String,
    /// `[out, in]` for a weight, `[out]` for a bias.
    pub shape: Vec<usize>,
}

impl MlpParams {
    /// Parameters from their parts, or an error saying which vector does not fit `sizes`.
    pub fn new(sizes: Vec<usize>, weights: Vec<Vec<f32>>, biases: Vec<Vec<f32>>) -> Result<MlpParams, Error> {
        check_sizes(&sizes).map_err(Error::Params)?;
        let n_layers = sizes.len() - 1;
        if weights.len() != n_layers || biases.len() != n_layers {
            return Err(Error::Params(format!(
                "layer sizes {sizes:?} need {n_layers} weight and bias vectors, got {} and {}",
                weights.len(),
                biases.len()
            )));
        }
        for (l, pair) in sizes.windows(2).enumerate() {
            if weights[l].len() != pair[0] * pair[1] || biases[l].len() != pair[1] {
                return Err(Error::Params(format!(
                    "layer {l} should have {}x{} weights and {} biases, got {} and {}",
                    pair[1],
                    pair[0],
                    pair[1],
                    weights[l].len(),
                    biases[l].len()
                )));
            }
        }
        Ok(MlpParams { sizes, weights, biases })
    }

    /// Random parameters as PyTorch's `nn.Linear` default init: every weight and bias of a layer
    /// with `fan_in` inputs drawn from `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`, layer by layer,
    /// weights (row-major) before biases.
    ///
    /// # Panics
    /// If `sizes` has fewer than two entries or contains a zero.
    pub fn new_random(sizes: &[usize], rng: &mut impl Rng) -> MlpParams {
        assert_valid_sizes(sizes);
        let mut weights = Vec::with_capacity(sizes.len() - 1);
        let mut biases = Vec::with_capacity(sizes.len() - 1);
        for pair in sizes.windows(2) {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let bound = 1.0 / (fan_in as f32).sqrt();
            weights.push((0..fan_out * fan_in).map(|_| rng.random_range(-bound..bound)).collect());
            biases.push((0..fan_out).map(|_| rng.random_range(-bound..bound)).collect());
        }
        MlpParams { sizes: sizes.to_vec(), weights, biases }
    }

    /// All-zero parameters of the given layer widths.
    ///
    /// # Panics
    /// If `sizes` has fewer than two entries or contains a zero.
    pub fn zeros(sizes: &[usize]) -> MlpParams {
        assert_valid_sizes(sizes);
        MlpParams {
            sizes: sizes.to_vec(),
            weights: sizes.windows(2).map(|p| vec![0.0; p[0] * p[1]]).collect(),
            biases: sizes.windows(2).map(|p| vec![0.0; p[1]]).collect(),
        }
    }

    /// Layer widths `[n_in, h1, .., n_out]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Layer `l`'s weights, `[sizes[l + 1], sizes[l]]` row-major.
    pub fn weights(&self, l: usize) -> &[f32] {
        &self.weights[l]
    }

    /// Layer `l`'s biases, `[sizes[l + 1]]`.
    pub fn biases(&self, l: usize) -> &[f32] {
        &self.biases[l]
    }

    /// Layer `l`'s weights, to change in place.
    pub fn weights_mut(&mut self, l: usize) -> &mut [f32] {
        &mut self.weights[l]
    }

    /// Layer `l`'s biases, to change in place.
    pub fn biases_mut(&mut self, l: usize) -> &mut [f32] {
        &mut self.biases[l]
    }

    /// Every tensor: the weights of each layer, then the biases of each layer.
    pub fn tensors(&self) -> impl Iterator<Item = &[f32]> {
        self.weights.iter().chain(&self.biases).map(Vec::as_slice)
    }

    /// [`MlpParams::tensors`], to change in place.
    pub fn tensors_mut(&mut self) -> impl Iterator<Item = &mut [f32]> {
        self.weights.iter_mut().chain(self.biases.iter_mut()).map(Vec::as_mut_slice)
    }

    /// Number of inputs (`sizes[0]`).
    pub fn n_inputs(&self) -> usize {
        self.sizes[0]
    }

    /// Number of outputs, i.e. actions (`sizes[last]`).
    pub fn n_outputs(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Hidden layer widths (`sizes` without the first and last entries).
    pub fn hidden(&self) -> &[usize] {
        &self.sizes[1..self.sizes.len() - 1]
    }

    /// Number of linear layers (`sizes.len() - 1`).
    pub fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Number of scalar parameters (weights and biases).
    pub fn n_parameters(&self) -> usize {
        self.sizes.windows(2).map(|p| p[0] * p[1] + p[1]).sum()
    }

    /// Whether `other` has the same layer widths (so parameters can be copied or blended).
    pub fn same_shape(&self, other: &MlpParams) -> bool {
        self.sizes == other.sizes
    }

    /// `[weight, bias]` name and shape of every layer of a network of widths `sizes`, names
    /// starting with `prefix` (`""`, or e.g. `extractor.` for a network embedded in another's file).
    pub fn tensor_specs(sizes: &[usize], prefix: &str) -> Vec<[TensorSpec; 2]> {
        sizes
            .windows(2)
            .enumerate()
            .map(|(l, pair)| {
                let (n_in, n_out) = (pair[0], pair[1]);
                [
                    TensorSpec { name: format!("{prefix}layers.{}.weight", 2 * l), shape: vec![n_out, n_in] },
                    TensorSpec { name: format!("{prefix}layers.{}.bias", 2 * l), shape: vec![n_out] },
                ]
            })
            .collect()
    }

    /// Every tensor with its name and shape ([`MlpParams::tensor_specs`]), layer by layer,
    /// weight before bias.
    pub fn named_tensors(&self, prefix: &str) -> Vec<(TensorSpec, &[f32])> {
        MlpParams::tensor_specs(&self.sizes, prefix)
            .into_iter()
            .zip(self.weights.iter().zip(&self.biases))
            .flat_map(|([weight, bias], (w, b))| [(weight, w.as_slice()), (bias, b.as_slice())])
            .collect()
    }

    /// Panics unless `incoming` has the same layer sizes (a caller bug otherwise).
    pub(super) fn assert_replaceable_by(&self, incoming: &MlpParams) {
        assert!(
            self.same_shape(incoming),
            "set_params with sizes {:?} on a network of sizes {:?}",
            incoming.sizes,
            self.sizes
        );
    }
}

impl Persist for MlpParams {
    /// The layer widths `[n_in, h1, .., n_out]`.
    type Shape = [usize];

    /// Every tensor of [`MlpParams::named_tensors`], f32 in PyTorch layout.
    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        for (spec, values) in self.named_tensors(prefix) {
            out.f32(spec.name, spec.shape, values);
        }
    }

    fn load(prefix: &str, file: &TensorReader<'_>, sizes: &[usize]) -> Result<MlpParams, TensorError> {
        let mut weights = Vec::with_capacity(sizes.len().saturating_sub(1));
        let mut biases = Vec::with_capacity(sizes.len().saturating_sub(1));
        for [weight, bias] in MlpParams::tensor_specs(sizes, prefix) {
            weights.push(file.f32(&weight.name, &weight.shape)?);
            biases.push(file.f32(&bias.name, &bias.shape)?);
        }
        MlpParams::new(sizes.to_vec(), weights, biases).map_err(|e| TensorError::Invalid(e.to_string()))
    }
}

/// `[64, 64]` -> `"64,64"` (as model files and the CLI write hidden widths); none -> `""`.
pub fn hidden_string(hidden: &[usize]) -> String {
    hidden.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

/// Parse hidden widths like `64,64` (spaces around a width are allowed): positive integers
/// separated by commas, else `hidden sizes are positive integers separated by commas, got "x"`.
pub fn parse_hidden(text: &str) -> Result<Vec<usize>, String> {
    text.split(',')
        .map(|s| match s.trim().parse::<usize>() {
            Ok(0) | Err(_) => Err(format!("hidden sizes are positive integers separated by commas, got {text:?}")),
            Ok(n) => Ok(n),
        })
        .collect()
}

/// Why `sizes` are not the widths of a network, if they are not.
fn check_sizes(sizes: &[usize]) -> Result<(), String> {
    if sizes.len() >= 2 && !sizes.contains(&0) {
        Ok(())
    } else {
        Err(format!("MLP layer sizes must be at least two positive numbers, got {sizes:?}"))
    }
}

fn assert_valid_sizes(sizes: &[usize]) {
    if let Err(message) = check_sizes(sizes) {
        panic!("{message}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_refuses_vectors_that_do_not_fit_the_sizes() {
        let ok = MlpParams::new(vec![2, 1], vec![vec![1.0, 2.0]], vec![vec![0.5]]).unwrap();
        assert_eq!((ok.weights(0), ok.biases(0)), (&[1.0, 2.0][..], &[0.5][..]));
        let short = MlpParams::new(vec![2, 1], vec![vec![1.0]], vec![vec![0.5]]).unwrap_err().to_string();
        assert_eq!(short, "invalid network parameters: layer 0 should have 1x2 weights and 1 biases, got 1 and 1");
        let missing = MlpParams::new(vec![2, 3, 1], vec![vec![0.0; 6]], vec![vec![0.0; 3]]).unwrap_err().to_string();
        assert!(missing.contains("need 2 weight and bias vectors, got 1 and 1"), "{missing}");
        let zero = MlpParams::new(vec![2, 0], vec![vec![]], vec![vec![]]).unwrap_err().to_string();
        assert!(zero.contains("at least two positive numbers"), "{zero}");
    }

    #[test]
    fn hidden_widths_parse_and_print() {
        assert_eq!(parse_hidden("64, 64").unwrap(), [64, 64]);
        assert_eq!(hidden_string(&[64, 32]), "64,32");
        let err = parse_hidden("64,0").unwrap_err();
        assert_eq!(err, "hidden sizes are positive integers separated by commas, got \"64,0\"");
        assert!(parse_hidden("").is_err());
    }

    #[test]
    fn tensors_are_named_as_pytorch_names_them() {
        let p = MlpParams::zeros(&[28, 64, 5]);
        let names: Vec<(String, Vec<usize>)> =
            p.named_tensors("extractor.").into_iter().map(|(spec, _)| (spec.name, spec.shape)).collect();
        assert_eq!(
            names,
            [
                ("extractor.layers.0.weight".to_string(), vec![64, 28]),
                ("extractor.layers.0.bias".to_string(), vec![64]),
                ("extractor.layers.2.weight".to_string(), vec![5, 64]),
                ("extractor.layers.2.bias".to_string(), vec![5]),
            ]
        );
    }
}
