//! Zenoh sessions on explicit loopback endpoints, and typed publish/subscribe of
//! protocol envelopes.
//!
//! Every session of the project is opened by [`open`]: peer mode, the listen
//! and connect endpoints of its [`NetConfig`] and nothing else (multicast
//! scouting off), so that runs and tests in parallel on one machine never meet.
//! Messages go out through an [`Outbox`] (which stamps the envelope header
//! with the sender, a per-sender sequence number and the mission time) and come
//! in through an [`Inbox`] (which decodes strictly, counts and logs what it
//! cannot decode, and keeps going).
//!
//! The skeleton every process of a run shares, in order:
//! 1. [`join`] a network: open the session and print its `LISTENING` line
//!    ([`vap_config::lines`]), the
//!    endpoints the OS actually gave (a process listens on port 0, so two runs
//!    can never be handed the same port; the launcher reads the line and tells
//!    the next processes where to connect);
//! 2. [`await_link`]: wait for the link's statistics on that network;
//! 3. [`announce_ready`]: print the `READY` line the launcher waits for;
//! 4. the process's loop, with its periodic duties as [`vap_clock::Periodic`]
//!    deadlines, ended by the one [`Shutdown`] future made at the start;
//! 5. [`leave`]: close the session.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use vap_clock::SharedClock;
use vap_config::ProcessLine;
use vap_config::net::NetConfig;
use vap_protocol::{DecodeError, Envelope, Message, MessageKind, Node};
use zenoh::qos::{CongestionControl, Priority as ZPriority};

pub use zenoh::Session;

