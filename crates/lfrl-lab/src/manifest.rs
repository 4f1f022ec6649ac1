//! `manifest.json`: what an experiment folder holds and how it was made, so that a reader
//! (`lfrl plot`) needs nothing but it and the CSV rows ([`crate::rows`]), never the Markdown.
//!
//! ```json
//! {
//!   "format": "lfrl-experiment", "version": 1, "kind": "table1",
//!   "command": ["lfrl", "reproduce", "table1", "--seeds", "1"],
//!   "seeds": [1],
//!   "budgets": {"steps": 100000, "test_steps": 250000, "retention_episodes": null},
//!   "recipe": {"name": "lfrl", "fusion": {"method": "entropy", "..": ".."}, "transfer_epsilon": {..}, "transfer": {..}},
//!   "lifelong": {"envs": [{"name": "env1", "score_requirement": 3660.0}], "seeds": [1], "robots": 1, "partial": null},
//!   "tests": [{"name": "test1", "score_requirement": 2310.0}],
//!   "shared": null,
//!   "partial": null,
//!   "files": ["lifelong.csv", "curves.csv", ".."]
//! }
//! ```

use lfrl_fusion::FusionConfig;
use lfrl_sim::ArenaSpec;
use serde::{Deserialize, Serialize};

use crate::partial::Partial;
use crate::{Error, Result};

/// The manifest's file name in an experiment folder.
pub const MANIFEST: &str = "manifest.json";
/// The manifest's `format`.
pub const MANIFEST_FORMAT: &str = "lfrl-experiment";
/// The manifest's `version`.
pub const MANIFEST_VERSION: u32 = 1;

/// Which experiment made a folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// `lfrl lifelong`: Fig. 6 and the retention evaluation.
    Lifelong,
    /// `lfrl reproduce table1`.
    Table1,
    /// `lfrl reproduce transfer`: Fig. 8.
    Transfer,
}

/// An experiment folder's `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// The experiment.
    pub kind: Kind,
    /// The command line that made the folder, program name first.
    pub command: Vec<String>,
    /// The experiment's seeds.
    pub seeds: Vec<u64>,
    /// Environment steps of the runs (and episodes of the evaluations).
    pub budgets: Budgets,
    /// How the generations were fused.
    pub recipe: Recipe,
    /// The lifelong loop the experiment ran; `None` when it ran none (`reproduce transfer
    /// --from`).
    pub lifelong: Option<LoopPart>,
    /// The test arenas (Table 1's; Fig. 8's one); empty for `lifelong`.
    pub tests: Vec<ArenaInfo>,
    /// The shared model Fig. 8 transferred; `None` for the others (and when a stopped loop made
    /// none).
    pub shared: Option<String>,
    /// What a signal left out of the experiment; `None` when it is whole.
    pub partial: Option<Partial>,
    /// The files the experiment wrote in the folder (beside this one), by name; a folder's name
    /// ends with `/`.
    pub files: Vec<String>,
}

/// An experiment's budgets.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Budgets {
    /// Environment steps of each run of the lifelong loop; `None` without a loop.
    pub steps: Option<u64>,
    /// Environment steps of each test run (Table 1, Fig. 8).
    pub test_steps: Option<u64>,
    /// Navigation episodes of each retention evaluation (`lifelong`); `None` when off.
    pub retention_episodes: Option<usize>,
}

/// How the robots took over the shared models and how the generations were fused: the
/// recipe's name ([`crate::Recipe`]: `paper`, `lfrl`) and the settings it resolved to under the
/// flags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// The recipe's name (`--recipe`); `None` in manifests written before recipes had names.
    pub name: Option<String>,
    /// Algorithm 2's settings of every fusion (each seed's fusion adds the seed to its `seed`).
    pub fusion: FusionConfig,
    /// The exploration of parameter-transfer runs; `None` in manifests written before.
    #[serde(default)]
    pub transfer_epsilon: Option<lfrl_rl::EpsilonSchedule>,
    /// The `[dqn.transfer]` of parameter-transfer runs; `None` in manifests written before.
    #[serde(default)]
    pub transfer: Option<lfrl_rl::TransferConfig>,
}

