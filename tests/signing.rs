//! End-to-end tests of signed uploads (issue 29, "who uploaded it"): `lfrl robot keygen`,
//! `lfrl cloud enroll`, `upload --key`, `train --upload URL --key`, and the evolver's refusals
//! in an enrolled store. Every case runs on a folder store (`on_folder::*`) and on S3 (moto,
//! `on_s3::*`).

use std::path::{Path, PathBuf};
use std::process::Output;

use lfrl_cloud::{Key, OpenOptions, Store};

use crate::cloud::moto;

/// A store to test on, and a folder to run `lfrl` in.
struct Case {
    dir: tempfile::TempDir,
    url: String,
    /// The S3 server of an `s3://` store; killed on drop.
    server: Option<moto::MotoServer>,
}

impl Case {
    /// A folder store, `store` in the test's folder (not made yet).
    fn folder() -> Case {
        Case { dir: tempfile::tempdir().unwrap(), url: "store".to_string(), server: None }
    }

    /// `s3://fleet/signed` on a moto server of its own.
    fn s3() -> Case {
        let server = moto::MotoServer::start();
        server.create_bucket("fleet");
        Case { dir: tempfile::tempdir().unwrap(), url: "s3://fleet/signed".to_string(), server: Some(server) }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// `lfrl args..` in the test's folder, with the AWS variables of the S3 server, if any.
    fn lfrl(&self, args: &[&str]) -> Output {
        let mut command = crate::util::lfrl_command();
        command.args(args).current_dir(self.path());
        for name in ["AWS_SESSION_TOKEN", "AWS_DEFAULT_REGION", "AWS_ENDPOINT", "AWS_PROFILE"] {
            command.env_remove(name);
        }
        if let Some(server) = &self.server {
            command
                .env("AWS_ACCESS_KEY_ID", moto::ACCESS_KEY_ID)
                .env("AWS_SECRET_ACCESS_KEY", moto::SECRET_ACCESS_KEY)
                .env("AWS_REGION", "us-east-1")
                .env("AWS_ENDPOINT_URL", server.endpoint())
                .env("AWS_ALLOW_HTTP", "true");
        }
        let out = command.output().expect("run lfrl");
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(!text.contains(moto::SECRET_ACCESS_KEY), "the S3 secret in the output: {text}");
        for secret in self.secret_keys() {
            assert!(!text.contains(&secret), "a secret key in the output: {text}");
        }
        out
    }

    /// The base64 bodies of the secret keys made so far (`keys/`, `new/`).
    fn secret_keys(&self) -> Vec<String> {
        let mut secrets = Vec::new();
        for folder in ["keys", "new"] {
            let Ok(entries) = std::fs::read_dir(self.path().join(folder)) else { continue };
            for entry in entries.flatten() {
                if entry.path().extension().is_some_and(|e| e == "key") {
                    let text = std::fs::read_to_string(entry.path()).unwrap();
                    secrets.extend(text.lines().filter(|l| !l.starts_with("-----")).map(str::to_string));
                }
            }
        }
        secrets
    }

    /// Runs lfrl expecting success; its stdout.
    fn ok(&self, args: &[&str]) -> String {
        let out = self.lfrl(args);
        assert!(
            out.status.success(),
            "lfrl {args:?} failed: {}{}",
            String::from_utf8_lossy(&out.stderr),
            String::from_utf8_lossy(&out.stdout)
        );
        String::from_utf8(out.stdout).unwrap()
    }

    /// Runs lfrl expecting a refusal: exit 1, one line `error: ...`, no panic; its stderr.
    fn fails(&self, args: &[&str]) -> String {
        let out = self.lfrl(args);
        assert_eq!(out.status.code(), Some(1), "lfrl {args:?} should be refused: {out:?}");
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert!(!stderr.contains("panicked"), "lfrl {args:?} panicked: {stderr}");
        assert!(stderr.starts_with("error: ") && stderr.trim_end().lines().count() == 1, "{stderr}");
        stderr
    }

    /// `--json` output as JSON.
    fn json(&self, args: &[&str]) -> serde_json::Value {
        let text = self.ok(args);
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("lfrl {args:?}: not one JSON object ({e}):\n{text}"))
    }

    /// The store, opened by the test itself (on S3 with the server's settings).
    fn store(&self) -> Store {
        let options = match &self.server {
            Some(server) => server.options(),
            None => OpenOptions { create: true, ..OpenOptions::default() },
        };
        let url =
            if self.server.is_some() { self.url.clone() } else { self.path().join(&self.url).display().to_string() };
        Store::open_with(&url, &options).unwrap()
    }

