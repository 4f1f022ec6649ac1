//! End-to-end tests of `lfrl upload`, `lfrl download` and `lfrl train --init URL@N --upload URL`,
//! on a local folder store and on a real S3 server (moto).

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use lfrl_cloud::{OpenOptions, PutOutcome, Store};
use lfrl_rl::ModelFile;

use crate::util::{fails, ok, ok_output};

#[path = "../crates/lfrl-cloud/tests/support/moto.rs"]
pub(crate) mod moto;

/// Train a tiny private model into `dir/name`.
fn train(dir: &Path, name: &str, seed: u64) -> PathBuf {
    let run_dir = format!("run-{name}");
    let seed = seed.to_string();
    ok(
        &["train", "--env", "env1", "--steps", "300", "--seed", &seed, "--eval-episodes", "0", "-q"]
            .into_iter()
            .chain(["--out", name, "--run-dir", &run_dir])
            .collect::<Vec<_>>(),
        dir,
    );
    dir.join(name)
}

/// Fuse `privates` into a tiny shared model `dir/out` (1G).
fn fuse(dir: &Path, privates: &[&str], out: &str) -> PathBuf {
    let mut args = vec!["fuse"];
    args.extend_from_slice(privates);
    args.extend(["--out", out, "--samples", "500", "--epochs", "2", "-q"]);
    ok(&args, dir);
    dir.join(out)
}

fn json_of(out: &Output) -> serde_json::Value {
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}):\n{text}"))
}

/// The keys of the objects of a local store, sorted (staging files included).
fn objects(store: &Path) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, keys: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, keys);
            } else {
                keys.push(path.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    let mut keys = Vec::new();
    walk(store, store, &mut keys);
    keys.sort();
    keys
}

/// Publish the shared model at `path` as generation `generation` of the store at `url`.
fn put_generation(url: &str, options: &OpenOptions, generation: u32, path: &Path) {
    let store = Store::open_with(url, options).unwrap();
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(store.put_generation(generation, &bytes).unwrap(), PutOutcome::Created);
}

fn local() -> OpenOptions {
    OpenOptions { create: true, ..OpenOptions::default() }
}

#[test]
fn upload_is_idempotent_and_checks_every_file_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = train(d, "a.st", 1);
    let model = ModelFile::load(&a).unwrap();
    let sha = model.tensor_sha256();
    let key = format!("privates/{sha}.st");

    let first = json_of(&ok_output(&["upload", "a.st", "--store", "store", "--json"], d));
    assert_eq!(first["store"], "store");
    let upload = &first["uploads"][0];
    assert_eq!(
        (&upload["file"], &upload["key"], &upload["sha256"]),
        (&"a.st".into(), &key.clone().into(), &sha.clone().into())
    );
    assert_eq!(upload["new"], true);
    assert_eq!(upload["robot"], serde_json::Value::Null);
    assert_eq!(std::fs::read(d.join("store").join(&key)).unwrap(), std::fs::read(&a).unwrap(), "the file as it is");
    let again = ok(&["upload", "a.st", "--store", "store"], d);
    assert_eq!(again.trim(), format!("a.st: {key} (already there)"));
    let stored = objects(&d.join("store"));
    // The model, its upload journal entry (one: the second upload wrote nothing) and the marker.
    assert_eq!(stored, vec!["journal/000000000001.json".to_string(), key.clone(), "store.json".to_string()]);

    // A shared model, a truncated file, a file of another spec: refused, nothing written.
    let shared = fuse(d, &["a.st"], "shared.st");
    let err = fails(&["upload", "shared.st", "--store", "store"], d);
    assert!(err.contains("cannot upload shared.st: it is a shared model"), "{err}");
    let bytes = std::fs::read(&a).unwrap();
    std::fs::write(d.join("cut.st"), &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&["upload", "cut.st", "--store", "store"], d);
    assert!(err.contains("cannot upload cut.st: not a valid model file"), "{err}");
    let mut other = ModelFile::load(&a).unwrap();
    other.meta.obs.range_max *= 2.0;
    other.save(&d.join("other.st")).unwrap();
    let err = fails(&["upload", "other.st", "--store", "store"], d);
    assert!(err.contains("cannot upload other.st: its observations or actions differ from the store's"), "{err}");
    assert_eq!(objects(&d.join("store")), stored);

    // Several files: a bad one anywhere leaves nothing written, not even a new store's folder.
    let b = train(d, "b.st", 2);
    for (files, needle) in [
        (["b.st", "cut.st"], "cannot upload cut.st"),
        (["b.st", "shared.st"], "cannot upload shared.st"),
        (["b.st", "other.st"], "b.st and other.st have different observations or actions"),
    ] {
        let err = fails(&["upload", files[0], files[1], "--store", "store"], d);
        assert!(err.contains(needle), "{err}");
        assert_eq!(objects(&d.join("store")), stored);
        let err = fails(&["upload", files[0], files[1], "--store", "new-store"], d);
        assert!(err.contains(needle), "{err}");
        assert!(!d.join("new-store").exists());
    }
    assert!(shared.is_file() && b.is_file());

    // --robot is recorded in the stored model's lineage; the key stays the tensor hash.
    let out = json_of(&ok_output(&["upload", "b.st", "--store", "store2", "--robot", "tb3-b", "--json"], d));
    let b_key = format!("privates/{}.st", ModelFile::load(&b).unwrap().tensor_sha256());
    assert_eq!(out["uploads"][0]["key"], b_key.as_str());
    assert_eq!(out["uploads"][0]["robot"], "tb3-b");
    let stored = ModelFile::load(&d.join("store2").join(&b_key)).unwrap();
    assert_eq!(stored.meta.provenance.private().unwrap().robot.as_deref(), Some("tb3-b"));
    assert_eq!(
        ModelFile::load(&b).unwrap().meta.provenance.private().unwrap().robot,
        None,
        "the file is left as it is"
    );
    std::fs::copy(d.join("store2").join(&b_key), d.join("b-robot.st")).unwrap();
    let err = fails(&["upload", "b-robot.st", "--store", "store2", "--robot", "tb3-c"], d);
    assert!(err.contains("b-robot.st records robot \"tb3-b\"; --robot \"tb3-c\" would replace it"), "{err}");
    let again = ok(&["upload", "b-robot.st", "--store", "store2", "--robot", "tb3-b"], d);
    assert_eq!(again.trim(), format!("b-robot.st: {b_key} (already there, robot tb3-b)"));
    let err = fails(&["upload", "b.st", "--store", "store2", "--robot", ""], d);
    assert!(err.contains("a robot name cannot be empty"), "{err}");
    let err = fails(&["upload", "b.st", "--store", "store2", "--robot", "a\tb"], d);
    assert!(err.contains("control character"), "{err}");
}

