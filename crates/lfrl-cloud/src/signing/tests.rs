use lfrl_fusion::{FusionConfig, NoObserver};
use lfrl_rl::{PrivateOrigin, Provenance};

use super::*;
use crate::{EvolveConfig, evolve};

/// A small private that fuses, recording `robot`.
fn private(seed: u64, robot: Option<&str>) -> ModelFile {
    let origin = PrivateOrigin { robot: robot.map(str::to_string), ..PrivateOrigin::default() };
    let mut model =
        ModelFile::builder().hidden(&[16]).env_steps(1000).seed(seed).provenance(Provenance::Private(origin)).build();
    let last = model.params.n_layers() - 1;
    model.params.biases_mut(last).iter_mut().for_each(|b| *b = *b * 4.0 + 3.0);
    model.meta.reward_scale = Some(0.01);
    model
}

/// A `memory://` store made with the simulator's spec.
fn store() -> Store {
    let store = Store::open("memory://").unwrap();
    store.init(&StoreSpec::of(&private(0, None))).unwrap();
    store
}

fn config() -> EvolveConfig {
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, seed: 3, ..FusionConfig::default() };
    EvolveConfig { min_privates: 1, fusion, threads: 1, admission: crate::AdmissionConfig::off() }
}

#[test]
fn a_signature_verifies_and_fails_for_a_flipped_byte_another_key_or_another_robot() {
    let key = RobotKey::generate().unwrap();
    let other = RobotKey::generate().unwrap();
    assert_ne!(key.public_key(), other.public_key(), "two keys drawn from the OS differ");
    let bytes = private(1, Some("tb3-a")).to_bytes().unwrap();
    let record = sign_private(&bytes, "tb3-a", &key);
    assert_eq!(record.public_key, key.public_key().to_hex());
    assert_eq!((record.public_key.len(), record.file_sha256.len(), record.signature.len()), (64, 64, 128));
    verify(&record, &bytes).unwrap();

    // One byte of the file changed (in its metadata or its tensors).
    for at in [20, bytes.len() / 2, bytes.len() - 1] {
        let mut flipped = bytes.clone();
        flipped[at] ^= 1;
        let error = verify(&record, &flipped).unwrap_err();
        assert!(error.contains("not the bytes robot tb3-a signed (tampered after signing)"), "{error}");
    }
    // The record says the key is A's, another key signed: the signature does not verify.
    let by_other = sign_private(&bytes, "tb3-a", &other);
    let forged = SignatureRecord { public_key: key.public_key().to_hex(), ..by_other.clone() };
    assert!(verify(&forged, &bytes).unwrap_err().contains("does not verify"));
    verify(&by_other, &bytes).unwrap();
    // Robot A's signature given as robot B's.
    let renamed = SignatureRecord { robot: "tb3-b".to_string(), ..record.clone() };
    assert!(verify(&renamed, &bytes).unwrap_err().contains("does not verify"));
    // The file's hash rewritten to match other bytes: the signature is of the first.
    let mut flipped = bytes.clone();
    flipped[20] ^= 1;
    let rehashed = SignatureRecord { file_sha256: hex(&sha256(&flipped)), ..record.clone() };
    assert!(verify(&rehashed, &flipped).unwrap_err().contains("does not verify"));
    let mut signature = record.signature.clone().into_bytes();
    signature[0] = if signature[0] == b'0' { b'1' } else { b'0' };
    let altered = SignatureRecord { signature: String::from_utf8(signature).unwrap(), ..record.clone() };
    assert!(verify(&altered, &bytes).unwrap_err().contains("does not verify"));
    let malformed = SignatureRecord { signature: "00".to_string(), ..record };
    assert!(verify(&malformed, &bytes).unwrap_err().contains("128 hex digits"));
}

