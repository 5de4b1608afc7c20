//! The VAP wire protocol.
//!
//! Every message travels in a versioned [`Envelope`]: protocol version, message
//! kind, a per-sender sequence number, the sender, and the mission time of
//! sending. There is exactly one way in and one way out:
//! [`encode`] and the strict [`decode`] (or [`decode_expect`], which also checks
//! the kind against what a key carries). An unknown version, trailing bytes, a
//! truncated payload or a body that does not match its declared kind are typed
//! [`DecodeError`]s.
//!
//! The wire form is postcard (compact, non-self-describing): a varint protocol
//! version first, so that a future version is refused before anything else is
//! read, then the header and the body.
//!
//! [`keys`] documents which key expressions exist on the Earth and the Mars
//! networks and which ones the link carries in which direction;
//! [`teleprogram`] holds the task-level teleprogram and its validation;
//! [`route`] the route network a teleprogram carries (centimetres);
//! [`corridor`] the orbital map of the routes' corridor it may carry (the rover
//! localises against it);
//! [`signing`] the operator's signature and sequence number on every upload,
//! and the rover's gate that checks them;
//! [`hardware`] the rover's hardware messages (drive, mast and cameras,
//! odometry and IMU) and the evaluation truth, which stay on the Mars network;
//! [`angle`] the one angle helper the rover and the simulator share.
//!
//! A message that must arrive (a command up, the rover's acknowledgements,
//! events and data down) carries a [`Reliable`] header in its envelope: its
//! stream (the priority class) and its number in that stream of that sender.
//! The receiver answers with [`Message::TransportAck`]s; the state machine of
//! both ends is `vap-transport`'s (retransmission, duplicates, order).

use serde::{Deserialize, Serialize};
use vap_clock::MissionTime;

pub mod angle;
pub mod corridor;
pub mod hardware;
pub mod keys;
pub mod message;
pub mod route;
pub mod signing;
pub mod teleprogram;

pub use message::*;
pub use teleprogram::{Task, TaskAction, Teleprogram, TeleprogramError};

/// The protocol version this build speaks. Bump it on any wire change.
pub const PROTOCOL_VERSION: u16 = 12;

/// Who sent a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Node {
    /// The Earth operator station.
    EarthStation,
    /// The rover's on-board Robot Control System.
    Rover,
    /// The simulated Mars (orbiter and rover hardware).
    OrbiterSim,
    /// The link emulator.
    Link,
}

impl Node {
    /// Every node, in a fixed order.
    pub const ALL: [Node; 4] = [Node::EarthStation, Node::Rover, Node::OrbiterSim, Node::Link];

    /// The name used in keys, logs and file names.
    pub fn name(self) -> &'static str {
        match self {
            Node::EarthStation => "earth-station",
            Node::Rover => "rover",
            Node::OrbiterSim => "orbiter-sim",
            Node::Link => "link",
        }
    }
}

impl std::fmt::Display for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A message with its header, as it travels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    /// Protocol version ([`PROTOCOL_VERSION`] when built here).
    pub version: u16,
    /// The kind of `body` (checked on decode).
    pub kind: MessageKind,
    /// Per-sender sequence number, from 0, one per message sent.
    pub seq: u64,
    /// Who sent it.
    pub sender: Node,
    /// Mission time of sending.
    pub sent: MissionTime,
    /// The reliable transport's header, on a message that must arrive (None: best effort).
    pub reliable: Option<Reliable>,
    /// The message.
    pub body: Message,
}

impl Envelope {
    /// Wraps `body` with a header of the current version (best effort: no [`Reliable`] header).
    pub fn new(sender: Node, seq: u64, sent: MissionTime, body: Message) -> Self {
        Envelope { version: PROTOCOL_VERSION, kind: body.kind(), seq, sender, sent, reliable: None, body }
    }

    /// The same envelope with the reliable transport's header.
    pub fn with_reliable(self, reliable: Reliable) -> Self {
        Envelope { reliable: Some(reliable), ..self }
    }
}