/// Errors of the network layer.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// The session configuration was refused.
    #[error("zenoh configuration {key}: {detail}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// What zenoh said.
        detail: String,
    },
    /// The session could not be opened.
    #[error("cannot open the zenoh session (listen {listen:?}, connect {connect:?}): {detail}")]
    Open {
        /// Listen endpoints.
        listen: Vec<String>,
        /// Connect endpoints.
        connect: Vec<String>,
        /// What zenoh said.
        detail: String,
    },
    /// No link statistics arrived: the link emulator is not on this network.
    #[error("{who}: no link statistics within {timeout_s:.0} s: is the link emulator up?")]
    NoLink {
        /// The process waiting.
        who: String,
        /// How long it waited, wall seconds.
        timeout_s: f64,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] vap_protocol::EncodeError),
    /// Zenoh refused a put or a declaration.
    #[error("zenoh {op} on {key}: {detail}")]
    Zenoh {
        /// What was attempted.
        op: &'static str,
        /// On which key.
        key: String,
        /// What zenoh said.
        detail: String,
    },
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// The zenoh configuration of a session of this project.
pub fn zenoh_config(net: &NetConfig) -> Result<zenoh::Config, NetError> {
    let mut c = zenoh::Config::default();
    let settings: [(&'static str, String); 8] = [
        ("mode", "\"peer\"".into()),
        ("scouting/multicast/enabled", "false".into()),
        // Peers of one network learn each other's listeners through the peers they reach.
        ("scouting/gossip/enabled", "true".into()),
        ("listen/endpoints", json_list(&net.listen)),
        ("connect/endpoints", json_list(&net.connect)),
        // Keep retrying connections: processes of a run start in any order.
        ("connect/timeout_ms", "{ router: -1, peer: -1, client: -1 }".into()),
        ("connect/exit_on_failure", "{ router: false, peer: false, client: false }".into()),
        ("connect/retry", "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }".into()),
    ];
    for (key, value) in settings {
        c.insert_json5(key, &value).map_err(|e| NetError::Config { key, detail: e.to_string() })?;
    }
    c.insert_json5("timestamping/enabled", "{ router: false, peer: false, client: false }")
        .map_err(|e| NetError::Config { key: "timestamping/enabled", detail: e.to_string() })?;
    Ok(c)
}

/// Opens a session on the endpoints of `net`.
pub async fn open(net: &NetConfig) -> Result<Session, NetError> {
    let config = zenoh_config(net)?;
    zenoh::open(config).await.map_err(|e| NetError::Open {
        listen: net.listen.clone(),
        connect: net.connect.clone(),
        detail: e.to_string(),
    })
}

/// The endpoints `session` listens on, as the OS bound them (a listener asked
/// for port 0 shows the port it got), sorted.
pub async fn listening(session: &Session) -> Vec<String> {
    let mut endpoints: Vec<String> =
        session.info().locators().await.iter().map(|l| format!("{}/{}", l.protocol(), l.address())).collect();
    endpoints.sort();
    endpoints
}

/// Opens the session of process `who` on `network` and prints its
/// `LISTENING` line ([`vap_config::ProcessLine`]), so that whoever started the
/// process learns the ports.
pub async fn join(who: &str, network: &str, net: &NetConfig) -> Result<Session, NetError> {
    let session = open(net).await?;
    let endpoints = listening(&session).await;
    if endpoints.is_empty() && !net.listen.is_empty() {
        return Err(NetError::Open {
            listen: net.listen.clone(),
            connect: net.connect.clone(),
            detail: format!("{who}: the session listens on nothing"),
        });
    }
    tracing::info!(network, ?endpoints, "{who} joined the {network} network");
    println!("{}", ProcessLine::Listening { network: network.to_string(), endpoints });
    Ok(session)
}

/// Waits for the first message on `stats` (an inbox on [`vap_protocol::keys::LINK_STATS`]):
/// the link emulator is up on this network. Fails after `timeout` of wall time.
pub async fn await_link(stats: &mut Inbox, who: &str, timeout: std::time::Duration) -> Result<(), NetError> {
    match tokio::time::timeout(timeout, stats.recv()).await {
        Ok(Some(_)) => Ok(()),
        _ => Err(NetError::NoLink { who: who.to_string(), timeout_s: timeout.as_secs_f64() }),
    }
}

/// Prints the `READY <who> <mission time>` line the launcher waits for.
pub fn announce_ready(who: &str, now: vap_clock::MissionTime) {
    println!("{}", ProcessLine::Ready { process: who.to_string(), at: now.to_string() });
    tracing::info!(%now, "{who} ready");
}

/// Sleeps (in wall time) until mission time `t` on `clock`: the one way a
/// process waits for a mission-time deadline.
///
/// The wall duration is recomputed after each wake-up, so a clock that jumps
/// is followed; the sleep is chunked to at most 250 ms of wall time.
pub async fn sleep_until(clock: &dyn vap_clock::Clock, t: vap_clock::MissionTime) {
    loop {
        let wait = clock.wall_until(t);
        if wait.is_zero() {
            return;
        }
        tokio::time::sleep(wait.min(std::time::Duration::from_millis(250))).await;
    }
}

/// Closes a session at the end of a run.
pub async fn leave(session: Session, who: &str) -> Result<(), NetError> {
    session.close().await.map_err(|e| NetError::Zenoh { op: "close", key: who.to_string(), detail: e.to_string() })
}

fn zenoh_priority(kind: MessageKind) -> ZPriority {
    match kind.priority() {
        vap_protocol::Priority::Command => ZPriority::InteractiveHigh,
        vap_protocol::Priority::Event => ZPriority::DataHigh,
        vap_protocol::Priority::Telemetry => ZPriority::Data,
        vap_protocol::Priority::Bulk => ZPriority::DataLow,
    }
}

/// Sends messages as one node: stamps sender, sequence number and mission time.
#[derive(Clone, Debug)]
pub struct Outbox {
    session: Session,
    sender: Node,
    seq: Arc<AtomicU64>,
    clock: SharedClock,
}

impl Outbox {
    /// An outbox for `sender` on `session`, timed by `clock`.
    pub fn new(session: Session, sender: Node, clock: SharedClock) -> Self {
        Outbox { session, sender, seq: Arc::new(AtomicU64::new(0)), clock }
    }

    /// The session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Wraps `body` in an envelope (next sequence number, now) and publishes it on `key`.
    /// Returns the envelope sent.
    pub async fn send(&self, key: &str, body: Message) -> Result<Envelope, NetError> {
        self.send_with(key, body, None).await
    }

    /// As [`Outbox::send`], with the reliable transport's header (`vap-transport`
    /// numbers the message; a retransmission is a new envelope with the same header).
    pub async fn send_reliable(
        &self,
        key: &str,
        body: Message,
        reliable: vap_protocol::Reliable,
    ) -> Result<Envelope, NetError> {
        self.send_with(key, body, Some(reliable)).await
    }

    async fn send_with(
        &self,
        key: &str,
        body: Message,
        reliable: Option<vap_protocol::Reliable>,
    ) -> Result<Envelope, NetError> {
        let seq = self.seq.fetch_add(1, Ordering::SeqCst);
        let mut env = Envelope::new(self.sender, seq, self.clock.now(), body);
        env.reliable = reliable;
        let bytes = vap_protocol::encode(&env)?;
        put_bytes(&self.session, key, env.kind, bytes).await?;
        Ok(env)
    }
}

/// Publishes already-encoded bytes (the link forwards envelopes untouched).
/// Reliable, and blocking under congestion so that nothing is dropped silently.
pub async fn put_bytes(session: &Session, key: &str, kind: MessageKind, bytes: Vec<u8>) -> Result<(), NetError> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Block)
        .priority(zenoh_priority(kind))
        .await
        .map_err(|e| NetError::Zenoh { op: "put", key: key.to_string(), detail: e.to_string() })
}

