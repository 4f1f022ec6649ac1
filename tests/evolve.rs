//! End-to-end tests of `lfrl cloud evolve | run | status` on folder stores, run as a user would.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfrl_cloud::{Area, Key, Store, StoreState};
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};

use crate::util::{fails, lfrl_bin, ok};

/// A private model `28 -> 16 -> 5` with random parameters.
fn private(seed: u64) -> ModelFile {
    ModelFile::builder()
        .hidden(&[16])
        .arena(&format!("env{}", seed % 4 + 1))
        .env_steps(100)
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .build()
}

/// A folder store `dir/store` holding privates of these seeds.
fn store_with(dir: &Path, seeds: &[u64]) -> (String, Store) {
    let url = dir.join("store").display().to_string();
    let store = Store::open_or_create(&url).unwrap();
    for &seed in seeds {
        store.upload_private_model(&private(seed)).unwrap();
    }
    (url, store)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not one JSON object ({e}):\n{text}"))
}

#[test]
fn evolve_publishes_the_next_generation_and_status_shows_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (url, store) = store_with(d, &[1, 2]);
    let before = json(&ok(&["cloud", "status", "--store", &url, "--json"], d));
    assert_eq!(before["latest"], serde_json::Value::Null);
    assert_eq!(before["pending"].as_array().unwrap().len(), 2);

    let waiting =
        json(&ok(&["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--min-privates", "3", "--json"], d));
    assert_eq!(waiting["published"], serde_json::Value::Null, "2 pending, 3 asked for");
    assert_eq!(waiting["pending"], 2);

    let first =
        json(&ok(&["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "2000", "--json"], d));
    assert_eq!(first["published"]["generation"], 1);
    assert_eq!(first["published"]["key"], "shared/000001.st");
    assert_eq!(first["published"]["fused"].as_array().unwrap().len(), 2);
    store.upload_private_model(&private(3)).unwrap();
    let text = ok(&["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "2000"], d);
    assert!(text.starts_with("published 2G (shared/000002.st): fused 1 of 1 pending onto 1G"), "{text}");

    let status = json(&ok(&["cloud", "status", "--store", &url, "--json"], d));
    assert_eq!(status["latest"], 2);
    assert_eq!(status["pending"].as_array().unwrap().len(), 0);
    assert_eq!(status["fused"].as_array().unwrap().len(), 3);
    let inputs = status["generations"][1]["inputs"].as_array().unwrap();
    assert_eq!(inputs[1]["role"], "shared");
    assert_eq!(inputs[1]["sha256"], status["generations"][0]["sha256"], "2G records the 1G it continues");
    let text = ok(&["cloud", "status", "--store", &url], d);
    assert!(text.contains("2 generations (latest 2G), 3 privates, 0 pending, 0 refused"), "{text}");
}

#[test]
fn a_corrupt_private_is_skipped_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (url, store) = store_with(d, &[1]);
    let mut truncated = private(2).to_bytes().unwrap();
    truncated.truncate(truncated.len() - 10);
    let bad = Key::private(&private(2).tensor_sha256()).unwrap();
    store.put_create(&bad, truncated).unwrap();
    let out = crate::util::lfrl_command()
        .args(["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "2000"])
        .current_dir(d)
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("warning: refused {bad}")), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("fused 1 of 2 pending"));
    let status = ok(&["cloud", "status", "--store", &url], d);
    assert!(status.contains("refused by the evolver:") && status.contains(bad.as_str()), "{status}");
    assert!(status.contains("1 pending") || status.contains("0 pending"), "{status}");
    let state = StoreState::read(&store).unwrap();
    assert_eq!(state.pending().count(), 0, "the refused private no longer waits");
}

#[test]
fn a_killed_evolver_leaves_the_store_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (url, store) = store_with(d, &[1, 2]);
    // A fusion of 2M samples takes seconds; kill -9 it in the middle.
    let mut child = crate::util::lfrl_command()
        .args(["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "2000000", "--threads", "1"])
        .current_dir(d)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(store.list(Area::Shared).unwrap().is_empty(), "no generation, no partial object");
    let stray: Vec<_> = walk(&d.join("store")).into_iter().filter(|p| p.contains('#')).collect();
    assert!(stray.is_empty(), "no staging files: {stray:?}");
    // The next evolver proceeds.
    let text = ok(&["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "2000"], d);
    assert!(text.starts_with("published 1G"), "{text}");
}

fn walk(dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(walk(&path));
        } else {
            files.push(path.display().to_string());
        }
    }
    files
}

#[test]
fn cloud_run_evolves_what_arrives_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("store").display().to_string();
    // The loop starts before any robot: it creates the store folder.
    let child = crate::util::lfrl_command()
        .args([
            "cloud",
            "run",
            "--store",
            &url,
            "--every",
            "200ms",
            "--min-privates",
            "2",
            "--samples",
            "2000",
            "--admit-episodes",
            "0",
            "--json",
        ])
        .current_dir(d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let store = wait_for(|| Store::open(&url).ok());
    store.upload_private_model(&private(1)).unwrap();
    // One private waits for a second one (--min-privates 2) over a few checks.
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(store.latest_generation().unwrap(), None);
    store.upload_private_model(&private(2)).unwrap();
    wait_for(|| (store.latest_generation().unwrap() == Some(1)).then_some(()));
    store.upload_private_model(&private(3)).unwrap();
    store.upload_private_model(&private(4)).unwrap();
    wait_for(|| (store.latest_generation().unwrap() == Some(2)).then_some(()));
    #[cfg(unix)]
    {
        // SIGTERM: stop after the current check, exit 130.
        let pid = child.id().to_string();
        assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(130));
        let stdout = String::from_utf8(out.stdout).unwrap();
        let checks: Vec<serde_json::Value> = stdout.lines().map(json).collect();
        let published: Vec<&serde_json::Value> = checks.iter().filter(|c| !c["published"].is_null()).collect();
        assert_eq!(published.len(), 2, "{stdout}");
        assert!(published.iter().all(|c| c["published"]["fused"].as_array().unwrap().len() == 2), "{stdout}");
        assert!(checks.len() > published.len(), "checks that found too few privates: {stdout}");
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert!(stderr.contains("stopped after"), "{stderr}");
    }
    let state = StoreState::read(&store).unwrap();
    assert!(state.privates.iter().all(|p| p.fused_in.is_some()), "every private fused");
}

/// Polls `f` every 50 ms for up to 60 s.
fn wait_for<T>(mut f: impl FnMut() -> Option<T>) -> T {
    let started = Instant::now();
    loop {
        if let Some(value) = f() {
            return value;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "timed out waiting");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn cloud_commands_refuse_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let err = fails(&["cloud", "evolve", "--store", "missing-store"], d);
    assert!(err.contains("no store at missing-store"), "{err}");
    let err = fails(&["cloud", "status", "--store", "gs://bucket"], d);
    assert!(err.contains("unsupported store address"), "{err}");
    std::fs::write(d.join("notes.txt"), "hello").unwrap();
    let err = fails(&["cloud", "status", "--store", "."], d);
    assert!(err.contains("is not an lfrl store"), "{err}");
    let (url, _) = store_with(d, &[1]);
    let err = fails(&["cloud", "evolve", "--store", &url, "--admit-episodes", "0", "--samples", "3"], d);
    assert!(err.contains("--samples"), "{err}");
}

/// `examples/fleet.sh` in a reduced form: a local S3 server, `lfrl cloud run` and four robots
/// that share only the store. Every private is fused, and the last generation is downloaded.
#[test]
fn the_fleet_example_runs_with_small_budgets() {
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/fleet.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg(dir.path().join("fleet"))
        .envs([
            ("STEPS", "2000"),
            ("STAGGER", "1"),
            ("EVERY", "200ms"),
            ("SAMPLES", "2000"),
            ("TRANSFER", "0"),
            ("ADMIT_EPISODES", "0"),
        ])
        .env("LFRL", lfrl_bin())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "fleet.sh failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("4 privates, 0 pending, 0 refused"), "{stdout}");
    for robot in 1..=4 {
        assert!(stdout.contains(&format!("robot{robot} done: uploaded")), "{stdout}");
    }
    let latest = ModelFile::load(&dir.path().join("fleet/shared-latest.st")).unwrap();
    let generation = latest.meta.provenance.generation().unwrap();
    assert!((1..=4).contains(&generation), "{generation}");
}
