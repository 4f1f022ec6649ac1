//! Write a model store with a long history, quickly, to measure what its bookkeeping costs:
//! `--generations G` generations fusing `--privates P` privates between them (all but
//! `--pending N`, left for the next evolution), written as uploads and evolve write them: each
//! private with its journal entry `journal/<NNNNNNNNNNNN>.json` (in upload order), each
//! generation `shared/<NNNNNN>.st` (a small shared model whose lineage lists its privates and
//! the generation it continues) with its lineage record, then the index of the latest tenth
//! generation and the hint, as an evolution writes them. Models are small real model files
//! (28 -> 16 -> 5); nothing is fused. `--states S` gives every generation a reservoir of S
//! observations (112 bytes each), as a fusion of trained models keeps (18,000: about 2 MB, as in
//! the load test). `--no-journal` writes the privates as a build before the
//! journal did (no entries, no index): a store to measure the first evolution's migration on.
//!
//! ```sh
//! cargo run --release -p lfrl-cloud --example populate_store -- \
//!     --store s3://fleet/big --generations 1000 --privates 10000
//! ```
//!
//! The store must be empty (a new folder, prefix or `memory://`). `--add N --seed S` instead
//! uploads N more privates (models S, S+1, ..) into an existing store as `lfrl upload` does,
//! journal entries included: the pending privates of the next evolution to measure.

use std::time::Instant;

use lfrl_cloud::{Books, JOURNAL_FORMAT, JournalEntry, Key, LineageRecord, Store, StoreSpec};
use lfrl_rl::{FitReport, FusedInput, InputRole, ModelFile, PrivateOrigin, Provenance, SharedOrigin};

struct Args {
    store: String,
    generations: u32,
    privates: usize,
    pending: usize,
    threads: usize,
    journal: bool,
    add: usize,
    seed: usize,
    states: usize,
}

const USAGE: &str = "usage: populate_store --store URL --generations G --privates P [--pending N (10)] [--threads T (8)] [--states S (0)] [--no-journal]\n       populate_store --store URL --add N --seed S";

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        store: String::new(),
        generations: 0,
        privates: 0,
        pending: 10,
        threads: 8,
        journal: true,
        add: 0,
        seed: 0,
        states: 0,
    };
    let mut words = std::env::args().skip(1);
    while let Some(flag) = words.next() {
        if flag == "--no-journal" {
            args.journal = false;
            continue;
        }
        let value = words.next().ok_or_else(|| format!("{flag} takes a value; {USAGE}"))?;
        let number = |what: &str| value.parse::<usize>().map_err(|e| format!("{what} {value:?}: {e}"));
        match flag.as_str() {
            "--store" => args.store = value.clone(),
            "--generations" => args.generations = u32::try_from(number("--generations")?).map_err(|e| e.to_string())?,
            "--privates" => args.privates = number("--privates")?,
            "--pending" => args.pending = number("--pending")?,
            "--threads" => args.threads = number("--threads")?.max(1),
            "--add" => args.add = number("--add")?,
            "--seed" => args.seed = number("--seed")?,
            "--states" => args.states = number("--states")?,
            other => return Err(format!("unknown flag {other}; {USAGE}")),
        }
    }
    if !args.store.is_empty() && args.add > 0 {
        return Ok(args);
    }
    if args.store.is_empty() || args.generations == 0 {
        return Err(USAGE.to_string());
    }
    let fused = args.privates.saturating_sub(args.pending);
    if fused < args.generations as usize {
        return Err(format!(
            "{} privates, {} of them pending, leave fewer than one per generation for {} generations",
            args.privates, args.pending, args.generations
        ));
    }
    Ok(args)
}

/// Private `i`: a model trained in one of env1..env4, with Q-values of a few units.
fn private(i: usize) -> ModelFile {
    let mut model = ModelFile::builder()
        .hidden(&[16])
        .env_steps(1000)
        .seed(i as u64)
        .arena(&format!("env{}", i % 4 + 1))
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .build();
    let last = model.params.n_layers() - 1;
    model.params.biases_mut(last).iter_mut().for_each(|b| *b = *b * 4.0 + 3.0);
    model.meta.reward_scale = Some(0.01);
    model
}

/// Generation `generation` fusing `privates` onto `previous` (its number and tensor hash).
fn shared(generation: u32, privates: &[(String, usize)], previous: Option<(u32, String)>, states: &[f32]) -> ModelFile {
    let mut inputs: Vec<FusedInput> = privates
        .iter()
        .map(|(sha256, i)| FusedInput {
            file: format!("{sha256}.st"),
            role: InputRole::Private,
            arena: format!("env{}", i % 4 + 1),
            seed: *i as u64,
            generation: None,
            sha256: sha256.clone(),
        })
        .collect();
    if let Some((generation, sha256)) = previous {
        let file = format!("{generation:06}.st");
        inputs.push(FusedInput {
            file,
            role: InputRole::Shared,
            arena: "fused".into(),
            seed: 0,
            generation: Some(generation),
            sha256,
        });
    }
    let origin = SharedOrigin {
        generation,
        tensor_sha256: None,
        inputs,
        fusion_config: "{}".to_string(),
        fit: FitReport { r2: 0.9, mse: 0.01, action_agreement: 0.9, mean_regret: 0.0 },
    };
    let mut model = ModelFile::builder()
        .hidden(&[16])
        .env_steps(1000 * privates.len() as u64)
        .seed(1_000_000 + u64::from(generation))
        .arena("fused")
        .provenance(Provenance::Shared(origin))
        .build();
    model.meta.reward_scale = Some(0.01);
    model.states = states.to_vec();
    model
}

