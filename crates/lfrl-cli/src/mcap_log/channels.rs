//! The topics: their JSON Schemas (Foxglove's own for its well-known schemas, as it publishes
//! them in `assets/foxglove-schemas`, and flat objects of numbers for the Plot panel's topics)
//! and the channel ids a [`super::Recorder`] writes to.

use std::collections::BTreeMap;

use anyhow::Result;
use serde_json::{Value, json};

use super::{Channel, Sink};

/// `foxglove.FrameTransforms`.
static FRAME_TRANSFORMS: &[u8] = include_bytes!("../../assets/foxglove-schemas/FrameTransforms.json");
/// `foxglove.LaserScan`.
static LASER_SCAN: &[u8] = include_bytes!("../../assets/foxglove-schemas/LaserScan.json");
/// `foxglove.SceneUpdate`.
static SCENE_UPDATE: &[u8] = include_bytes!("../../assets/foxglove-schemas/SceneUpdate.json");
/// `foxglove.PosesInFrame`.
static POSES_IN_FRAME: &[u8] = include_bytes!("../../assets/foxglove-schemas/PosesInFrame.json");
/// `foxglove.Log`.
static LOG: &[u8] = include_bytes!("../../assets/foxglove-schemas/Log.json");

/// The Plot panel's topics: topic, schema name, fields; `/train` and `/eval` in a `train` file only.
const FLAT_TOPICS: [(&str, &str, &[&str]); 5] = [
    ("/q", "lfrl.Q", &["q0", "q1", "q2", "q3", "q4", "action", "epsilon", "greedy", "env_steps"]),
    ("/reward", "lfrl.Reward", &["reward", "return", "distance", "heading", "step", "env_steps"]),
    (
        "/episode",
        "lfrl.Episode",
        &["episode", "return", "length", "goals", "outcome", "outcome_code", "epsilon", "env_steps"],
    ),
    (
        "/train",
        "lfrl.Train",
        &[
            "td_loss",
            "q_values",
            "td_error_abs",
            "grad_norm",
            "mean_abs_q",
            "sps",
            "epsilon",
            "mean_return",
            "env_steps",
            "episodes",
        ],
    ),
    (
        "/eval",
        "lfrl.Eval",
        &["episodes", "success_rate", "collision_rate", "timeout_rate", "spl", "mean_score", "env_steps"],
    ),
];

/// Channel ids of the topics.
pub struct Channels {
    pub tf: u16,
    pub scan: u16,
    pub arena: u16,
    /// `/arena/static`: the walls and static obstacles, with every recorded state.
    pub arena_static: u16,
    pub path: u16,
    pub log: u16,
    pub q: u16,
    pub reward: u16,
    pub episode: u16,
    /// `/train`, in a `train` file.
    pub train: Option<u16>,
    /// `/eval`, in a `train` file.
    pub eval: Option<u16>,
}

impl Channels {
    /// Adds every topic's schema and channel to `sink`; `range_max`: the laser's range cap;
    /// `training`: a `train` file (with `/train` and `/eval`).
    pub fn add(sink: &mut impl Sink, range_max: f32, training: bool) -> Result<Channels> {
        let mut add = |topic: &str, schema_name: &str, schema: &[u8], metadata: BTreeMap<String, String>| {
            sink.add_channel(&Channel { topic, schema_name, schema, metadata })
        };
        let mut scan_metadata = BTreeMap::new();
        scan_metadata.insert("range_min".to_string(), lfrl_sim::LASER_MIN_RANGE.to_string());
        scan_metadata.insert("range_max".to_string(), range_max.to_string());
        let tf = add("/tf", "foxglove.FrameTransforms", FRAME_TRANSFORMS, BTreeMap::new())?;
        let scan = add("/scan", "foxglove.LaserScan", LASER_SCAN, scan_metadata)?;
        let arena = add("/arena", "foxglove.SceneUpdate", SCENE_UPDATE, BTreeMap::new())?;
        let arena_static = add("/arena/static", "foxglove.SceneUpdate", SCENE_UPDATE, BTreeMap::new())?;
        let path = add("/robot/path", "foxglove.PosesInFrame", POSES_IN_FRAME, BTreeMap::new())?;
        let log = add("/log", "foxglove.Log", LOG, BTreeMap::new())?;
        let n_flat = if training { FLAT_TOPICS.len() } else { 3 };
        let mut flat = Vec::with_capacity(n_flat);
        for (topic, schema_name, fields) in &FLAT_TOPICS[..n_flat] {
            let schema = serde_json::to_vec(&flat_schema(fields)).expect("a JSON value serializes");
            flat.push(add(topic, schema_name, &schema, BTreeMap::new())?);
        }
        let (q, reward, episode) = (flat[0], flat[1], flat[2]);
        Ok(Channels {
            tf,
            scan,
            arena,
            arena_static,
            path,
            log,
            q,
            reward,
            episode,
            train: flat.get(3).copied(),
            eval: flat.get(4).copied(),
        })
    }
}

/// The flat topics' fields that are text (`/episode`'s `outcome`: `goal`, `collision`, ..).
const TEXT_FIELDS: [&str; 1] = ["outcome"];

/// An object of the named fields, numbers (the Plot panel's kind of message) or the text of
/// [`TEXT_FIELDS`]: one type a field, as the Foxglove-family viewers read a JSON Schema (their
/// reader refuses a type array such as `["number", "null"]`, and with it the whole topic). A
/// value that is missing (the Q-values of a random or played action, a metric before the first
/// update) or not finite is left out of the message, never `null`. No `additionalProperties`
/// either (the viewers' reader knows no such keyword): every field a message carries is
/// declared here, which the tests check.
fn flat_schema(fields: &[&str]) -> Value {
    let kind = |f: &str| if TEXT_FIELDS.contains(&f) { json!({"type": "string"}) } else { json!({"type": "number"}) };
    let properties: serde_json::Map<String, Value> = fields.iter().map(|f| (f.to_string(), kind(f))).collect();
    json!({"type": "object", "properties": properties})
}