#[test]
fn keys_read_back_from_pem_and_the_wrong_kind_is_refused() {
    let key = RobotKey::generate().unwrap();
    let secret = key.to_pem().unwrap();
    assert!(secret.starts_with("-----BEGIN PRIVATE KEY-----\n"), "{}", secret.as_str());
    let public = key.public_key().to_pem();
    assert!(public.starts_with("-----BEGIN PUBLIC KEY-----\n"), "{public}");
    let read = RobotKey::from_pem(&secret, "a.key").unwrap();
    assert_eq!(read.public_key(), key.public_key());
    assert_eq!(PublicKey::from_pem(&public, "a.pub").unwrap(), key.public_key());
    assert_eq!(PublicKey::from_hex(&key.public_key().to_hex()), Some(key.public_key()));
    assert!(!format!("{read:?}").contains(secret.lines().nth(1).unwrap()), "Debug shows no secret");

    let error = RobotKey::from_pem(&public, "a.pub").unwrap_err().to_string();
    assert!(error.starts_with("key file a.pub: a public key"), "{error}");
    let error = PublicKey::from_pem(&secret, "a.key").unwrap_err().to_string();
    assert!(error.starts_with("key file a.key: a secret key"), "{error}");
    assert!(!error.contains(secret.lines().nth(1).unwrap()), "{error}");
    for garbage in ["", "hello", "ssh-ed25519 AAAA robot"] {
        let error = RobotKey::from_pem(garbage, "x").unwrap_err().to_string();
        assert!(error.contains("not a PEM key file"), "{error}");
    }
    let rsa = "-----BEGIN RSA PRIVATE KEY-----\nMIIB\n-----END RSA PRIVATE KEY-----\n";
    assert!(RobotKey::from_pem(rsa, "x").unwrap_err().to_string().contains("\"RSA PRIVATE KEY\""));
    let truncated = secret.replace(secret.lines().nth(1).unwrap(), "MC4CAQAwBQYDK2VwBCIEI");
    assert!(RobotKey::from_pem(&truncated, "x").unwrap_err().to_string().contains("not an ed25519 secret key"));

    let dir = tempfile::tempdir().unwrap();
    let error = RobotKey::read(&dir.path().join("missing.key")).unwrap_err().to_string();
    assert!(error.contains("missing.key: cannot read it"), "{error}");
    assert!(PublicKey::read(dir.path()).unwrap_err().to_string().contains("not a regular file"));
}

#[test]
fn uploads_into_an_enrolled_store_must_be_signed_by_their_robots_enrolled_key() {
    let store = store();
    let (a, b, stranger) =
        (RobotKey::generate().unwrap(), RobotKey::generate().unwrap(), RobotKey::generate().unwrap());
    // Open: unsigned and signed uploads are taken, a signature is stored.
    store.upload_private_model(&private(1, Some("tb3-a"))).unwrap();
    let signed = store.upload_private_model_signed(&private(2, Some("tb3-a")), Some(&a)).unwrap();
    assert_eq!(signed.signed_by.as_deref(), Some("tb3-a"));
    assert_eq!(store.get_signature(&signed.sha256).unwrap().robot, "tb3-a");

    assert_eq!(store.enroll("tb3-a", &a.public_key(), false).unwrap(), EnrollOutcome::Enrolled);
    assert_eq!(store.enroll("tb3-a", &a.public_key(), false).unwrap(), EnrollOutcome::AlreadyEnrolled);
    assert_eq!(store.enroll("tb3-b", &b.public_key(), false).unwrap(), EnrollOutcome::Enrolled);
    let error = store.enroll("tb3-a", &stranger.public_key(), false).unwrap_err().to_string();
    assert!(error.contains("robot tb3-a is enrolled with another key"), "{error}");
    let error = store.enroll("tb3-c", &a.public_key(), false).unwrap_err().to_string();
    assert!(error.contains("this key is robot tb3-a's already"), "{error}");
    assert!(store.enroll("robot 7", &stranger.public_key(), false).is_err());
    assert_eq!(
        store.enrolled_robots().unwrap().iter().map(|r| r.robot.as_str()).collect::<Vec<_>>(),
        ["tb3-a", "tb3-b"]
    );

    let before = store.privates().unwrap();
    let model = private(3, Some("tb3-a"));
    let refused = |key: Option<&RobotKey>, model: &ModelFile| {
        store.upload_private_model_signed(model, key).unwrap_err().to_string()
    };
    let error = refused(None, &model);
    assert!(error.contains("the store enrolls robots (2: tb3-a, tb3-b)") && error.contains("--key"), "{error}");
    let error = refused(Some(&stranger), &model);
    assert!(
        error.contains("robot tb3-a is enrolled with another key; this key is not enrolled in the store"),
        "{error}"
    );
    let error = refused(Some(&a), &private(3, Some("tb3-b")));
    assert!(error.contains("robot tb3-b is enrolled with another key; this key is robot tb3-a's"), "{error}");
    let error = refused(Some(&a), &private(3, None));
    assert!(error.contains("--key signs for a robot: give --robot NAME"), "{error}");
    let error = refused(Some(&a), &private(3, Some("tb3-z")));
    assert!(error.contains("robot tb3-z is not enrolled in the store (2: tb3-a, tb3-b); this key is robot tb3-a's"));
    assert_eq!(store.privates().unwrap(), before, "nothing written");
    assert!(store.list(Area::Signatures).unwrap().len() == 1);

    let outcome = store.upload_private_model_signed(&model, Some(&a)).unwrap();
    assert!(outcome.new && outcome.signed_by.as_deref() == Some("tb3-a"), "{outcome:?}");
}

