//! Sharded experiments (issue 26, item 1): shards of `lfrl lifelong`, `lfrl reproduce table1`
//! and `lfrl reproduce transfer` run as separate processes against one SeaweedFS store, then `--collect`, give what
//! one process gives (wall times aside); a shard run twice changes no object; a missing shard
//! is named.

use std::path::Path;
use std::process::{Command, Output};

use lfrl_cloud::{Area, Key, Store};
use sha2::Digest;

#[path = "../crates/lfrl-cloud/tests/support/seaweedfs.rs"]
mod seaweedfs;

/// `lfrl args..` in `dir` with the S3 settings of `server`.
fn command(server: &seaweedfs::SeaweedServer, args: &[&str], dir: &Path) -> Command {
    let mut command = crate::util::lfrl_command();
    for name in ["AWS_SESSION_TOKEN", "AWS_DEFAULT_REGION", "AWS_ENDPOINT", "AWS_PROFILE"] {
        command.env_remove(name);
    }
    for name in ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN", "JOB_COMPLETION_INDEX"] {
        command.env_remove(name);
    }
    command
        .args(args)
        .current_dir(dir)
        .env("AWS_ACCESS_KEY_ID", seaweedfs::ACCESS_KEY_ID)
        .env("AWS_SECRET_ACCESS_KEY", seaweedfs::SECRET_ACCESS_KEY)
        .env("AWS_REGION", "us-east-1")
        .env("AWS_ENDPOINT_URL", server.endpoint())
        .env("AWS_ALLOW_HTTP", "true");
    command
}

fn succeeded(args: &[&str], out: Output) -> String {
    assert!(
        out.status.success(),
        "lfrl {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Run every argument list of `shards` as its own process at once; their stderr.
fn run_at_once(server: &seaweedfs::SeaweedServer, shards: &[Vec<String>], dir: &Path) -> Vec<String> {
    let children: Vec<_> = shards
        .iter()
        .map(|args| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            command(server, &args, dir)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("start lfrl")
        })
        .collect();
    children
        .into_iter()
        .zip(shards)
        .map(|(child, args)| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            succeeded(&args, child.wait_with_output().unwrap())
        })
        .collect()
}

fn run(server: &seaweedfs::SeaweedServer, args: &[&str], dir: &Path) -> String {
    succeeded(args, command(server, args, dir).output().unwrap())
}

/// `args` then `extra`, owned.
fn with(args: &[&str], extra: &[&str]) -> Vec<String> {
    args.iter().chain(extra).map(|s| s.to_string()).collect()
}

/// The rows of the CSV file `path` without the columns `skip` (wall times).
fn rows_without(path: &Path, skip: &[&str]) -> Vec<Vec<String>> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(str::to_string).collect();
    let keep: Vec<usize> = (0..header.len()).filter(|&i| !skip.contains(&header[i].as_str())).collect();
    assert!(keep.len() < header.len() || skip.is_empty(), "{path:?} has no column of {skip:?}: {header:?}");
    let rows: Vec<Vec<String>> =
        reader.records().map(|r| keep.iter().map(|&i| r.as_ref().unwrap()[i].to_string()).collect()).collect();
    assert!(!rows.is_empty(), "{} has no rows", path.display());
    rows
}

/// Every model of `dir/models`, by name, as loaded.
fn models(dir: &Path) -> Vec<(String, lfrl_rl::ModelFile)> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir.join("models")).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    names.into_iter().map(|n| (n.clone(), lfrl_rl::ModelFile::load(&dir.join("models").join(&n)).unwrap())).collect()
}

/// Every object of the seed stores `url/seed-<n>` of `seeds`: key, size, time and SHA-256.
fn objects(server: &seaweedfs::SeaweedServer, url: &str, seeds: &[u64]) -> Vec<(String, u64, String, String)> {
    let mut all = Vec::new();
    for &seed in seeds {
        let store = Store::open_with(&format!("{url}/seed-{seed}"), &server.options()).unwrap();
        let marker = store.get(&Key::marker(), 1 << 20).unwrap();
        all.push((format!("seed-{seed}/store.json"), marker.len() as u64, String::new(), hex(&marker)));
        for area in [Area::Privates, Area::Shared, Area::Refused, Area::Evals, Area::Lineage, Area::Results] {
            for object in store.list(area).unwrap() {
                let bytes = raw_get(&store, &object.key);
                all.push((
                    format!("seed-{seed}/{}", object.key),
                    object.size,
                    format!("{:?}", object.last_modified),
                    hex(&bytes),
                ));
            }
        }
    }
    assert!(all.iter().any(|o| o.0.contains("/results/lifelong.json")), "no records: {all:?}");
    all
}

