//! End-to-end tests of `lfrl transfer`, `lfrl lifelong` and `lfrl reproduce` with tiny budgets:
//! the files, columns and model lineage a user and their scripts rely on.

use std::path::Path;

use lfrl_rl::ModelFile;

use crate::util::{fails, ok};
#[cfg(unix)]
use crate::util::{interrupt, spawn, wait_until};

/// Header and rows of a CSV file.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut reader = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = reader.headers().unwrap().iter().map(str::to_string).collect();
    let rows = reader.records().map(|r| r.unwrap().iter().map(str::to_string).collect()).collect();
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

#[test]
fn transfer_in_both_modes_records_its_origin() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["train", "--env", "env1", "--steps", "1500", "--out", "prior.st", "-q", "--eval-episodes", "0"], d);
    ok(&["fuse", "prior.st", "--out", "shared-1G.st", "--samples", "500", "--json"], d);

    ok(
        &[
            "transfer",
            "--from",
            "shared-1G.st",
            "--mode",
            "params",
            "--env",
            "env2",
            "--steps",
            "1500",
            "--out",
            "p.st",
            "--run-dir",
            "rp",
            "-q",
            "--eval-episodes",
            "2",
        ],
        d,
    );
    let params = ModelFile::load(&d.join("p.st")).unwrap();
    assert!(params.extractor.is_none());
    assert_eq!(params.meta.provenance.private().and_then(|p| p.init.as_deref()), Some("shared-1G.st"));
    let config = std::fs::read_to_string(d.join("rp/config.toml")).unwrap();
    // --recipe lfrl (the default): exploration from 0.1 as the paper's, from halfway between the
    // model and a fresh network (shrink and perturb).
    let lfrl_transfer = lfrl_rl::TransferConfig { shrink_perturb: 0.5, ..lfrl_rl::TransferConfig::default() };
    assert_eq!(lfrl_lab::Recipe::Lfrl.transfer(), lfrl_transfer);
    assert!(config.contains("start_e = 0.1") && config.contains("shrink_perturb = 0.5"), "{config}");

    // --recipe paper: the paper's exploration from 0.1 and nothing else.
    let paper_run = ["--from", "shared-1G.st", "--env", "env2", "--steps", "1500", "-q", "--eval-episodes", "0"];
    ok(&[&["transfer", "--recipe", "paper", "--out", "pp.st", "--run-dir", "rpp"][..], &paper_run].concat(), d);
    let config = std::fs::read_to_string(d.join("rpp/config.toml")).unwrap();
    assert!(config.contains("start_e = 0.1") && config.contains("shrink_perturb = 0.0"), "{config}");
    // It is `train --init` with the paper's exploration, bit for bit.
    ok(
        &[
            &["train", "--init", "shared-1G.st", "--recipe", "paper", "--start-e", "0.1"][..],
            &["--exploration-fraction", "0.1", "--out", "pt.st", "--run-dir", "rpt"],
            &paper_run[2..],
        ]
        .concat(),
        d,
    );
    assert_eq!(std::fs::read(d.join("pp.st")).unwrap(), std::fs::read(d.join("pt.st")).unwrap());
    // The lfrl recipe's transfer is the paper's with 3-step targets and shrink and perturb: with
    // one-step targets and a `[dqn.transfer]` of its own (every setting off) it is the paper's,
    // bit for bit.
    std::fs::write(d.join("off.toml"), "[dqn.transfer]\n").unwrap();
    let one_step = ["transfer", "--out", "pl.st", "--run-dir", "rpl", "--n-step", "1", "--config", "off.toml"];
    ok(&[&one_step[..], &paper_run].concat(), d);
    assert_eq!(std::fs::read(d.join("pp.st")).unwrap(), std::fs::read(d.join("pl.st")).unwrap());
    ok(&[&["transfer", "--out", "p3.st", "--run-dir", "rp3"][..], &paper_run].concat(), d);
    assert_ne!(std::fs::read(d.join("pp.st")).unwrap(), std::fs::read(d.join("p3.st")).unwrap());
    let config = std::fs::read_to_string(d.join("rp3/config.toml")).unwrap();
    assert!(config.contains("n_step = 3"), "{config}");
    // A --config with [dqn.transfer] wins over the recipe's.
    std::fs::write(d.join("t.toml"), "[dqn.transfer]\nlr_warmup_steps = 7\n").unwrap();
    ok(
        &[
            &["train", "--init", "shared-1G.st", "--config", "t.toml", "--out", "ct.st", "--run-dir", "rct"][..],
            &paper_run[2..],
        ]
        .concat(),
        d,
    );
    let config = std::fs::read_to_string(d.join("rct/config.toml")).unwrap();
    assert!(config.contains("lr_warmup_steps = 7") && config.contains("start_e = 0.1"), "{config}");
    assert!(config.contains("shrink_perturb = 0.0"), "the file's table, not the recipe's: {config}");

    ok(
        &[
            "transfer",
            "--from",
            "shared-1G.st",
            "--mode",
            "features",
            "--env",
            "env2",
            "--steps",
            "1500",
            "--out",
            "f.st",
            "-q",
            "--eval-episodes",
            "2",
        ],
        d,
    );
    let features = ModelFile::load(&d.join("f.st")).unwrap();
    let shared = ModelFile::load(&d.join("shared-1G.st")).unwrap();
    assert_eq!(features.extractor.as_ref(), Some(&shared.params), "the extractor is the shared model, frozen");
    assert_eq!(features.params.n_inputs(), 33);
    // The feature-extractor model evaluates on its own and can continue training from --init.
    ok(&["eval", "f.st", "--env", "env2", "--episodes", "2"], d);
    ok(
        &["train", "--env", "env2", "--init", "f.st", "--steps", "500", "--out", "f2.st", "-q", "--eval-episodes", "0"],
        d,
    );
    assert_eq!(ModelFile::load(&d.join("f2.st")).unwrap().extractor, features.extractor);

    let err = fails(&["train", "--env", "env2", "--features", "f.st", "--steps", "100"], d);
    assert!(err.contains("has a feature extractor of its own"), "{err}");
    let err = fails(&["transfer", "--from", "missing.st", "--env", "env2"], d);
    assert!(err.contains("missing.st"), "{err}");

    // --hidden sizes the new network in features mode (clap once panicked on this flag).
    let args = ["transfer", "--from", "shared-1G.st", "--env", "env2", "--steps", "200", "-q", "--eval-episodes", "0"];
    ok(&[&args[..], &["--mode", "features", "--hidden", "32,16", "--out", "f3.st"]].concat(), d);
    assert_eq!(ModelFile::load(&d.join("f3.st")).unwrap().params.sizes(), [33, 32, 16, 5]);
    let err = fails(&[&args[..], &["--mode", "params", "--hidden", "32,16"]].concat(), d);
    assert!(err.contains("--init model has hidden layers [64, 64], training asks for [32, 16]"), "{err}");
    assert!(err.starts_with("error: --from shared-1G.st (--mode params trains with it as --init): "), "{err}");
    let err = fails(&[&args[..], &["--start-e", "1.5"]].concat(), d);
    assert_eq!(err.trim_end(), "error: --start-e must be in [0, 1], got 1.5");

    // An experiment of zero steps is a typo, refused by the parser (`train --steps 0` is allowed).
    let err = fails(&["lifelong", "--steps", "0", "--out", "z"], d);
    assert!(err.contains("invalid value '0' for '--steps <N>'"), "{err}");
    let err = fails(&["reproduce", "table1", "--test-steps", "0", "--out", "z"], d);
    assert!(err.contains("invalid value '0' for '--test-steps <N>'"), "{err}");
    assert!(!d.join("z").exists());

    // A bad --from is refused before the experiment's folder is made.
    let err = fails(&["reproduce", "transfer", "--from", "missing.st", "--out", "rt"], d);
    assert!(err.contains("missing.st"), "{err}");
    let err = fails(&["reproduce", "transfer", "--from", "f.st", "--out", "rt"], d);
    assert!(err.contains("f.st"), "a model with an extractor is not a plain shared model: {err}");
    assert!(!d.join("rt").exists(), "no folder for a refused --from");
}

