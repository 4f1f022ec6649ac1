//! Fill a store with `N` private models and `G` generations (each fusing `N / G` of them), to
//! measure `lfrl cloud status` on a large store:
//!
//! ```text
//! cargo run --release -p lfrl-cloud --example populate_store -- s3://bucket/prefix 1000 50
//! time lfrl cloud status --store s3://bucket/prefix > /dev/null
//! ```
//!
//! The privates are small random networks (28 -> 16 -> 5); the fusions use 1,000 samples.

use lfrl_cloud::{EvolveConfig, Store, evolve};
use lfrl_fusion::{FusionConfig, NoObserver};
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};

fn private(seed: u64) -> ModelFile {
    let robot = Some(format!("robot-{}", seed % 16));
    ModelFile::builder()
        .hidden(&[16])
        .arena(&format!("env{}", seed % 4 + 1))
        .env_steps(1000)
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin { robot, ..PrivateOrigin::default() }))
        .build()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [url, privates, generations] = args.as_slice() else {
        return Err("usage: populate_store URL N_PRIVATES N_GENERATIONS".into());
    };
    let (privates, generations): (u64, u64) = (privates.parse()?, generations.parse()?);
    let store = Store::open_or_create(url)?;
    let per_generation = (privates / generations.max(1)).max(1);
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, ..FusionConfig::default() };
    let config = EvolveConfig { min_privates: 1, fusion, threads: 0 };
    for seed in 0..privates {
        store.upload_private_model(&private(seed))?;
        if (seed + 1) % per_generation == 0 && store.latest_generation()?.unwrap_or(0) < generations as u32 {
            let evolution = evolve(&store, &config, &mut NoObserver)?;
            eprintln!("{} privates, latest {:?}", seed + 1, evolution.latest);
        }
    }
    Ok(())
}