/// The bytes of the object `key` of `store`, through the typed key it is.
fn raw_get(store: &Store, key: &str) -> Vec<u8> {
    let typed = if let Some(sha) = lfrl_cloud::parse_private_key(key) {
        Key::private(sha).unwrap()
    } else if let Some(generation) = lfrl_cloud::parse_shared_key(key) {
        Key::shared(generation).unwrap()
    } else if let Some(generation) = lfrl_cloud::parse_evaluation_key(key) {
        Key::evaluation(generation).unwrap()
    } else if let Some(generation) = lfrl_cloud::parse_lineage_key(key) {
        Key::lineage(generation).unwrap()
    } else if key == "results/lifelong.json" {
        Key::loop_results()
    } else if key == "results/lifelong-claim.json" {
        Key::loop_claim()
    } else if let Some(index) = key.strip_prefix("results/test-").and_then(|k| k.strip_suffix(".json")) {
        Key::test_results(index.parse().unwrap())
    } else if let Some(index) = key.strip_prefix("results/transfer-").and_then(|k| k.strip_suffix(".json")) {
        Key::transfer_results(index.parse().unwrap())
    } else if let Some(sha) = key.strip_prefix("results/").and_then(|k| k.strip_suffix(".st")) {
        Key::results_model(sha).unwrap()
    } else {
        panic!("an object outside the layout: {key}");
    };
    store.get(&typed, 1 << 30).unwrap()
}

fn hex(bytes: &[u8]) -> String {
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn lifelong_shards_through_seaweedfs_collect_to_the_single_process_results() {
    let server = seaweedfs::SeaweedServer::start();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = format!("s3://{}/lifelong", seaweedfs::BUCKET);
    // Reduced from --steps 20000 --samples 5000 (docs/sharding.md gives the full-size check).
    let flags = [
        "lifelong",
        "--seeds",
        "3",
        "--steps",
        "2000",
        "--samples",
        "1000",
        "--envs",
        "env1,env2",
        "--retention-episodes",
        "3",
        "--threads",
        "1",
        "-q",
    ];
    let shards: Vec<Vec<String>> = (1..=3)
        .map(|k| with(&flags, &["--shard", &format!("{k}/3"), "--store", &url, "--out", &format!("shard-{k}")]))
        .collect();
    run_at_once(&server, &shards, d);
    run(
        &server,
        &with(&flags, &["--store", "one-store", "--out", "one"]).iter().map(String::as_str).collect::<Vec<_>>(),
        d,
    );
    let collect = with(&flags, &["--collect", "--store", &url, "--out", "collected"]);
    run(&server, &collect.iter().map(String::as_str).collect::<Vec<_>>(), d);

    let (one, collected) = (d.join("one"), d.join("collected"));
    for (file, wall) in
        [("lifelong.csv", &["wall_s_to_requirement"][..]), ("retention.csv", &[][..]), ("curves.csv", &[][..])]
    {
        assert_eq!(rows_without(&collected.join(file), wall), rows_without(&one.join(file), wall), "{file}");
    }
    assert_eq!(
        rows_without(&collected.join("fusion.csv"), &["file", "seconds"]),
        rows_without(&one.join("fusion.csv"), &["file", "seconds"])
    );
    let (a, b) = (models(&one), models(&collected));
    assert_eq!(a.len(), 3 * (2 + 2 + 2), "generic, private and shared models of 2 arenas and 3 seeds");
    assert_eq!(a.iter().map(|m| &m.0).collect::<Vec<_>>(), b.iter().map(|m| &m.0).collect::<Vec<_>>());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert_eq!(x.tensor_sha256(), y.tensor_sha256(), "{name}");
        assert_eq!(x, y, "{name}");
    }
    for file in ["lifelong.md", "curves.png", "manifest.json", "cautious.csv"] {
        assert!(collected.join(file).is_file(), "{file}");
    }
    let md = std::fs::read_to_string(collected.join("lifelong.md")).unwrap();
    assert!(!md.contains("Partial"), "{md}");
    let own = std::fs::read_to_string(d.join("shard-2/lifelong.md")).unwrap();
    assert!(own.contains("shard 2/3 of the experiment, seed 2"), "{own}");

    // A shard run twice changes no object.
    let before = objects(&server, &url, &[1, 2, 3]);
    let again = with(&flags, &["--shard", "2/3", "--store", &url, "--out", "again"]);
    let out = command(&server, &again.iter().map(String::as_str).collect::<Vec<_>>(), d).output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("shard 2/3: nothing to run"), "{out:?}");
    assert_eq!(objects(&server, &url, &[1, 2, 3]), before);

    // A missing shard: four seeds over the three shards' stores, seed 4 (shard 1/3's) not run.
    let mut four = flags.to_vec();
    four[2] = "4";
    let four = with(&four, &["--collect", "--shards", "3", "--store", &url, "--out", "four"]);
    let stderr = run(&server, &four.iter().map(String::as_str).collect::<Vec<_>>(), d);
    assert!(stderr.contains("seed 4 of 4 missing in the store: no results of shard 1/3"), "{stderr}");
    let md = std::fs::read_to_string(d.join("four/lifelong.md")).unwrap();
    assert!(md.contains("**Partial: seed 4 of 4 missing in the store**: no results of shard 1/3."), "{md}");
    assert_eq!(rows_without(&d.join("four/lifelong.csv"), &[]), rows_without(&collected.join("lifelong.csv"), &[]));

    // Other flags than the shards' are refused by name.
    let mut longer = flags.to_vec();
    longer[4] = "3000"; // --steps
    let other = with(&longer, &["--collect", "--store", &url, "--out", "other"]);
    let out = command(&server, &other.iter().map(String::as_str).collect::<Vec<_>>(), d).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("was made with other settings than these"), "{stderr}");

    // A store that holds nothing of the experiment is an error, not an empty partial collect.
    let elsewhere = format!("s3://{}/nothing-here", seaweedfs::BUCKET);
    let none = with(&flags, &["--collect", "--store", &elsewhere, "--out", "none"]);
    let out = command(&server, &none.iter().map(String::as_str).collect::<Vec<_>>(), d).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("nothing to collect: none of seeds 1, 2, 3 has results"),
        "{stderr}"
    );
    assert!(!d.join("none/lifelong.csv").exists());
}