/// The lifelong loop an experiment ran.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopPart {
    /// Its arenas, in order.
    pub envs: Vec<ArenaInfo>,
    /// Its seeds (`reproduce transfer`'s loop runs the first seed only).
    pub seeds: Vec<u64>,
    /// Robots per generation.
    pub robots: usize,
    /// What a signal left out of the loop; `None` when it is whole.
    pub partial: Option<Partial>,
}

/// An arena as the pictures need it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArenaInfo {
    /// Its name.
    pub name: String,
    /// Its score requirement, drawn as a dashed line.
    pub score_requirement: Option<f32>,
}

impl ArenaInfo {
    /// What the manifest records of `arena`.
    pub fn of(arena: &ArenaSpec) -> ArenaInfo {
        ArenaInfo { name: arena.name.clone(), score_requirement: arena.score_requirement }
    }

    /// What the manifest records of each of `arenas`.
    pub fn all(arenas: &[ArenaSpec]) -> Vec<ArenaInfo> {
        arenas.iter().map(ArenaInfo::of).collect()
    }
}

impl Manifest {
    /// A manifest of `kind` with nothing recorded but the fusion config.
    pub fn new(kind: Kind, fusion: FusionConfig) -> Manifest {
        Manifest {
            format: MANIFEST_FORMAT.to_string(),
            version: MANIFEST_VERSION,
            kind,
            command: Vec::new(),
            seeds: Vec::new(),
            budgets: Budgets::default(),
            recipe: Recipe { name: None, fusion, transfer_epsilon: None, transfer: None },
            lifelong: None,
            tests: Vec::new(),
            shared: None,
            partial: None,
            files: Vec::new(),
        }
    }

    /// The manifest as the text of its file (pretty JSON, a newline at the end).
    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).expect("a manifest serializes");
        text.push('\n');
        text
    }

    /// A manifest read from its file's text; refuses another format or version.
    pub fn parse(text: &str) -> Result<Manifest> {
        #[derive(Deserialize)]
        struct Head {
            format: Option<String>,
            version: Option<u32>,
        }
        let bad = |e: serde_json::Error| Error::Manifest(format!("not an experiment manifest: {e}"));
        let head: Head = serde_json::from_str(text).map_err(bad)?;
        if head.format.as_deref() != Some(MANIFEST_FORMAT) {
            return Err(Error::Manifest(format!(
                "format {:?} is not {MANIFEST_FORMAT:?}",
                head.format.unwrap_or_default()
            )));
        }
        if head.version != Some(MANIFEST_VERSION) {
            return Err(Error::Manifest(format!(
                "version {} is not {MANIFEST_VERSION}: written by another lfrl",
                head.version.map_or("none".to_string(), |v| v.to_string())
            )));
        }
        serde_json::from_str(text).map_err(bad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_reads_back_and_refuses_another_format() {
        let mut manifest = Manifest::new(Kind::Table1, FusionConfig::default());
        manifest.seeds = vec![1, 2];
        manifest.budgets = Budgets { steps: Some(300), test_steps: Some(400), retention_episodes: None };
        manifest.lifelong = Some(LoopPart {
            envs: vec![ArenaInfo::of(&ArenaSpec::builtin("env1").unwrap())],
            seeds: vec![1, 2],
            robots: 1,
            partial: Some(Partial::new("stopped".into())),
        });
        manifest.files = vec!["table1.csv".into(), "models/".into()];
        let text = manifest.to_json();
        assert!(text.contains("\"kind\": \"table1\""), "{text}");
        assert_eq!(Manifest::parse(&text).unwrap(), manifest);
        let other = text.replace("lfrl-experiment", "lfrl-eval");
        assert_eq!(Manifest::parse(&other).unwrap_err().to_string(), "format \"lfrl-eval\" is not \"lfrl-experiment\"");
        let newer = text.replace("\"version\": 1", "\"version\": 2");
        assert!(Manifest::parse(&newer).unwrap_err().to_string().starts_with("version 2 is not 1"));
        assert!(Manifest::parse("[1]").unwrap_err().to_string().starts_with("not an experiment manifest"));
    }
}
