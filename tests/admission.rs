//! Admission by simulation: the evolver drives each pending private in its own arena before it
//! fuses it, and refuses one that fails the bar.

use std::path::Path;

use serde_json::Value;

use crate::util::{fails, ok};

/// `model` with its output layer replaced: `constant` sets every weight to 0 and the biases to
/// (10, 0, 0, 0, 0) (a confident liar); otherwise the layer is negated.
fn attacked(d: &Path, from: &str, to: &str, constant: bool) {
    let mut model = lfrl_rl::ModelFile::load(&d.join(from)).unwrap();
    let last = model.params.n_layers() - 1;
    if constant {
        model.params.weights_mut(last).fill(0.0);
        let biases = model.params.biases_mut(last);
        biases.fill(0.0);
        biases[0] = 10.0;
    } else {
        model.params.weights_mut(last).iter_mut().for_each(|w| *w = -*w);
        model.params.biases_mut(last).iter_mut().for_each(|b| *b = -*b);
    }
    model.save(&d.join(to)).unwrap();
}

fn json(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn sha(d: &Path, file: &str) -> String {
    lfrl_rl::ModelFile::load(&d.join(file)).unwrap().tensor_sha256()
}

#[test]
fn liars_are_refused_by_simulation_with_their_figures_and_honest_privates_fused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 3000 steps of env1 reach every goal greedily (seed 1).
    ok(&["train", "--env", "env1", "--steps", "3000", "--seed", "1", "--eval-episodes", "0", "-q", "--out", "h.st"], d);
    attacked(d, "h.st", "constant.st", true);
    attacked(d, "h.st", "negated.st", false);
    ok(&["upload", "h.st", "constant.st", "negated.st", "--store", "store"], d);
    let evolution =
        json(&ok(&["cloud", "evolve", "--store", "store", "--samples", "2000", "--admit-episodes", "20", "--json"], d));
    assert_eq!(evolution["published"]["fused"], serde_json::json!([sha(d, "h.st")]), "{evolution}");
    let refused = evolution["refused"].as_array().unwrap();
    assert_eq!(refused.len(), 2, "{evolution}");
    let reason = |file: &str| {
        let sha = sha(d, file);
        refused.iter().find(|r| r["sha256"] == sha.as_str()).unwrap()["reason"].as_str().unwrap().to_string()
    };
    let constant = reason("constant.st");
    assert!(constant.starts_with("admission: driven in env1 for 20 episodes, it reached the goal in 0%"), "{constant}");
    let negated = reason("negated.st");
    assert!(negated.contains("reached the goal in 0%") && negated.contains("collided in"), "{negated}");
    let admission = evolution["admission"].as_array().unwrap();
    assert_eq!(admission.len(), 3);
    let honest = admission.iter().find(|r| r["admitted"] == true).unwrap();
    assert!(honest["success_rate"].as_f64().unwrap() >= 0.5 && honest["arena"] == "env1", "{honest}");
    assert!(evolution["admission_seconds"].as_f64().unwrap() > 0.0);
    // The refusals are recorded with their figures.
    let status = ok(&["cloud", "status", "--store", "store"], d);
    assert!(status.contains("it reached the goal in 0%"), "{status}");

    // Without admission the paper's cloud fuses the liar.
    ok(&["upload", "h.st", "constant.st", "--store", "open"], d);
    let open =
        json(&ok(&["cloud", "evolve", "--store", "open", "--samples", "2000", "--admit-episodes", "0", "--json"], d));
    assert_eq!(open["published"]["fused"].as_array().unwrap().len(), 2, "{open}");
    assert_eq!(open["admission"], serde_json::json!([]));
}

/// `corridor.toml` (examples/, an arena the cloud cannot build by name) into `d`, and `c.st`, a
/// private trained there for 300 steps (too few to learn it).
fn corridor_private(d: &Path) {
    let corridor = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/corridor.toml");
    std::fs::copy(&corridor, d.join("corridor.toml")).unwrap();
    ok(&["train", "--env", "corridor.toml", "--steps", "300", "--eval-episodes", "0", "-q", "--out", "c.st"], d);
}

