//! `mission.mcap`: the recording of both networks, chunked, JSON-encoded
//! Foxglove messages ([`crate::foxglove`]).
//!
//! [`McapWriter`] keeps each chunk in memory and writes it whole when it is
//! full or on [`McapWriter::flush`], so a recording killed mid-run leaves
//! whole chunks on disk and [`read_mcap`] reads it up to the last one (the
//! summary and footer are written by [`McapWriter::finish`]). Log time and
//! publish time are mission time in nanoseconds ([`crate::foxglove::log_time_ns`]).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use vap_clock::MissionTime;

use crate::RecordError;
use crate::foxglove::{FoxgloveSchema, log_time_ns};

/// Bytes of messages per chunk before it is written (chunks also end on flush).
pub const CHUNK_BYTES: u64 = 1 << 20;

/// Writes `mission.mcap`.
pub struct McapWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    schemas: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, (u16, u32)>,
    messages: u64,
}

impl std::fmt::Debug for McapWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter").field("path", &self.path).field("messages", &self.messages).finish()
    }
}

impl McapWriter {
    /// Creates (truncates) the file.
    pub fn create(path: &Path) -> Result<McapWriter, RecordError> {
        let file =
            std::fs::File::create(path).map_err(|source| RecordError::Io { path: path.to_path_buf(), source })?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(concat!("vap-record ", env!("CARGO_PKG_VERSION")))
            // Each chunk whole in memory, then written at once: a killed recorder
            // leaves only whole chunks (and perhaps a torn last write) behind.
            .disable_seeking(true)
            .create(BufWriter::new(file))
            .map_err(|e| mcap_error(path, &e))?;
        Ok(McapWriter {
            path: path.to_path_buf(),
            writer,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            messages: 0,
        })
    }

    /// Writes `message` on `topic` (its channel and schema are added on first
    /// use), logged at `log_time` (when the recorder saw it) and published at
    /// `publish_time` (its sender's time).
    pub fn write<M: FoxgloveSchema>(
        &mut self,
        topic: &str,
        message: &M,
        log_time: MissionTime,
        publish_time: MissionTime,
    ) -> Result<(), RecordError> {
        let data =
            serde_json::to_vec(message).map_err(|source| RecordError::Encode { path: self.path.clone(), source })?;
        let path = &self.path;
        let channel = match self.channels.get_mut(topic) {
            Some(c) => c,
            None => {
                let schema = match self.schemas.get(M::NAME) {
                    Some(&id) => id,
                    None => {
                        let text = M::json_schema().to_string();
                        let id = self
                            .writer
                            .add_schema(M::NAME, "jsonschema", text.as_bytes())
                            .map_err(|e| mcap_error(path, &e))?;
                        self.schemas.insert(M::NAME, id);
                        id
                    }
                };
                let id = self
                    .writer
                    .add_channel(schema, topic, "json", &BTreeMap::new())
                    .map_err(|e| mcap_error(path, &e))?;
                self.channels.entry(topic.to_string()).or_insert((id, 0))
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence: channel.1,
            log_time: log_time_ns(log_time),
            publish_time: log_time_ns(publish_time),
        };
        channel.1 = channel.1.wrapping_add(1);
        self.writer.write_to_known_channel(&header, &data).map_err(|e| mcap_error(path, &e))?;
        self.messages += 1;
        Ok(())
    }

    /// Ends the chunk being filled and writes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush().map_err(|e| mcap_error(&self.path, &e))
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the last chunk, the summary and the footer.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.writer.finish().map_err(|e| mcap_error(&self.path, &e))?;
        Ok(())
    }
}

fn mcap_error(path: &Path, e: &mcap::McapError) -> RecordError {
    RecordError::Mcap { path: path.to_path_buf(), reason: e.to_string() }
}

/// One message read back from an MCAP file.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedMessage {
    /// Its topic.
    pub topic: String,
    /// Its channel's schema name.
    pub schema: String,
    /// Log time, nanoseconds.
    pub log_time_ns: u64,
    /// Publish time, nanoseconds.
    pub publish_time_ns: u64,
    /// The JSON message.
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// Log time as mission time.
    pub fn log_time(&self) -> MissionTime {
        MissionTime((self.log_time_ns / 1000) as i64)
    }
}

