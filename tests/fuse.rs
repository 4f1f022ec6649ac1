//! End-to-end tests of `lfrl fuse`, run as a user would.

use std::path::{Path, PathBuf};
use std::process::Output;

use lfrl_rl::ModelFile;

use crate::util::{fails, lfrl, ok_output};

/// A model file `n_inputs -> hidden -> 5` with random parameters.
fn write_model(dir: &Path, name: &str, n_inputs: usize, hidden: &[usize], seed: u64) -> PathBuf {
    let path = dir.join(name);
    ModelFile::builder()
        .n_inputs(n_inputs)
        .hidden(hidden)
        .arena(&format!("env{seed}"))
        .env_steps(100)
        .seed(seed)
        .build()
        .save(&path)
        .unwrap();
    path
}

fn json_of(out: &Output) -> serde_json::Value {
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}):\n{text}"))
}

#[test]
fn fuse_prints_json_and_writes_generation_1_then_2() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[64, 64], 1);
    write_model(d, "b.st", 28, &[32], 2);
    let out = ok_output(&["fuse", "a.st", "b.st", "--out", "s1.st", "--json", "--samples", "2000"], d);
    assert!(out.stderr.is_empty(), "no progress bar with --json: {}", String::from_utf8_lossy(&out.stderr));
    let v = json_of(&out);
    assert_eq!(v["generation"], 1);
    let inputs = v["inputs"].as_array().unwrap();
    assert_eq!(inputs.len(), 2);
    assert_eq!(inputs[0]["file"], "a.st");
    assert_eq!(inputs[1]["file"], "b.st");
    let weights: f64 = inputs.iter().map(|i| i["mean_weight"].as_f64().unwrap()).sum();
    assert!((weights - 1.0).abs() < 1e-9, "{v}");
    assert!(inputs.iter().all(|i| i["mean_entropy"].as_f64().is_some() && i.get("mean_confidence").is_none()));
    for key in ["r2", "mse", "action_agreement"] {
        assert!(v["fit"][key].as_f64().unwrap().is_finite(), "fit.{key}: {v}");
    }
    assert!(v["seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(v["samples"], 2000);

    let s1 = ModelFile::load(&d.join("s1.st")).unwrap();
    assert_eq!(s1.meta.provenance.kind(), Some("shared"));
    assert_eq!(s1.meta.provenance.generation(), Some(1));
    assert_eq!(s1.params.sizes(), [28, 64, 64, 5]);

    write_model(d, "c.st", 28, &[64, 64], 3);
    let out = ok_output(&["fuse", "c.st", "--shared", "s1.st", "--out", "s2.st", "--json", "--samples", "2000"], d);
    let v = json_of(&out);
    assert_eq!(v["generation"], 2);
    assert_eq!(v["inputs"][1]["file"], "s1.st");
    assert_eq!(v["inputs"][1]["role"], "shared");
    let s2 = ModelFile::load(&d.join("s2.st")).unwrap();
    assert_eq!(s2.meta.provenance.generation(), Some(2));
    let from = serde_json::to_value(&s2.meta.provenance.shared().unwrap().inputs).unwrap();
    assert_eq!(from[1]["file"], "s1.st");
    assert_eq!(from[1]["generation"], 1);
    // `inspect --json` shows the lineage parsed, and the fit that fuse reported.
    let info = json_of(&ok_output(&["inspect", "s2.st", "--json"], d));
    assert_eq!(info["fusion"]["generation"], 2);
    assert_eq!(info["fusion"]["fused_from"][1]["generation"], 1);
    assert_eq!(info["fusion"]["fit"]["r2"], v["fit"]["r2"]);
    assert_eq!(info["fusion"]["config"]["samples"], 2000);
    assert_eq!(json_of(&ok_output(&["inspect", "c.st", "--json"], d))["fusion"], serde_json::Value::Null);
}

#[test]
fn fuse_prints_a_summary_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    write_model(d, "b.st", 28, &[16], 2);
    let args = |out: &'static str, threads: &'static str| {
        vec!["fuse", "a.st", "b.st", "--out", out, "--samples", "1000", "--seed", "4", "--threads", threads, "-q"]
    };
    let out = ok_output(&args("x.st", "1"), d);
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in ["a.st", "b.st", "mean_entropy", "mean_weight", "R^2", "action agreement", "x.st (generation 1)"] {
        assert!(text.contains(needle), "{needle} missing from:\n{text}");
    }
    assert!(out.stderr.is_empty(), "--quiet hides the progress bar");
    ok_output(&args("y.st", "2"), d);
    assert_eq!(std::fs::read(d.join("x.st")).unwrap(), std::fs::read(d.join("y.st")).unwrap());
    // Other methods and samplers run too.
    for extra in [
        &["--method", "fedavg"][..],
        &["--method", "variance", "--sampling", "scenes"],
        &["--method", "std", "--normalize", "softmax", "--temperature", "0.5"],
        &["--method", "uniform", "--hidden", "8,8"],
    ] {
        let mut all = vec!["fuse", "a.st", "b.st", "--out", "z.st", "--samples", "500", "--json", "--force"];
        all.extend_from_slice(extra);
        let v = json_of(&ok_output(&all, d));
        assert_eq!(v["generation"], 1, "{extra:?}");
    }
}