    /// `lfrl robot keygen --robot NAME --out-dir keys`: the secret key file.
    fn keygen(&self, robot: &str) -> String {
        self.ok(&["robot", "keygen", "--robot", robot, "--out-dir", "keys"]);
        format!("keys/{robot}.key")
    }

    /// A store made (`cloud init`) that enrolls `robots`, each with a key made for it.
    fn enrolled(&self, robots: &[&str]) {
        self.ok(&["cloud", "init", "--store", &self.url]);
        for robot in robots {
            self.keygen(robot);
            let public = format!("keys/{robot}.pub");
            self.ok(&["cloud", "enroll", "--store", &self.url, "--robot", robot, "--public-key", &public]);
        }
    }

    /// Train a tiny private model into `name` (a few hundred steps).
    fn train(&self, name: &str, seed: u64) -> PathBuf {
        let seed = seed.to_string();
        let run_dir = format!("run-{name}");
        self.ok(&[
            "train",
            "--env",
            "env1",
            "--steps",
            "300",
            "--seed",
            &seed,
            "--eval-episodes",
            "0",
            "-q",
            "--out",
            name,
            "--run-dir",
            &run_dir,
        ]);
        self.path().join(name)
    }

    /// `lfrl cloud evolve --json` with a small fusion, every private that loads admitted
    /// untested (a few hundred steps do not navigate).
    fn evolve(&self) -> serde_json::Value {
        let url = &self.url;
        self.json(&[
            "cloud",
            "evolve",
            "--store",
            url,
            "--samples",
            "500",
            "--epochs",
            "2",
            "--admit-episodes",
            "0",
            "--json",
        ])
    }
}

/// The good path: keygen, enroll, a signed upload, an evolution that publishes 1G, and a status
/// that lists the robot (the open store before says it is open).
fn a_signed_upload_of_an_enrolled_robot_is_fused(case: &Case) {
    let url = &case.url;
    case.train("a.st", 1);
    case.ok(&["cloud", "init", "--store", url]);
    let status = case.ok(&["cloud", "status", "--store", url]);
    assert!(status.contains("robots: open (no robot enrolled: every upload is fused)"), "{status}");
    assert_eq!(case.json(&["cloud", "status", "--store", url, "--json"])["enrolled_robots"], serde_json::json!([]));

    let made = case.json(&["robot", "keygen", "--robot", "tb3-a", "--out-dir", "keys", "--json"]);
    let hex = made["public_key"].as_str().unwrap().to_string();
    assert_eq!(hex.len(), 64, "{made}");
    assert_eq!(made["key"], "keys/tb3-a.key");
    let text = std::fs::read_to_string(case.path().join("keys/tb3-a.key")).unwrap();
    assert!(text.starts_with("-----BEGIN PRIVATE KEY-----"), "PKCS#8 PEM");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(case.path().join("keys/tb3-a.key")).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "the secret key is its owner's only");
    }
    let again = case.fails(&["robot", "keygen", "--robot", "tb3-a", "--out-dir", "keys"]);
    assert!(again.contains("keys/tb3-a.key exists: --force replaces"), "{again}");
    assert_eq!(std::fs::read_to_string(case.path().join("keys/tb3-a.key")).unwrap(), text, "kept");

    let enroll = ["cloud", "enroll", "--store", url, "--robot", "tb3-a", "--public-key", "keys/tb3-a.pub"];
    let out = case.ok(&enroll);
    assert!(out.contains("robot tb3-a enrolled (robots/tb3-a.json), public key ") && out.contains(&hex), "{out}");
    assert!(case.ok(&enroll).contains("enrolled with this key already (robots/tb3-a.json): nothing written"));
    let record: serde_json::Value =
        serde_json::from_slice(&case.store().get(&Key::enrollment("tb3-a").unwrap(), 4096).unwrap()).unwrap();
    assert_eq!((record["format"].as_str(), record["public_key"].as_str()), (Some("lfrl-robot"), Some(hex.as_str())));

    let upload =
        case.json(&["upload", "a.st", "--store", url, "--robot", "tb3-a", "--key", "keys/tb3-a.key", "--json"]);
    let sha = upload["uploads"][0]["sha256"].as_str().unwrap().to_string();
    assert_eq!(upload["uploads"][0]["signed_by"], "tb3-a", "{upload}");
    let signature = case.store().get_signature(&sha).unwrap();
    assert_eq!((signature.format.as_str(), signature.robot.as_str()), ("lfrl-signature", "tb3-a"));
    assert_eq!(signature.public_key, hex);

    let evolution = case.evolve();
    assert_eq!(evolution["published"]["generation"], 1, "{evolution}");
    assert_eq!(evolution["published"]["fused"], serde_json::json!([sha]), "{evolution}");
    assert_eq!(evolution["refused"], serde_json::json!([]), "{evolution}");
    let status = case.ok(&["cloud", "status", "--store", url]);
    assert!(status.contains("robots: 1 enrolled (tb3-a): only their signed privates are fused"), "{status}");
    assert_eq!(
        case.json(&["cloud", "status", "--store", url, "--json"])["enrolled_robots"],
        serde_json::json!(["tb3-a"])
    );

    // Another key for an enrolled robot is refused without --force, replaced with it.
    case.ok(&["robot", "keygen", "--robot", "tb3-a", "--out-dir", "new", "--force"]);
    let other = ["cloud", "enroll", "--store", url, "--robot", "tb3-a", "--public-key", "new/tb3-a.pub"];
    let error = case.fails(&other);
    assert!(error.contains("robot tb3-a is enrolled with another key") && error.contains("--force"), "{error}");
    let replaced = case.json(&[&other[..], &["--force", "--json"]].concat());
    assert_eq!(
        (replaced["outcome"].as_str(), replaced["previous_public_key"].as_str()),
        (Some("replaced"), Some(hex.as_str()))
    );
    let error = case.fails(&["cloud", "enroll", "--store", url, "--robot", "tb3-b", "--public-key", "keys/tb3-a.key"]);
    assert!(error.contains("--public-key: key file keys/tb3-a.key: a secret key"), "{error}");
}