/// What an MCAP file holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct McapContents {
    /// Its messages, in file order.
    pub messages: Vec<RecordedMessage>,
    /// Why reading stopped before the end (a truncated or damaged file), if it did.
    pub truncated: Option<String>,
}

impl McapContents {
    /// The messages on `topic`, decoded as `T`; a message that does not decode
    /// is an error naming the topic and its index.
    pub fn decoded<T: DeserializeOwned>(&self, topic: &str) -> Result<Vec<(MissionTime, T)>, String> {
        self.messages
            .iter()
            .filter(|m| m.topic == topic)
            .enumerate()
            .map(|(i, m)| {
                serde_json::from_slice(&m.data)
                    .map(|v| (m.log_time(), v))
                    .map_err(|e| format!("{topic}: message {i}: {e}"))
            })
            .collect()
    }

    /// The topics and their message counts, sorted by topic.
    pub fn counts(&self) -> BTreeMap<&str, usize> {
        let mut c = BTreeMap::new();
        for m in &self.messages {
            *c.entry(m.topic.as_str()).or_default() += 1;
        }
        c
    }
}

/// Reads every message of an MCAP file in order, up to the last complete
/// chunk of a truncated file (then [`McapContents::truncated`] says why it stopped).
pub fn read_mcap(path: &Path) -> Result<McapContents, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io { path: path.to_path_buf(), source })?;
    parse_mcap(&bytes).map_err(|reason| RecordError::Mcap { path: path.to_path_buf(), reason })
}

/// [`read_mcap`] on bytes; an error only when not even the file's start is MCAP.
pub fn parse_mcap(bytes: &[u8]) -> Result<McapContents, String> {
    // The mcap crate (0.26) reserves a string's declared length before it reads
    // it: a few damaged bytes ask for gigabytes. Such a record and what follows
    // it are left out, as a truncated file's tail is (found by fuzzing, docs/fuzzing.md).
    let (bytes, damaged) = match first_oversized_string(bytes) {
        Some((at, why)) => (&bytes[..at], Some(why)),
        None => (bytes, None),
    };
    let stream = mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| format!("not an MCAP file: {e}"))?;
    let mut out = McapContents::default();
    // The mcap crate's reader (0.26) can overflow an integer on a damaged chunk
    // length (a panic in debug builds): a damaged file is reported, never a panic.
    let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        for m in stream {
            match m {
                Ok(m) => out.messages.push(RecordedMessage {
                    topic: m.channel.topic.clone(),
                    schema: m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                    log_time_ns: m.log_time,
                    publish_time_ns: m.publish_time,
                    data: m.data.into_owned(),
                }),
                Err(e) => {
                    out.truncated = Some(e.to_string());
                    break;
                }
            }
        }
    }));
    if read.is_err() {
        out.truncated = Some("a damaged record stopped the MCAP reader".into());
    }
    if damaged.is_some() {
        out.truncated = damaged;
    }
    if out.truncated.is_none() && (bytes.len() <= 2 * mcap::MAGIC.len() || !bytes.ends_with(mcap::MAGIC)) {
        out.truncated = Some("the file ends before its footer: the recording did not finish".into());
    }
    if out.messages.is_empty() && out.truncated.is_some() && bytes.len() < 8 {
        return Err(out.truncated.unwrap_or_default());
    }
    Ok(out)
}

/// One field of an MCAP record, as far as the string check needs to know it.
#[derive(Clone, Copy)]
enum Field {
    /// Fixed width, bytes.
    Fixed(usize),
    /// A string: `u32` length, then the bytes.
    Str,
    /// A map of strings to strings: `u32` length in bytes, then (string, string) pairs.
    StrMap,
    /// A map or array of fixed-width entries: `u32` length in bytes, then the entries.
    Sized,
}

