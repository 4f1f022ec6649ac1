//! A real S3 server for tests: moto (`pip install "moto[server]"`), started on 127.0.0.1 at a
//! free port and killed when the [`MotoServer`] is dropped.
//!
//! Other test crates can use it with `#[path = "../../lfrl-cloud/tests/support/moto.rs"] mod moto;`.

#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use lfrl_cloud::{OpenOptions, S3Settings};

/// Access key the tests sign with (moto accepts any unless told to check).
pub const ACCESS_KEY_ID: &str = "AKIALFRLTESTKEY00001";
/// Secret the tests sign with.
pub const SECRET_ACCESS_KEY: &str = "lfrl-test-secret-do-not-print";

/// Longest wait for the server to answer after it was started.
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// A running `moto_server`; dropping it kills the process.
pub struct MotoServer {
    child: Child,
    port: u16,
    log: tempfile::NamedTempFile,
}

impl MotoServer {
    /// Start a server and wait until it answers.
    ///
    /// # Panics
    /// If `moto_server` is not on `PATH` (the message says how to install it) or does not
    /// answer within a minute.
    pub fn start() -> MotoServer {
        MotoServer::start_with_env(&[])
    }

    /// [`MotoServer::start`] with extra environment variables for the server, e.g.
    /// `INITIAL_NO_AUTH_ACTION_COUNT=0` to make it check credentials.
    pub fn start_with_env(env: &[(&str, &str)]) -> MotoServer {
        let mut last_log = String::new();
        for _attempt in 0..3 {
            let port = free_port();
            let log = tempfile::NamedTempFile::new().expect("temporary log file");
            let mut command = Command::new("moto_server");
            command
                .args(["-H", "127.0.0.1", "-p", &port.to_string()])
                .stdin(Stdio::null())
                .stdout(log.reopen().expect("log file"))
                .stderr(log.reopen().expect("log file"));
            for (name, value) in env {
                command.env(name, value);
            }
            let child = match command.spawn() {
                Ok(child) => child,
                Err(error) if error.kind() == std::io::ErrorKind::NotFound => panic!(
                    "moto_server is not on PATH: the S3 tests need it, install it with \
                     `python3 -m pip install \"moto[server]\"`"
                ),
                Err(error) => panic!("cannot start moto_server: {error}"),
            };
            let mut server = MotoServer { child, port, log };
            if server.wait_until_up() {
                return server;
            }
            last_log = std::fs::read_to_string(server.log.path()).unwrap_or_default();
        }
        panic!("moto_server did not answer on 127.0.0.1; its log:\n{last_log}");
    }

    /// Whether the server answers HTTP before [`START_TIMEOUT`] (false when it exited).
    fn wait_until_up(&mut self) -> bool {
        let start = Instant::now();
        while start.elapsed() < START_TIMEOUT {
            if let Ok(Some(_status)) = self.child.try_wait() {
                return false;
            }
            if self.request("GET", "/").is_ok() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }

    /// `http://127.0.0.1:PORT`.
    pub fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Create a bucket (an unsigned `PUT /bucket`, which moto accepts).
    pub fn create_bucket(&self, bucket: &str) {
        let status = self.request("PUT", &format!("/{bucket}")).expect("moto answers");
        assert_eq!(status, 200, "creating bucket {bucket}");
    }

    /// Settings that reach this server with the test credentials.
    pub fn settings(&self) -> S3Settings {
        S3Settings {
            access_key_id: Some(ACCESS_KEY_ID.to_string()),
            secret_access_key: Some(SECRET_ACCESS_KEY.to_string()),
            session_token: None,
            region: Some("us-east-1".to_string()),
            endpoint: Some(self.endpoint()),
            allow_http: true,
        }
    }

    /// Open options with [`MotoServer::settings`].
    pub fn options(&self) -> OpenOptions {
        OpenOptions { create: true, s3: self.settings() }
    }

    /// The status code of a bodiless request.
    fn request(&self, method: &str, path: &str) -> std::io::Result<u16> {
        let mut stream = TcpStream::connect(("127.0.0.1", self.port))?;
        stream.set_read_timeout(Some(Duration::from_secs(10)))?;
        write!(
            stream,
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            self.port
        )?;
        let mut response = String::new();
        stream.read_to_string(&mut response)?;
        let status = response.split_whitespace().nth(1).and_then(|code| code.parse().ok());
        status.ok_or_else(|| std::io::Error::other(format!("not an HTTP answer: {response:?}")))
    }
}

impl Drop for MotoServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A port on 127.0.0.1 that nothing listens on (at the time of the call).
pub fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    listener.local_addr().expect("local address").port()
}
