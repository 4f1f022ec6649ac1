//! `lfrl train --live [ADDR]`: a training run watched in Foxglove while it runs.
//!
//! The Foxglove SDK's WebSocket server (the `foxglove` crate, protocol `foxglove.sdk.v1`) offers
//! the topics of a `train --mcap` file ([`crate::mcap_log`]), with the same schemas and JSON
//! messages. Training runs tens of times faster than the robot drives, so an episode is shown
//! at the robot's speed (0.2 s a step, or `--live-speed` times faster): when a client is
//! connected and the last shown episode has finished playing, the next episode is recorded,
//! its messages stamped with the wall-clock times at which they will play, and a player thread
//! sends each at its time. Training never waits for the player; the episodes in between are
//! not shown. Every episode's numbers (`/episode`), the training metrics (`/train`) and the
//! final evaluation (`/eval`) go out at once. With no client connected nothing is recorded,
//! so training runs as fast as without `--live`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context as _, Result, anyhow};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use lfrl_sim::{Env, Step};
use serde_json::Value;

use crate::mcap_log::{Channel, Decision, Recorder, RunInfo, Sink};

/// `--live` without an address.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// How far ahead of now a shown episode starts playing, ns: its first messages are recorded
/// and queued by then.
const LEAD_NS: u64 = 100_000_000;

/// Topics whose messages go out when they are written (not at a shown episode's pace).
const IMMEDIATE: [&str; 3] = ["/episode", "/train", "/eval"];

/// `--live [ADDR]`: `PORT`, `HOST:PORT` or `[V6]:PORT` (a host name is refused: the address
/// is bound, not looked up).
pub fn parse_addr(text: &str) -> Result<SocketAddr, String> {
    if let Ok(port) = text.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    text.parse::<SocketAddr>()
        .map_err(|_| format!("{text:?} is not an address to listen on; give PORT or IP:PORT, e.g. {DEFAULT_ADDR}"))
}

/// `--live-speed X`: how many times faster than the robot's real speed a shown episode plays.
pub fn parse_speed(text: &str) -> Result<f64, String> {
    let speed: f64 = text.parse().map_err(|_| format!("{text:?} is not a number"))?;
    if !(speed.is_finite() && (0.01..=1000.0).contains(&speed)) {
        return Err(format!("{speed} is outside 0.01..=1000 (1 plays episodes at the robot's speed)"));
    }
    Ok(speed)
}

/// A message waiting for its time.
struct Queued {
    channel: Arc<RawChannel>,
    log_time: u64,
    data: Vec<u8>,
}

/// The live view's [`Sink`]: channels of the server's context; messages of a shown episode
/// queued for the player, the others sent at once.
pub struct LiveSink {
    context: Arc<Context>,
    channels: Vec<Arc<RawChannel>>,
    immediate: Vec<bool>,
    queue: mpsc::Sender<Queued>,
}

impl Sink for LiveSink {
    fn add_channel(&mut self, spec: &Channel) -> Result<u16> {
        let topic = spec.topic;
        let channel = self
            .context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(spec.schema_name, "jsonschema", spec.schema.to_vec()))
            .metadata(spec.metadata.clone())
            .build_raw()
            .map_err(|e| anyhow!("cannot offer {topic} to the live view: {e}"))?;
        let id = u16::try_from(self.channels.len()).context("too many live topics")?;
        self.channels.push(channel);
        self.immediate.push(IMMEDIATE.contains(&topic));
        Ok(id)
    }

    fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<()> {
        let index = usize::from(channel);
        let channel = &self.channels[index];
        if !channel.has_sinks() {
            return Ok(());
        }
        if self.immediate[index] {
            channel.log_with_meta(data, PartialMetadata::with_log_time(now_ns()));
        } else {
            // The player is gone only once the view is finishing; a message then is dropped.
            let _ = self.queue.send(Queued { channel: channel.clone(), log_time, data: data.to_vec() });
        }
        Ok(())
    }
}

impl LiveSink {
    /// Some client is subscribed to a topic of the shown episodes.
    fn watched(&self) -> bool {
        self.channels.iter().zip(&self.immediate).any(|(channel, &immediate)| !immediate && channel.has_sinks())
    }
}

/// A training run's live view: the server, the player thread and the run's recorder.
pub struct LiveView {
    recorder: Recorder<LiveSink>,
    server: Option<WebSocketServerHandle>,
    player: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    /// The current episode is being shown.
    showing: bool,
    /// When the last shown episode has finished playing, ns since the Unix epoch.
    busy_until: u64,
    url: String,
}