#[test]
fn bad_inputs_give_one_error_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    write_model(d, "b.st", 28, &[32], 2);
    write_model(d, "short.st", 26, &[16], 3);
    std::fs::write(d.join("notes.st"), "these are notes\n").unwrap();
    let cases: [(&[&str], &str); 11] = [
        (&["missing.st", "--out", "o.st"], "missing.st"),
        (&["a.st", "notes.st", "--out", "o.st"], "notes.st: not a valid safetensors file: it is text"),
        (&["a.st", "short.st", "--out", "o.st"], "cannot fuse short.st with a.st: short.st has 26 inputs"),
        (&["a.st", "--shared", "short.st", "--out", "o.st"], "short.st has 26 inputs"),
        (
            &["a.st", "b.st", "--out", "o.st", "--method", "fedavg"],
            "fedavg averages parameters of identical networks only: b.st has layers [28, 32, 5], a.st has [28, 16, 5]",
        ),
        (&["a.st", "--out", "o.st", "--samples", "5"], "--samples must be at least 10, got 5"),
        // Regression: 2^64 - 1 panicked (capacity overflow), 1e9 aborted on a 112 GB allocation.
        (&["a.st", "--out", "o.st", "--samples", "18446744073709551615"], "--samples must be at most 10000000"),
        (&["a.st", "--out", "o.st", "--samples", "1000000000"], "would take 312.0 GB with one model"),
        (
            &["a.st", "--out", "o.st", "--samples", "10000000", "--batch-size", "10000000"],
            "--batch-size 9000000 with layer sizes [28, 16, 5] would take 4.6 GB for one training step",
        ),
        (&["a.st", "--out", "o.st", "--temperature", "2"], "--temperature needs --normalize softmax"),
        (&["a.st", "--out", "o.st", "--kl-weight=-1"], "--kl-weight must be finite and >= 0, got -1"),
    ];
    for (args, needle) in cases {
        let mut all = vec!["fuse"];
        all.extend_from_slice(args);
        let err = fails(&all, d);
        assert!(err.contains(needle), "lfrl {all:?}: {needle:?} missing from {err}");
        assert!(!d.join("o.st").exists(), "lfrl {all:?} left an output file");
    }
    let err = fails(&["fuse", "a.st", "--out", "a.st/x.st"], d);
    assert!(err.contains("--out"), "{err}");
    let err = fails(&["fuse", "--out", "o.st"], d);
    assert!(err.contains("MODEL.st"), "{err}");
    let leftovers: Vec<_> =
        std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(leftovers.iter().all(|n| !n.starts_with('.')), "temporary files left: {leftovers:?}");
}

