//! The fusion flags `lfrl lifelong` and `lfrl reproduce` share.

use anyhow::Result;
use lfrl_fusion::{FusionConfig, Method, Sampling};

/// Label weighting of a fusion, as typed on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// The paper's entropy confidence, formulas (1)-(5).
    Entropy,
    /// Equal weights.
    Uniform,
    /// Parameter averaging (identical shapes only).
    Fedavg,
    /// Weights proportional to the variance of each model's scores.
    Variance,
    /// Weights proportional to their standard deviation.
    Std,
}

impl MethodArg {
    pub fn method(self) -> Method {
        match self {
            MethodArg::Entropy => Method::Entropy,
            MethodArg::Uniform => Method::Uniform,
            MethodArg::Fedavg => Method::Fedavg,
            MethodArg::Variance => Method::Variance,
            MethodArg::Std => Method::StdDev,
        }
    }
}

/// How fusion samples are drawn, as typed on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplingArg {
    /// Independent uniform sensor values (the paper's).
    Uniform,
    /// Scans ray-cast in random rooms with obstacles.
    Scenes,
}

impl SamplingArg {
    pub fn sampling(self) -> Sampling {
        match self {
            SamplingArg::Uniform => Sampling::Uniform,
            SamplingArg::Scenes => Sampling::Scenes,
        }
    }
}

#[derive(clap::Args, Clone, Debug)]
pub struct FuseOptions {
    /// Generated samples per fusion (the paper: 50,000).
    #[arg(long, default_value_t = 50_000, value_name = "K")]
    pub samples: usize,
    /// How fusion weighs the models' scores.
    #[arg(long, value_enum, default_value_t = MethodArg::Entropy)]
    pub method: MethodArg,
    /// How fusion samples are drawn.
    #[arg(long, value_enum, default_value_t = SamplingArg::Uniform)]
    pub sampling: SamplingArg,
}

impl FuseOptions {
    /// The fusion config of these flags (defaults elsewhere), checked.
    pub fn config(&self) -> Result<FusionConfig> {
        let config = FusionConfig {
            samples: self.samples,
            method: self.method.method(),
            sampling: self.sampling.sampling(),
            ..FusionConfig::default()
        };
        config.validate()?;
        Ok(config)
    }
}
