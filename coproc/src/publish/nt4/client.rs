//! The NT4 connection: WebSocket handshake (4.1, falling back to 4.0), publish, announce, time
//! sync, pings, and the reconnect loop. Runs on its own thread ([`super::NtHandle`]); nothing
//! here is ever called from the pose path.

use std::collections::VecDeque;
use std::io::ErrorKind;
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, TryRecvError};
use phil_wire::{PoseEstimate, ServiceHealth};
use serde_json::{Value as Json, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message as WsMessage, WebSocket};

use super::msgpack::{self, Value};
use super::timesync::TimeSync;
use super::topics::{ClientState, Layout, Rates};
use super::{Shared, Update};
use crate::runtime::clock::monotonic_us;
use crate::runtime::config::NtConfig;
use crate::runtime::logging::Log;

pub const PROTOCOL_V41: &str = "v4.1.networktables.first.wpi.edu";
/// NT 4.0's subprotocol: offered (in the request header below) as the fallback, never matched.
#[allow(dead_code)]
pub const PROTOCOL_V40: &str = "networktables.first.wpi.edu";

/// How long the thread sleeps between looks at the updates and the socket. It is paced, never
/// woken per pose: the publish process shares the pose path's core, where a wake-up per pose
/// would cost it a futex call and this thread a context switch (and crossbeam's spin) each time.
/// NT subscribers get values every 100 ms by default, so 5 ms more is nothing to them.
const POLL: Duration = Duration::from_millis(5);
/// ... and while a time-sync reply is due: its arrival time is the measurement, so it is read
/// within this of arriving (a reply read 5 ms late would look like a 5 ms round trip).
const POLL_SYNC: Duration = Duration::from_micros(100);
/// How long a time-sync reply is waited for that closely.
const SYNC_REPLY_WAIT: Duration = Duration::from_millis(20);
/// Time-sync exchanges: a quick burst after connecting, then one a second.
const SYNC_BURST: u32 = 5;
const SYNC_BURST_PERIOD: Duration = Duration::from_millis(50);
const SYNC_PERIOD: Duration = Duration::from_secs(1);
/// Exchanges the lowest-RTT choice is made over (≈ 10 s at one a second).
const SYNC_WINDOW: usize = 10;
/// WebSocket pings (4.1 only; 4.0 servers may not answer them).
const PING_PERIOD: Duration = Duration::from_secs(1);
/// Updates held while connected but not yet announced / synced; the oldest go first.
const PENDING_MAX: usize = 256;

/// Why a connection ended.
enum Exit {
    /// The publish process dropped its end of the channel: stop.
    Stop,
    Lost(String),
}