#[test]
fn a_private_of_an_arena_the_cloud_cannot_build_is_refused_unless_given_or_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    corridor_private(d);
    let evolve = |store: &str, more: &[&str]| {
        ok(&["upload", "c.st", "--store", store], d);
        let args =
            [&["cloud", "evolve", "--store", store, "--samples", "1000", "--admit-episodes", "20", "--json"][..], more]
                .concat();
        json(&ok(&args, d))
    };
    let refused = evolve("a", &[]);
    let reason = refused["refused"][0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("its arena `corridor` is not one the cloud can build") && reason.contains("--trust"),
        "{reason}"
    );
    assert!(refused["published"].is_null());
    // Given as a file, it is driven there (300 steps do not learn the corridor).
    let driven =
        evolve("b", &["--admit-arena", "corridor.toml", "--admit-min-success", "0", "--admit-max-collision", "1"]);
    assert_eq!(driven["admission"][0]["tested"], true, "{driven}");
    assert_eq!(driven["admission"][0]["arena"], "corridor");
    // Trusted, it is fused untested.
    let trusted = evolve("c", &["--trust"]);
    assert_eq!(trusted["published"]["fused"].as_array().unwrap().len(), 1, "{trusted}");
    assert_eq!(trusted["admission"][0]["tested"], false);
    let err = fails(&["cloud", "evolve", "--store", "c", "--admit-min-success", "1.5"], d);
    assert!(err.contains("must be between 0 and 1"), "{err}");
}

/// `from` saved as `to` with one output bias moved by `nudge`: another private (privates are
/// named by their tensors' hash) that drives as `from` does.
fn copy_as(d: &Path, from: &str, to: &str, nudge: f32) {
    let mut model = lfrl_rl::ModelFile::load(&d.join(from)).unwrap();
    let last = model.params.n_layers() - 1;
    model.params.biases_mut(last)[0] += nudge;
    model.save(&d.join(to)).unwrap();
}

