//! Issue 24's findings on the model store, each reproduced as the issue wrote it, through the
//! `lfrl` binary on folder stores (the store fault suite of `crates/lfrl-cloud/tests/store/`
//! runs the same damage on S3). One test per numbered item (`item_NN_...`).

use std::path::Path;
use std::time::{Duration, Instant};

use lfrl_cloud::{Key, Store};
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};

use crate::util::{fails, lfrl, ok};

/// A private model `28 -> 16 -> 5` with random parameters, saved as `dir/p<seed>.st`.
fn private_file(dir: &Path, seed: u64) -> (String, String) {
    let model = private(seed);
    let path = dir.join(format!("p{seed}.st"));
    model.save(&path).unwrap();
    (path.display().to_string(), model.tensor_sha256())
}

fn private(seed: u64) -> ModelFile {
    ModelFile::builder()
        .hidden(&[16])
        .arena(&format!("env{}", seed % 4 + 1))
        .env_steps(100)
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .build()
}

const FAST: [&str; 4] = ["--samples", "1000", "--epochs", "2"];

fn evolve(url: &str, dir: &Path) -> String {
    let args: Vec<&str> = ["cloud", "evolve", "--store", url, "-q"].into_iter().chain(FAST).collect();
    ok(&args, dir)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not one JSON object ({e}):\n{text}"))
}

#[test]
fn item_06_a_damaged_middle_generation_changes_nothing_fused_and_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    for seed in [1, 2] {
        ok(&["upload", &private_file(d, seed).0, "--store", &url], d);
    }
    evolve(&url, d);
    ok(&["upload", &private_file(d, 3).0, "--store", &url], d);
    evolve(&url, d);
    std::fs::write(d.join("S/shared/000001.st"), b"garbage").unwrap();
    let status = ok(&["cloud", "status", "--store", &url], d);
    assert!(status.contains("2 generations (latest 2G, 1 damaged: 1G), 3 privates, 0 pending"), "{status}");
    assert!(status.contains("1G  damaged: ") && status.contains("its privates are known from lineage/"), "{status}");

    // The next evolution fuses only the new private onto 2G, and names the damaged generation.
    let (file, new) = private_file(d, 4);
    ok(&["upload", &file, "--store", &url], d);
    let args: Vec<&str> = ["cloud", "evolve", "--store", &url, "--json"].into_iter().chain(FAST).collect();
    let out = json(&ok(&args, d));
    assert_eq!(out["published"]["generation"], 3);
    assert_eq!(out["published"]["fused"], serde_json::json!([new]));
    assert_eq!(out["damaged"][0]["key"], "shared/000001.st", "{out}");
    // Deleted instead of damaged: the same.
    std::fs::remove_file(d.join("S/shared/000001.st")).unwrap();
    let status = json(&ok(&["cloud", "status", "--store", &url, "--json"], d));
    assert_eq!(status["pending"], serde_json::json!([]), "{status}");
}

