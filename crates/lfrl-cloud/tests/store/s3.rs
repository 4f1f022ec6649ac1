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

/// A TCP relay to an S3 server on a port of its own, that can be stopped (connections refused,
/// open ones cut), as a server that goes down, and started again on the same port.
struct Relay {
    port: u16,
    upstream: std::net::SocketAddr,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Relay {
    fn start(port: u16, upstream: std::net::SocketAddr) -> Relay {
        use std::sync::atomic::Ordering;
        let listener = std::net::TcpListener::bind(("127.0.0.1", port)).unwrap();
        listener.set_nonblocking(true).unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = std::sync::Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut pipes = Vec::new();
            while !flag.load(Ordering::SeqCst) {
                match listener.accept() {
                    Ok((client, _)) => {
                        let server = std::net::TcpStream::connect(upstream).unwrap();
                        for (from, to) in [(&client, &server), (&server, &client)] {
                            let (mut from, mut to) = (from.try_clone().unwrap(), to.try_clone().unwrap());
                            from.set_nonblocking(false).unwrap();
                            from.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
                            let flag = std::sync::Arc::clone(&flag);
                            pipes.push(std::thread::spawn(move || pipe(&mut from, &mut to, &flag)));
                        }
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
            pipes.into_iter().for_each(|p| p.join().unwrap());
        });
        Relay { port, upstream, stop, thread: Some(thread) }
    }

    /// Stop: the port refuses connections and open connections are closed.
    fn stop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            thread.join().unwrap();
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Copy `from` to `to` until either closes or `stop` is set, then close both.
fn pipe(from: &mut std::net::TcpStream, to: &mut std::net::TcpStream, stop: &std::sync::atomic::AtomicBool) {
    use std::io::{Read, Write};
    let mut buffer = [0u8; 16 * 1024];
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        match from.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) if to.write_all(&buffer[..n]).is_ok() => {}
            Ok(_) => break,
            Err(error) if matches!(error.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
    let _ = from.shutdown(std::net::Shutdown::Both);
    let _ = to.shutdown(std::net::Shutdown::Both);
}

/// Stops the relay at the first epoch of the fusion, and counts the epochs.
struct StopAtFirstEpoch<'a> {
    relay: Option<&'a mut Relay>,
    epochs: usize,
}

impl lfrl_fusion::FusionObserver for StopAtFirstEpoch<'_> {
    fn on_epoch(&mut self, _epoch: usize, _train: f64, _val: f64) {
        self.epochs += 1;
        if let Some(relay) = self.relay.take() {
            relay.stop();
        }
    }
}

/// The S3 server stops during a fusion: the publish fails, and the evolver's next evolution,
/// once the server is back, writes the fused bytes without fusing again (issue 24, item 12).
#[test]
fn a_publish_the_stopped_server_refused_is_written_again_without_fusing_again() {
    let server = MotoServer::start();
    server.create_bucket("fleet");
    let upstream: std::net::SocketAddr =
        server.endpoint().trim_start_matches("http://").parse().expect("moto's endpoint is 127.0.0.1:port");
    let port = moto::free_port();
    let mut relay = Relay::start(port, upstream);
    let mut options = server.options();
    options.s3.endpoint = Some(format!("http://127.0.0.1:{port}"));
    let store = Store::open_with("s3://fleet/lab", &options).unwrap();
    let sha = store.upload_private_model(&crate::fixture::trained_private(1)).unwrap().sha256;
    let config = lfrl_cloud::EvolveConfig {
        min_privates: 1,
        fusion: lfrl_fusion::FusionConfig { samples: 500, max_epochs: 2, patience: 0, ..Default::default() },
        threads: 1,
        admission: lfrl_cloud::AdmissionConfig::off(),
    };
    let mut evolver = lfrl_cloud::Evolver::new(&store, config);
    let mut observer = StopAtFirstEpoch { relay: Some(&mut relay), epochs: 0 };
    let started = Instant::now();
    let error = evolver.evolve(&mut observer).unwrap_err().to_string();
    assert!(error.contains("cannot write shared/000001.st"), "{error}");
    assert!(started.elapsed() < Duration::from_secs(60), "{:?}", started.elapsed());
    assert_eq!(evolver.unpublished(), Some(1));

    let _back = Relay::start(relay.port, relay.upstream);
    let mut counter = StopAtFirstEpoch { relay: None, epochs: 0 };
    let published = evolver.evolve(&mut counter).unwrap().published.expect("1G written");
    assert!(published.retried, "{published:?}");
    assert_eq!(counter.epochs, 0, "no second fusion");
    assert_eq!(published.fused, vec![sha]);
    assert_eq!(store.get_generation(1).unwrap().0, published.model);
}