#[test]
fn download_writes_a_generation_or_says_there_is_none() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let err = fails(&["download", "--store", "nowhere", "--out", "g.st"], d);
    assert!(err.contains("no store at nowhere"), "{err}");
    train(d, "a.st", 1);
    ok(&["upload", "a.st", "--store", "store"], d);
    let err = fails(&["download", "--store", "store", "--out", "g.st"], d);
    assert_eq!(
        err.trim(),
        "error: the store store has no shared model yet; `lfrl cloud evolve --store store` makes 1G"
    );
    assert!(!d.join("g.st").exists());

    let shared = fuse(d, &["a.st"], "shared.st");
    put_generation(d.join("store").to_str().unwrap(), &local(), 1, &shared);
    let out = json_of(&ok_output(&["download", "--store", "store", "--out", "g.st", "--json"], d));
    let sha = ModelFile::load(&shared).unwrap().tensor_sha256();
    assert_eq!(out["generation"], 1);
    assert_eq!(out["key"], "shared/000001.st");
    assert_eq!(out["sha256"], sha.as_str());
    assert_eq!(out["out"], "g.st");
    assert_eq!(std::fs::read(d.join("g.st")).unwrap(), std::fs::read(&shared).unwrap());
    // An existing --out is replaced, as `fuse --out` does.
    std::fs::write(d.join("g.st"), b"old").unwrap();
    let text = ok(&["download", "--store", "store", "--generation", "1", "--out", "g.st", "--force"], d);
    assert_eq!(text.trim(), format!("1G: shared/000001.st (sha256 {sha}) -> g.st"));
    assert_eq!(std::fs::read(d.join("g.st")).unwrap(), std::fs::read(&shared).unwrap());

    let err = fails(&["download", "--store", "store", "--generation", "2", "--out", "h.st"], d);
    assert!(err.contains("the store store has no generation 2: it has only 1G; the latest is 1"), "{err}");
    let err = fails(&["download", "--store", "store", "--generation", "0", "--out", "h.st"], d);
    assert!(err.contains("generations start at 1"), "{err}");
    let err = fails(&["download", "--store", "store", "--generation", "last", "--out", "h.st"], d);
    assert!(err.contains("`latest` or a number"), "{err}");
    assert!(!d.join("h.st").exists());
}

