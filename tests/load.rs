//! The fleet load test (`scripts/load-test.py`, issue 26 item 3) in a reduced form: robot
//! processes and two racing `lfrl cloud run` evolvers on one SeaweedFS store, then the store
//! checked object by object. The full form is 64 robots (docs/results.md).

use std::path::Path;
use std::process::Command;

use crate::util::lfrl_bin;

/// Eight robots, two evolvers: every robot uploads, every private is fused exactly once, in
/// contiguous generations whose lineage chains, nothing lost; then eight concurrent uploads and
/// the fusion of eight privates in one generation.
#[test]
fn eight_robots_and_two_racing_evolvers_lose_nothing_and_fuse_each_private_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("load");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/load-test.py");
    let output = Command::new("python3")
        .arg(&script)
        .envs([
            ("ROBOTS", "8"),
            ("STEPS", "600"),
            ("KEEP_STATES", "600"),
            ("EVOLVERS", "2"),
            ("SAMPLES", "2000"),
            ("EVERY", "200ms"),
            ("STAGGER", "0.3"),
            ("TIMEOUT", "600"),
        ])
        .env("OUT", &out)
        .env("LFRL", lfrl_bin())
        .output()
        .expect("run python3 scripts/load-test.py");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "load-test.py failed:\n{stdout}\n{stderr}");
    assert_eq!(stdout.lines().last(), Some("PASS"), "{stdout}");

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["pass"], true, "{report:#}");
    assert_eq!(report["failures"].as_array().map(Vec::len), Some(0), "{report:#}");
    assert_eq!(report["robots_ok"], 8, "{report:#}");
    assert_eq!(report["uploads"], 8, "{report:#}");
    for field in ["fused_twice", "never_fused", "lost", "strangers", "unknown_fused"] {
        assert_eq!(report[field], 0, "{field}: {report:#}");
    }
    assert_eq!(report["fused_once"], 8, "{report:#}");
    assert_eq!(report["contiguous"], true, "{report:#}");
    let generations = report["generations"].as_u64().unwrap();
    assert!((1..=8).contains(&generations), "{report:#}");
    // What the evolvers published adds up to the generations, and every fused private is
    // counted once across them.
    let evolvers = report["evolver_stats"].as_array().unwrap();
    assert_eq!(evolvers.len(), 2, "{report:#}");
    let published: u64 = evolvers.iter().map(|e| e["published"].as_u64().unwrap()).sum();
    assert_eq!(published, generations, "{report:#}");
    let per_generation = &report["privates_per_generation"];
    assert!(per_generation["min"].as_u64().unwrap() >= 1, "{report:#}");
    // The rates are reported as numbers (not asserted: they are wall-clock figures).
    assert!(report["uploads_per_s"].is_number() && report["generations_per_min"].is_number(), "{report:#}");
    assert_eq!(report["burst"]["count"], 8, "{report:#}");
    let fuse = &report["fuse"];
    assert_eq!(
        (fuse["privates"].as_u64(), fuse["states_each"].as_u64(), fuse["ok"].as_bool()),
        (Some(8), Some(600), Some(true))
    );
    assert!(fuse["peak_rss_mb"].as_f64().unwrap() > 0.0, "{report:#}");
    // Every generation was downloaded and checked by the script.
    for g in 1..=generations {
        let model = lfrl_rl::ModelFile::load(&out.join(format!("generations/{g:06}.st"))).unwrap();
        assert_eq!(model.meta.provenance.generation(), Some(g as u32), "{g}G");
    }
}