#[test]
fn fit_options_are_used_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    write_model(d, "b.st", 28, &[32], 2);
    let args = [
        "fuse",
        "a.st",
        "b.st",
        "--out",
        "s.st",
        "--samples",
        "500",
        "--init",
        "teacher",
        "--kl-weight",
        "3",
        "--cosine",
        "--epochs",
        "20",
        "--patience",
        "0",
        "--batch-size",
        "32",
        "--normalize",
        "min-shift",
        "--json",
    ];
    let v = json_of(&ok_output(&args, d));
    assert_eq!(v["epochs"], 20, "no early stopping with --patience 0: {v}");
    assert_eq!(v["normalization"]["kind"], "min_shift");
    let heaviest = if v["inputs"][0]["mean_weight"].as_f64() > v["inputs"][1]["mean_weight"].as_f64() { 0 } else { 1 };
    // The new model has a's sizes (the first private's): it starts from a only if a weighs more.
    let want = if heaviest == 0 { "a.st" } else { "random" };
    assert_eq!(v["init"], want, "{v}");
    let model = ModelFile::load(&d.join("s.st")).unwrap();
    let config: serde_json::Value =
        serde_json::from_str(&model.meta.provenance.shared().unwrap().fusion_config).unwrap();
    assert_eq!(config["kl_weight"], 3.0);
    assert_eq!(config["lr_schedule"], "cosine");
    assert_eq!(config["init"], "teacher");
    assert_eq!(config["batch_size"], 32);
    // The defaults: a first generation (no shared input) from its teacher and the KL term with
    // --recipe lfrl; random parameters and the paper's MSE with --recipe paper.
    let v = json_of(&ok_output(&["fuse", "a.st", "--out", "p.st", "--samples", "500", "--json"], d));
    assert_eq!(v["init"], "a.st");
    let paper = ["fuse", "a.st", "--out", "pp.st", "--samples", "500", "--json", "--recipe", "paper"];
    assert_eq!(json_of(&ok_output(&paper, d))["init"], "random");
    let model = ModelFile::load(&d.join("p.st")).unwrap();
    let config: serde_json::Value =
        serde_json::from_str(&model.meta.provenance.shared().unwrap().fusion_config).unwrap();
    assert_eq!(config["kl_weight"], 30.0, "--recipe lfrl distils the policy too");
    let model = ModelFile::load(&d.join("pp.st")).unwrap();
    let config: serde_json::Value =
        serde_json::from_str(&model.meta.provenance.shared().unwrap().fusion_config).unwrap();
    assert_eq!(config["kl_weight"], 0.0, "--recipe paper: the paper's MSE alone");
    assert_eq!(config["normalization"]["kind"], "shift");
}

/// `--average-epochs`: the report, the text output and the recorded config say the mean was
/// kept; the recipe averages 14 and `--recipe paper` none.
#[test]
fn average_epochs_keeps_the_mean_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    write_model(d, "b.st", 28, &[16], 2);
    let base = ["fuse", "a.st", "b.st", "--samples", "500", "--epochs", "6", "--rollout-steps", "0"];
    let run = |out: &str, more: &[&str]| {
        let args: Vec<&str> = base.iter().copied().chain(["--out", out]).chain(more.iter().copied()).collect();
        ok_output(&args, d)
    };
    let v = json_of(&run("m.st", &["--average-epochs", "3", "--json"]));
    assert_eq!(
        (v["epochs"].as_u64(), v["best_epoch"].as_u64(), v["averaged_epochs"].as_u64()),
        (Some(6), Some(6), Some(3))
    );
    let text = String::from_utf8(run("t.st", &["--average-epochs", "3", "--force"]).stdout).unwrap();
    assert!(text.contains("6 epochs (the mean of the last 3 students,"), "{text}");
    let model = |name: &str| ModelFile::load(&d.join(name)).unwrap();
    let config: serde_json::Value =
        serde_json::from_str(&model("m.st").meta.provenance.shared().unwrap().fusion_config).unwrap();
    assert_eq!(config["average_epochs"], 3);
    // Off: the best epoch's student, other parameters, no field in the report.
    let v = json_of(&run("b0.st", &["--average-epochs", "0", "--json"]));
    assert!(v.get("averaged_epochs").is_none(), "{v}");
    assert_ne!(model("b0.st").params, model("m.st").params);
    // The recipe's 14 cover every epoch of a 6-epoch run; the paper's recipe averages none.
    assert_eq!(json_of(&run("r.st", &["--json"]))["averaged_epochs"], 6);
    assert!(json_of(&run("p.st", &["--json", "--recipe", "paper"])).get("averaged_epochs").is_none());
}

