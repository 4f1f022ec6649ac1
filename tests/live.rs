//! `lfrl train --live`: a WebSocket client speaking Foxglove's protocol (`foxglove.sdk.v1`)
//! connects to a real training process, reads the server's info and channel advertisements,
//! subscribes to `/scan` and receives scans.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use crate::util::fails;

/// Kills the training process however the test ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The next JSON text message (skipping binary ones), within `deadline`.
fn next_text(socket: &mut WebSocket<MaybeTlsStream<std::net::TcpStream>>, deadline: Instant) -> Value {
    while Instant::now() < deadline {
        match socket.read().expect("the server keeps the connection") {
            Message::Text(text) => return serde_json::from_str(&text).expect("a JSON text message"),
            _ => continue,
        }
    }
    panic!("no text message from the live view in time");
}

#[test]
fn a_foxglove_client_connects_subscribes_to_scan_and_receives_scans() {
    let dir = tempfile::tempdir().unwrap();
    // Port 0: the system picks a free one, and the tool says which.
    let child = crate::util::lfrl_command()
        .args(["train", "--env", "env1", "--steps", "2000000", "--eval-episodes", "0", "--quiet"])
        .args(["--run-dir", "run", "--live", "127.0.0.1:0", "--live-speed", "50"])
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("lfrl runs");
    let mut child = Killed(child);
    let mut stderr = BufReader::new(child.0.stderr.take().unwrap());
    let mut line = String::new();
    stderr.read_line(&mut line).unwrap();
    let url = line
        .split_whitespace()
        .find(|word| word.starts_with("ws://"))
        .unwrap_or_else(|| panic!("the live view's address is printed first: {line:?}"))
        .to_string();
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");

    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut socket, response) = tungstenite::connect(request).expect("the live view accepts a connection");
    assert_eq!(response.headers()["Sec-WebSocket-Protocol"], "foxglove.sdk.v1");
    if let MaybeTlsStream::Plain(stream) = socket.get_mut() {
        stream.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    }
    let deadline = Instant::now() + Duration::from_secs(120);

    let info = next_text(&mut socket, deadline);
    assert_eq!(info["op"], "serverInfo", "{info}");
    assert!(info["name"].as_str().unwrap().contains("env1"), "{info}");
    // Advertisements until every topic is known.
    let mut channels = std::collections::BTreeMap::new();
    while channels.len() < crate::mcap::TOPICS.len() {
        let message = next_text(&mut socket, deadline);
        if message["op"] == "advertise" {
            for channel in message["channels"].as_array().unwrap() {
                channels.insert(channel["topic"].as_str().unwrap().to_string(), channel.clone());
            }
        }
    }
    for (topic, schema) in crate::mcap::TOPICS {
        let channel = &channels[topic];
        assert_eq!(channel["schemaName"], schema, "{channel}");
        assert_eq!(channel["encoding"], "json", "{channel}");
        assert_eq!(channel["schemaEncoding"], "jsonschema", "{channel}");
    }
    let scan_channel = channels["/scan"]["id"].as_u64().unwrap();
    let subscribe = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": scan_channel}]});
    socket.send(Message::Text(subscribe.to_string().into())).unwrap();

    // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), the JSON payload.
    let mut scans = Vec::new();
    while scans.len() < 6 {
        assert!(Instant::now() < deadline, "no scans from the live view in time");
        let Message::Binary(data) = socket.read().expect("the server keeps the connection") else { continue };
        assert_eq!(data[0], 1, "a message data frame");
        assert_eq!(u32::from_le_bytes(data[1..5].try_into().unwrap()), 7);
        let log_time = u64::from_le_bytes(data[5..13].try_into().unwrap());
        let scan: Value = serde_json::from_slice(&data[13..]).expect("a JSON scan");
        scans.push((log_time, scan));
    }
    for (log_time, scan) in &scans {
        assert_eq!(scan["frame_id"], "base_scan");
        let ranges = scan["ranges"].as_array().unwrap();
        assert_eq!(ranges.len(), 24);
        assert!(ranges.iter().all(|r| (0.0..=3.5).contains(&r.as_f64().unwrap())), "{scan}");
        // The in-message timestamp is the log time: wall-clock time, as a live source has.
        let stamp =
            scan["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + scan["timestamp"]["nsec"].as_u64().unwrap();
        assert_eq!(stamp, *log_time);
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
        assert!(log_time.abs_diff(now) < 120_000_000_000, "log time {log_time} is not about now ({now})");
    }
    // The scans come in time order at the shown episode's pace: 0.2 s / 50 apart in log time
    // (a new shown episode starts its clock afresh).
    let times: Vec<u64> = scans.iter().map(|s| s.0).collect();
    assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
    assert!(times.windows(2).filter(|w| w[1] - w[0] == 4_000_000).count() >= 3, "{times:?}");
}

#[test]
fn live_on_a_port_in_use_says_so_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let err = fails(
        &["train", "--env", "env1", "--steps", "1000", "--quiet", "--run-dir", "run", "--live", &addr],
        dir.path(),
    );
    assert!(err.contains(&format!("--live {addr}: the address is in use")), "{err}");
    assert!(!dir.path().join("run").exists(), "no run folder is made");
    let err = fails(&["train", "--env", "env1", "--live", "localhost:80"], dir.path());
    assert!(err.contains("is not an address to listen on"), "{err}");
    let err = fails(&["train", "--env", "env1", "--live", "--live-speed", "0"], dir.path());
    assert!(err.contains("outside 0.01..=1000"), "{err}");
}
