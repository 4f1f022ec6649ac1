//! The fleet load test (`scripts/load-test.py`, issue 26 item 3) in a reduced form: robot
//! processes and two racing `lfrl cloud run` evolvers on one SeaweedFS store, then the store
//! checked object by object. The full form is 64 robots (docs/results.md).

use std::path::Path;
use std::process::Command;

use crate::util::lfrl_bin;

/// Run the script with `settings`; its report, after asserting it passed.
fn load_test(out: &Path, settings: &[(&str, &str)]) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/load-test.py");
    let output = Command::new("python3")
        .arg(&script)
        .envs(settings.iter().copied())
        .env("OUT", out)
        .env("LFRL", lfrl_bin())
        // Random and few-hundred-step models: admission by simulation would refuse them.
        .env("LFRL_ADMIT_EPISODES", "0")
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
    report
}

/// What holds of every passing run of `robots` robots: each uploaded, each private fused once,
/// nothing lost or unknown, contiguous generations, each downloaded and checked into
/// `out/generations`.
fn assert_whole(out: &Path, report: &serde_json::Value, robots: u64) -> u64 {
    assert_eq!(report["robots_ok"], robots, "{report:#}");
    assert_eq!(report["uploads"], robots, "{report:#}");
    for field in ["fused_twice", "never_fused", "lost", "strangers", "unknown_fused"] {
        assert_eq!(report[field], 0, "{field}: {report:#}");
    }
    assert_eq!(report["fused_once"], robots, "{report:#}");
    assert_eq!(report["contiguous"], true, "{report:#}");
    let generations = report["generations"].as_u64().unwrap();
    assert!((1..=robots).contains(&generations), "{report:#}");
    assert!(report["privates_per_generation"]["min"].as_u64().unwrap() >= 1, "{report:#}");
    let indexes: Vec<String> = (10..=generations).step_by(10).map(|g| format!("{g:06}.json")).collect();
    assert_eq!(report["indexes"], serde_json::json!(indexes), "{report:#}");
    for g in 1..=generations {
        let model = lfrl_rl::ModelFile::load(&out.join(format!("generations/{g:06}.st"))).unwrap();
        assert_eq!(model.meta.provenance.generation(), Some(g as u32), "{g}G");
    }
    generations
}

/// Eight robots, two evolvers: every robot uploads, every private is fused exactly once, in
/// contiguous generations whose lineage chains, nothing lost; then eight concurrent uploads and
/// the fusion of eight privates in one generation.
#[test]
fn eight_robots_and_two_racing_evolvers_lose_nothing_and_fuse_each_private_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("load");
    let settings = [
        ("ROBOTS", "8"),
        ("STEPS", "600"),
        ("KEEP_STATES", "600"),
        ("EVOLVERS", "2"),
        ("SAMPLES", "2000"),
        ("EVERY", "200ms"),
        ("STAGGER", "0.3"),
        ("PARALLEL", "4"),
        ("TIMEOUT", "600"),
    ];
    let report = load_test(&out, &settings);
    let generations = assert_whole(&out, &report, 8);
    // What the evolvers published adds up to the generations, and every fused private is
    // counted once across them.
    let evolvers = report["evolver_stats"].as_array().unwrap();
    assert_eq!(evolvers.len(), 2, "{report:#}");
    let published: u64 = evolvers.iter().map(|e| e["published"].as_u64().unwrap()).sum();
    let errors: u64 = evolvers.iter().map(|e| e["errors"].as_u64().unwrap()).sum();
    if errors == 0 {
        assert_eq!(published, generations, "{report:#}");
    } else {
        // A publish whose answer was lost may have landed: its evolver then logs no generation.
        assert!(published <= generations, "{report:#}");
    }
    // The rates are reported as numbers (not asserted: they are wall-clock figures).
    assert!(report["uploads_per_s"].is_number() && report["generations_per_min"].is_number(), "{report:#}");
    assert_eq!(report["burst"]["count"], 8, "{report:#}");
    let fuse = &report["fuse"];
    assert_eq!(
        (fuse["privates"].as_u64(), fuse["states_each"].as_u64(), fuse["ok"].as_bool()),
        (Some(8), Some(600), Some(true))
    );
    assert!(fuse["peak_rss_mb"].as_f64().unwrap() > 0.0, "{report:#}");
}

/// Sixteen robots while an evolver is killed (kill -9) about every second, at whatever it is
/// doing, and started again: the store still ends whole (each private fused once, every lineage
/// record and index written, nothing damaged).
#[test]
fn evolvers_killed_at_random_moments_leave_a_whole_store() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("load");
    let settings = [
        ("ROBOTS", "16"),
        ("STEPS", "600"),
        ("KEEP_STATES", "600"),
        ("SAMPLES", "1000"),
        ("EVERY", "200ms"),
        // The robots take at least 15 x 0.5 s, the first kill comes within 1.5 s.
        ("STAGGER", "0.5"),
        ("PARALLEL", "2"),
        ("KILL_EVERY", "1"),
        ("FUSE", "0"),
        ("TIMEOUT", "600"),
    ];
    let report = load_test(&out, &settings);
    assert_whole(&out, &report, 16);
    assert!(report["evolvers_killed"].as_u64().unwrap() >= 1, "{report:#}");
    assert!(report.get("fuse").is_none(), "{report:#}");
}