#[test]
fn out_must_not_be_an_input_and_odd_roles_are_warned_about() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    let before = std::fs::read(d.join("a.st")).unwrap();
    let err = fails(&["fuse", "a.st", "--out", "a.st", "--samples", "100"], d);
    assert!(err.contains("--out a.st is also an input (a.st); write to another file"), "{err}");
    let err = fails(&["fuse", "a.st", "--out", "./a.st", "--samples", "100"], d);
    assert!(err.contains("is also an input"), "the same file by another path: {err}");
    assert_eq!(std::fs::read(d.join("a.st")).unwrap(), before, "the input is untouched");
    std::fs::create_dir(d.join("folder.st")).unwrap();
    let err = fails(&["fuse", "a.st", "--out", "folder.st", "--samples", "100"], d);
    assert!(err.contains("--out folder.st is a folder"), "{err}");

    // Accepted, with a warning on stderr: an input twice, a shared model among the privates,
    // a --shared model that is not a fused one.
    let warned = |args: &[&str], needle: &str| {
        let out = lfrl(args, d);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        assert!(stderr.contains(needle), "{needle:?} missing from {stderr}");
    };
    warned(&["fuse", "a.st", "a.st", "--out", "s1.st", "--samples", "100", "-q"], "warning: a.st is given twice");
    warned(
        &["fuse", "s1.st", "a.st", "--shared", "s1.st", "--out", "s2.st", "--samples", "100", "-q"],
        "warning: s1.st is given twice",
    );
    warned(
        &["fuse", "s1.st", "--shared", "a.st", "--out", "s3.st", "--samples", "100", "-q"],
        "warning: --shared a.st is not a fused model (kind = unknown); the new model is generation 1",
    );
}

/// `lfrl fuse dir/*.st --out shared-3G.st` with the shared model kept beside the privates: its
/// lineage makes it the shared input; an `--out` named for another generation is warned about;
/// several shared models need `--shared`.
#[test]
fn a_shared_model_among_the_inputs_is_the_shared_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[32], 1);
    write_model(d, "b.st", 28, &[32], 2);
    ok_output(&["fuse", "a.st", "--out", "shared-1G.st", "--samples", "500", "-q"], d);
    // The shared model first or last among the inputs: the same second generation.
    for (order, out) in [(["shared-1G.st", "b.st"], "x-2G.st"), (["b.st", "shared-1G.st"], "y-2G.st")] {
        let output = ok_output(&["fuse", order[0], order[1], "--out", out, "--samples", "500", "-q", "--json"], d);
        assert!(output.stderr.is_empty(), "{}", String::from_utf8_lossy(&output.stderr));
        let v = json_of(&output);
        assert_eq!(v["generation"], 2, "{v}");
        assert_eq!(v["shared_from_lineage"], true);
        let roles: Vec<(&str, &str)> = v["inputs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| (i["file"].as_str().unwrap(), i["role"].as_str().unwrap()))
            .collect();
        assert!(roles.contains(&("shared-1G.st", "shared")) && roles.contains(&("b.st", "private")), "{roles:?}");
    }
    assert_eq!(std::fs::read(d.join("x-2G.st")).unwrap(), std::fs::read(d.join("y-2G.st")).unwrap());
    let model = lfrl_rl::ModelFile::load(&d.join("x-2G.st")).unwrap();
    assert_eq!(model.meta.provenance.generation(), Some(2));
    // The summary says where the shared input came from.
    let output = ok_output(&["fuse", "b.st", "shared-1G.st", "--out", "z.st", "--samples", "500", "-q"], d);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("shared input shared-1G.st (1G) found among the inputs by its lineage"), "{stdout}");
    // A name that says another generation: fused, with a warning.
    let output = lfrl(&["fuse", "b.st", "shared-1G.st", "--out", "shared-3G.st", "--samples", "500", "-q"], d);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning: --out shared-3G.st is named for generation 3, but this fusion makes generation 2 (the shared input shared-1G.st is 1G)"),
        "{stderr}"
    );
    let output = lfrl(&["fuse", "a.st", "b.st", "--out", "shared-2G.st", "--samples", "500", "-q"], d);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("named for generation 2, but this fusion makes generation 1 (there is no shared input"),
        "{stderr}"
    );
    // Two shared models: which one is current is the user's to say.
    let err = fails(&["fuse", "shared-1G.st", "x-2G.st", "b.st", "--out", "n.st", "--samples", "500", "-q"], d);
    assert!(
        err.contains(
            "2 shared models among the inputs: shared-1G.st (1G), x-2G.st (2G); pick the current one with --shared"
        ),
        "{err}"
    );
    let output = ok_output(
        &["fuse", "shared-1G.st", "b.st", "--shared", "x-2G.st", "--out", "n.st", "--samples", "500", "-q", "--json"],
        d,
    );
    assert_eq!(json_of(&output)["generation"], 3);
    // A shared model alone has nothing to be fused with.
    let err = fails(&["fuse", "shared-1G.st", "--out", "m.st", "--samples", "500"], d);
    assert!(
        err.contains("shared-1G.st is a shared model (1G) and the only input: give the private models to fuse onto it"),
        "{err}"
    );
    assert!(!d.join("m.st").exists(), "no output for a refused fusion");
}