/// The fields of each record type up to its last string (MCAP specification,
/// the records the `mcap` crate parses field by field); the rest of a record
/// holds no length the crate trusts before checking it.
fn layout(op: u8) -> &'static [Field] {
    use Field::*;
    match op {
        0x01 => &[Str, Str],                                    // header
        0x03 => &[Fixed(2), Str, Str],                          // schema
        0x04 => &[Fixed(2), Fixed(2), Str, Str, StrMap],        // channel
        0x06 => &[Fixed(8), Fixed(8), Fixed(8), Fixed(4), Str], // chunk
        0x08 => &[Fixed(32), Sized, Fixed(8), Str],             // chunk index
        0x09 => &[Fixed(16), Str, Str],                         // attachment
        0x0A => &[Fixed(40), Str, Str],                         // attachment index
        0x0C => &[Str, StrMap],                                 // metadata
        0x0D => &[Fixed(16), Str],                              // metadata index
        _ => &[],
    }
}

/// Reads a little-endian `u32` at `at`, if the bytes are there.
fn u32_at(b: &[u8], at: usize) -> Option<usize> {
    let w = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as usize)
}

/// Whether every string of a record body lies within it (`Err`: why not).
/// A body that ends early is no concern here: the crate reports it.
fn strings_fit(op: u8, body: &[u8]) -> Result<(), String> {
    let mut at = 0usize;
    let string = |at: &mut usize, end: usize| -> Result<bool, String> {
        let Some(len) = u32_at(&body[..end], *at) else { return Ok(false) };
        if len > end - *at - 4 {
            return Err(format!("a string of {len} bytes in {} bytes of record", end - *at - 4));
        }
        *at += 4 + len;
        Ok(true)
    };
    for field in layout(op) {
        match *field {
            Field::Fixed(n) => at = at.saturating_add(n),
            Field::Str => {
                if at > body.len() || !string(&mut at, body.len())? {
                    return Ok(());
                }
            }
            Field::Sized | Field::StrMap => {
                let Some(len) = u32_at(body, at) else { return Ok(()) };
                let end = (at + 4).saturating_add(len).min(body.len());
                at += 4;
                if matches!(field, Field::StrMap) {
                    while at < end {
                        if !string(&mut at, end)? || !string(&mut at, end)? {
                            break;
                        }
                    }
                }
                at = end;
            }
        }
    }
    Ok(())
}