/// An unsigned upload into an enrolled store is refused, naming the robots and `--key`;
/// nothing is written.
fn an_unsigned_upload_to_an_enrolled_store_is_refused(case: &Case) {
    case.train("a.st", 2);
    case.enrolled(&["tb3-a", "tb3-b"]);
    for args in
        [vec!["upload", "a.st", "--store", &case.url], vec!["upload", "a.st", "--store", &case.url, "--robot", "tb3-a"]]
    {
        let error = case.fails(&args);
        assert!(
            error.contains(
                "cannot upload a.st: the store enrolls robots (2: tb3-a, tb3-b) and fuses only their signed privates: sign the upload with --key"
            ),
            "{error}"
        );
    }
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--key", "keys/tb3-a.key"]);
    assert!(error.contains("--key signs for a robot: give --robot NAME"), "{error}");
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-a", "--key", "keys/tb3-a.pub"]);
    assert!(error.contains("--key: key file keys/tb3-a.pub: a public key"), "{error}");
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-a", "--key", "keys/none.key"]);
    assert!(error.contains("--key: key file keys/none.key: cannot read it"), "{error}");
    assert!(case.store().privates().unwrap().is_empty(), "nothing written");
}

/// An upload signed by a key the store does not enroll is refused.
fn an_upload_signed_by_an_unenrolled_key_is_refused(case: &Case) {
    case.train("a.st", 3);
    case.enrolled(&["tb3-a"]);
    let stranger = case.keygen("stranger");
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-a", "--key", &stranger]);
    assert!(
        error.contains("robot tb3-a is enrolled with another key; this key is not enrolled in the store"),
        "{error}"
    );
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--robot", "stranger", "--key", &stranger]);
    assert!(
        error.contains("this key is not enrolled in the store, nor is robot stranger (enrolled: 1: tb3-a)"),
        "{error}"
    );
    assert!(case.store().privates().unwrap().is_empty(), "nothing written");
    assert!(case.store().list(lfrl_cloud::Area::Signatures).unwrap().is_empty());
}