#[test]
fn the_publish_check_refuses_the_private_that_makes_a_generation_fall_and_publishes_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&["train", "--env", "env1", "--steps", "3000", "--seed", "1", "--eval-episodes", "0", "-q", "--out", "h.st"], d);
    let evolve = |extra: &[&str]| {
        let mut args = vec!["cloud", "evolve", "--store", "store", "--samples", "2000", "--admit-episodes", "20"];
        // Admission's bars lowered to nothing and its figures not weighed: the publish check
        // alone stands against the liar.
        args.extend(["--admit-min-success", "0", "--admit-max-collision", "1", "--admit-tolerance", "1"]);
        args.extend(["--no-calibration", "--json"]);
        args.extend(extra);
        json(&ok(&args, d))
    };
    ok(&["upload", "h.st", "--store", "store"], d);
    let first = evolve(&[]);
    assert_eq!(first["published"]["generation"], 1, "{first}");
    assert_eq!(first["gate"]["arenas"], serde_json::json!([]), "nothing to compare 1G with: {first}");
    let stored: Value = json(&std::fs::read_to_string(d.join("store/evals/000001.json")).unwrap());
    assert_eq!(stored["publish_check"], true);
    assert_eq!(stored["results"][0]["env"], "env1");
    let one = stored["results"][0]["success_rate"].as_f64().unwrap();
    assert!(one >= 0.75, "1G reaches goals in env1: {stored}");

    // An honest private (the same network but for a bias, another name) and a confident liar.
    copy_as(d, "h.st", "h2.st", 1e-3);
    attacked(d, "h.st", "constant.st", true);
    ok(&["upload", "h2.st", "constant.st", "--store", "store"], d);
    let second = evolve(&[]);
    assert_eq!(second["published"]["fused"], serde_json::json!([sha(d, "h2.st")]), "{second}");
    let gate = &second["gate"];
    assert_eq!(gate["arenas"], serde_json::json!(["env1"]), "{gate}");
    assert_eq!(gate["previous_stored"], true, "1G's figures are read from its stored evaluation: {gate}");
    assert_eq!(gate["fusions"], 2, "each private left out once: {gate}");
    let refused = gate["refused"].as_array().unwrap();
    assert_eq!(refused.len(), 1, "{gate}");
    assert_eq!(refused[0]["sha256"], sha(d, "constant.st").as_str());
    let reason = refused[0]["reason"].as_str().unwrap();
    assert!(
        reason.starts_with(
            "publish check: the fusion onto 1G fell more than 25 points under the bar (20 episodes): in env1"
        ) && reason.contains("without this private"),
        "{reason}"
    );
    assert!(gate["candidate"][0]["success_rate"].as_f64().unwrap() >= one - 0.25, "{gate}");
    assert!(second["gate_seconds"].as_f64().unwrap() > 0.0);
    let status = ok(&["cloud", "status", "--store", "store"], d);
    assert!(status.contains("publish check: the fusion onto 1G"), "{status}");

    // Without the check, the liar is fused and the generation falls.
    attacked(d, "h2.st", "negated.st", false);
    ok(&["upload", "negated.st", "--store", "store"], d);
    let open = evolve(&["--gate-episodes", "0"]);
    assert_eq!(open["gate"], Value::Null, "{open}");
    assert_eq!(open["published"]["generation"], 3, "{open}");

    // A first generation is held to its privates' own figures.
    let mut args = vec!["cloud", "evolve", "--store", "first", "--samples", "2000", "--admit-episodes", "20"];
    args.extend(["--admit-min-success", "0", "--admit-max-collision", "1", "--admit-tolerance", "1"]);
    args.extend(["--no-calibration", "--json"]);
    ok(&["upload", "h.st", "constant.st", "--store", "first"], d);
    let first = json(&ok(&args, d));
    assert_eq!(first["published"]["fused"], serde_json::json!([sha(d, "h.st")]), "{first}");
    assert_eq!(first["gate"]["privates"][0]["arena"], "env1", "{first}");
    let reason = first["refused"][0]["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("publish check: the first generation's fusion fell more than 25 points under the bar")
            && reason.contains("where the best private trained there reaches"),
        "{reason}"
    );

    // Calibrated by what it did (the default), the liar weighs nothing: admitted, fused, harmless.
    let mut args = vec!["cloud", "evolve", "--store", "calibrated", "--samples", "2000", "--admit-episodes", "20"];
    args.extend(["--admit-min-success", "0", "--admit-max-collision", "1", "--admit-tolerance", "1", "--json"]);
    ok(&["upload", "h.st", "constant.st", "--store", "calibrated"], d);
    let calibrated = json(&ok(&args, d));
    let inputs = calibrated["published"]["inputs"].as_array().unwrap();
    let trust = |file: &str| {
        let sha = sha(d, file);
        inputs.iter().find(|i| i["sha256"] == sha.as_str()).unwrap()["trust"].as_f64().unwrap()
    };
    assert_eq!(trust("constant.st"), 0.0, "it reached no goal in admission: {calibrated}");
    let measured = calibrated["admission"].as_array().unwrap().iter().find(|r| r["success_rate"] != 0.0).unwrap();
    assert_eq!(trust("h.st"), measured["success_rate"].as_f64().unwrap(), "its trust is its admission success rate");
    assert_eq!(calibrated["refused"], serde_json::json!([]), "{calibrated}");
    assert!(calibrated["gate"]["candidate"][0]["success_rate"].as_f64().unwrap() >= one - 0.25, "{calibrated}");

    // Another evaluation of a generation replaces the check's record.
    copy_as(d, "h.st", "h3.st", 2e-3);
    ok(&["upload", "h3.st", "--store", "store"], d);
    let evaluated = evolve(&["--eval", "env1", "--eval-episodes", "5"]);
    assert_eq!(evaluated["published"]["generation"], 4, "{evaluated}");
    let stored: Value = json(&std::fs::read_to_string(d.join("store/evals/000004.json")).unwrap());
    assert_eq!(stored["results"][0]["episodes"], 5, "{stored}");
    assert_eq!(stored.get("publish_check"), None, "{stored}");
}