/// `train --keep-states`, then `fuse --sampling visited`: a private file without states fuses
/// beside one with them; with none, a clear error. `inspect` shows the count.
#[test]
fn fuse_sampling_visited_labels_the_states_train_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let train = |env: &str, keep: &str| {
        let out = format!("{env}.st");
        ok_output(
            &["train", "--env", env, "--steps", "1500", "--keep-states", keep, "--eval-episodes", "0", "-q"]
                .into_iter()
                .chain(["--out", &out, "--run-dir", &format!("run-{env}")])
                .collect::<Vec<_>>(),
            d,
        );
    };
    train("env1", "400");
    train("env2", "0");
    let kept = ModelFile::load(&d.join("env1.st")).unwrap();
    assert_eq!(kept.n_states(), 400);
    assert!(ModelFile::load(&d.join("env2.st")).unwrap().states.is_empty(), "--keep-states 0 keeps none");
    // By default no robot data is kept: the file is the network alone.
    ok_output(
        &[
            "train",
            "--env",
            "env3",
            "--steps",
            "300",
            "--eval-episodes",
            "0",
            "-q",
            "--out",
            "env3.st",
            "--run-dir",
            "run-env3",
        ],
        d,
    );
    assert!(ModelFile::load(&d.join("env3.st")).unwrap().states.is_empty(), "no states unless asked");
    let text = crate::util::ok(&["inspect", "env1.st"], d);
    assert!(text.contains("states        400 observations [400, 28]"), "{text}");
    let v: serde_json::Value = serde_json::from_str(&crate::util::ok(&["inspect", "env1.st", "--json"], d)).unwrap();
    assert_eq!(v["states"], 400);

    let err = fails(&["fuse", "env2.st", "--sampling", "visited", "--out", "s.st"], d);
    assert!(err.contains("none of env2.st has any") && err.contains("--keep-states"), "{err}");
    assert!(!d.join("s.st").exists());
    let out = ok_output(
        &["fuse", "env1.st", "env2.st", "--sampling", "visited", "--max-states", "300", "--out", "s.st", "--json"],
        d,
    );
    let v = json_of(&out);
    assert_eq!(
        (v["samples"].as_u64(), v["visited_samples"].as_u64(), v["states_kept"].as_u64()),
        (Some(400), Some(400), Some(300))
    );
    assert_eq!((v["inputs"][0]["states"].as_u64(), v["inputs"][1]["states"].as_u64()), (Some(400), Some(0)));
    // Fewer states than the samples asked: the fusion says why it labelled fewer.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("note: 400 samples, not the 50000 asked: the inputs carry 400 states"), "{stderr}");
    let out = ok_output(&["fuse", "env1.st", "--sampling", "mixed", "--samples", "1000", "--out", "m.st"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("note: 800 samples, not the 1000 asked: the inputs carry 400 states"), "{stderr}");
    assert!(stderr.contains("and 400 generated samples, keeping the visited share"), "{stderr}");
    let out = ok_output(&["fuse", "env1.st", "--sampling", "mixed", "--samples", "600", "--out", "m2.st"], d);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("note:"), "enough states: no note");
    assert_eq!(ModelFile::load(&d.join("s.st")).unwrap().n_states(), 300);
    let err = fails(&["fuse", "env1.st", "--recipe", "paper", "--visited-fraction", "0.3", "--out", "t.st"], d);
    assert!(err.contains("--visited-fraction needs --sampling mixed"), "{err}");
    let err = fails(&["fuse", "env1.st", "--sampling", "mixed", "--visited-fraction", "2", "--out", "t.st"], d);
    assert!(err.contains("--visited-fraction") && err.contains("must be in (0, 1], got 2"), "{err}");
}