#[test]
fn lifelong_writes_the_generations_and_the_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args =
        ["lifelong", "--envs", "env1,env2", "--seeds", "2", "--steps", "1200", "--samples", "400", "--robots", "2"];
    ok(&[&args[..], &["--out", "ll", "-q"]].concat(), d);
    let (header, rows) = read_csv(&d.join("ll/lifelong.csv"));
    assert_eq!(header[..5], ["arena", "approach", "seed", "steps_to_requirement", "mean_return"]);
    // generic: 2 envs x 2 seeds; lfrl: 2 envs x 2 seeds x 2 robots.
    let approach = column(&header, "approach");
    assert_eq!(rows.iter().filter(|r| r[approach] == "generic").count(), 4);
    assert_eq!(rows.iter().filter(|r| r[approach] == "lfrl").count(), 8);
    for row in &rows {
        assert!(row[4].parse::<f64>().is_ok(), "mean_return is a number: {row:?}");
    }
    let (curve_header, curves) = read_csv(&d.join("ll/curves.csv"));
    assert_eq!(curve_header, ["approach", "arena", "seed", "robot", "episode", "global_step", "episodic_return"]);
    assert!(!curves.is_empty());

    for seed in [1, 2] {
        let one = ModelFile::load(&d.join(format!("ll/models/shared-1G-s{seed}.st"))).unwrap();
        let two = ModelFile::load(&d.join(format!("ll/models/shared-2G-s{seed}.st"))).unwrap();
        assert_eq!(one.meta.provenance.generation(), Some(1));
        assert_eq!(two.meta.provenance.generation(), Some(2));
        // env2's robots started from 1G, downloaded from the seed's store; 2G was fused there
        // from both of their uploads and 1G.
        let private = |robot| ModelFile::load(&d.join(format!("ll/models/private-env2-s{seed}-r{robot}.st"))).unwrap();
        let init = private(1).meta.provenance.private().and_then(|p| p.init.clone());
        assert_eq!(init.as_deref(), Some("shared/000001.st"));
        let inputs = &two.meta.provenance.shared().expect("a shared model").inputs;
        let files: Vec<&str> = inputs.iter().map(|i| i.file.as_str()).collect();
        let (r0, r1) = (private(0).tensor_sha256(), private(1).tensor_sha256());
        for file in [format!("{r0}.st"), format!("{r1}.st"), "000001.st".to_string()] {
            assert!(files.contains(&file.as_str()), "{file} not in {files:?}");
        }
        let hashes: Vec<&str> = inputs.iter().map(|i| i.sha256.as_str()).collect();
        assert_eq!(hashes.len(), 3);
        assert!([r0, r1, one.tensor_sha256()].iter().all(|h| hashes.contains(&h.as_str())), "{hashes:?}");
    }
    assert!(std::fs::read_to_string(d.join("ll/lifelong.md")).unwrap().contains("| env2 | 1G |"));

    // The same command gives the same models (wall times aside).
    ok(&[&args[..], &["--out", "again", "-q"]].concat(), d);
    for name in ["shared-2G-s2.st", "private-env2-s1-r1.st"] {
        assert_eq!(
            std::fs::read(d.join("ll/models").join(name)).unwrap(),
            std::fs::read(d.join("again/models").join(name)).unwrap(),
            "{name}"
        );
    }

    let err = fails(&["lifelong", "--envs", "env1,nowhere", "--steps", "100"], d);
    assert!(err.contains("nowhere"), "{err}");
    // --fusion-config sets any fusion field; the fusion flags win over it.
    std::fs::write(d.join("fit.json"), r#"{"kl_weight": 2, "samples": 50000, "init": "teacher", "seed": 7}"#).unwrap();
    let fc = ["lifelong", "--envs", "env1", "--seeds", "1", "--steps", "300", "--samples", "200"];
    ok(&[&fc[..], &["--fusion-config", "fit.json", "--out", "fc", "-q"]].concat(), d);
    let one = ModelFile::load(&d.join("fc/models/shared-1G-s1.st")).unwrap();
    let config: serde_json::Value = serde_json::from_str(&one.meta.provenance.shared().unwrap().fusion_config).unwrap();
    assert_eq!((config["kl_weight"].as_f64(), config["samples"].as_u64()), (Some(2.0), Some(200)), "{config}");
    assert_eq!(config["init"], "teacher");
    assert_eq!(config["seed"], 8, "a fusion-config seed is added to the run's seed (1)");
    // Without a terminal the bar draws nothing; the stages and fusions are printed as lines.
    let out = crate::util::lfrl(
        &["lifelong", "--envs", "env1", "--seeds", "1", "--steps", "300", "--samples", "200", "--out", "pl"],
        d,
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("env1: training 1 run (1 generic, 0 lfrl)"), "{stderr}");
    assert!(stderr.contains("fused pl/models/shared-1G-s1.st (generation 1): R2 "), "{stderr}");
    std::fs::write(d.join("typo.json"), r#"{"kl_wieght": 3}"#).unwrap();
    let err = fails(&["lifelong", "--steps", "100", "--fusion-config", "typo.json"], d);
    assert!(err.contains("--fusion-config typo.json is not a fusion config") && err.contains("kl_wieght"), "{err}");
    let err = fails(&["lifelong", "--steps", "100", "--fusion-config", "none.json"], d);
    assert!(err.contains("cannot read --fusion-config none.json"), "{err}");
    let err = fails(&["lifelong", "--seeds", "0"], d);
    assert!(err.contains("--seeds"), "{err}");
    // Every run's TD targets: the recipe's (3 with lfrl, 1 with paper) unless --n-step says,
    // recorded in settings.json; the runs change with them.
    let short = ["lifelong", "--envs", "env1", "--seeds", "1", "--steps", "1500", "--samples", "200", "-q"];
    ok(&[&short[..], &["--out", "n3"]].concat(), d);
    ok(&[&short[..], &["--out", "n1", "--n-step", "1"]].concat(), d);
    ok(&[&short[..], &["--out", "np", "--recipe", "paper"]].concat(), d);
    let n_steps = |dir: &str| {
        let settings: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(dir).join("settings.json")).unwrap()).unwrap();
        (settings["dqn"]["n_step"].as_u64(), settings["dqn_transfer"]["n_step"].as_u64())
    };
    assert_eq!(n_steps("n3"), (Some(3), Some(3)), "the lfrl recipe's 3-step targets");
    assert_eq!(n_steps("n1"), (Some(1), Some(1)));
    assert_eq!(n_steps("np"), (Some(1), Some(1)), "the paper's one-step targets");
    let calibrated = |dir: &str| {
        let settings: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(dir).join("settings.json")).unwrap()).unwrap();
        settings["admission"]["calibrate"].as_bool()
    };
    assert_eq!(calibrated("n3"), Some(true), "the lfrl recipe weighs privates by their measured success too");
    assert_eq!(calibrated("np"), Some(false), "the paper's recipe by formula (1) alone");
    let model = |dir: &str| ModelFile::load(&d.join(dir).join("models/generic-env1-s1.st")).unwrap().params;
    assert_ne!(model("n1"), model("n3"), "3-step targets train another model");
    assert_eq!(model("n1"), model("np"), "from scratch the recipes differ only in the targets");
    let err = fails(&["lifelong", "--n-step", "0"], d);
    assert!(err.contains("--n-step"), "{err}");
}