#[test]
fn train_starts_from_a_store_generation_and_uploads_what_it_trained() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("store")).unwrap();
    let args = ["train", "--env", "env1", "--steps", "300", "--eval-episodes", "0", "-q", "--out", "b.st"];
    let with = |extra: &[&'static str]| args.iter().copied().chain(extra.iter().copied()).collect::<Vec<_>>();
    let err = fails(&with(&["--features", "store@2", "--run-dir", "r0"]), d);
    assert!(err.contains("the store store has no shared model yet"), "{err}");
    for address in ["s3://AKIDSECRET:hunter2@fleet/lab@latest", "s3://AKIDSECRET:hunter2@fleet/lab@0"] {
        let err = fails(&with(&["--init", address, "--run-dir", "r0"]), d);
        assert!(!err.contains("hunter2") && !err.contains("AKIDSECRET"), "{err}");
    }
    assert!(!d.join("b.st").exists() && !d.join("r0").exists(), "nothing trained");
    // `@latest` of a store without a generation: the first robot of a fleet trains from scratch.
    let out = ok_output(&with(&["--init", "store@latest", "--run-dir", "r0", "--json"]), d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("warning: store has no shared model yet; training starts from scratch"), "{stderr}");
    assert_eq!(json_of(&out)[0]["init"], serde_json::Value::Null);
    std::fs::remove_file(d.join("b.st")).unwrap();

    train(d, "a.st", 1);
    let shared = fuse(d, &["a.st"], "shared.st");
    put_generation(d.join("store").to_str().unwrap(), &local(), 1, &shared);
    let out = ok_output(
        &with(&["--init", "store@latest", "--upload", "store", "--robot", "tb3-b", "--json", "--run-dir", "r1"]),
        d,
    );
    let summary = json_of(&out);
    let run = &summary[0];
    assert_eq!(run["init"], "store@1", "the generation resolved");
    let trained = ModelFile::load(&d.join("b.st")).unwrap();
    let private = trained.meta.provenance.private().unwrap();
    assert_eq!((private.init.as_deref(), private.robot.as_deref()), (Some("store@1"), Some("tb3-b")));
    let key = format!("privates/{}.st", trained.tensor_sha256());
    assert_eq!(run["upload"]["key"], key.as_str());
    assert_eq!(run["upload"]["new"], true);
    assert_eq!(std::fs::read(d.join("store").join(&key)).unwrap(), std::fs::read(d.join("b.st")).unwrap());
    // The same as an existing file named like an address: the file wins.
    std::fs::copy(&shared, d.join("x@1")).unwrap();
    let out = json_of(&ok_output(&with(&["--features", "x@1", "--json", "--run-dir", "r2", "--force"]), d));
    assert_eq!(out[0]["features"], "x@1");
    // transfer --from takes an address too.
    let out = ok_output(
        &["transfer", "--from", "store@1", "--env", "env2", "--steps", "300", "--eval-episodes", "0", "-q", "--json"]
            .into_iter()
            .chain(["--out", "c.st", "--run-dir", "r3", "--upload", "store"])
            .collect::<Vec<_>>(),
        d,
    );
    let out = json_of(&out);
    assert_eq!(out[0]["init"], "store@1");
    let c_key = format!("privates/{}.st", ModelFile::load(&d.join("c.st")).unwrap().tensor_sha256());
    assert_eq!(out[0]["upload"]["key"], c_key.as_str());
    assert!(d.join("store").join(&c_key).is_file());
}

#[test]
fn help_states_the_store_timeout() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(lfrl_cloud::OPERATION_TIMEOUT, Duration::from_secs(15));
    for (command, flag) in [("upload", "--store"), ("download", "--store"), ("train", "--upload")] {
        let help = ok(&[command, "--help"], dir.path());
        // The flag's line in the options list (the usage line names it too).
        let text = help.rsplit(&format!("{flag} <URL>")).next().unwrap();
        let text = text.split("\n      --").next().unwrap();
        assert!(text.contains("gives up after 15 s"), "{command} {flag}: {text}");
    }
}

// ----- S3 (moto).

/// `lfrl args..` in `dir` with the AWS variables that reach `endpoint` with the test credentials.
fn lfrl_s3(args: &[&str], dir: &Path, endpoint: &str) -> Output {
    let mut command = crate::util::lfrl_command();
    for name in ["AWS_SESSION_TOKEN", "AWS_DEFAULT_REGION", "AWS_ENDPOINT", "AWS_PROFILE"] {
        command.env_remove(name);
    }
    command
        .args(args)
        .current_dir(dir)
        .env("AWS_ACCESS_KEY_ID", moto::ACCESS_KEY_ID)
        .env("AWS_SECRET_ACCESS_KEY", moto::SECRET_ACCESS_KEY)
        .env("AWS_REGION", "us-east-1")
        .env("AWS_ENDPOINT_URL", endpoint)
        .env("AWS_ALLOW_HTTP", "true")
        .output()
        .expect("run lfrl")
}

