//! Where a model came from: its lineage, typed.
//!
//! A model file records its lineage in metadata entries of their own, as strings (safetensors
//! metadata is a string map, and PyTorch users read it as one):
//!
//! | entry | kinds | value |
//! |---|---|---|
//! | `kind` | all | `private` (trained by a robot) or `shared` (fused by the cloud) |
//! | `robot` | private | the robot that trained it (set on upload or with `--robot`) |
//! | `init` | private | the model whose parameters training started from (parameter transfer) |
//! | `features` | private | the model frozen as its feature extractor (feature transfer) |
//! | `generation` | shared | 1 for 1G, 2 for 2G, ... |
//! | `tensor_sha256` | shared | SHA-256 of its own tensor data ([`ModelFile::tensor_sha256`](crate::ModelFile::tensor_sha256)), checked on load |
//! | `fused_from` | shared | JSON list of [`FusedInput`]: the inputs with role and tensor hash |
//! | `fusion_config` | shared | JSON object: the fusion settings (`lfrl_fusion::FusionConfig`) |
//! | `fusion_fit` | shared | JSON of [`FitReport`]: the fit on held-out samples |
//!
//! Arena, seed and environment steps are [`ModelMeta`](crate::ModelMeta) fields of every
//! model, not lineage entries. A file without `kind` (made by another tool) has
//! [`Provenance::Unrecorded`] and may carry no other lineage entry; a lineage entry of the
//! other kind (a private with a `generation`) is refused on load.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

/// Metadata keys of the lineage; [`ModelMeta::extra`](crate::ModelMeta::extra) may not use them.
pub(crate) const LINEAGE_KEYS: [&str; 9] =
    ["kind", "robot", "init", "features", "generation", "tensor_sha256", "fused_from", "fusion_config", "fusion_fit"];

/// The lineage keys only a shared model has.
const SHARED_KEYS: [&str; 5] = ["generation", "tensor_sha256", "fused_from", "fusion_config", "fusion_fit"];

/// Where a model came from.
#[derive(Clone, Debug, PartialEq)]
pub enum Provenance {
    /// The file records no lineage (no `kind` entry).
    Unrecorded,
    /// Trained by a robot (`kind` = `private`).
    Private(PrivateOrigin),
    /// Fused by the cloud (`kind` = `shared`).
    Shared(SharedOrigin),
}

/// The lineage of a private model beyond its arena, seed and steps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PrivateOrigin {
    /// The robot that trained it.
    pub robot: Option<String>,
    /// Name of the model whose parameters training started from (parameter transfer).
    pub init: Option<String>,
    /// Name of the model frozen as the feature extractor (feature transfer).
    pub features: Option<String>,
}

/// The lineage of a shared model.
#[derive(Clone, Debug, PartialEq)]
pub struct SharedOrigin {
    /// 1 for 1G, 2 for 2G, ...; never 0.
    pub generation: u32,
    /// SHA-256 of the model's own tensor data, as fusion wrote it; loading a file whose tensors
    /// do not match it fails. `None` in files written before it was recorded.
    pub tensor_sha256: Option<String>,
    /// The models fused into it, privates first, then the shared model it continues (if any).
    pub inputs: Vec<FusedInput>,
    /// The fusion settings as a JSON object (`lfrl_fusion::FusionConfig`, which this crate
    /// does not know; kept as written so the file's bytes round-trip).
    pub fusion_config: String,
    /// The fit of the model to its labels on held-out samples.
    pub fit: FitReport,
}

/// One input of a fusion, as a shared model's `fused_from` records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusedInput {
    /// Its file name when it was fused (the last path component).
    pub file: String,
    /// A private model or the shared model the new generation continues.
    pub role: InputRole,
    /// The arena it was trained on (`fused` for a shared model).
    pub arena: String,
    /// Its seed.
    pub seed: u64,
    /// Its generation, for a shared input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generation: Option<u32>,
    /// SHA-256 (lowercase hex) of its tensor data ([`ModelFile::tensor_sha256`](crate::ModelFile::tensor_sha256)).
    pub sha256: String,
}

/// The part an input plays in a fusion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputRole {
    /// A robot's private model.
    Private,
    /// The current shared model.
    Shared,
}

impl InputRole {
    /// `private` or `shared`.
    pub fn as_str(self) -> &'static str {
        match self {
            InputRole::Private => "private",
            InputRole::Shared => "shared",
        }
    }
}