#[test]
fn a_refused_private_readmitted_is_fused_by_the_next_evolution_with_its_arena_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    corridor_private(d);
    let c = sha(d, "c.st");
    let evolve = |store: &str, more: &[&str]| {
        let args =
            [&["cloud", "evolve", "--store", store, "--samples", "1000", "--admit-episodes", "20", "--json"][..], more]
                .concat();
        json(&ok(&args, d))
    };
    // Driven in the corridor (300 steps do not learn it), it is admitted with the bars lowered.
    let with_file = [
        "--admit-arena",
        "corridor.toml",
        "--admit-min-success",
        "0",
        "--admit-max-collision",
        "1",
        "--no-calibration",
    ];
    ok(&["upload", "c.st", "--store", "store"], d);
    let refused = evolve("store", &[]);
    assert_eq!(refused["refused"][0]["sha256"], c.as_str(), "{refused}");
    let reason = refused["refused"][0]["reason"].as_str().unwrap().to_string();
    assert!(reason.contains("not one the cloud can build") && reason.contains("lfrl cloud readmit"), "{reason}");
    // Refused for good: the arena file comes too late.
    let late = evolve("store", &with_file);
    assert!(late["published"].is_null() && late["pending"] == 0, "{late}");
    let status = ok(&["cloud", "status", "--store", "store"], d);
    assert!(status.contains("lift a refusal with `lfrl cloud readmit --store URL SHA256`"), "{status}");

    // Errors, before anything is lifted.
    let err = fails(&["cloud", "readmit", "--store", "store", "xyz"], d);
    assert!(err.contains("invalid sha256 \"xyz\": expected 64 hex digits"), "{err}");
    let zeros = "0".repeat(64);
    let err = fails(&["cloud", "readmit", "--store", "store", &c, &zeros], d);
    assert!(err.contains(&format!("cannot readmit: private {zeros} is not refused")), "{err}");
    let err = fails(&["cloud", "readmit", "--store", "nowhere", &c], d);
    assert!(err.contains("no store at nowhere"), "{err}");
    assert!(!d.join("nowhere").exists(), "readmit makes no store");

    // Readmitted by a prefix, it is pending again and the next evolution fuses it.
    let lifted = json(&ok(&["cloud", "readmit", "--store", "store", &c[..12], "--json"], d));
    assert_eq!(lifted, serde_json::json!([{ "sha256": c, "reason": reason }]));
    assert!(!d.join(format!("store/refused/{c}.json")).exists());
    let err = fails(&["cloud", "readmit", "--store", "store", &c], d);
    assert!(err.contains("is not refused: it is pending"), "{err}");
    let fused = evolve("store", &with_file);
    assert_eq!(fused["published"]["fused"], serde_json::json!([c]), "{fused}");
    assert_eq!(fused["admission"][0]["tested"], true, "{fused}");
    let status = json(&ok(&["cloud", "status", "--store", "store", "--json"], d));
    assert_eq!(status["fused"][0]["sha256"], c.as_str(), "{status}");
    assert_eq!(status["fused"][0]["fused_in"], 1, "{status}");
    assert_eq!((status["pending"].as_array().unwrap().len(), status["refused"].as_array().unwrap().len()), (0, 0));

    // A fused private is not readmitted, even with a refusal of its own (written by hand).
    let err = fails(&["cloud", "readmit", "--store", "store", &c], d);
    assert!(err.contains("is not refused: it was fused by 1G"), "{err}");
    let store = lfrl_cloud::Store::open(d.join("store").to_str().unwrap()).unwrap();
    store.put_refused(&c, "by hand").unwrap();
    let err = fails(&["cloud", "readmit", "--store", "store", &c], d);
    assert!(err.contains("was fused by 1G: lifting its refusal would not make it pending"), "{err}");

    // --all, as text: every refusal of a private not fused.
    ok(&["upload", "c.st", "--store", "other"], d);
    evolve("other", &[]);
    let all = ok(&["cloud", "readmit", "--store", "other", "--all"], d);
    assert!(all.starts_with(&format!("readmitted {} (was refused: {reason})\n", &c[..8])), "{all}");
    assert!(all.contains("store other: 1 readmitted, pending again"), "{all}");
    let all = ok(&["cloud", "readmit", "--store", "store", "--all"], d);
    assert!(all.contains(&format!("kept the refusal of {}: it was fused by 1G", &c[..8])), "{all}");
    assert!(all.contains("no refusal lifted"), "{all}");
}