/// Robot A's key signing for robot B's name is refused, at upload and, for a signature written
/// into the store by hand, by the evolver.
fn a_signature_from_one_robot_on_anothers_name_is_refused(case: &Case) {
    case.train("a.st", 4);
    case.enrolled(&["tb3-a", "tb3-b"]);
    let error = case.fails(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-b", "--key", "keys/tb3-a.key"]);
    assert!(
        error.contains("cannot upload a.st: robot tb3-b is enrolled with another key; this key is robot tb3-a's"),
        "{error}"
    );
    assert!(case.store().privates().unwrap().is_empty(), "nothing written");

    // Uploaded as robot A, then its signature replaced by one of robot B's key on A's name.
    let upload =
        case.json(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-a", "--key", "keys/tb3-a.key", "--json"]);
    let sha = upload["uploads"][0]["sha256"].as_str().unwrap().to_string();
    let store = case.store();
    let (_, bytes) = store.get_private(&sha).unwrap();
    let b = lfrl_cloud::RobotKey::read(&case.path().join("keys/tb3-b.key")).unwrap();
    let forged = lfrl_cloud::sign_private(&bytes, "tb3-a", &b);
    let key = Key::signature(&sha).unwrap();
    store.delete(&key).unwrap();
    store.put_create(&key, serde_json::to_vec(&forged).unwrap()).unwrap();
    let evolution = case.evolve();
    assert!(evolution["published"].is_null(), "{evolution}");
    assert_eq!(evolution["refused"][0]["reason"], "signed by a key robot tb3-a is not enrolled with", "{evolution}");
}

/// A signed private whose stored bytes get one byte changed (in its metadata: its tensors, so
/// its key, still hold) is refused by the evolver as tampered; nothing is published.
fn a_signed_private_changed_in_the_store_is_refused_by_evolve(case: &Case) {
    case.train("a.st", 5);
    case.enrolled(&["tb3-a"]);
    let upload =
        case.json(&["upload", "a.st", "--store", &case.url, "--robot", "tb3-a", "--key", "keys/tb3-a.key", "--json"]);
    let sha = upload["uploads"][0]["sha256"].as_str().unwrap().to_string();
    let store = case.store();
    let key = Key::private(&sha).unwrap();
    let mut bytes = store.get(&key, u64::MAX).unwrap();
    let at = bytes.windows(7).position(|w| w == b"\"tb3-a\"").expect("the robot in the metadata");
    bytes[at + 5] = b'b';
    store.delete(&key).unwrap();
    store.put_create(&key, bytes).unwrap();
    assert_eq!(store.get_private(&sha).unwrap().0.tensor_sha256(), sha, "it still loads, under its key");

    let evolution = case.evolve();
    assert!(evolution["published"].is_null(), "{evolution}");
    let reason = evolution["refused"][0]["reason"].as_str().unwrap();
    assert_eq!(reason, "its bytes are not the bytes robot tb3-a signed (tampered after signing)", "{evolution}");
    let status = case.ok(&["cloud", "status", "--store", &case.url]);
    assert!(status.contains("tampered after signing"), "{status}");
}

/// `train --upload URL --key K` with a key the store does not take fails before training and
/// creates nothing: no run folder, no model, no object.
fn train_with_a_wrong_key_fails_before_training(case: &Case) {
    case.enrolled(&["tb3-a"]);
    let stranger = case.keygen("stranger");
    let train = |key: &str, robot: &[&str]| {
        let mut args = vec!["train", "--env", "env1", "--steps", "300", "--eval-episodes", "0", "-q"];
        args.extend(["--out", "c.st", "--run-dir", "run-c", "--upload", &case.url, "--key", key]);
        args.extend_from_slice(robot);
        case.fails(&args)
    };
    let error = train(&stranger, &["--robot", "tb3-a"]);
    assert!(
        error.contains("the trained models would be refused: robot tb3-a is enrolled with another key; this key is not enrolled in the store"),
        "{error}"
    );
    assert!(train("keys/tb3-a.pub", &["--robot", "tb3-a"]).contains("--key: key file keys/tb3-a.pub: a public key"));
    assert!(train("keys/tb3-a.key", &[]).contains("--key signs for a robot: give --robot NAME"));
    assert!(!case.path().join("run-c").exists() && !case.path().join("c.st").exists(), "nothing made");
    assert!(case.store().privates().unwrap().is_empty());
    // Unsigned into the enrolled store: refused before step 0 too.
    let mut args = vec!["train", "--env", "env1", "--steps", "300", "--eval-episodes", "0", "-q"];
    args.extend(["--out", "c.st", "--run-dir", "run-c", "--upload", &case.url, "--robot", "tb3-a"]);
    assert!(case.fails(&args).contains("sign the upload with --key"));
    assert!(!case.path().join("run-c").exists());
    // The right key: trained, uploaded, signed.
    args.extend(["--key", "keys/tb3-a.key", "--json"]);
    let summary = case.json(&args);
    assert_eq!(summary[0]["upload"]["signed_by"], "tb3-a", "{summary}");
}

/// Each case as a test on a folder store and on S3.
macro_rules! on_every_store {
    ($($case:ident),* $(,)?) => {
        mod on_folder {
            $(#[test] fn $case() { super::$case(&super::Case::folder()) })*
        }
        mod on_s3 {
            $(#[test] fn $case() { super::$case(&super::Case::s3()) })*
        }
    };
}

on_every_store!(
    a_signed_upload_of_an_enrolled_robot_is_fused,
    an_unsigned_upload_to_an_enrolled_store_is_refused,
    an_upload_signed_by_an_unenrolled_key_is_refused,
    a_signature_from_one_robot_on_anothers_name_is_refused,
    a_signed_private_changed_in_the_store_is_refused_by_evolve,
    train_with_a_wrong_key_fails_before_training,
);