/// Run `work` on `items` split over `threads` clones of the store.
fn in_parallel<T: Sync>(store: &Store, items: &[T], threads: usize, work: impl Fn(&Store, &T) + Sync) {
    let chunk = items.len().div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        for part in items.chunks(chunk) {
            let store = store.clone();
            let work = &work;
            scope.spawn(move || part.iter().for_each(|item| work(&store, item)));
        }
    });
}

fn main() {
    let args = parse_args().unwrap_or_else(|error| {
        eprintln!("error: {error}");
        std::process::exit(2);
    });
    let started = Instant::now();
    let store = Store::open_or_create(&args.store).unwrap_or_else(|error| {
        eprintln!("error: {error}");
        std::process::exit(1);
    });
    if args.add > 0 {
        for i in args.seed..args.seed + args.add {
            store.upload_private_model(&private(i)).unwrap();
        }
        println!("{}: {} privates uploaded; store requests: {}", store.url(), args.add, store.requests());
        return;
    }
    if !store.generations().unwrap().is_empty() || !store.privates().unwrap().is_empty() {
        eprintln!("error: {} is not empty: populate a new store", store.url());
        std::process::exit(1);
    }
    let first = private(0);
    store.init(&StoreSpec::of(&first)).unwrap();

    // The privates, uploaded as `lfrl upload` writes them (create-only, named by their hash).
    let privates: Vec<(String, Vec<u8>)> = (0..args.privates)
        .map(|i| {
            let model = private(i);
            (model.tensor_sha256(), model.to_bytes().unwrap())
        })
        .collect();
    let numbered: Vec<(u64, &(String, Vec<u8>))> = (1..).zip(privates.iter()).collect();
    let uploaded = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true);
    in_parallel(&store, &numbered, args.threads, |store, (sequence, (sha256, bytes))| {
        store.put_create(&Key::private(sha256).unwrap(), bytes.clone()).unwrap();
        if args.journal {
            let entry = JournalEntry {
                format: JOURNAL_FORMAT.to_string(),
                sequence: *sequence,
                key: Key::private(sha256).unwrap().to_string(),
                sha256: sha256.clone(),
                size: bytes.len() as u64,
                uploaded: uploaded.clone(),
            };
            store.put_create(&Key::journal(*sequence).unwrap(), serde_json::to_vec(&entry).unwrap()).unwrap();
        }
    });
    eprintln!("{} privates written, {:.1} s", privates.len(), started.elapsed().as_secs_f64());

    // The generations: the privates in upload order, spread evenly, the last --pending left out.
    let fused = args.privates - args.pending;
    let per = fused / args.generations as usize;
    let extra = fused % args.generations as usize;
    let mut next = 0;
    let mut previous: Option<(u32, String)> = None;
    let mut generations = Vec::new();
    // The state reservoir every generation keeps (--states, 112 bytes each), as a fusion does.
    let obs = private(0).meta.obs;
    let scenes = lfrl_fusion::Sampling::Scenes;
    let states = if args.states == 0 {
        Vec::new()
    } else {
        lfrl_fusion::generate_samples(&obs, scenes, args.states, 5.0, 1).expect("the observations are drawn")
    };
    for generation in 1..=args.generations {
        let count = per + usize::from((generation as usize) <= extra);
        let mine: Vec<(String, usize)> = (next..next + count).map(|i| (privates[i].0.clone(), i)).collect();
        next += count;
        let model = shared(generation, &mine, previous.take(), &states);
        previous = Some((generation, model.tensor_sha256()));
        generations.push(model);
    }
    in_parallel(&store, &generations, args.threads, |store, model| {
        let generation = model.meta.provenance.generation().unwrap();
        store.put_generation(generation, &model.to_bytes().unwrap()).unwrap();
        let inputs = &model.meta.provenance.shared().unwrap().inputs;
        let privates = inputs.iter().filter(|i| i.role == InputRole::Private).map(|i| i.sha256.clone()).collect();
        let previous = inputs.iter().find_map(|i| i.generation);
        let record = LineageRecord::new(generation, &model.tensor_sha256(), previous, privates).unwrap();
        store.put_lineage(&record).unwrap();
    });
    // The index of the latest tenth generation and the hint, as the next evolution writes them
    // (a reading of the whole store, once); a store of a build before the journal has none.
    let written = if args.journal { Books::read(&store, true).unwrap().written } else { Vec::new() };
    println!(
        "{}: {} generations, {} privates ({} pending), {} indexes, {:.1} s; store requests: {}",
        store.url(),
        args.generations,
        args.privates,
        args.pending,
        written.len(),
        started.elapsed().as_secs_f64(),
        store.requests()
    );
}