/// Regression: the rules between fusion settings ("visited_fraction needs mixed sampling") were
/// checks of the flags alone, so a `--fusion-config` file that broke them was accepted silently.
/// (`--recipe paper`: uniform sampling; `lfrl`'s `auto` takes a visited fraction.)
#[test]
fn a_fusion_config_file_obeys_the_rules_the_flags_do() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    std::fs::write(d.join("fraction.json"), r#"{"visited_fraction": 0.3}"#).unwrap();
    std::fs::write(d.join("states.json"), r#"{"max_states": 10, "sampling": "scenes"}"#).unwrap();
    let err = fails(&["fuse", "a.st", "--recipe", "paper", "--fusion-config", "fraction.json", "--out", "o.st"], d);
    let want = "--fusion-config fraction.json: invalid fusion config: visited_fraction needs `sampling` mixed or auto, got uniform";
    assert!(err.contains(want), "{err}");
    let err = fails(&["cloud", "evolve", "--store", "memory://", "--fusion-config", "states.json"], d);
    assert!(err.contains("max_states needs `sampling` visited, mixed or auto, got scenes"), "{err}");
    let err = fails(
        &["lifelong", "--steps", "100", "--recipe", "paper", "--fusion-config", "fraction.json", "--out", "l"],
        d,
    );
    assert!(err.contains(want), "{err}");
    // The flag that breaks a rule is named, whether the other field came from the file or not.
    let err = fails(&["fuse", "a.st", "--fusion-config", "states.json", "--max-states", "5", "--out", "o.st"], d);
    assert!(err.contains("--max-states needs --sampling visited, mixed or auto, got scenes"), "{err}");
    assert!(!d.join("o.st").exists() && !d.join("l").exists());
}

/// `--max-share` caps every input's weight and is recorded; `--method median` labels by the
/// median; each is refused out of its domain, naming the flag.
#[test]
fn max_share_and_median_fuse_and_bad_values_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_model(d, "a.st", 28, &[16], 1);
    write_model(d, "b.st", 28, &[16], 2);
    write_model(d, "c.st", 28, &[16], 3);
    let base = ["fuse", "a.st", "b.st", "c.st", "--samples", "500", "--epochs", "2", "--json", "--force"];
    let run = |extra: &[&str]| {
        let mut all = base.to_vec();
        all.extend_from_slice(extra);
        json_of(&ok_output(&all, d))
    };
    let v = run(&["--out", "capped.st", "--max-share", "0.4"]);
    let inputs = v["inputs"].as_array().unwrap();
    assert!(inputs.iter().all(|i| i["mean_weight"].as_f64().unwrap() <= 0.4 + 1e-9 && i["trust"] == 1.0), "{v}");
    let recorded = ModelFile::load(&d.join("capped.st")).unwrap().meta.provenance.entries()["fusion_config"].clone();
    assert!(recorded.contains(r#""max_share":0.4"#), "{recorded}");
    let plain = run(&["--out", "plain.st"]);
    let recorded = ModelFile::load(&d.join("plain.st")).unwrap().meta.provenance.entries()["fusion_config"].clone();
    assert!(!recorded.contains("max_share"), "{recorded}");
    assert_eq!(plain["method"], "entropy");
    let v = run(&["--out", "median.st", "--method", "median"]);
    assert_eq!(v["method"], "median");
    let inputs = v["inputs"].as_array().unwrap();
    assert!(inputs.iter().all(|i| (i["mean_weight"].as_f64().unwrap() - 1.0 / 3.0).abs() < 1e-9), "{v}");
    for (extra, want) in [
        (&["--max-share", "0"][..], "--max-share must be in (0, 1], got 0"),
        (&["--max-share", "1.5"], "--max-share must be in (0, 1], got 1.5"),
        (
            &["--max-share", "0.5", "--method", "median"],
            "--max-share needs --method entropy, uniform, variance or std_dev, got median",
        ),
    ] {
        let mut all = vec!["fuse", "a.st", "b.st", "--out", "bad.st"];
        all.extend_from_slice(extra);
        let err = fails(&all, d);
        assert!(err.contains(want), "{extra:?}: {err}");
    }
    assert!(!d.join("bad.st").exists());
}
