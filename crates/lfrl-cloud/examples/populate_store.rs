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
use lfrl_rl::network::MlpParams;
use lfrl_rl::{ModelFile, ModelMeta, PrivateOrigin, Provenance};
use rand::SeedableRng;

fn private(seed: u64) -> ModelFile {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let meta = ModelMeta {
        format_version: 1,
        obs: lfrl_rl::obs_spec(&lfrl_sim::SimConfig::default()),
        actions: lfrl_rl::action_spec(),
        hidden: vec![16],
        arena: format!("env{}", seed % 4 + 1),
        env_steps: 1000,
        seed,
        provenance: Provenance::Private(PrivateOrigin {
            robot: Some(format!("robot-{}", seed % 16)),
            ..PrivateOrigin::default()
        }),
        extra: Default::default(),
    };
    ModelFile { params: MlpParams::new_random(&[28, 16, 5], &mut rng), extractor: None, meta, states: Vec::new() }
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