/// `lfrl lifelong --store DIR` runs the loop through a store per seed, kept afterwards: every
/// generation is there and every private model was fused.
#[test]
fn lifelong_runs_through_a_store_per_seed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["lifelong", "--seeds", "2", "--steps", "300", "--samples", "200", "-q"];
    ok(&[&args[..], &["--store", "cloud", "--out", "a"]].concat(), d);
    for seed in [1, 2] {
        let store = lfrl_cloud::Store::open(&d.join(format!("cloud/seed-{seed}")).display().to_string()).unwrap();
        let state = lfrl_cloud::StoreState::read(&store).unwrap();
        assert_eq!(state.generations.iter().map(|g| g.generation).collect::<Vec<_>>(), [1, 2, 3, 4]);
        assert!(state.unreadable.is_empty() && state.refused.is_empty(), "{state:?}");
        // One robot per arena: four privates, generation k fused the one of env k.
        assert_eq!(state.privates.len(), 4);
        assert_eq!(state.pending().count(), 0, "every private is fused: {state:?}");
        for (k, generation) in state.generations.iter().enumerate() {
            let private = ModelFile::load(&d.join(format!("a/models/private-env{}-s{seed}-r0.st", k + 1))).unwrap();
            assert_eq!(generation.private_hashes().collect::<Vec<_>>(), [private.tensor_sha256()]);
            // The copy in the output folder is the published model.
            let copy = ModelFile::load(&d.join(format!("a/models/shared-{}G-s{seed}.st", k + 1))).unwrap();
            assert_eq!(copy.tensor_sha256(), generation.sha256);
        }
    }
    assert!(!d.join("a/store").exists(), "--store replaces the default store in the output folder");
    // A used store is refused: the loop starts from an empty one.
    let err = fails(&[&args[..], &["--store", "cloud", "--out", "b"]].concat(), d);
    assert!(err.contains("--store cloud: store cloud/seed-1 already holds 4 generations and 4 privates"), "{err}");
    assert!(!d.join("b").exists(), "refused before the output folder is made");

    // By default the stores are in the output folder; --force replaces them with the run's files.
    let short = ["lifelong", "--envs", "env1,env2", "--seeds", "1", "--steps", "300", "--samples", "200", "-q"];
    ok(&[&short[..], &["--out", "c"]].concat(), d);
    ok(&[&short[..], &["--out", "c", "--force"]].concat(), d);
    let store = lfrl_cloud::Store::open(&d.join("c/store/seed-1").display().to_string()).unwrap();
    assert_eq!(lfrl_cloud::StoreState::read(&store).unwrap().generations.len(), 2);
}