/// stdout and stderr of a command, checked for the test credentials.
fn no_secrets(out: &Output) -> String {
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!text.contains(moto::SECRET_ACCESS_KEY), "the secret in the output: {text}");
    assert!(!text.contains(moto::ACCESS_KEY_ID), "the key id in the output: {text}");
    text
}

/// A failed command: exit 1, one error line, no credentials; its stderr.
fn s3_fails(args: &[&str], dir: &Path, endpoint: &str) -> String {
    let out = lfrl_s3(args, dir, endpoint);
    no_secrets(&out);
    assert_eq!(out.status.code(), Some(1), "lfrl {args:?}: {out:?}");
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.starts_with("error: ") && stderr.trim_end().lines().count() == 1, "{stderr}");
    stderr
}

#[test]
fn upload_and_download_on_s3() {
    let server = moto::MotoServer::start();
    server.create_bucket("fleet");
    let endpoint = server.endpoint();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = train(d, "a.st", 1);
    let url = "s3://fleet/lab";

    let err = s3_fails(&["download", "--store", url, "--out", "g.st"], d, &endpoint);
    assert!(err.contains("the store s3://fleet/lab has no shared model yet"), "{err}");
    let err = s3_fails(&["upload", "a.st", "--store", "s3://no-such-bucket/lab"], d, &endpoint);
    assert!(err.contains("s3://no-such-bucket/lab"), "{err}");

    let out = lfrl_s3(&["upload", "a.st", "--store", url, "--json"], d, &endpoint);
    assert!(out.status.success(), "{}", no_secrets(&out));
    no_secrets(&out);
    let v = json_of(&out);
    assert_eq!(v["store"], url);
    assert_eq!(v["uploads"][0]["new"], true);
    let out = lfrl_s3(&["upload", "a.st", "--store", url, "--json"], d, &endpoint);
    assert_eq!(json_of(&out)["uploads"][0]["new"], false);

    let shared = fuse(d, &["a.st"], "shared.st");
    put_generation(url, &server.options(), 1, &shared);
    let out = lfrl_s3(&["download", "--store", &format!("{url}/"), "--out", "g.st", "--json"], d, &endpoint);
    assert!(out.status.success(), "{}", no_secrets(&out));
    assert_eq!(json_of(&out)["generation"], 1);
    assert_eq!(std::fs::read(d.join("g.st")).unwrap(), std::fs::read(&shared).unwrap());

    let out = lfrl_s3(
        &["train", "--env", "env2", "--steps", "300", "--eval-episodes", "0", "-q", "--json", "--out", "b.st"]
            .into_iter()
            .chain(["--run-dir", "r1", "--init", "s3://fleet/lab@latest", "--upload", url])
            .collect::<Vec<_>>(),
        d,
        &endpoint,
    );
    assert!(out.status.success(), "{}", no_secrets(&out));
    let v = json_of(&out);
    assert_eq!(v[0]["init"], "s3://fleet/lab@1");
    assert_eq!(v[0]["upload"]["new"], true);
    let store = Store::open_with(url, &server.options()).unwrap();
    assert_eq!(store.privates().unwrap().len(), 2);
    assert!(a.is_file());
}

#[test]
fn an_unreachable_store_fails_in_bounded_time_without_credentials() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = train(d, "a.st", 1);
    let closed = format!("http://127.0.0.1:{}", moto::free_port());
    for args in [
        vec!["upload", "a.st", "--store", "s3://fleet/lab"],
        vec!["download", "--store", "s3://fleet/lab", "--out", "g.st"],
    ] {
        let start = Instant::now();
        let err = s3_fails(&args, d, &closed);
        let took = start.elapsed();
        assert!(took < lfrl_cloud::OPERATION_TIMEOUT + Duration::from_secs(5), "{args:?} took {took:?}");
        assert!(err.contains("s3://fleet/lab"), "{err}");
    }
    assert!(!d.join("g.st").exists());
    // Without credentials: an immediate, clear error.
    let out = crate::util::lfrl_command()
        .args(["upload", "a.st", "--store", "s3://fleet/lab"])
        .current_dir(d)
        .env_remove("AWS_ACCESS_KEY_ID")
        .env_remove("AWS_SECRET_ACCESS_KEY")
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(err.contains("no credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"), "{err}");
    assert!(a.is_file());
}
