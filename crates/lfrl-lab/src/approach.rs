//! What a training run of an experiment stands for: its approach, the word the tables, CSV files
//! and pictures use for it.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The approach of a run: how it starts and what it is compared with. Written in CSV files,
/// JSON and tables as its [`Display`](fmt::Display) text (`generic`, `lfrl`, `generic1`,
/// `shared`, `scratch`, `params`, `features`), read back with [`FromStr`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Approach {
    /// Fig. 6: every arena trained from scratch (`generic`).
    Generic,
    /// Fig. 6: every arena after the first trained from the previous generation (`lfrl`).
    Lfrl,
    /// Table 1: the generic model of the k-th training arena (1-based), transferred by
    /// parameters into a test arena (`generic<k>`).
    GenericModel(usize),
    /// Table 1: the lifelong loop's last shared model, transferred by parameters (`shared`).
    Shared,
    /// Table 1 and Fig. 8: a new network trained from scratch in the test arena (`scratch`).
    Scratch,
    /// Fig. 8: the shared model's parameters as the initial Q-network (`params`).
    Params,
    /// Fig. 8: the shared model frozen as a feature extractor (`features`).
    Features,
}

impl Approach {
    /// The approaches of Fig. 6, in the order of their lines.
    pub const LIFELONG: [Approach; 2] = [Approach::Generic, Approach::Lfrl];
    /// The approaches of Fig. 8, in the order of their lines and table rows.
    pub const TRANSFER: [Approach; 3] = [Approach::Scratch, Approach::Params, Approach::Features];

    /// The models of Table 1 for `n_envs` training arenas, in the order of its rows:
    /// `generic1..generic<n>`, `shared`, `scratch`.
    pub fn table1(n_envs: usize) -> Vec<Approach> {
        let mut models: Vec<Approach> = (1..=n_envs).map(Approach::GenericModel).collect();
        models.extend([Approach::Shared, Approach::Scratch]);
        models
    }
}

impl fmt::Display for Approach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Approach::Generic => f.write_str("generic"),
            Approach::Lfrl => f.write_str("lfrl"),
            Approach::GenericModel(k) => write!(f, "generic{k}"),
            Approach::Shared => f.write_str("shared"),
            Approach::Scratch => f.write_str("scratch"),
            Approach::Params => f.write_str("params"),
            Approach::Features => f.write_str("features"),
        }
    }
}

/// A text that names no [`Approach`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown approach `{0}`: expected generic, lfrl, generic<k>, shared, scratch, params or features")]
pub struct UnknownApproach(pub String);

impl FromStr for Approach {
    type Err = UnknownApproach;

    fn from_str(text: &str) -> Result<Approach, UnknownApproach> {
        Ok(match text {
            "generic" => Approach::Generic,
            "lfrl" => Approach::Lfrl,
            "shared" => Approach::Shared,
            "scratch" => Approach::Scratch,
            "params" => Approach::Params,
            "features" => Approach::Features,
            other => match other.strip_prefix("generic").map(str::parse::<usize>) {
                Some(Ok(k)) if k >= 1 && !other["generic".len()..].starts_with('+') => Approach::GenericModel(k),
                _ => return Err(UnknownApproach(other.to_string())),
            },
        })
    }
}

impl Serialize for Approach {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Approach {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Approach, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_approach_reads_back_from_its_text() {
        let all = [
            Approach::Generic,
            Approach::Lfrl,
            Approach::GenericModel(1),
            Approach::GenericModel(12),
            Approach::Shared,
            Approach::Scratch,
            Approach::Params,
            Approach::Features,
        ];
        for approach in all {
            assert_eq!(approach.to_string().parse::<Approach>(), Ok(approach));
        }
        assert_eq!(Approach::GenericModel(3).to_string(), "generic3");
        for bad in ["", "generic0", "generic+1", "genericx", "LFRL", "generic 1"] {
            assert_eq!(bad.parse::<Approach>(), Err(UnknownApproach(bad.to_string())), "{bad:?}");
        }
        assert_eq!(
            Approach::table1(2).iter().map(|a| a.to_string()).collect::<Vec<_>>(),
            ["generic1", "generic2", "shared", "scratch"]
        );
        assert_eq!(serde_json::to_string(&Approach::Params).unwrap(), "\"params\"");
        assert_eq!(serde_json::from_str::<Approach>("\"generic2\"").unwrap(), Approach::GenericModel(2));
    }
}