/// Why bytes could not be decoded into an [`Envelope`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// No bytes at all.
    #[error("empty payload")]
    Empty,
    /// The version field could not be read.
    #[error("unreadable protocol version: {0}")]
    BadVersionField(String),
    /// A protocol version this build does not speak.
    #[error("unsupported protocol version {found} (this build speaks {expected})")]
    UnsupportedVersion {
        /// The version in the payload.
        found: u16,
        /// [`PROTOCOL_VERSION`].
        expected: u16,
    },
    /// The header or body is malformed or truncated.
    #[error("malformed {part}: {detail}")]
    Malformed {
        /// `header` or `body`.
        part: &'static str,
        /// What postcard said.
        detail: String,
    },
    /// Bytes left after a complete envelope.
    #[error("{0} trailing bytes after the envelope")]
    TrailingBytes(usize),
    /// The header's kind does not match the body.
    #[error("header says {declared:?} but the body is {actual:?}")]
    KindMismatch {
        /// The kind in the header.
        declared: MessageKind,
        /// The kind of the body.
        actual: MessageKind,
    },
    /// The kind is not one the key carries.
    #[error("unexpected message kind {found:?} (expected one of {expected:?})")]
    UnexpectedKind {
        /// What arrived.
        found: MessageKind,
        /// What the key carries.
        expected: Vec<MessageKind>,
    },
}

/// Why an envelope could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The header's kind does not match the body.
    #[error("header says {declared:?} but the body is {actual:?}")]
    KindMismatch {
        /// The kind in the header.
        declared: MessageKind,
        /// The kind of the body.
        actual: MessageKind,
    },
    /// Serialisation failed.
    #[error("serialisation failed: {0}")]
    Serialise(String),
}

#[derive(Serialize, Deserialize)]
struct Header {
    kind: MessageKind,
    seq: u64,
    sender: Node,
    sent: MissionTime,
    reliable: Option<Reliable>,
}

/// Encodes an envelope: the one way out.
pub fn encode(envelope: &Envelope) -> Result<Vec<u8>, EncodeError> {
    let actual = envelope.body.kind();
    if envelope.kind != actual {
        return Err(EncodeError::KindMismatch { declared: envelope.kind, actual });
    }
    let ser = |e: postcard::Error| EncodeError::Serialise(e.to_string());
    let mut out = postcard::to_stdvec(&envelope.version).map_err(ser)?;
    let header = Header {
        kind: envelope.kind,
        seq: envelope.seq,
        sender: envelope.sender,
        sent: envelope.sent,
        reliable: envelope.reliable,
    };
    out.extend(postcard::to_stdvec(&header).map_err(ser)?);
    out.extend(postcard::to_stdvec(&envelope.body).map_err(ser)?);
    Ok(out)
}

/// Reads the version (refusing any other before reading further) and the header.
fn read_header(bytes: &[u8]) -> Result<(u16, Header, &[u8]), DecodeError> {
    if bytes.is_empty() {
        return Err(DecodeError::Empty);
    }
    let (version, rest): (u16, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| DecodeError::BadVersionField(e.to_string()))?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion { found: version, expected: PROTOCOL_VERSION });
    }
    let (header, rest): (Header, &[u8]) = postcard::take_from_bytes(rest)
        .map_err(|e| DecodeError::Malformed { part: "header", detail: e.to_string() })?;
    Ok((version, header, rest))
}

/// Decodes an envelope, strictly: the one way in.
pub fn decode(bytes: &[u8]) -> Result<Envelope, DecodeError> {
    let (version, header, rest) = read_header(bytes)?;
    let (body, rest): (Message, &[u8]) =
        postcard::take_from_bytes(rest).map_err(|e| DecodeError::Malformed { part: "body", detail: e.to_string() })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes(rest.len()));
    }
    if body.kind() != header.kind {
        return Err(DecodeError::KindMismatch { declared: header.kind, actual: body.kind() });
    }
    Ok(Envelope {
        version,
        kind: header.kind,
        seq: header.seq,
        sender: header.sender,
        sent: header.sent,
        reliable: header.reliable,
        body,
    })
}

/// Decodes an envelope and checks that its kind is one of `expected`.
pub fn decode_expect(bytes: &[u8], expected: &[MessageKind]) -> Result<Envelope, DecodeError> {
    let env = decode(bytes)?;
    if !expected.contains(&env.kind) {
        return Err(DecodeError::UnexpectedKind { found: env.kind, expected: expected.to_vec() });
    }
    Ok(env)
}

/// Reads only the header of an encoded envelope (kind, seq, sender, sent),
/// without decoding the body.
pub fn peek_header(bytes: &[u8]) -> Result<(MessageKind, u64, Node, MissionTime), DecodeError> {
    let (_, h, _) = read_header(bytes)?;
    Ok((h.kind, h.seq, h.sender, h.sent))
}

#[cfg(test)]
mod tests;
