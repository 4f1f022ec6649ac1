//! The fusion flags `lfrl lifelong` and `lfrl reproduce` share.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use lfrl_fusion::{FusionConfig, Method, Sampling};

#[derive(clap::Args, Clone, Debug)]
pub struct FuseOptions {
    /// Generated samples per fusion [default: 50000, the paper's].
    #[arg(long, value_name = "K")]
    pub samples: Option<usize>,
    /// How fusion weighs the models' scores [default: entropy].
    #[arg(long, value_enum)]
    pub method: Option<Method>,
    /// How fusion samples are drawn [default: uniform]: visited and mixed label the states the
    /// robots keep (each run then keeps 10000 of its replay buffer's observations).
    #[arg(long, value_enum)]
    pub sampling: Option<Sampling>,
    /// With --sampling mixed: the share of visited states among the samples [default: 0.5].
    #[arg(long, value_name = "F")]
    pub visited_fraction: Option<f32>,
    /// A JSON file with any other fusion settings: fields of the `fusion_config` entry that
    /// `lfrl inspect` shows in a shared model, e.g. a file holding {"kl_weight": 3} (see
    /// examples/fusion-best-fit.json); the flags above win. Its `seed` is added to each run's
    /// seed.
    #[arg(long, value_name = "FILE.json")]
    pub fusion_config: Option<PathBuf>,
}

impl FuseOptions {
    /// The fusion config of these flags (defaults elsewhere), checked.
    pub fn config(&self) -> Result<FusionConfig> {
        let mut config = match &self.fusion_config {
            None => FusionConfig::default(),
            Some(path) => read_fusion_config(path)?,
        };
        if let Some(samples) = self.samples {
            config.samples = samples;
        }
        if let Some(method) = self.method {
            config.method = method;
        }
        if let Some(sampling) = self.sampling {
            config.sampling = sampling;
        }
        if self.visited_fraction.is_some() {
            if config.sampling != Sampling::Mixed {
                bail!("--visited-fraction needs --sampling mixed");
            }
            config.visited_fraction = self.visited_fraction;
        }
        let mut flags = super::Flags::default();
        flags.set(self.samples.is_some(), "samples", "--samples");
        flags.set(self.visited_fraction.is_some(), "visited_fraction", "--visited-fraction");
        config.validate().map_err(|e| flags.fusion(e))?;
        Ok(config)
    }
}

/// A `--fusion-config` file: a JSON object of `FusionConfig` fields (the others default), not
/// yet validated.
pub fn read_fusion_config(path: &std::path::Path) -> Result<FusionConfig> {
    let text = lfrl_sim::read_capped_to_string(path, super::MAX_TEXT_FILE_BYTES, "a fusion config file")
        .with_context(|| format!("cannot read --fusion-config {}", path.display()))?;
    // serde also takes a struct from a JSON array (`[]` would be all defaults).
    if !text.trim_start().starts_with('{') {
        bail!(
            "--fusion-config {} is not a fusion config: it must hold a JSON object such as {{\"kl_weight\": 3}}",
            path.display()
        );
    }
    serde_json::from_str(&text).with_context(|| format!("--fusion-config {} is not a fusion config", path.display()))
}