/// The offset of the first record (a whole chunk, when it is in one) holding
/// a string longer than its record, or running past its chunk, and why; None
/// when there is none.
fn first_oversized_string(bytes: &[u8]) -> Option<(usize, String)> {
    /// The first bad record of the records in `b` from `b[at]` (`b[0]` is byte
    /// `base` of the file; `chunk`: the records' declared length when they are a
    /// chunk's): its offset in `b` and why, with file offsets.
    fn walk(b: &[u8], mut at: usize, base: usize, chunk: Option<u64>) -> Option<(usize, String)> {
        while let Some(head) = b.get(at..at.checked_add(9)?) {
            let op = head[0];
            let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
            let start = at + 9;
            let end = (start as u64).checked_add(len);
            if end.is_none() {
                // The crate adds the opcode and length's 9 bytes to it: an overflow.
                return Some((at, format!("record {op:#04x} at byte {}: a length of {len} bytes", base + at)));
            }
            if let Some(declared) = chunk
                && end.is_none_or(|e| e > declared)
            {
                // The crate's chunk reader subtracts it from what the chunk holds: an overflow.
                return Some((at, format!("record {op:#04x} at byte {}: {len} bytes run past its chunk", base + at)));
            }
            // None: the file ends first (the crate reads what is there, even of a chunk).
            let end = end.and_then(|e| usize::try_from(e).ok()).filter(|&e| e <= b.len());
            let body = &b[start..end.unwrap_or(b.len())];
            if let Err(why) = strings_fit(op, body) {
                return Some((at, format!("record {op:#04x} at byte {}: {why}", base + at)));
            }
            // An uncompressed chunk (compression "", 28 bytes in) holds `compressed_size`
            // bytes of records after its 40 bytes of header.
            if op == 0x06
                && chunk.is_none()
                && body.get(28..32) == Some(&[0, 0, 0, 0])
                && let Some(size) = body.get(32..40).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes)
                && let Some(records) =
                    body.get(40..).map(|r| &r[..r.len().min(usize::try_from(size).unwrap_or(usize::MAX))])
                && let Some((_, why)) = walk(records, 0, base + start + 40, Some(size))
            {
                return Some((at, format!("in the chunk at byte {}, {why}", base + at)));
            }
            at = end?;
        }
        if let Some(declared) = chunk
            && b.len() as u64 == declared
            && at < b.len()
        {
            return Some((at, format!("{} bytes at byte {} are no record", b.len() - at, base + at)));
        }
        None
    }
    if !bytes.starts_with(mcap::MAGIC) {
        return None;
    }
    walk(bytes, mcap::MAGIC.len(), 0, None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::foxglove::{self, LogLevel};

    fn write_run(path: &Path, n: usize, flush_every: usize) {
        let mut w = McapWriter::create(path).unwrap();
        for i in 0..n {
            let t = MissionTime(i as i64 * 1_000_000);
            w.write("/earth/events", &foxglove::log(LogLevel::Info, "rover", format!("event {i}"), t), t, t).unwrap();
            let pose = vap_protocol::Pose2 { x_m: i as f64, y_m: 0.0, yaw_rad: 0.0 };
            w.write("/mars/rover/pose", &foxglove::pose_estimate(&pose, t), t, t).unwrap();
            if (i + 1) % flush_every == 0 {
                w.flush().unwrap();
            }
        }
        w.finish().unwrap();
    }

    #[test]
    fn a_recording_reads_back_whole_in_time_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mcap");
        write_run(&path, 30, 10);
        let c = read_mcap(&path).unwrap();
        assert_eq!(c.truncated, None);
        assert_eq!(c.counts().into_iter().collect::<Vec<_>>(), [("/earth/events", 30), ("/mars/rover/pose", 30)]);
        assert!(c.messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
        let poses: Vec<(MissionTime, foxglove::PoseInFrame)> = c.decoded("/mars/rover/pose").unwrap();
        assert_eq!(poses[7].0, MissionTime(7_000_000));
        assert_eq!(poses[7].1.pose.position.x, 7.0);
        assert_eq!(c.messages[0].schema, "foxglove.Log");
    }

    #[test]
    fn a_truncated_recording_reads_up_to_its_last_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mcap");
        // Three chunks of ten pairs (flushed), then the summary.
        write_run(&path, 30, 10);
        let whole = std::fs::read(&path).unwrap();
        let all = parse_mcap(&whole).unwrap().messages;
        let chunks = mcap::Summary::read(&whole).unwrap().expect("a summary").chunk_indexes;
        assert_eq!(chunks.len(), 3);
        for cut in (8..whole.len()).step_by(41) {
            let c = parse_mcap(&whole[..cut]).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            // Every message of every chunk that ends before the cut, in order, and nothing made up.
            let complete = chunks.iter().filter(|k| k.chunk_start_offset + k.chunk_length <= cut as u64).count();
            assert!(c.messages.len() >= 20 * complete, "cut at {cut}: {} messages", c.messages.len());
            assert_eq!(c.messages[..], all[..c.messages.len()], "cut at {cut}");
            if c.messages.len() < all.len() {
                assert!(c.truncated.is_some(), "cut at {cut}: a short read says so");
            }
        }
        // The file's start alone is no recording at all.
        assert!(parse_mcap(b"\x89MC").is_err() || parse_mcap(b"\x89MC").unwrap().messages.is_empty());
        assert!(parse_mcap(b"not an mcap file at all").map(|c| c.messages.is_empty()).unwrap_or(true));
    }

    /// Found by the `records` fuzz target: a header whose profile string claims
    /// 2.35 GB (the crate reserved it before reading) in 24 bytes of record.
    #[test]
    fn a_string_longer_than_its_record_is_damage_not_an_allocation() {
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.push(0x01);
        bytes.extend(24u64.to_le_bytes());
        bytes.extend([0x43, 0xbf, 0x57, 0x8c]);
        bytes.extend([0u8; 20]);
        let c = parse_mcap(&bytes).unwrap();
        assert!(c.messages.is_empty());
        let why = c.truncated.unwrap();
        assert!(why.contains("record 0x01 at byte 8: a string of 2354560835 bytes in 20 bytes of record"), "{why}");

        // In a chunk of a real recording: the chunks before it are still read.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mcap");
        write_run(&path, 30, 10);
        let mut whole = std::fs::read(&path).unwrap();
        let all = parse_mcap(&whole).unwrap().messages;
        let chunks = mcap::Summary::read(&whole).unwrap().expect("a summary").chunk_indexes;
        // The last chunk's compression string claims 4 GiB: the two chunks before it are still read.
        let last = chunks[2].chunk_start_offset as usize;
        let mut damaged = whole.clone();
        damaged[last + 9 + 28..last + 9 + 32].copy_from_slice(&u32::MAX.to_le_bytes());
        let c = parse_mcap(&damaged).unwrap();
        assert_eq!(c.messages[..], all[..40], "the two chunks before the damaged one");
        assert!(c.truncated.unwrap().starts_with(&format!("record 0x06 at byte {last}: a string of 4294967295")));
        // The first chunk's first record (a schema: its id, then its name) inside the chunk.
        let first = chunks[0].chunk_start_offset as usize;
        let inner = first + 9 + 40;
        assert_eq!(whole[inner], 0x03, "the first chunk starts with a schema");
        whole[inner + 9 + 2..inner + 9 + 6].copy_from_slice(&u32::MAX.to_le_bytes());
        let c = parse_mcap(&whole).unwrap();
        assert!(c.messages.is_empty());
        let why = c.truncated.unwrap();
        assert!(why.starts_with(&format!("in the chunk at byte {first}, record 0x03 at byte {inner}")), "{why}");
        // Found next: the same in a chunk that claims to run past the file's end
        // (the crate still reads the records it holds).
        whole[first + 1..first + 9].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        let c = parse_mcap(&whole).unwrap();
        assert!(c.messages.is_empty());
        let why = c.truncated.unwrap();
        assert!(why.starts_with(&format!("in the chunk at byte {first}, record 0x03 at byte {inner}")), "{why}");
        // A valid recording has no such string.
        assert_eq!(first_oversized_string(&std::fs::read(&path).unwrap()), None);
    }

    /// Found by the `records` fuzz target: a record whose length overflows the
    /// crate's sum of it and its 9 bytes of opcode and length (a panic, caught, in debug builds).
    #[test]
    fn a_record_length_near_the_largest_integer_is_damage() {
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.push(0x01);
        bytes.extend((u64::MAX - 4).to_le_bytes());
        bytes.extend([0u8; 12]);
        let why = parse_mcap(&bytes).unwrap().truncated.unwrap();
        assert_eq!(why, format!("record 0x01 at byte 8: a length of {} bytes", u64::MAX - 4));
    }

    /// Found by the `records` fuzz target: a record in a chunk longer than the
    /// chunk's records overflowed the crate's count of what the chunk holds (a
    /// panic, caught, in debug builds).
    #[test]
    fn a_record_running_past_its_chunk_is_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mcap");
        write_run(&path, 30, 10);
        let whole = std::fs::read(&path).unwrap();
        let all = parse_mcap(&whole).unwrap().messages;
        let chunks = mcap::Summary::read(&whole).unwrap().expect("a summary").chunk_indexes;
        let second = chunks[1].chunk_start_offset as usize;
        let inner = second + 9 + 40;
        let lengths = [
            (chunks[1].chunk_length, format!("{} bytes run past its chunk", chunks[1].chunk_length)),
            (u64::MAX - 3, format!("a length of {} bytes", u64::MAX - 3)),
        ];
        for (len, what) in lengths {
            let mut damaged = whole.clone();
            damaged[inner + 1..inner + 9].copy_from_slice(&len.to_le_bytes());
            let c = parse_mcap(&damaged).unwrap();
            assert_eq!(c.messages[..], all[..20], "the chunk before the damaged one");
            let why = c.truncated.unwrap();
            assert_eq!(why, format!("in the chunk at byte {second}, record 0x05 at byte {inner}: {what}"));
        }
    }
}