/// The client thread: connects, serves, reconnects with backoff, until the channel closes.
pub(super) fn run(
    cfg: NtConfig,
    server: String,
    rx: Receiver<Update>,
    shared: Arc<Shared>,
    log: Log,
) {
    let layout = Layout::new(&cfg.table, &cfg.limelight_table);
    let initial = Duration::from_millis(cfg.reconnect_backoff_initial_ms);
    let max = Duration::from_millis(cfg.reconnect_backoff_max_ms);
    let mut backoff = initial;
    let mut rates = Rates::default();
    let mut failures: u64 = 0;
    loop {
        match connect(&cfg, &server) {
            Ok((ws, v41)) => {
                let n = shared.connects.fetch_add(1, Ordering::Relaxed) + 1;
                log.say(format_args!(
                    "nt: connected to {server} ({}), connection {n}",
                    if v41 { "NT 4.1" } else { "NT 4.0" }
                ));
                failures = 0;
                backoff = initial;
                let mut conn = Conn::new(ws, v41, &layout, &cfg);
                match conn.serve(&rx, &shared, &mut rates) {
                    Exit::Stop => return,
                    Exit::Lost(why) => {
                        log.say(format_args!("nt: connection to {server} lost: {why}"))
                    }
                }
            }
            Err(why) => {
                failures += 1;
                // The first failure and then every 30th: an absent server must not flood the log.
                if failures == 1 || failures.is_multiple_of(30) {
                    log.say(format_args!(
                        "nt: cannot connect to {server}: {why} (attempt {failures}, retrying)"
                    ));
                }
            }
        }
        // Back off, draining the channel so the publish process never sees it full for long.
        let until = Instant::now() + backoff;
        loop {
            loop {
                match rx.try_recv() {
                    Ok(u) => {
                        if let Update::Pose(_) = u {
                            rates.on_pose();
                        }
                        shared.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return,
                }
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            std::thread::sleep(left.min(POLL));
        }
        backoff = (backoff * 2).min(max);
    }
}

/// TCP connect (bounded), then the WebSocket handshake (bounded by read/write timeouts).
fn connect(cfg: &NtConfig, server: &str) -> Result<(WebSocket<TcpStream>, bool), String> {
    let timeout = Duration::from_millis(cfg.connect_timeout_ms);
    let addrs: Vec<_> = server
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve: {e}"))?
        .collect();
    let mut last_err = String::from("no address");
    let mut stream = None;
    for a in &addrs {
        match TcpStream::connect_timeout(a, timeout) {
            Ok(s) => {
                stream = Some(s);
                break;
            }
            Err(e) => last_err = e.to_string(),
        }
    }
    let stream = stream.ok_or(last_err)?;
    let _ = stream.set_nodelay(true);
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|_| stream.set_write_timeout(Some(timeout)))
        .map_err(|e| e.to_string())?;
    let url = format!("ws://{server}/nt/{}", cfg.client_name);
    let mut req = url.into_client_request().map_err(|e| e.to_string())?;
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static("v4.1.networktables.first.wpi.edu, networktables.first.wpi.edu"),
    );
    let ws_config = WebSocketConfig::default()
        .max_write_buffer_size(1 << 20)
        .max_message_size(Some(1 << 20))
        .max_frame_size(Some(1 << 20));
    let (ws, resp) = tungstenite::client::client_with_config(req, stream, Some(ws_config))
        .map_err(|e| format!("WebSocket handshake: {e}"))?;
    let v41 = resp
        .headers()
        .get("Sec-WebSocket-Protocol")
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.trim() == PROTOCOL_V41);
    ws.get_ref()
        .set_nonblocking(true)
        .map_err(|e| e.to_string())?;
    Ok((ws, v41))
}

/// One live connection. Topic state does not survive it: a new connection publishes again.
struct Conn<'a> {
    ws: WebSocket<TcpStream>,
    v41: bool,
    layout: &'a Layout,
    announced: Vec<bool>,
    n_announced: usize,
    sync: TimeSync,
    syncs_sent: u32,
    next_sync: Instant,
    /// When the last time-sync request went out, while its reply is still awaited.
    sync_sent_at: Option<Instant>,
    next_ping: Instant,
    last_rx: Instant,
    silence: Duration,
    ready: bool,
    pending: VecDeque<Update>,
    frame: Vec<u8>,
}

impl<'a> Conn<'a> {
    fn new(ws: WebSocket<TcpStream>, v41: bool, layout: &'a Layout, cfg: &NtConfig) -> Self {
        let now = Instant::now();
        Conn {
            ws,
            v41,
            layout,
            announced: vec![false; layout.topics.len()],
            n_announced: 0,
            sync: TimeSync::new(SYNC_WINDOW),
            syncs_sent: 0,
            next_sync: now,
            sync_sent_at: None,
            next_ping: now + PING_PERIOD,
            last_rx: now,
            silence: Duration::from_millis(cfg.server_timeout_ms),
            ready: false,
            pending: VecDeque::new(),
            frame: Vec::with_capacity(512),
        }
    }