#[test]
fn item_07_the_store_s_spec_is_fixed_once_and_another_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    let mut odd = private(2);
    odd.meta.obs.range_max = 4.0;
    odd.save(&d.join("odd.st")).unwrap();
    let (standard, _) = private_file(d, 1);
    // Two first uploads into an empty store at once: exactly one spec is the store's.
    let children: Vec<_> = [standard.as_str(), "odd.st"]
        .iter()
        .map(|file| crate::util::spawn(&["upload", file, "--store", &url], d).0)
        .collect();
    let outputs: Vec<_> = children.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
    assert_eq!(outputs.iter().filter(|o| o.status.success()).count(), 1, "one upload wins the store's spec");
    let loser = outputs.iter().find(|o| !o.status.success()).unwrap();
    let stderr = String::from_utf8_lossy(&loser.stderr);
    // The loser names what it was checked against: the winner's `store.json`, or, when the
    // winner's whole upload ended before the loser's first check, the winner's private.
    let against_private = stderr.contains("privates/") && stderr.contains(".st has");
    assert!(
        stderr.contains("differ from the store's") && (stderr.contains("store.json has") || against_private),
        "{stderr}"
    );

    // `cloud init` fixes the spec of an empty store; train --upload of another spec is refused
    // before step 0 (no run folder, no model).
    let init = d.join("I").display().to_string();
    let made = ok(&["cloud", "init", "--store", &init, "--like", "odd.st"], d);
    assert!(made.contains("made, for models of") && made.contains("laser range 4 m"), "{made}");
    let again = ok(&["cloud", "init", "--store", &init, "--like", "odd.st"], d);
    assert!(again.contains("already a store"), "{again}");
    let error = fails(&["cloud", "init", "--store", &init], d);
    assert!(error.contains("records") && error.contains("laser range 4 m"), "{error}");
    let error = fails(&["upload", &standard, "--store", &init], d);
    assert!(error.contains("store.json has") && error.contains("laser range 4 m"), "{error}");
    let train = ["train", "--env", "env2", "--steps", "600", "--eval-episodes", "0", "-q", "--run-dir", "R"];
    let args: Vec<&str> = train.into_iter().chain(["--upload", &init]).collect();
    let error = fails(&args, d);
    assert!(error.contains("--upload") && error.contains("would be refused"), "{error}");
    assert!(!d.join("R").exists(), "refused before the run folder is made");
}

#[test]
fn item_09_an_upload_repairs_a_damaged_copy_and_lifts_its_refusal() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    let (file, sha) = private_file(d, 1);
    ok(&["upload", &file, "--store", &url], d);
    let object = d.join(format!("S/privates/{sha}.st"));
    let bytes = std::fs::read(&object).unwrap();
    std::fs::remove_file(&object).unwrap();
    std::fs::write(&object, &bytes[..bytes.len() / 2]).unwrap();
    let out = lfrl(&["cloud", "evolve", "--store", &url, "-q"], d);
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("refused privates/{sha}.st")));

    // Re-uploading the intact file is not "already there": the copy is replaced, the refusal lifted.
    let line = ok(&["upload", &file, "--store", &url], d);
    assert!(line.contains("new: replaced a damaged copy") && line.contains("its refusal lifted"), "{line}");
    assert_eq!(std::fs::read(&object).unwrap(), bytes);
    let published = evolve(&url, d);
    assert!(published.starts_with("published 1G") && published.contains("fused 1 of 1 pending"), "{published}");

    // Deleted by hand after a refusal: the upload is new and the refusal lifted.
    let (file, sha) = private_file(d, 2);
    ok(&["upload", &file, "--store", &url], d);
    let object = d.join(format!("S/privates/{sha}.st"));
    std::fs::remove_file(&object).unwrap();
    std::fs::write(&object, b"garbage").unwrap();
    lfrl(&["cloud", "evolve", "--store", &url, "-q"], d);
    std::fs::remove_file(&object).unwrap();
    let line = ok(&["upload", &file, "--store", &url], d);
    assert!(line.contains("(new, its refusal lifted"), "{line}");
    assert!(evolve(&url, d).starts_with("published 2G"));
}