#[test]
fn table1_shards_through_seaweedfs_collect_to_the_single_process_table() {
    let server = seaweedfs::SeaweedServer::start();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = format!("s3://{}/table1", seaweedfs::BUCKET);
    let flags = [
        "reproduce",
        "table1",
        "--seeds",
        "2",
        "--steps",
        "1000",
        "--test-steps",
        "1000",
        "--samples",
        "500",
        "--envs",
        "env1,env2",
        "--tests",
        "test1,test2",
        "--threads",
        "1",
        "-q",
    ];
    let shards: Vec<Vec<String>> = (1..=2)
        .map(|k| {
            with(
                &flags,
                &["--shard", &format!("{k}/2"), "--store", &url, "--out", &format!("shard-{k}"), "--wait", "5m"],
            )
        })
        .collect();
    run_at_once(&server, &shards, d);
    run(
        &server,
        &with(&flags, &["--store", "one-store", "--out", "one"]).iter().map(String::as_str).collect::<Vec<_>>(),
        d,
    );
    let collect = with(&flags, &["--collect", "--store", &url, "--out", "collected"]);
    run(&server, &collect.iter().map(String::as_str).collect::<Vec<_>>(), d);

    let (one, collected) = (d.join("one"), d.join("collected"));
    let table1 = rows_without(&collected.join("table1.csv"), &["wall_s", "wall_s_total"]);
    assert_eq!(table1.len(), 2 * 2 * 4, "2 test arenas x 2 seeds x (2 generic, shared, scratch)");
    assert_eq!(table1, rows_without(&one.join("table1.csv"), &["wall_s", "wall_s_total"]));
    assert_eq!(
        rows_without(&collected.join("curves-tests.csv"), &[]),
        rows_without(&one.join("curves-tests.csv"), &[])
    );
    let wall = ["wall_s_to_requirement"];
    assert_eq!(rows_without(&collected.join("lifelong.csv"), &wall), rows_without(&one.join("lifelong.csv"), &wall));
    assert_eq!(models(&collected), models(&one));
    assert!(collected.join("table1.png").is_file());
    // A shard's own --out holds its seeds' loops and its test runs, labelled as the shard's.
    let own = std::fs::read_to_string(d.join("shard-2/table1.md")).unwrap();
    assert!(own.contains("shard 2/2 of the experiment, 8 of 16 test runs and the lifelong loop of seed 2"), "{own}");
    let own = rows_without(&d.join("shard-2/table1.csv"), &["wall_s", "wall_s_total"]);
    assert_eq!(own, table1.iter().skip(1).step_by(2).cloned().collect::<Vec<_>>(), "test runs 1, 3, ..");
    let own = rows_without(&d.join("shard-2/lifelong.csv"), &wall);
    assert!(!own.is_empty() && own.iter().all(|row| row[2] == "2"), "seed 2 only: {own:?}");
    assert!(std::fs::read_to_string(d.join("shard-2/lifelong.md")).unwrap().contains("shard 2/2 of the experiment"));

    let before = objects(&server, &url, &[1, 2]);
    let again = with(&flags, &["--shard", "1/2", "--store", &url, "--out", "again"]);
    run(&server, &again.iter().map(String::as_str).collect::<Vec<_>>(), d);
    assert_eq!(objects(&server, &url, &[1, 2]), before, "a shard run twice changes no object");

    // Shard 2/2's test run 1 (seed 1's generic2 in test1) gone: --collect names it.
    let seed1 = Store::open_with(&format!("{url}/seed-1"), &server.options()).unwrap();
    seed1.delete(&Key::test_results(1)).unwrap();
    let missing = with(&flags, &["--collect", "--shards", "2", "--store", &url, "--out", "tests-missing"]);
    let stderr = run(&server, &missing.iter().map(String::as_str).collect::<Vec<_>>(), d);
    assert!(stderr.contains("1 of 16 test runs missing in the store: no test runs of shard 2/2"), "{stderr}");
    let md = std::fs::read_to_string(d.join("tests-missing/table1.md")).unwrap();
    assert!(md.contains("**Partial: 1 of 16 test runs missing in the store**"), "{md}");
    assert_eq!(rows_without(&d.join("tests-missing/table1.csv"), &["wall_s", "wall_s_total"]).len(), 15);

    // Another --tests is other settings than the shards'.
    let mut more = flags.to_vec();
    more[13] = "test1,test2,test3"; // --tests
    let other = with(&more, &["--collect", "--store", &url, "--out", "other"]);
    let out = command(&server, &other.iter().map(String::as_str).collect::<Vec<_>>(), d).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("other settings"), "{stderr}");
}