#[test]
fn the_evolver_of_an_enrolled_store_fuses_only_privates_signed_by_their_robots() {
    let store = store();
    let (a, b) = (RobotKey::generate().unwrap(), RobotKey::generate().unwrap());
    // Uploaded while the store was open: one unsigned, one signed by a key tb3-a is not enrolled with.
    let unsigned = store.upload_private_model(&private(1, Some("tb3-a"))).unwrap().sha256;
    let by_b = store.upload_private_model_signed(&private(2, Some("tb3-a")), Some(&b)).unwrap().sha256;
    store.enroll("tb3-a", &a.public_key(), false).unwrap();
    // Signed by the right key, then one byte of its metadata changed in the store.
    let good = store.upload_private_model_signed(&private(3, Some("tb3-a")), Some(&a)).unwrap().sha256;
    let tampered = store.upload_private_model_signed(&private(4, Some("tb3-a")), Some(&a)).unwrap().sha256;
    let key = Key::private(&tampered).unwrap();
    let mut bytes = store.get(&key, u64::MAX).unwrap();
    let at = bytes.windows(5).position(|w| w == b"tb3-a").expect("the robot is in the metadata");
    bytes[at + 4] = b'b';
    store.delete(&key).unwrap();
    store.put_create(&key, bytes).unwrap();
    let (model, _) = store.get_private(&tampered).unwrap();
    assert_eq!(model.tensor_sha256(), tampered, "the tensors, hence the key, still hold");

    let evolution = evolve(&store, &config(), &mut NoObserver).unwrap();
    let published = evolution.published.clone().unwrap_or_else(|| panic!("the good private is fused: {evolution:?}"));
    assert_eq!(published.fused, [good]);
    let reason = |sha: &str| evolution.refused.iter().find(|r| r.sha256 == sha).map(|r| r.reason.clone()).unwrap();
    assert!(reason(&unsigned).starts_with("unsigned: the store enrolls robots"), "{}", reason(&unsigned));
    assert_eq!(reason(&by_b), "signed by a key robot tb3-a is not enrolled with");
    assert!(reason(&tampered).contains("tampered after signing"), "{}", reason(&tampered));
    assert_eq!(store.get_refusal(&tampered).unwrap().reason, reason(&tampered));

    // A signed upload of the refused unsigned private writes its signature and lifts the refusal.
    let again = store.upload_private_model_signed(&private(1, Some("tb3-a")), Some(&a)).unwrap();
    assert!(again.lifted && !again.new && again.signed_by.as_deref() == Some("tb3-a"), "{again:?}");
    let evolution = evolve(&store, &config(), &mut NoObserver).unwrap();
    assert_eq!(evolution.published.map(|p| p.fused), Some(vec![unsigned]));
}

#[test]
fn enrollment_needs_a_store_and_reads_back_checked() {
    let empty = Store::open("memory://").unwrap();
    let key = RobotKey::generate().unwrap();
    let error = empty.enroll("tb3-a", &key.public_key(), false).unwrap_err().to_string();
    assert!(error.contains("is no store yet") && error.contains("lfrl cloud init"), "{error}");
    let store = store();
    assert!(!store.enrollments().unwrap().is_enrolled());
    store.put_create(&Key::enrollment("tb3-x").unwrap(), b"{}".to_vec()).unwrap();
    let enrollments = store.enrollments().unwrap();
    assert!(
        enrollments.is_enrolled() && enrollments.robots.is_empty(),
        "a damaged enrollment still makes the store enrolled"
    );
    assert_eq!(enrollments.damaged[0].key, "robots/tb3-x.json");
    assert_eq!(store.enroll("tb3-x", &key.public_key(), false).unwrap(), EnrollOutcome::Enrolled, "it is replaced");
    let other = RobotKey::generate().unwrap();
    let outcome = store.enroll("tb3-x", &other.public_key(), true).unwrap();
    assert_eq!(outcome, EnrollOutcome::Replaced { previous: key.public_key() });
    assert_eq!(store.get_enrollment("tb3-x").unwrap().public_key, other.public_key());
}