/// Publishes bytes that are no envelope (the Earth station's JSON mirror for
/// outside watchers) at the lowest priority, dropped rather than waiting when
/// the network is congested: a slow watcher never holds up the publisher.
pub async fn put_best_effort(session: &Session, key: &str, bytes: Vec<u8>) -> Result<(), NetError> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Drop)
        .priority(ZPriority::Background)
        .await
        .map_err(|e| NetError::Zenoh { op: "put", key: key.to_string(), detail: e.to_string() })
}

/// A raw sample: key and bytes.
#[derive(Clone, Debug)]
pub struct RawSample {
    /// The key it was published on.
    pub key: String,
    /// The payload.
    pub bytes: Vec<u8>,
}

/// Receives samples on a key expression into a channel.
#[derive(Debug)]
pub struct RawInbox {
    rx: tokio::sync::mpsc::UnboundedReceiver<RawSample>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl RawInbox {
    /// Subscribes to `key_expr` on `session`.
    pub async fn subscribe(session: &Session, key_expr: &str) -> Result<RawInbox, NetError> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let subscriber = session
            .declare_subscriber(key_expr.to_string())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes().into_owned();
                let _ = tx.send(RawSample { key: sample.key_expr().as_str().to_string(), bytes });
            })
            .await
            .map_err(|e| NetError::Zenoh { op: "subscribe", key: key_expr.to_string(), detail: e.to_string() })?;
        Ok(RawInbox { rx, _subscriber: subscriber })
    }

    /// The next sample (None when the session closed).
    pub async fn recv(&mut self) -> Option<RawSample> {
        self.rx.recv().await
    }
}

/// A strictly decoded message, or what was wrong with a payload.
pub type Received = Result<(String, Envelope), (String, DecodeError)>;

/// Receives and decodes envelopes of the expected kinds on a key expression,
/// counting the payloads it cannot decode.
#[derive(Debug)]
pub struct Inbox {
    raw: RawInbox,
    expected: Vec<MessageKind>,
    malformed: u64,
}

impl Inbox {
    /// Subscribes to `key_expr`, accepting only `expected` kinds.
    pub async fn subscribe(session: &Session, key_expr: &str, expected: &[MessageKind]) -> Result<Inbox, NetError> {
        Ok(Inbox { raw: RawInbox::subscribe(session, key_expr).await?, expected: expected.to_vec(), malformed: 0 })
    }

    /// The next message. A payload that does not decode is counted, logged
    /// with its key and reason, and returned as an error; the caller keeps going.
    /// None when the session closed.
    pub async fn recv(&mut self) -> Option<Received> {
        let s = self.raw.recv().await?;
        Some(match vap_protocol::decode_expect(&s.bytes, &self.expected) {
            Ok(env) => Ok((s.key, env)),
            Err(e) => {
                self.malformed += 1;
                tracing::warn!(key = %s.key, bytes = s.bytes.len(), error = %e, "malformed payload ignored");
                Err((s.key, e))
            }
        })
    }

    /// How many payloads could not be decoded so far.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }
}

/// A process's presence on its network: a zenoh liveliness token on a key,
/// alive while this value is held (and while the process's session lives: a
/// process that dies loses it with its connection).
#[derive(Debug)]
pub struct Presence {
    _token: zenoh::liveliness::LivelinessToken,
}