impl LiveView {
    /// Starts the server on `addr` and offers `info`'s run's topics; episodes play `speed`
    /// times faster than the robot drives.
    pub fn start(addr: SocketAddr, info: &RunInfo, speed: f64) -> Result<LiveView> {
        let context = Context::new();
        let server = WebSocketServer::new()
            .name(format!("lfrl train {}", info.arena.name))
            .bind(addr.ip().to_string(), addr.port())
            .context(&context)
            .start_blocking()
            .map_err(|error| match error {
                foxglove::FoxgloveError::Bind(io) if io.kind() == std::io::ErrorKind::AddrInUse => anyhow!(
                    "--live {addr}: the address is in use (another `lfrl train --live`, or a Foxglove bridge?); \
                     give another port, e.g. --live 127.0.0.1:8766"
                ),
                foxglove::FoxgloveError::Bind(io) => anyhow!("--live {addr}: cannot listen there: {io}"),
                other => anyhow!("--live {addr}: cannot start the live view: {other}"),
            })?;
        let url = format!("ws://{}:{}", addr.ip(), server.port());
        let (queue, incoming) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let player = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("lfrl-live".into())
                .spawn(move || play(&incoming, &stop))
                .context("cannot start the live view's player thread")?
        };
        let sink = LiveSink { context, channels: Vec::new(), immediate: Vec::new(), queue };
        let step_ns = (crate::mcap_log::STEP_NS as f64 / speed).round().max(1.0) as u64;
        // A client that connects during a shown episode sees the whole arena at once: every
        // shown state carries the walls (`/arena/static`).
        let recorder = Recorder::with_sink(sink, info, now_ns(), step_ns)?;
        Ok(LiveView { recorder, server: Some(server), player: Some(player), stop, showing: false, busy_until: 0, url })
    }

    /// The address to open in Foxglove (`ws://HOST:PORT`).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Whether the episode about to start is shown (then [`LiveView::begin`] and
    /// [`LiveView::step`] follow): a client is connected and the last shown one has played.
    pub fn wants_episode(&mut self, episode: u64) -> bool {
        self.showing = self.recorder.sink().watched() && now_ns() >= self.busy_until;
        if self.showing {
            self.recorder.number_next_episode(episode + 1);
        }
        self.showing
    }

    /// Whether the current episode is shown.
    pub fn showing(&self) -> bool {
        self.showing
    }

    /// A shown episode began with `env` just reset.
    pub fn begin(&mut self, env: &Env) {
        self.recorder.restart_clock(now_ns() + LEAD_NS);
        let _ = self.recorder.begin_episode(env, None);
    }

    /// A step of a shown episode.
    pub fn step(&mut self, env: &Env, action: usize, decision: &Decision, step: &Step) {
        let _ = self.recorder.step(env, action, decision, step);
        self.busy_until = self.recorder.time_ns();
    }

    /// An episode's `/episode` message (shown or not), ending at training's step `env_steps`.
    pub fn episode_report(&mut self, value: &Value, env_steps: u64) {
        let _ = self.recorder.episode_report(value, env_steps);
    }

    /// A `/train` message.
    pub fn train_metrics(&mut self, value: &Value) {
        let _ = self.recorder.train_metrics(value);
    }

    /// The final evaluation's `/eval` message.
    pub fn eval_report(&mut self, value: &Value) {
        let _ = self.recorder.eval_report(value);
    }

    /// Stops the player (what it has not played is dropped) and the server, waiting at most
    /// [`SHUTDOWN_WAIT`] for its connections to close: a client that never finished its
    /// handshake (an idle TCP connection) would otherwise hold the run open.
    pub fn finish(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(player) = self.player.take() {
            let _ = player.join();
        }
        if let Some(server) = self.server.take() {
            let shutdown = server.stop();
            let (done, finished) = mpsc::channel();
            let waiter = std::thread::Builder::new().name("lfrl-live-stop".into()).spawn(move || {
                shutdown.wait_blocking();
                let _ = done.send(());
            });
            if waiter.is_ok() {
                let _ = finished.recv_timeout(SHUTDOWN_WAIT);
            }
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(server) = self.server.take() {
            drop(server.stop());
        }
    }
}

/// The longest a finished run waits for the live view's connections to close.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(2);

/// The player: sends each queued message at its log time, until `stop` or the queue closes.
fn play(incoming: &mpsc::Receiver<Queued>, stop: &AtomicBool) {
    const TICK: Duration = Duration::from_millis(50);
    while !stop.load(Ordering::Relaxed) {
        let message = match incoming.recv_timeout(TICK) {
            Ok(message) => message,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => return,
        };
        loop {
            let now = now_ns();
            if now >= message.log_time {
                break;
            }
            if stop.load(Ordering::Relaxed) {
                return;
            }
            std::thread::sleep(Duration::from_nanos(message.log_time - now).min(TICK));
        }
        message.channel.log_with_meta(&message.data, PartialMetadata::with_log_time(message.log_time));
    }
}

/// Now, ns since the Unix epoch.
fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}