#[test]
fn item_10_one_bad_record_stops_no_reporting() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    ok(&["upload", &private_file(d, 1).0, "--store", &url], d);
    // A garbage evaluation left under 1G's number before 1G exists.
    std::fs::create_dir_all(d.join("S/evals")).unwrap();
    std::fs::write(d.join("S/evals/000001.json"), b"garbage").unwrap();
    let args: Vec<&str> = ["cloud", "evolve", "--store", &url, "--eval", "env1", "--eval-episodes", "1", "-q"]
        .into_iter()
        .chain(FAST)
        .collect();
    let out = ok(&args, d);
    assert!(out.contains("evaluated 1G") && !out.contains("kept the first"), "{out}");
    let status = json(&ok(&["cloud", "status", "--store", &url, "--json"], d));
    assert_eq!(status["evaluations"].as_array().unwrap().len(), 1, "{status}");

    // A refusal record of `{}`, one over 64 KiB, a corrupt evaluation, a 700 MB sparse generation.
    std::fs::create_dir_all(d.join("S/refused")).unwrap();
    std::fs::write(d.join(format!("S/refused/{}.json", "a".repeat(64))), b"{}").unwrap();
    std::fs::write(d.join(format!("S/refused/{}.json", "b".repeat(64))), vec![b' '; 65 * 1024]).unwrap();
    std::fs::write(d.join("S/evals/000002.json"), b"garbage").unwrap();
    std::fs::File::create(d.join("S/shared/000003.st")).unwrap().set_len(700_000_000).unwrap();
    let status = ok(&["cloud", "status", "--store", &url], d);
    for needle in [
        "3G  damaged: 700000000 bytes",
        &format!("refused/{}.json  not a refusal record", "a".repeat(64)),
        &format!("refused/{}.json  66560 bytes", "b".repeat(64)),
        "evals/000002.json  not an evaluation record",
        "env1",
    ] {
        assert!(status.contains(needle), "{needle}: {status}");
    }
    // Evolving refuses the unreadable latest generation by name, and `run` goes on checking.
    let error = fails(&["cloud", "evolve", "--store", &url], d);
    assert!(error.contains("shared/000003.st") && error.contains("cannot be evolved"), "{error}");
    std::fs::remove_file(d.join("S/shared/000003.st")).unwrap();
    ok(&["upload", &private_file(d, 2).0, "--store", &url], d);
    let args: Vec<&str> =
        ["cloud", "run", "--store", &url, "--every", "10ms", "--generations", "1"].into_iter().chain(FAST).collect();
    let log = ok(&args, d);
    assert!(log.contains("published 2G"), "{log}");
}

#[test]
fn item_11_a_fifo_or_a_folder_where_an_object_should_be_is_reported_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mkfifo = |path: &Path| assert!(std::process::Command::new("mkfifo").arg(path).status().unwrap().success());
    std::fs::create_dir(d.join("F")).unwrap();
    mkfifo(&d.join("F/store.json"));
    let started = Instant::now();
    let error = fails(&["cloud", "status", "--store", "F"], d);
    assert!(error.contains("store.json is not an object but a FIFO"), "{error}");
    assert!(started.elapsed() < Duration::from_secs(15), "{:?}", started.elapsed());

    for (name, make) in [("fifo", true), ("folder", false)] {
        let url = d.join(name).display().to_string();
        ok(&["upload", &private_file(d, 1).0, "--store", &url], d);
        evolve(&url, d);
        ok(&["upload", &private_file(d, 2).0, "--store", &url], d);
        evolve(&url, d);
        ok(&["upload", &private_file(d, 3).0, "--store", &url], d);
        let target = d.join(name).join("shared/000003.st");
        if make {
            mkfifo(&target)
        } else {
            std::fs::create_dir(&target).unwrap()
        }
        let started = Instant::now();
        let error = fails(&["cloud", "evolve", "--store", &url], d);
        assert!(error.contains("shared/000003.st") && error.contains("not an object but a "), "{error}");
        assert!(!error.contains("another evolver"), "{error}");
        assert!(started.elapsed() < Duration::from_secs(15), "{:?}", started.elapsed());
        let status = ok(&["cloud", "status", "--store", &url], d);
        assert!(status.contains("3G  damaged: not an object but a "), "{status}");
    }
}

