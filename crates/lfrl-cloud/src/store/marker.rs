//! The marker `store.json`: what makes a location a store, and the observation and action spec
//! the store's models share, fixed once by the create-only write of the marker.

use lfrl_rl::{ActionSpec, ObsSpec};
use serde::{Deserialize, Serialize};

use super::{MAX_MARKER_BYTES, PutOutcome, Store};
use crate::layout::{Key, MARKER_KEY, STORE_FORMAT, STORE_VERSION};
use crate::{Error, Result};

/// The observation and action spec every model of a store has: recorded in `store.json` by the
/// first writer (an upload, a generation or `lfrl cloud init`), create-only, so it is fixed once
/// and never decided by which model's hash sorts first.
#[derive(Clone, Debug, PartialEq)]
pub struct StoreSpec {
    /// What the models' inputs are.
    pub obs: ObsSpec,
    /// What their outputs mean.
    pub actions: ActionSpec,
}

impl StoreSpec {
    /// The spec of a model file.
    pub fn of(model: &lfrl_rl::ModelFile) -> StoreSpec {
        StoreSpec { obs: model.meta.obs.clone(), actions: model.meta.actions.clone() }
    }

    /// Whether models of the two specs fit each other: the same inputs (count, beams, laser
    /// range, layout) and actions; the input scaling is each model's own.
    pub fn matches(&self, other: &StoreSpec) -> bool {
        let (a, b) = (&self.obs, &other.obs);
        a.n_inputs == b.n_inputs
            && a.beams == b.beams
            && a.range_max == b.range_max
            && a.layout == b.layout
            && self.actions == other.actions
    }
}

/// The marker object's contents: `{"format":"lfrl-store","version":1}` and, since the spec is
/// recorded, `"obs_spec"` and `"action_spec"` beside them (older builds read the marker and
/// ignore them; older stores have none and take the spec of their models).
#[derive(Serialize, Deserialize)]
struct Marker {
    format: String,
    version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    obs_spec: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    action_spec: Option<serde_json::Value>,
}

/// What the store knows of its marker.
#[derive(Clone, Debug, Default)]
pub(crate) struct MarkerState {
    /// Whether the marker is known to be there.
    pub(crate) present: bool,
    /// The spec it records, if it records one that reads.
    pub(crate) spec: Option<StoreSpec>,
    /// Why its spec does not read, if it records one that does not.
    pub(crate) damaged: Option<String>,
}

impl Store {
    /// The spec `store.json` records, if it records one (`None` for an empty store and for a
    /// store made before the spec was recorded, whose models' spec is then the reference).
    pub fn spec(&self) -> Option<StoreSpec> {
        self.marker_state().spec
    }

    /// Why the spec `store.json` records does not read, if it does not: the store then takes
    /// its models' spec, and the next good upload writes the marker again ([`Store::upload_private`]).
    pub fn marker_damage(&self) -> Option<String> {
        self.marker_state().damaged
    }

    /// Make an empty store with this spec: write `store.json` create-only. On a store that has
    /// a marker already, [`PutOutcome::AlreadyExists`] when it records this spec (or none, for
    /// a store made before the spec was recorded, whose models are then checked), and
    /// [`Error::Refused`] when it records another.
    pub fn init(&self, spec: &StoreSpec) -> Result<PutOutcome> {
        let outcome = self.ensure_marker(Some(spec))?;
        match self.spec() {
            Some(recorded) if !recorded.matches(spec) => Err(Error::Refused(format!(
                "the store's {MARKER_KEY} records {}, not {}",
                lfrl_rl::describe_spec(&recorded.obs, &recorded.actions),
                lfrl_rl::describe_spec(&spec.obs, &spec.actions)
            ))),
            _ => Ok(outcome),
        }
    }

    /// Read `store.json` again when it was not there as this handle opened it: another writer
    /// may have made the store since (a long-running `cloud run` started on an empty store).
    /// A failure leaves the state as it was: the readers that need the marker report it.
    pub(crate) fn refresh_marker(&self) {
        if !self.marker_state().present {
            let _ = self.check_marker();
        }
    }

    pub(crate) fn marker_state(&self) -> MarkerState {
        self.inner.marker.lock().expect("marker state poisoned").clone()
    }