    fn serve(&mut self, rx: &Receiver<Update>, shared: &Shared, rates: &mut Rates) -> Exit {
        if let Err(e) = self.announce() {
            return Exit::Lost(e);
        }
        loop {
            let now = Instant::now();
            if let Err(e) = self.keep_alive(now) {
                return Exit::Lost(e);
            }

            // Updates from the publish process: sleep a poll period, then take what came.
            let poll = match self.sync_sent_at {
                Some(t) if now.duration_since(t) < SYNC_REPLY_WAIT => POLL_SYNC,
                _ => POLL,
            };
            std::thread::sleep(poll);
            for _ in 0..PENDING_MAX {
                let u = match rx.try_recv() {
                    Ok(u) => u,
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return Exit::Stop,
                };
                if let Update::Pose(_) = u {
                    rates.on_pose();
                }
                if self.pending.len() == PENDING_MAX {
                    self.pending.pop_front();
                    shared.dropped.fetch_add(1, Ordering::Relaxed);
                }
                self.pending.push_back(u);
            }

            if let Err(e) = self.read_all(shared) {
                return Exit::Lost(e);
            }
            if let Err(e) = self.send_pending(shared, rates) {
                return Exit::Lost(e);
            }
            match self.ws.flush() {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {}
                Err(e) => return Exit::Lost(e.to_string()),
            }
        }
    }

    /// Publishes every topic of the layout, and subscribes to our own table.
    fn announce(&mut self) -> Result<(), String> {
        let publish: Vec<Json> = self
            .layout
            .topics
            .iter()
            .enumerate()
            .map(|(pubuid, t)| {
                json!({"method": "publish", "params": {
                    "name": t.name, "pubuid": pubuid, "type": t.type_str, "properties": {}
                }})
            })
            .collect();
        let mut control = publish;
        // ntcore flushes a client's queued control messages (our announces among them) on the
        // period of that client's subscriptions: a client without any never hears its announces.
        // So subscribe, topics only (no values), to our own table.
        control.push(json!({"method": "subscribe", "params": {
            "topics": [format!("{}/", self.layout.table)],
            "subuid": 0,
            "options": {"topicsonly": true, "prefix": true, "periodic": 0.05}
        }}));
        self.send(WsMessage::text(Json::Array(control).to_string()))
    }

    /// Time-sync requests (a burst, then periodic), pings (4.1), and the silence timeout.
    fn keep_alive(&mut self, now: Instant) -> Result<(), String> {
        if now >= self.next_sync {
            self.frame.clear();
            msgpack::encode_time_request(&mut self.frame, monotonic_us());
            self.send(WsMessage::binary(self.frame.clone()))?;
            self.syncs_sent += 1;
            self.sync_sent_at = Some(now);
            self.next_sync = now
                + if self.syncs_sent < SYNC_BURST {
                    SYNC_BURST_PERIOD
                } else {
                    SYNC_PERIOD
                };
        }
        if self.v41 && now >= self.next_ping {
            self.send(WsMessage::Ping(Vec::new().into()))?;
            self.next_ping = now + PING_PERIOD;
        }
        if now.duration_since(self.last_rx) > self.silence {
            return Err(format!("server silent for {:?}", self.silence));
        }
        Ok(())
    }

    /// Once synced and announced: the static values first, then every pending update.
    fn send_pending(&mut self, shared: &Shared, rates: &mut Rates) -> Result<(), String> {
        if !self.ready && self.sync.is_synced() && self.n_announced == self.announced.len() {
            self.ready = true;
            let statics = self.layout.static_values();
            self.send_values(monotonic_us(), &statics, shared)?;
        }
        if self.ready {
            while let Some(u) = self.pending.pop_front() {
                match u {
                    Update::Pose(p) => self.send_pose(&p, shared)?,
                    Update::Health(h) => self.send_health(&h, shared, rates)?,
                }
            }
        }
        Ok(())
    }

    fn send_pose(&mut self, p: &PoseEstimate, shared: &Shared) -> Result<(), String> {
        let (t_local_us, values) = self.layout.pose_values(p, monotonic_us());
        self.send_values(t_local_us, &values, shared)
    }