#[test]
fn transfer_shards_through_seaweedfs_collect_to_the_single_process_figure() {
    let server = seaweedfs::SeaweedServer::start();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = format!("s3://{}/transfer", seaweedfs::BUCKET);
    let flags = [
        "reproduce",
        "transfer",
        "--seeds",
        "2",
        "--steps",
        "1000",
        "--test-steps",
        "1000",
        "--samples",
        "500",
        "--envs",
        "env1,env2",
        "--env",
        "test1",
        "--threads",
        "1",
        "-q",
    ];
    // Shard 1/3: the loop and the feature runs; 2/3: the runs from scratch (they wait for
    // nothing); 3/3: parameter transfer, which waits for shard 1's loop.
    let shard = |k: usize, out: &str| {
        with(&flags, &["--shard", &format!("{k}/3"), "--store", &url, "--out", out, "--wait", "5m"])
    };
    let shards: Vec<Vec<String>> = (1..=3).map(|k| shard(k, &format!("shard-{k}"))).collect();
    let stderr = run_at_once(&server, &shards, d);
    assert!(!stderr[1].contains("waiting"), "{}", stderr[1]);
    run(
        &server,
        &with(&flags, &["--store", "one-store", "--out", "one"]).iter().map(String::as_str).collect::<Vec<_>>(),
        d,
    );
    let collect = with(&flags, &["--collect", "--store", &url, "--out", "collected"]);
    run(&server, &collect.iter().map(String::as_str).collect::<Vec<_>>(), d);

    let (one, collected) = (d.join("one"), d.join("collected"));
    let rows = rows_without(&collected.join("transfer.csv"), &["wall_s"]);
    assert_eq!(rows.len(), 2 * 3, "2 seeds x (scratch, params, features)");
    assert_eq!(rows, rows_without(&one.join("transfer.csv"), &["wall_s"]));
    let curves = "curves-transfer.csv";
    assert_eq!(rows_without(&collected.join(curves), &[]), rows_without(&one.join(curves), &[]));
    let wall = ["wall_s_to_requirement"];
    assert_eq!(rows_without(&collected.join("lifelong.csv"), &wall), rows_without(&one.join("lifelong.csv"), &wall));
    assert_eq!(models(&collected).len(), 2 + 2 + 2, "generic, private and shared models of 2 arenas");
    assert_eq!(models(&collected), models(&one));
    let md = std::fs::read_to_string(collected.join("transfer.md")).unwrap();
    assert!(!md.contains("Partial") && md.contains("collected/models/shared-2G-s1.st"), "{md}");
    assert!(collected.join("transfer.png").is_file());
    // A shard's own --out holds its runs, labelled as the shard's.
    let own = std::fs::read_to_string(d.join("shard-3/transfer.md")).unwrap();
    assert!(own.contains("shard 3/3 of the experiment, 2 of 6 transfer runs"), "{own}");
    let own = rows_without(&d.join("shard-3/transfer.csv"), &["wall_s"]);
    assert_eq!(own, rows.iter().filter(|r| r[0] == "params").cloned().collect::<Vec<_>>());

    // A shard run twice changes no object.
    let before = objects(&server, &url, &[1, 2]);
    for k in [1, 3] {
        let again = shard(k, &format!("again-{k}"));
        let stdout = run(&server, &again.iter().map(String::as_str).collect::<Vec<_>>(), d);
        assert!(!stdout.contains("waiting"), "{stdout}");
        assert_eq!(objects(&server, &url, &[1, 2]), before, "shard {k}/3 run twice changes no object");
    }

    // Shard 2/3's run 3 (seed 2 from scratch) gone: --collect names it.
    let seed2 = Store::open_with(&format!("{url}/seed-2"), &server.options()).unwrap();
    seed2.delete(&Key::transfer_results(3)).unwrap();
    let missing = with(&flags, &["--collect", "--shards", "3", "--store", &url, "--out", "missing"]);
    let stderr = run(&server, &missing.iter().map(String::as_str).collect::<Vec<_>>(), d);
    assert!(stderr.contains("1 of 6 transfer runs missing in the store: no transfer runs of shard 2/3"), "{stderr}");
    let md = std::fs::read_to_string(d.join("missing/transfer.md")).unwrap();
    assert!(md.contains("**Partial: 1 of 6 transfer runs missing in the store**"), "{md}");
    assert_eq!(rows_without(&d.join("missing/transfer.csv"), &["wall_s"]).len(), 5);

    // Another test arena is other settings than the shards'.
    let mut other = flags.to_vec();
    other[13] = "test2"; // --env
    let other = with(&other, &["--collect", "--store", &url, "--out", "other"]);
    let out = command(&server, &other.iter().map(String::as_str).collect::<Vec<_>>(), d).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("other settings"), "{stderr}");
}