#[test]
fn reproduce_table1_and_transfer_write_their_tables() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = ok(
        &[
            "reproduce",
            "table1",
            "--envs",
            "env1,env2",
            "--tests",
            "test1",
            "--seeds",
            "1",
            "--steps",
            "1200",
            "--test-steps",
            "1200",
            "--samples",
            "400",
            "--out",
            "t1",
            "-q",
        ],
        d,
    );
    assert!(out.contains("# Table 1"), "{out}");
    let (header, rows) = read_csv(&d.join("t1/table1.csv"));
    assert_eq!(header[..7], ["model", "arena", "seed", "steps_to_requirement", "wall_s", "mean_score", "last5_score"]);
    let models: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(models, ["generic1", "generic2", "shared", "scratch"]);
    assert!(rows.iter().all(|r| r[1] == "test1" && r[2] == "1"));
    let md = std::fs::read_to_string(d.join("t1/table1.md")).unwrap();
    assert!(md.contains("| shared |") && md.contains("shared ranks"), "{md}");
    assert!(d.join("t1/lifelong.csv").is_file() && d.join("t1/models/shared-2G-s1.st").is_file());

    ok(&["train", "--env", "env1", "--steps", "1500", "--out", "prior.st", "-q", "--eval-episodes", "0"], d);
    ok(&["fuse", "prior.st", "--out", "shared.st", "--samples", "400"], d);
    ok(
        &[
            "reproduce",
            "transfer",
            "--env",
            "test1",
            "--from",
            "shared.st",
            "--seeds",
            "2",
            "--test-steps",
            "1200",
            "--out",
            "f8",
            "-q",
        ],
        d,
    );
    let (header, rows) = read_csv(&d.join("f8/transfer.csv"));
    assert_eq!(header[..4], ["approach", "arena", "seed", "steps_to_requirement"]);
    let approaches: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(approaches, ["scratch", "params", "features", "scratch", "params", "features"]);
    assert!(std::fs::read_to_string(d.join("f8/transfer.md")).unwrap().contains("| features |"));
    let (header, rows) = read_csv(&d.join("f8/curves-transfer.csv"));
    assert_eq!(header[..2], ["approach", "arena"]);
    assert!(rows.iter().all(|r| r[1] == "test1"), "only the transfer runs' curves");
}