#[test]
fn item_18_upload_names_the_stored_robot_evolve_says_why_nothing_evolved() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    let (file, sha) = private_file(d, 1);
    ok(&["upload", &file, "--store", &url, "--robot", "tb3-a"], d);
    let line = ok(&["upload", &file, "--store", &url, "--robot", "tb3-b"], d);
    assert!(line.contains("already there, the stored copy's robot tb3-a"), "{line}");
    assert!(line.contains("robot tb3-b not recorded"), "{line}");

    // The only pending private refused: nothing evolved, and why.
    let object = d.join(format!("S/privates/{sha}.st"));
    std::fs::remove_file(&object).unwrap();
    std::fs::write(&object, b"garbage").unwrap();
    let out = ok(&["cloud", "evolve", "--store", &url], d);
    assert!(out.contains("nothing evolved: 1 pending, 1 refused"), "{out}");

    // A corrupt latest generation's privates are not pending.
    let store = Store::open(&url).unwrap();
    store.upload_private_model(&private(2)).unwrap();
    evolve(&url, d);
    std::fs::write(d.join("S").join(Key::shared(1).unwrap().as_str()), b"garbage").unwrap();
    let status = json(&ok(&["cloud", "status", "--store", &url, "--json"], d));
    assert_eq!(status["pending"], serde_json::json!([]), "{status}");
    assert_eq!(status["unreadable"][0]["lineage_known"], true, "{status}");
}

/// CPU seconds process `pid` has used (Linux `/proc/<pid>/stat`, at 100 ticks a second).
fn cpu_seconds(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

#[test]
fn item_12_a_failed_publish_is_written_again_and_not_fused_again() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    ok(&["upload", &private_file(d, 1).0, "--store", &url], d);
    let run = [
        "cloud",
        "run",
        "--store",
        &url,
        "--every",
        "1s",
        "--generations",
        "1",
        "--samples",
        "200000",
        "--epochs",
        "120",
        // Every row every epoch: a fusion of a few seconds, long enough to break the store in
        // (30 epochs took under a second of CPU once the kernels had AVX-512).
        "--epoch-rows",
        "0",
        "--threads",
        "1",
    ];
    let (mut child, pid) = crate::util::spawn(&run, d);
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let stderr = child.stderr.take().unwrap();
    let lines = std::sync::Arc::clone(&log);
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            let mut log = lines.lock().unwrap();
            log.push_str(&line);
            log.push('\n');
        }
    });
    // Once the fusion runs, the store breaks (a file where `shared/` goes): its publish fails.
    crate::util::wait_until(60, "the fusion starts", || cpu_seconds(&pid) > 1.0);
    std::fs::write(d.join("S/shared"), b"in the way").unwrap();
    crate::util::wait_until(60, "the publish fails and the fusion is kept", || {
        log.lock().unwrap().contains("the fused 1G is kept: the next check writes it again")
    });
    std::fs::remove_file(d.join("S/shared")).unwrap();
    let out = child.wait_with_output().unwrap();
    reader.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", log.lock().unwrap());
    assert!(
        stdout.contains(
            "published 1G (shared/000001.st) (the fusion of an earlier check, whose publish failed, written again)"
        ),
        "{stdout}"
    );
    assert_eq!(stdout.matches("published").count(), 1, "{stdout}");
}

#[test]
fn item_12_the_loser_of_an_evolver_race_does_not_say_it_published() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = d.join("S").display().to_string();
    ok(&["upload", &private_file(d, 1).0, "--store", &url], d);
    // Two evolvers at once on the same privates: the same fusion, the same bytes.
    let evolve = ["cloud", "evolve", "--store", &url, "-q", "--samples", "50000", "--epochs", "10", "--threads", "1"];
    let children: Vec<_> = (0..2).map(|_| crate::util::spawn(&evolve, d).0).collect();
    let outputs: Vec<String> = children
        .into_iter()
        .map(|child| {
            let out = child.wait_with_output().unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            String::from_utf8(out.stdout).unwrap()
        })
        .collect();
    let published: Vec<&String> = outputs.iter().filter(|o| o.starts_with("published 1G")).collect();
    assert_eq!(published.len(), 1, "exactly one evolver published 1G: {outputs:?}");
    let other = outputs.iter().find(|o| !o.starts_with("published")).unwrap();
    assert!(
        other.contains("lost 1G: another evolver published it first") || other.contains("0 pending"),
        "the other lost the race or came after it: {other}"
    );
}
