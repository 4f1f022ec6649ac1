//! Model stores on the command line: `--store URL`, `--upload URL`, `--robot NAME`, `--key FILE`,
//! and model inputs that name a generation of a store (`URL@latest`, `URL@N`).

use std::path::Path;

use anyhow::{Context, Result};
pub use lfrl_cloud::UploadRecord;
use lfrl_cloud::{Generation, Store, Wording, parse_generation, parse_robot};
use lfrl_rl::ModelFile;
use lfrl_sim::SimConfig;

/// `--robot`'s value parser: [`lfrl_cloud::parse_robot`], whose refusal is the whole message (clap's own
/// would echo the raw value, escape characters and all).
#[derive(Clone, Copy, Debug)]
pub struct RobotName;

impl clap::builder::TypedValueParser for RobotName {
    type Value = String;

    fn parse_ref(
        &self,
        _cmd: &clap::Command,
        _arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<String, clap::Error> {
        let text = value.to_str().ok_or_else(|| {
            clap::Error::raw(clap::error::ErrorKind::InvalidUtf8, "--robot: a robot name is UTF-8 text\n")
        })?;
        parse_robot(text)
            .map_err(|reason| clap::Error::raw(clap::error::ErrorKind::InvalidValue, format!("--robot: {reason}\n")))
    }
}

/// A model input that names a generation of a store: `URL@latest` or `URL@N`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoreModel {
    /// The store's address.
    pub url: String,
    /// Which generation.
    pub generation: Generation,
}

/// The store generation a model input names, if it names one: an existing file wins;
/// otherwise `X@latest` or `X@<digits>` is generation of the store at `X`. Anything else is a
/// file path (`None`).
pub fn store_model(input: &Path) -> Option<Result<StoreModel>> {
    if input.is_file() {
        return None;
    }
    let text = input.to_str()?;
    let (url, suffix) = text.rsplit_once('@')?;
    if url.is_empty() || !(suffix == "latest" || (!suffix.is_empty() && suffix.bytes().all(|b| b.is_ascii_digit()))) {
        return None;
    }
    Some(
        parse_generation(suffix)
            .map(|generation| StoreModel { url: url.to_string(), generation })
            // Not the address itself: it is checked for credentials only when opened.
            .map_err(|reason| anyhow::anyhow!("store address ending in @{suffix}: {reason}")),
    )
}

/// A model input of `train` / `transfer`: a model file, or `URL@latest` / `URL@N` (downloaded
/// and checked). Either must fit the simulator. Gives the model and its name for the trained
/// model's lineage: the path as given, or `URL@N` with the generation resolved.
///
/// `empty_is_none`: `URL@latest` of a store without a generation yet (the first robot of a
/// fleet) gives `None` and a warning instead of an error.
pub fn load_model_input(input: &Path, sim: &SimConfig, empty_is_none: bool) -> Result<Option<(ModelFile, String)>> {
    let Some(address) = store_model(input) else {
        return Ok(Some((crate::inputs::load_model(input, sim)?, input.display().to_string())));
    };
    let address = address?;
    check_lasting("the store of", &address.url)?;
    let scratch_if_empty = empty_is_none && address.generation == Generation::Latest;
    // A missing local folder is a typo, not an empty fleet: only an S3 prefix (which exists
    // once something is written under it) may be missing for `@latest`.
    let is_s3 = address.url.to_ascii_lowercase().starts_with("s3://");
    let store = match Store::open(&address.url) {
        Err(lfrl_cloud::Error::NoStore { .. }) if scratch_if_empty && is_s3 => None,
        store => Some(store?),
    };
    let empty = match &store {
        Some(store) => scratch_if_empty && store.latest_generation()?.is_none(),
        None => true,
    };
    let (Some(store), false) = (store, empty) else {
        eprintln!("warning: {} has no shared model yet; training starts from scratch", address.url);
        return Ok(None);
    };
    let fetched =
        lfrl_cloud::download_generation_hinted(&store, address.generation, &format!("{}@latest", address.url))?;
    let name = format!("{}@{}", store.url(), fetched.generation);
    fetched
        .model
        .check_compatible(
            &lfrl_rl::with_history(lfrl_rl::obs_spec(sim), fetched.model.meta.obs.history),
            &lfrl_rl::action_spec(),
        )
        .with_context(|| format!("cannot use model {name} ({})", fetched.key))?;
    Ok(Some((fetched.model, name)))
}

/// Record `robot` as the robot that trained `model` ([`lfrl_cloud::set_robot`], in the CLI's
/// words).
pub fn set_robot(model: &mut ModelFile, robot: &str, name: &str) -> Result<()> {
    Ok(lfrl_cloud::set_robot(model, robot, name, Wording::CLI)?)
}

/// `--key FILE`: a robot's secret key, read with a bound and checked
/// ([`lfrl_cloud::RobotKey::read`]); `flag` names the option in the error.
pub fn read_key(flag: &str, file: &Path) -> Result<lfrl_cloud::RobotKey> {
    lfrl_cloud::RobotKey::read(file).with_context(|| flag.to_string())
}

/// Refuse `memory://` where nothing would survive: every `lfrl` command but the experiments runs
/// in one process, so a memory store is gone when the command exits (`--store memory://` on
/// `upload` reported "new" and lost the model). `flag` names the option.
pub fn check_lasting(flag: &'static str, url: &str) -> Result<()> {
    Ok(lfrl_cloud::check_lasting(url, Wording { store: flag, ..Wording::CLI })?)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn store_addresses_and_paths_are_told_apart() {
        let at = |url: &str, generation| Some(StoreModel { url: url.to_string(), generation });
        let parse = |text: &str| store_model(Path::new(text)).map(|r| r.unwrap());
        assert_eq!(parse("s3://fleet/lab@latest"), at("s3://fleet/lab", Generation::Latest));
        assert_eq!(parse("runs/store@3"), at("runs/store", Generation::Number(3)));
        assert_eq!(parse("file:///x/s@12"), at("file:///x/s", Generation::Number(12)));
        for path in ["model.st", "a@b.st", "x@", "@3", "x@3a", "x@Latest"] {
            assert_eq!(parse(path), None, "{path}");
        }
        let error = store_model(Path::new("s@0")).unwrap().unwrap_err().to_string();
        assert!(error.contains("generations start at 1"), "{error}");
        // An existing file wins.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m@3");
        std::fs::write(&file, b"x").unwrap();
        assert!(store_model(&file).is_none());
    }

    #[test]
    fn the_help_states_the_library_timeout() {
        assert_eq!(lfrl_cloud::OPERATION_TIMEOUT, std::time::Duration::from_secs(15), "update the --help texts");
    }
}