/// Declares the presence of this process on `key` (e.g.
/// [`vap_protocol::keys::EARTH_STATION_PRESENT`]), once what it must be present
/// for (its subscriptions) is declared: declarations travel in order.
pub async fn declare_presence(session: &Session, key: &str) -> Result<Presence, NetError> {
    let token = session.liveliness().declare_token(key.to_string()).await.map_err(|e| NetError::Zenoh {
        op: "declare liveliness token",
        key: key.to_string(),
        detail: e.to_string(),
    })?;
    Ok(Presence { _token: token })
}

/// Watches the presence of the processes whose tokens match a key expression.
#[derive(Debug)]
pub struct PresenceWatch {
    rx: tokio::sync::mpsc::UnboundedReceiver<(String, bool)>,
    alive: std::collections::BTreeSet<String>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl PresenceWatch {
    /// Watches `key_expr` on `session`, starting from the tokens already alive.
    pub async fn watch(session: &Session, key_expr: &str) -> Result<PresenceWatch, NetError> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let subscriber = session
            .liveliness()
            .declare_subscriber(key_expr.to_string())
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                let _ = tx.send((sample.key_expr().as_str().to_string(), alive));
            })
            .await
            .map_err(|e| NetError::Zenoh {
                op: "subscribe to liveliness",
                key: key_expr.to_string(),
                detail: e.to_string(),
            })?;
        Ok(PresenceWatch { rx, alive: Default::default(), _subscriber: subscriber })
    }

    /// Whether any matching token is alive, as far as the changes taken so far say.
    pub fn present(&self) -> bool {
        !self.alive.is_empty()
    }

    /// Waits for the next change and returns whether a matching token is now
    /// alive (None when the session closed).
    pub async fn changed(&mut self) -> Option<bool> {
        let (key, alive) = self.rx.recv().await?;
        if alive {
            self.alive.insert(key);
        } else {
            self.alive.remove(&key);
        }
        Some(self.present())
    }
}

/// Waits until a sample arrives on `key_expr` (e.g. the link's statistics: the
/// network is joined and the link is there), or `timeout` of wall time passes.
pub async fn wait_for(session: &Session, key_expr: &str, timeout: std::time::Duration) -> Result<bool, NetError> {
    let mut inbox = RawInbox::subscribe(session, key_expr).await?;
    Ok(tokio::time::timeout(timeout, inbox.recv()).await.ok().flatten().is_some())
}

/// The one shutdown future of a process: make it once at the start and poll
/// it by `&mut` in every `select!`, so that a signal arriving between two
/// turns of the loop is not missed (a new future per turn would be).
pub type Shutdown = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;

/// The process's [`Shutdown`] future (Ctrl-C or SIGTERM).
pub fn shutdown() -> Shutdown {
    Box::pin(shutdown_signal())
}

/// Resolves on Ctrl-C or SIGTERM: how every process is asked to stop.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => return std::future::pending().await,
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Logs to standard error, filtered by `RUST_LOG` (default: info, zenoh at warn).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_listener_on_port_zero_reports_the_port_it_got_and_two_sessions_never_share_one() {
        let net = NetConfig { listen: vec![NetConfig::loopback(0)], connect: vec![] };
        let a = open(&net).await.unwrap();
        let b = open(&net).await.unwrap();
        let (ea, eb) = (listening(&a).await, listening(&b).await);
        assert_eq!(ea.len(), 1, "{ea:?}");
        assert!(ea[0].starts_with("tcp/127.0.0.1:") && !ea[0].ends_with(":0"), "{ea:?}");
        assert_ne!(ea, eb);
        // A third session reaches the first through the reported endpoint.
        let c = open(&NetConfig { listen: vec![], connect: ea.clone() }).await.unwrap();
        let mut inbox = RawInbox::subscribe(&a, "vap/test/**").await.unwrap();
        let deadline = std::time::Duration::from_secs(20);
        let got = tokio::time::timeout(deadline, async {
            loop {
                c.put("vap/test/x", vec![1u8, 2, 3]).await.unwrap();
                if let Ok(Some(s)) = tokio::time::timeout(std::time::Duration::from_millis(100), inbox.recv()).await {
                    return s;
                }
            }
        })
        .await
        .expect("the reported endpoint is reachable");
        assert_eq!(got.bytes, vec![1, 2, 3]);
        for s in [a, b, c] {
            s.close().await.unwrap();
        }
    }
}
