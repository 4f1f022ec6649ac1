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

#[test]
fn a_private_of_an_arena_the_cloud_cannot_build_is_refused_unless_given_or_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let corridor = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/corridor.toml");
    std::fs::copy(&corridor, d.join("corridor.toml")).unwrap();
    ok(&["train", "--env", "corridor.toml", "--steps", "300", "--eval-episodes", "0", "-q", "--out", "c.st"], d);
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