/// Fit of a network to labels on held-out samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitReport {
    /// `1 - SSE / SST` pooled over every action, SST around each action's own mean label
    /// (1 when SST = 0 and SSE = 0, 0 when only SST = 0).
    pub r2: f64,
    /// Mean squared error over samples and actions (formula (6)).
    pub mse: f64,
    /// Share of samples where the network's greedy action is the label's.
    pub action_agreement: f64,
    /// Mean over samples of `max_a y_a - y_(greedy action of the network)`: the label value lost
    /// by acting greedily on the network, in Q units (0 when every greedy action agrees;
    /// disagreements on near-ties cost little).
    pub mean_regret: f64,
}

impl Provenance {
    /// `private`, `shared`, or `None` when unrecorded.
    pub fn kind(&self) -> Option<&'static str> {
        match self {
            Provenance::Unrecorded => None,
            Provenance::Private(_) => Some("private"),
            Provenance::Shared(_) => Some("shared"),
        }
    }

    /// The generation of a shared model.
    pub fn generation(&self) -> Option<u32> {
        match self {
            Provenance::Shared(shared) => Some(shared.generation),
            _ => None,
        }
    }

    /// The private lineage, if a private model.
    pub fn private(&self) -> Option<&PrivateOrigin> {
        match self {
            Provenance::Private(private) => Some(private),
            _ => None,
        }
    }

    /// The shared lineage, if a shared model.
    pub fn shared(&self) -> Option<&SharedOrigin> {
        match self {
            Provenance::Shared(shared) => Some(shared),
            _ => None,
        }
    }

    /// The metadata entries that record this lineage.
    pub fn entries(&self) -> BTreeMap<String, String> {
        let mut entries = BTreeMap::new();
        let mut put = |key: &str, value: String| {
            entries.insert(key.to_string(), value);
        };
        match self {
            Provenance::Unrecorded => {}
            Provenance::Private(private) => {
                put("kind", "private".to_string());
                let named = [("robot", &private.robot), ("init", &private.init), ("features", &private.features)];
                for (key, value) in named {
                    if let Some(value) = value {
                        put(key, value.clone());
                    }
                }
            }
            Provenance::Shared(shared) => {
                put("kind", "shared".to_string());
                put("generation", shared.generation.to_string());
                if let Some(sha256) = &shared.tensor_sha256 {
                    put("tensor_sha256", sha256.clone());
                }
                put("fused_from", serde_json::to_string(&shared.inputs).expect("fused_from serializes"));
                put("fusion_config", shared.fusion_config.clone());
                put("fusion_fit", serde_json::to_string(&shared.fit).expect("fit serializes"));
            }
        }
        entries
    }

    /// Read the lineage from a file's metadata entries, or say what is wrong.
    pub(crate) fn from_entries(metadata: &HashMap<String, String>) -> Result<Provenance, String> {
        let get = |key: &str| metadata.get(key);
        let present = |keys: &[&'static str]| keys.iter().copied().find(|key| metadata.contains_key(*key));
        match get("kind").map(String::as_str) {
            None => match present(&LINEAGE_KEYS) {
                Some(key) => Err(format!("metadata entry {key} is lineage, but the file has no `kind` entry")),
                None => Ok(Provenance::Unrecorded),
            },
            Some("private") => {
                if let Some(key) = present(&SHARED_KEYS) {
                    return Err(format!("metadata entry {key} belongs to a shared model, but kind is \"private\""));
                }
                Ok(Provenance::Private(PrivateOrigin {
                    robot: get("robot").cloned(),
                    init: get("init").cloned(),
                    features: get("features").cloned(),
                }))
            }
            Some("shared") => {
                if let Some(key) = present(&["robot", "init", "features"]) {
                    return Err(format!("metadata entry {key} belongs to a private model, but kind is \"shared\""));
                }
                let entry =
                    |key: &str| get(key).ok_or_else(|| format!("a shared model without a `{key}` metadata entry"));
                let generation = parse_generation(entry("generation")?)?;
                let tensor_sha256 = get("tensor_sha256").cloned();
                if let Some(sha256) = tensor_sha256.as_ref().filter(|sha256| !is_sha256(sha256)) {
                    return Err(format!("metadata entry tensor_sha256 = {sha256:?} is not 64 lowercase hex digits"));
                }
                let inputs: Vec<FusedInput> = serde_json::from_str(entry("fused_from")?)
                    .map_err(|e| format!("metadata entry fused_from is not valid: {e}"))?;
                if let Some(input) = inputs.iter().find(|input| !is_sha256(&input.sha256)) {
                    return Err(format!(
                        "metadata entry fused_from: input {:?} has sha256 {:?}, not 64 lowercase hex digits",
                        input.file, input.sha256
                    ));
                }
                let fusion_config = entry("fusion_config")?;
                match serde_json::from_str::<serde_json::Value>(fusion_config) {
                    Ok(serde_json::Value::Object(_)) => {}
                    Ok(_) => return Err("metadata entry fusion_config is not a JSON object".to_string()),
                    Err(e) => return Err(format!("metadata entry fusion_config is not valid JSON: {e}")),
                }
                let fit: FitReport = serde_json::from_str(entry("fusion_fit")?)
                    .map_err(|e| format!("metadata entry fusion_fit is not valid: {e}"))?;
                Ok(Provenance::Shared(SharedOrigin {
                    generation,
                    tensor_sha256,
                    inputs,
                    fusion_config: fusion_config.clone(),
                    fit,
                }))
            }
            Some(other) => Err(format!("metadata entry kind = {other:?} is neither \"private\" nor \"shared\"")),
        }
    }
}