/// Every file under `dir`, as paths relative to it.
fn files_under(dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    let mut folders = vec![dir.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                folders.push(path);
            } else {
                files.push(path.strip_prefix(dir).unwrap().display().to_string());
            }
        }
    }
    files.sort();
    files
}

/// A PNG file that decodes, and its size.
fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut pixels = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut pixels).unwrap();
    (info.width, info.height)
}

/// SIGINT (a real signal to a real process) once the lifelong loop's first round is stored: the
/// round in progress is dropped, the finished one is kept in the stores, the models and the
/// tables (labelled partial), the retention evaluation is skipped, the message names what was
/// kept, and the exit code is 130; nothing is half-written.
#[cfg(unix)]
#[test]
fn sigint_during_lifelong_keeps_the_finished_rounds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Rounds of 30,000 steps: the signal comes seconds before the second one could end.
    let args = ["lifelong", "--envs", "env1,env2,env3", "--seeds", "2", "--steps", "30000", "--samples", "400"];
    let (child, pid) = spawn(&[&args[..], &["--threads", "2", "--retention-episodes", "2", "--out", "ll"]].concat(), d);
    // The second seed's 1G is saved last in the first round.
    let last_of_round_one = d.join("ll/models/shared-1G-s2.st");
    wait_until(300, "no first round", || last_of_round_one.is_file());
    interrupt(&pid);
    let out = child.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains(
            "interrupted: kept 1 of 3 rounds of the lifelong loop (env1): generation 1G of 2 seeds in \
             ll/store/seed-<n> and ll/models; lifelong.csv, curves.csv, fusion.csv, lifelong.md and curves.png in ll \
             (partial: stopped by a signal after 1 of 3 rounds: "
        ),
        "{stderr}"
    );
    assert!(stderr.trim_end().ends_with("; no retention evaluation"), "{stderr}");

    // The stores hold 1G and the privates it fused, nothing of the round that was stopped.
    for seed in [1, 2] {
        let store = lfrl_cloud::Store::open(&d.join(format!("ll/store/seed-{seed}")).display().to_string()).unwrap();
        let state = lfrl_cloud::StoreState::read(&store).unwrap();
        assert_eq!(state.generations.iter().map(|g| g.generation).collect::<Vec<_>>(), [1]);
        assert_eq!((state.privates.len(), state.pending().count()), (1, 0), "{state:?}");
        let copy = ModelFile::load(&d.join(format!("ll/models/shared-1G-s{seed}.st"))).unwrap();
        assert_eq!(copy.tensor_sha256(), state.generations[0].sha256);
        assert!(store.evaluations().unwrap().is_empty(), "no retention evaluation");
    }
    let files = files_under(&d.join("ll"));
    assert!(!files.iter().any(|f| f.contains("env2") || f.contains("env3") || f.contains("2G")), "{files:?}");
    assert!(!files.iter().any(|f| f.contains(".tmp")), "{files:?}");
    assert!(!files.iter().any(|f| f.starts_with("retention") || f.starts_with("cautious")), "{files:?}");

    // The tables hold the first round's runs, whole; the Markdown says what is missing.
    let (header, rows) = read_csv(&d.join("ll/lifelong.csv"));
    let (arena, env_steps) = (column(&header, "arena"), column(&header, "env_steps"));
    assert_eq!(rows.len(), 4, "env1's generic and LFRL runs of 2 seeds: {rows:?}");
    assert!(rows.iter().all(|r| r[arena] == "env1" && r[env_steps] == "30000"), "{rows:?}");
    let (_, curves) = read_csv(&d.join("ll/curves.csv"));
    assert!(!curves.is_empty() && curves.iter().all(|r| r[1] == "env1"));
    let (header, fusions) = read_csv(&d.join("ll/fusion.csv"));
    let stopped_at = column(&header, "stopped_at_epoch");
    assert_eq!(fusions.len(), 2);
    assert!(fusions.iter().all(|r| r[stopped_at].is_empty()), "1G's fusions ran to their end: {fusions:?}");
    let md = std::fs::read_to_string(d.join("ll/lifelong.md")).unwrap();
    assert!(md.contains("**Partial: stopped by a signal after 1 of 3 rounds**: "), "{md}");
    assert!(md.contains("| env3 | 2G | not run | not run |"), "{md}");
    assert!(stdout.contains("**Partial: stopped by a signal after 1 of 3 rounds**"), "{stdout}");
    assert_eq!(png_size(&d.join("ll/curves.png")), (1240, 960), "three panels in rows of two");
}

