//! What only S3 has: credentials, a bucket, endpoints that are closed or never answer. These
//! tests need `moto_server` and fail (they do not skip) without it.

use std::time::{Duration, Instant};

use lfrl_cloud::{OPERATION_TIMEOUT, OpenOptions, S3Settings, Store};

use crate::backend::Backend;
use crate::fixture::private;
use crate::moto::{self, MotoServer, SECRET_ACCESS_KEY};

/// Options that reach `endpoint` over plain HTTP with key `access_key_id` and the tests' secret.
fn plain_http(endpoint: String, access_key_id: &str) -> OpenOptions {
    let s3 = S3Settings {
        access_key_id: Some(access_key_id.to_string()),
        secret_access_key: Some(SECRET_ACCESS_KEY.to_string()),
        endpoint: Some(endpoint),
        allow_http: true,
        ..S3Settings::default()
    };
    OpenOptions { create: true, s3 }
}

#[test]
fn s3_needs_credentials_and_https_unless_allowed() {
    let no_credentials = OpenOptions::default();
    let error = Store::open_with("s3://fleet/lab", &no_credentials).unwrap_err().to_string();
    assert!(error.contains("no credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"), "{error}");
    let mut options = plain_http("http://127.0.0.1:1".into(), "AKIAEXAMPLE");
    (options.create, options.s3.allow_http) = (false, false);
    let error = Store::open_with("s3://fleet/lab", &options).unwrap_err().to_string();
    assert!(error.contains("set AWS_ALLOW_HTTP=true"), "{error}");
    assert!(!error.contains(SECRET_ACCESS_KEY) && !error.contains("AKIAEXAMPLE"), "{error}");
}

/// Another handle on the prefix with a trailing slash is the same store; the bucket's root,
/// which holds lab/.. but no store.json, is not a store.
#[test]
fn the_bucket_root_above_a_store_is_not_a_store() {
    let backend = Backend::s3();
    backend.store.upload_private_model(&private(1)).unwrap();
    let options = backend.options();
    let again = Store::open_with("s3://fleet/lab/", options).unwrap();
    assert_eq!(again.privates().unwrap(), vec![private(1).tensor_sha256()]);
    let error = Store::open_with("s3://fleet", options).unwrap_err().to_string();
    assert_eq!(error, "s3://fleet is not an lfrl store: it holds other files and no store.json");
}

#[test]
fn an_unreachable_endpoint_fails_within_the_timeout() {
    let closed = moto::free_port();
    let options = plain_http(format!("http://127.0.0.1:{closed}"), "AKIAUNREACHABLE");
    let start = Instant::now();
    let error = Store::open_with("s3://fleet/lab", &options).unwrap_err();
    let elapsed = start.elapsed();
    assert!(elapsed < OPERATION_TIMEOUT + Duration::from_secs(5), "took {elapsed:?}: {error}");
    assert!(elapsed < Duration::from_secs(60));
    let message = error.to_string();
    assert!(message.starts_with("store s3://fleet/lab: cannot read store.json: "), "{message}");
    assert!(!message.contains(SECRET_ACCESS_KEY) && !message.contains('\n'), "{message}");
}

#[test]
fn a_missing_bucket_is_named() {
    let server = MotoServer::start();
    let error = Store::open_with("s3://nobucket/lab", &server.options()).unwrap_err().to_string();
    assert!(error.contains("s3://nobucket/lab") && error.contains("the bucket does not exist"), "{error}");
}

#[test]
fn wrong_credentials_are_named_and_not_shown() {
    // Told to check credentials, moto knows none of the test's.
    let server = MotoServer::start_with_env(&[("INITIAL_NO_AUTH_ACTION_COUNT", "0")]);
    let options = server.options();
    let start = Instant::now();
    let error = Store::open_with("s3://fleet/lab", &options).unwrap_err().to_string();
    assert!(start.elapsed() < Duration::from_secs(60));
    assert!(error.contains("access denied (check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)"), "{error}");
    assert!(!error.contains(SECRET_ACCESS_KEY) && !error.contains(moto::ACCESS_KEY_ID), "{error}");
    assert!(!error.contains('\n'), "{error}");
}

#[test]
fn a_server_that_never_answers_fails_within_the_timeout() {
    // Accepts connections and never answers: the request timeout, not the connect one, ends it.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let port = listener.local_addr().unwrap().port();
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            let mut held = Vec::new();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok((connection, _)) = listener.accept() {
                    held.push(connection);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        let options = plain_http(format!("http://127.0.0.1:{port}"), "AKIASILENT");
        let start = Instant::now();
        let result = Store::open_with("s3://fleet/lab", &options);
        let elapsed = start.elapsed();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let error = result.unwrap_err().to_string();
        assert!(elapsed <= OPERATION_TIMEOUT + Duration::from_secs(5), "took {elapsed:?}: {error}");
        assert!(error.starts_with("store s3://fleet/lab: cannot read store.json: "), "{error}");
    });
}