/// Shard 1/1 of a one-seed lifelong loop of two tiny arenas run in `d`, with `--store store
/// --out out` (and no scheduler's shard index from the environment).
fn tiny_lifelong_shard(d: &Path, store: &str, out: &str) -> Command {
    let mut command = crate::util::lfrl_command();
    command
        .args(["lifelong", "--seeds", "1", "--steps", "1000", "--samples", "500", "--envs", "env1,env2"])
        .args(["--retention-episodes", "0", "--threads", "1", "-q", "--shard", "1/1"])
        .args(["--store", store, "--out", out])
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .current_dir(d);
    command
}

/// A seed's store whose loop started and recorded no end (killed, or another copy running it
/// now) is refused, saying both, whichever way the race of two copies went.
#[test]
fn a_started_seed_without_its_record_is_refused_naming_both_causes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |out: &str| tiny_lifelong_shard(d, "st", out).output().unwrap();
    assert!(run("a").status.success());
    std::fs::remove_file(d.join("st/seed-1/results/lifelong.json")).unwrap();
    let out = run("b");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    for part in ["shard 1/1, seed 1", "stopped part-way", "another copy of shard 1/1", "let it finish"] {
        assert!(stderr.contains(part), "{part:?} missing: {stderr}");
    }
}

#[test]
fn two_copies_of_one_shard_at_once_name_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let children: Vec<_> = ["a", "b"]
        .iter()
        .map(|out| {
            tiny_lifelong_shard(d, "twin", out)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outputs: Vec<Output> = children.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
    assert!(outputs.iter().any(|o| o.status.success()), "{outputs:?}");
    for out in outputs.iter().filter(|o| !o.status.success()) {
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("another copy of shard 1/1"), "{stderr}");
    }
    assert!(d.join("twin/seed-1/results/lifelong.json").is_file(), "the seed is recorded once");
}