/// SIGINT during `reproduce table1`'s test runs (one at a time): the runs that finished are in
/// the table, the one in progress and those not started are left out (cells "not run"), the
/// tables and pictures are labelled partial, the message names what was kept, the exit code is
/// 130. Then the same for `reproduce transfer`.
#[cfg(unix)]
#[test]
fn sigint_during_reproduce_keeps_the_finished_runs() {
    use std::io::{BufRead, Read};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Stop after `finished` is printed, then read the rest; the exit status, stdout and stderr.
    let stop_after = |args: &[&str], finished: &str| {
        let (mut child, pid) = spawn(args, d);
        let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
        let mut seen = String::new();
        loop {
            let mut line = String::new();
            assert!(stderr.read_line(&mut line).unwrap() > 0, "ended before {finished}: {seen}");
            seen.push_str(&line);
            if line.starts_with(finished) {
                break;
            }
        }
        interrupt(&pid);
        stderr.read_to_string(&mut seen).unwrap();
        let mut stdout = String::new();
        child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
        (child.wait().unwrap(), stdout, seen)
    };

    // 6 test runs of 30,000 steps on one thread: generic1, shared and scratch in test1, per seed.
    let (status, stdout, stderr) = stop_after(
        &[
            "reproduce",
            "table1",
            "--envs",
            "env1",
            "--tests",
            "test1",
            "--seeds",
            "2",
            "--steps",
            "2000",
            "--test-steps",
            "30000",
            "--samples",
            "400",
            "--threads",
            "1",
            "--out",
            "t1",
        ],
        "finished generic1 in test1 (seed 1, robot 0)",
    );
    assert_eq!(status.code(), Some(130), "{stderr}");
    let (header, rows) = read_csv(&d.join("t1/table1.csv"));
    let kept = rows.len();
    assert!((1..6).contains(&kept), "{rows:?}");
    assert_eq!(rows[0][..3], ["generic1", "test1", "1"]);
    let env_steps = column(&header, "env_steps");
    assert!(rows.iter().all(|r| r[env_steps] == "30000"), "only whole runs: {rows:?}");
    assert!(
        stderr.contains(&format!(
            "interrupted: kept 1 of 1 rounds of the lifelong loop (env1): generation 1G of 2 seeds in t1/store/seed-<n> \
             and t1/models; {kept} of 6 test runs; table1.csv, table1.md, table1.png, curves-tests.csv and the \
             lifelong loop's files in t1 (partial: stopped by a signal after {kept} of 6 test runs: "
        )),
        "{stderr}"
    );
    let md = std::fs::read_to_string(d.join("t1/table1.md")).unwrap();
    assert!(md.contains(&format!("**Partial: stopped by a signal after {kept} of 6 test runs**")), "{md}");
    // A model's first row (steps to the requirement): "not run", or one seed of two, or both.
    let cell = |model: &str| {
        let line = md.lines().find(|l| l.starts_with(&format!("| {model} |"))).unwrap();
        match rows.iter().filter(|r| r[0] == model).count() {
            0 => assert_eq!(line, format!("| {model} | not run |")),
            1 => assert!(line.ends_with(" (1 of 2 seeds) |"), "{line}"),
            _ => assert!(!line.contains("seeds"), "{line}"),
        }
    };
    for model in ["generic1", "shared", "scratch"] {
        cell(model);
    }
    assert!(stdout.contains("# Table 1") && stdout.contains("**Partial: "), "{stdout}");
    // The lifelong loop before the tests is whole.
    assert!(!std::fs::read_to_string(d.join("t1/lifelong.md")).unwrap().contains("Partial"));
    let (_, curves) = read_csv(&d.join("t1/curves-tests.csv"));
    let runs: std::collections::BTreeSet<(&str, &str)> =
        curves.iter().map(|r| (r[0].as_str(), r[2].as_str())).collect();
    let whole: std::collections::BTreeSet<(&str, &str)> = rows.iter().map(|r| (r[0].as_str(), r[2].as_str())).collect();
    assert_eq!(runs, whole, "the curves of the whole runs, none of a dropped one");
    assert_eq!(png_size(&d.join("t1/table1.png")), (1240, 640));
    assert!(!files_under(&d.join("t1")).iter().any(|f| f.contains(".tmp")));

    // Fig. 8 from the loop's 1G: scratch, params, features per seed.
    let (status, _, stderr) = stop_after(
        &[
            "reproduce",
            "transfer",
            "--env",
            "test1",
            "--from",
            "t1/models/shared-1G-s1.st",
            "--seeds",
            "2",
            "--test-steps",
            "30000",
            "--threads",
            "1",
            "--out",
            "f8",
        ],
        "finished scratch in test1 (seed 1, robot 0)",
    );
    assert_eq!(status.code(), Some(130), "{stderr}");
    let (_, rows) = read_csv(&d.join("f8/transfer.csv"));
    let kept = rows.len();
    assert!((1..6).contains(&kept) && rows[0][..3] == ["scratch", "test1", "1"], "{rows:?}");
    assert!(stderr.contains(&format!("interrupted: kept {kept} of 6 runs; transfer.csv, ")), "{stderr}");
    let md = std::fs::read_to_string(d.join("f8/transfer.md")).unwrap();
    assert!(md.contains(&format!("**Partial: stopped by a signal after {kept} of 6 runs**")), "{md}");
    for approach in ["scratch", "params", "features"] {
        let line = md.lines().find(|l| l.starts_with(&format!("| {approach}"))).unwrap();
        match rows.iter().filter(|r| r[0] == approach).count() {
            0 => assert!(line.starts_with(&format!("| {approach} | not run |")), "{line}"),
            1 => assert!(line.starts_with(&format!("| {approach} (1 of 2 seeds) |")), "{line}"),
            _ => assert!(line.starts_with(&format!("| {approach} | ")), "{line}"),
        }
    }
    png_size(&d.join("f8/transfer.png"));
}