    fn send_health(
        &mut self,
        h: &ServiceHealth,
        shared: &Shared,
        rates: &mut Rates,
    ) -> Result<(), String> {
        let best = self.sync.best();
        let state = ClientState {
            server_offset_us: best.map(|b| b.offset_us),
            rtt_us: best.map(|b| b.rtt_us),
            connects: shared.connects.load(Ordering::Relaxed),
            dropped: shared.dropped.load(Ordering::Relaxed),
            rejected_frames: shared.rejected_frames.load(Ordering::Relaxed),
        };
        let values = rates.health_values(&self.layout.health, h, &state);
        self.send_values(monotonic_us(), &values, shared)
    }

    /// One binary frame with every value, stamped `t_local_us` (co-processor clock) moved onto
    /// the server's clock.
    fn send_values(
        &mut self,
        t_local_us: u64,
        values: &[(usize, Value)],
        shared: &Shared,
    ) -> Result<(), String> {
        let Some(t_server_us) = self.sync.to_server_us(t_local_us) else {
            return Ok(());
        };
        self.frame.clear();
        for (id, v) in values {
            msgpack::encode(&mut self.frame, *id as i64, t_server_us, v);
        }
        match self.ws.send(WsMessage::binary(self.frame.clone())) {
            Ok(()) => Ok(()),
            Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => Ok(()),
            Err(tungstenite::Error::WriteBufferFull(_)) => {
                // The server is not reading: drop, count, and let the silence timeout decide.
                shared.dropped.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(e) => Err(e.to_string()),
        }
    }

    /// Sends a control message (publish, time sync, ping); a full buffer here is fatal.
    fn send(&mut self, m: WsMessage) -> Result<(), String> {
        match self.ws.send(m) {
            Ok(()) => Ok(()),
            Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => Ok(()),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Everything the server has sent so far.
    fn read_all(&mut self, shared: &Shared) -> Result<(), String> {
        loop {
            let m = match self.ws.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                    return Ok(());
                }
                Err(e) => return Err(e.to_string()),
            };
            self.last_rx = Instant::now();
            let ok = match m {
                WsMessage::Text(t) => self.on_text(t.as_str()),
                WsMessage::Binary(b) => self.on_binary(&b),
                WsMessage::Close(_) => return Err("server closed the connection".into()),
                // tungstenite answers pings itself; pongs only prove the server is alive.
                WsMessage::Ping(_) | WsMessage::Pong(_) | WsMessage::Frame(_) => true,
            };
            if !ok {
                shared.rejected_frames.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// JSON control messages; false if the frame is not valid NT4 JSON.
    fn on_text(&mut self, text: &str) -> bool {
        let Ok(Json::Array(msgs)) = serde_json::from_str::<Json>(text) else {
            return false;
        };
        for m in msgs {
            if m.get("method").and_then(Json::as_str) != Some("announce") {
                continue;
            }
            let params = m.get("params");
            let pubuid = params
                .and_then(|p| p.get("pubuid"))
                .and_then(Json::as_u64)
                .and_then(|u| usize::try_from(u).ok());
            let name = params.and_then(|p| p.get("name")).and_then(Json::as_str);
            if let Some(i) = pubuid
                && i < self.announced.len()
                && name == Some(self.layout.topics[i].name.as_str())
                && !self.announced[i]
            {
                self.announced[i] = true;
                self.n_announced += 1;
            }
        }
        true
    }

    /// MessagePack messages; only time-sync replies matter to a publisher.
    fn on_binary(&mut self, bytes: &[u8]) -> bool {
        let Ok(msgs) = msgpack::decode_frame(bytes) else {
            return false;
        };
        let now = monotonic_us();
        for m in msgs {
            if m.id == -1
                && let Some(sent) = m.number
                && sent >= 0
            {
                self.sync.on_reply(sent as u64, m.timestamp_us, now);
                self.sync_sent_at = None;
            }
        }
        true
    }
}