/// A `generation` entry: a whole number from 1 to `u32::MAX`.
fn parse_generation(text: &str) -> Result<u32, String> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("metadata entry generation = {text:?} is not a whole number"));
    }
    match text.parse::<u32>() {
        Ok(0) => Err("metadata entry generation is 0; fused models start at generation 1".to_string()),
        Ok(generation) => Ok(generation),
        Err(_) => Err(format!("metadata entry generation = {text:?} is too large (the most is {})", u32::MAX)),
    }
}

/// 64 lowercase hex digits: a SHA-256 as the lineage records it.
pub fn is_sha256(text: &str) -> bool {
    text.len() == 64 && text.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(pairs: &[(&str, &str)]) -> HashMap<String, String> {
        pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    fn shared() -> Provenance {
        Provenance::Shared(SharedOrigin {
            generation: 3,
            tensor_sha256: Some("cd".repeat(32)),
            inputs: vec![FusedInput {
                file: "env3.st".into(),
                role: InputRole::Private,
                arena: "env3".into(),
                seed: 7,
                generation: None,
                sha256: "ab".repeat(32),
            }],
            fusion_config: r#"{"samples":100}"#.into(),
            fit: FitReport { r2: 0.5, mse: 0.25, action_agreement: 0.75, mean_regret: 0.125 },
        })
    }

    #[test]
    fn entries_round_trip() {
        let private = Provenance::Private(PrivateOrigin {
            robot: Some("tb3-a".into()),
            init: Some("shared-2G.st".into()),
            features: None,
        });
        for provenance in [Provenance::Unrecorded, private, shared()] {
            let map: HashMap<String, String> = provenance.entries().into_iter().collect();
            assert_eq!(Provenance::from_entries(&map).unwrap(), provenance);
        }
    }

    #[test]
    fn fused_from_keeps_its_written_form() {
        let map = shared().entries();
        assert_eq!(
            map["fused_from"],
            format!(
                r#"[{{"file":"env3.st","role":"private","arena":"env3","seed":7,"sha256":"{}"}}]"#,
                "ab".repeat(32)
            )
        );
        assert_eq!(map["fusion_fit"], r#"{"r2":0.5,"mse":0.25,"action_agreement":0.75,"mean_regret":0.125}"#);
    }

    #[test]
    fn inconsistent_lineage_is_refused() {
        let cases: [(&[(&str, &str)], &str); 6] = [
            (&[("generation", "2")], "no `kind`"),
            (&[("kind", "private"), ("generation", "2")], "belongs to a shared model"),
            (&[("kind", "robot")], "neither"),
            (&[("kind", "shared")], "without a `generation`"),
            (&[("kind", "shared"), ("generation", "0")], "generation is 0"),
            (&[("kind", "shared"), ("generation", "x1")], "not a whole number"),
        ];
        for (pairs, expected) in cases {
            let error = Provenance::from_entries(&entries(pairs)).unwrap_err();
            assert!(error.contains(expected), "{pairs:?}: {error}");
        }
        let mut map: HashMap<String, String> = shared().entries().into_iter().collect();
        map.insert(
            "fused_from".into(),
            r#"[{"file":"a","role":"private","arena":"x","seed":1,"sha256":"../x"}]"#.into(),
        );
        assert!(Provenance::from_entries(&map).unwrap_err().contains("not 64 lowercase hex"));
    }
}