    /// Check the marker, or that the location is empty when there is none.
    pub(super) fn check_marker(&self) -> Result<()> {
        match self.get_raw(MARKER_KEY, MAX_MARKER_BYTES) {
            Ok(bytes) => self.take_marker(&bytes),
            Err(Error::TooLarge { .. }) => {
                Err(self.not_a_store(format!("its {MARKER_KEY} is not an lfrl store marker")))
            }
            Err(Error::NotFound { .. }) => {
                if self.list_first()?.is_none() {
                    return Ok(());
                }
                // Another writer may have written the marker and its first object between the
                // two reads: the marker is always written first, so read it once more.
                match self.get_raw(MARKER_KEY, MAX_MARKER_BYTES) {
                    Ok(bytes) => self.take_marker(&bytes),
                    Err(Error::NotFound { .. }) => {
                        Err(self.not_a_store(format!("it holds other files and no {MARKER_KEY}")))
                    }
                    Err(other) => Err(other),
                }
            }
            Err(other) => Err(other),
        }
    }

    /// Check the marker's bytes and keep what they say.
    fn take_marker(&self, bytes: &[u8]) -> Result<()> {
        let Ok(marker) = serde_json::from_slice::<Marker>(bytes) else {
            return Err(self.not_a_store(format!("its {MARKER_KEY} is not an lfrl store marker")));
        };
        if marker.format != STORE_FORMAT {
            return Err(self.not_a_store(format!("its {MARKER_KEY} has format {:?}", marker.format)));
        }
        if marker.version != STORE_VERSION {
            return Err(self.not_a_store(format!(
                "its {MARKER_KEY} has layout version {}, this build reads version {STORE_VERSION}",
                marker.version
            )));
        }
        let (spec, damaged) = match (marker.obs_spec, marker.action_spec) {
            (None, None) => (None, None),
            (Some(obs), Some(actions)) => {
                match (serde_json::from_value::<ObsSpec>(obs), serde_json::from_value::<ActionSpec>(actions)) {
                    (Ok(obs), Ok(actions)) => (Some(StoreSpec { obs, actions }), None),
                    (Err(error), _) | (_, Err(error)) => (None, Some(format!("its spec does not read: {error}"))),
                }
            }
            _ => (None, Some("it records half a spec (obs_spec or action_spec alone)".to_string())),
        };
        *self.inner.marker.lock().expect("marker state poisoned") = MarkerState { present: true, spec, damaged };
        Ok(())
    }

    /// Write the marker, with `spec` when one is given, unless it is known to be there; then
    /// check the marker that is there (another writer's, written first, wins).
    pub(crate) fn ensure_marker(&self, spec: Option<&StoreSpec>) -> Result<PutOutcome> {
        if self.marker_state().present {
            return Ok(PutOutcome::AlreadyExists);
        }
        let outcome = self.put_create_raw(&Key::marker(), marker_bytes(spec))?;
        // Read back what is there: ours, or another writer's written since this store was opened.
        let bytes = self.get_raw(MARKER_KEY, MAX_MARKER_BYTES)?;
        self.take_marker(&bytes)?;
        Ok(outcome)
    }

    /// Write `store.json` again with `spec`, when the one there records a spec that does not
    /// read (a damaged marker, the one object of the store besides damaged models and records
    /// that is ever replaced). `true` when it was replaced.
    pub(crate) fn repair_marker(&self, spec: &StoreSpec) -> Result<bool> {
        if self.marker_state().damaged.is_none() {
            return Ok(false);
        }
        self.delete(&Key::marker())?;
        *self.inner.marker.lock().expect("marker state poisoned") = MarkerState::default();
        self.ensure_marker(Some(spec))?;
        Ok(true)
    }

    pub(super) fn not_a_store(&self, reason: String) -> Error {
        Error::NotAStore { url: self.inner.url.clone(), reason }
    }
}

/// The marker's bytes, with `spec` if given.
fn marker_bytes(spec: Option<&StoreSpec>) -> Vec<u8> {
    let marker = Marker {
        format: STORE_FORMAT.to_string(),
        version: STORE_VERSION,
        obs_spec: spec.map(|s| serde_json::to_value(&s.obs).expect("a spec serializes")),
        action_spec: spec.map(|s| serde_json::to_value(&s.actions).expect("a spec serializes")),
    };
    serde_json::to_vec(&marker).expect("the marker serializes")
}
