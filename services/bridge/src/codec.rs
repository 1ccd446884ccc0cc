//! The bytes a bridge puts on the network: an episode (its header and values), a policy
//! snapshot (its header and bincode bytes), and the small control messages (JSON).
//!
//! Episodes and snapshots are written field by field in little-endian order, behind a
//! format number, so both ends read the same bytes whatever their compilers did to the
//! `#[repr(C)]` structs; the values of an episode go as they lie in shared memory. A
//! message that is short, long, or of another format is refused, never half-read.
//!
//! Episodes cross in batches ([`EpisodeBatch`]): a rollout host's bridge puts every
//! episode already waiting for it into one message, up to [`BATCH_BYTES`], because
//! zenoh's cost is per message far more than per byte.

use gprl_wire::codec::allotment_bytes;
use gprl_wire::messages::{EpisodeHeader, SnapshotHeader, WorkerReport};
use serde::{Deserialize, Serialize};

use crate::BridgeError;

/// The layout of the network messages; bumped when it changes (4: episodes in batches).
pub const NETWORK_FORMAT: u32 = 4;

const EPISODE_TAG: u32 = 0x4550_4953; // "EPIS"
const BATCH_TAG: u32 = 0x4550_5342; // "EPSB"
const SNAPSHOT_TAG: u32 = 0x534e_4150; // "SNAP"

/// Bytes in front of an episode's values: tag, format numbers and the header's fields.
const EPISODE_HEADER_BYTES: usize = 109;
/// Bytes in front of a batch's first episode: tag, format number, episode count.
const BATCH_HEADER_BYTES: usize = 12;

/// The size up to which a batch takes more episodes: one zenoh message, so that a batch
/// travels whole and is read where it lies on arrival (4 episodes of 200 steps). An
/// episode larger than this goes in a batch of its own, which crosses in pieces
/// ([`crate::pieces`]) and is copied once as it is joined.
pub const BATCH_BYTES: usize = crate::pieces::MESSAGE_BYTES;

/// The bytes an episode of `values` values takes on the network: its encoding and its
/// length in the batch (the batch's own 12 bytes are shared by its episodes).
pub fn episode_bytes_on_network(values: usize) -> usize {
    4 + EPISODE_HEADER_BYTES + 8 * values
}

/// Episodes for one network message: `count`, then each episode's length and encoding.
pub struct EpisodeBatch {
    bytes: Vec<u8>,
    count: u32,
}

impl Default for EpisodeBatch {
    fn default() -> Self {
        Self::new()
    }
}

impl EpisodeBatch {
    pub fn new() -> Self {
        let mut bytes = Vec::with_capacity(BATCH_BYTES);
        put_u32(&mut bytes, BATCH_TAG);
        put_u32(&mut bytes, NETWORK_FORMAT);
        put_u32(&mut bytes, 0);
        Self { bytes, count: 0 }
    }

    /// Episodes in the batch.
    pub fn len(&self) -> u32 {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Whether an episode of `values` values still fits under [`BATCH_BYTES`] (an
    /// empty batch takes any episode).
    pub fn has_room_for(&self, values: usize) -> bool {
        self.is_empty() || self.bytes.len() + episode_bytes_on_network(values) <= BATCH_BYTES
    }

    pub fn push(&mut self, header: &EpisodeHeader, values: &[f64]) {
        let len = EPISODE_HEADER_BYTES + 8 * values.len();
        // An episode's length fits in 32 bits: the learner's episodes are sized for
        // shared memory, far below 4 GiB.
        put_u32(&mut self.bytes, len as u32);
        write_episode(&mut self.bytes, header, values);
        self.count += 1;
    }

    /// The message, and the episodes in it; the batch is empty again.
    pub fn take(&mut self) -> (Vec<u8>, u32) {
        let count = std::mem::replace(&mut self.count, 0);
        let mut bytes = std::mem::replace(&mut self.bytes, Self::new().bytes);
        bytes[8..BATCH_HEADER_BYTES].copy_from_slice(&count.to_le_bytes());
        (bytes, count)
    }
}

/// Where each episode of the batch in `bytes` lies, refused unless every byte is
/// accounted for; each episode is then read with [`decode_episode_header`]. A refused
/// batch says how many episodes it announced ([`Unbatched::announced`]), so that they
/// are counted.
pub fn split_batch(bytes: &[u8]) -> Result<Vec<std::ops::Range<usize>>, Unbatched> {
    let mut reader = Reader::new(bytes, "episode batch");
    let refuse = |announced, error| Unbatched { announced, error };
    reader.expect_tag(BATCH_TAG).map_err(|e| refuse(1, e))?;
    let count = reader.u32().map_err(|e| refuse(1, e))?;
    let announced = u64::from(count.max(1));
    let mut episodes = Vec::with_capacity(count.min(4096) as usize);
    for _ in 0..count {
        let len = reader.u32().map_err(|e| refuse(announced, e))? as usize;
        let start = reader.at;
        if reader.remaining() < len {
            let detail = format!("an episode of {len} bytes, {} left", reader.remaining());
            return Err(refuse(announced, reader.malformed(detail)));
        }
        reader.at += len;
        episodes.push(start..start + len);
    }
    if reader.remaining() != 0 {
        let detail = format!("{} bytes after {count} episodes", reader.remaining());
        return Err(refuse(announced, reader.malformed(detail)));
    }
    Ok(episodes)
}

/// A batch that could not be split, and how many episodes it said it held (at least 1).
#[derive(Debug)]
pub struct Unbatched {
    pub announced: u64,
    pub error: BridgeError,
}

fn write_episode(out: &mut Vec<u8>, header: &EpisodeHeader, values: &[f64]) {
    // Every field by name, with no `..`: a field added to the header fails to compile
    // here (and in `decode_episode`) until it crosses too, with NETWORK_FORMAT bumped.
    let EpisodeHeader {
        format,
        run_id,
        worker,
        state_dim,
        action_dim,
        index,
        policy_version,
        len,
        total_return,
        env_seed,
        terminated,
        epoch,
        batch,
        incarnation,
        slot,
    } = *header;
    put_u32(out, EPISODE_TAG);
    put_u32(out, NETWORK_FORMAT);
    put_u32(out, format);
    put_u64(out, run_id);
    put_u32(out, worker);
    put_u32(out, state_dim);
    put_u32(out, action_dim);
    put_u64(out, index);
    put_u64(out, policy_version);
    put_u64(out, len);
    put_u64(out, total_return.to_bits());
    put_u64(out, env_seed);
    out.push(terminated);
    put_u64(out, epoch);
    put_u64(out, batch);
    put_u64(out, incarnation);
    put_u32(out, slot);
    put_u64(out, values.len() as u64);
    // The values are most of the message, and this runs for every episode a rollout host
    // sends: on a little-endian host their bytes are the network's, one copy.
    #[cfg(target_endian = "little")]
    out.extend_from_slice(bytemuck::cast_slice(values));
    #[cfg(not(target_endian = "little"))]
    for value in values {
        out.extend_from_slice(&value.to_le_bytes());
    }
}

/// The episode in `bytes`, refused unless every byte is accounted for: the inverse of
/// [`write_episode`], for the tests. The bridge itself reads only the header
/// ([`decode_episode_header`]) and hands the values on as bytes ([`episode_value_bytes`]).
#[cfg(test)]
fn decode_episode(bytes: &[u8]) -> Result<(EpisodeHeader, Vec<f64>), BridgeError> {
    let header = decode_episode_header(bytes)?;
    let values = episode_value_bytes(bytes)
        .chunks_exact(8)
        .map(|value| f64::from_le_bytes(value.try_into().expect("8 bytes")))
        .collect();
    Ok((header, values))
}

/// The header of the episode in `bytes`, refused unless every byte is accounted for;
/// its values stay where they are ([`episode_value_bytes`]) until the learner host's
/// bridge writes them straight into a loaned shared-memory sample.
pub fn decode_episode_header(bytes: &[u8]) -> Result<EpisodeHeader, BridgeError> {
    let mut reader = Reader::new(bytes, "episode");
    reader.expect_tag(EPISODE_TAG)?;
    let header = EpisodeHeader {
        format: reader.u32()?,
        run_id: reader.u64()?,
        worker: reader.u32()?,
        state_dim: reader.u32()?,
        action_dim: reader.u32()?,
        index: reader.u64()?,
        policy_version: reader.u64()?,
        len: reader.u64()?,
        total_return: f64::from_bits(reader.u64()?),
        env_seed: reader.u64()?,
        terminated: reader.u8()?,
        epoch: reader.u64()?,
        batch: reader.u64()?,
        incarnation: reader.u64()?,
        slot: reader.u32()?,
    };
    let count = reader.u64()?;
    let left = reader.remaining() as u64;
    if count.checked_mul(8) != Some(left) {
        return Err(reader.malformed(format!("{count} values announced, {left} bytes follow")));
    }
    debug_assert_eq!(bytes.len() - reader.remaining(), EPISODE_HEADER_BYTES);
    Ok(header)
}

/// The values of the episode in `bytes` ([`decode_episode_header`] accepted it), 8
/// little-endian bytes each, where they lie in the message.
pub fn episode_value_bytes(bytes: &[u8]) -> &[u8] {
    bytes.get(EPISODE_HEADER_BYTES..).unwrap_or_default()
}

/// A snapshot's header and its sample's bytes (the encoding, then the allotment), as one
/// network message.
pub fn encode_snapshot(header: &SnapshotHeader, bytes: &[u8]) -> Vec<u8> {
    let SnapshotHeader {
        run_id,
        version,
        len,
        epoch,
        shares,
    } = *header;
    let mut out = Vec::with_capacity(44 + bytes.len());
    put_u32(&mut out, SNAPSHOT_TAG);
    put_u32(&mut out, NETWORK_FORMAT);
    put_u64(&mut out, run_id);
    put_u64(&mut out, version);
    put_u64(&mut out, len);
    put_u64(&mut out, epoch);
    put_u32(&mut out, shares);
    out.extend_from_slice(bytes);
    out
}

/// The snapshot in `message`: its header and its sample's bytes, as many as the header
/// says (the encoding's length and the allotment's entries).
pub fn decode_snapshot(message: &[u8]) -> Result<(SnapshotHeader, &[u8]), BridgeError> {
    let mut reader = Reader::new(message, "snapshot");
    reader.expect_tag(SNAPSHOT_TAG)?;
    let header = SnapshotHeader {
        run_id: reader.u64()?,
        version: reader.u64()?,
        len: reader.u64()?,
        epoch: reader.u64()?,
        shares: reader.u32()?,
    };
    let rest = reader.rest();
    let expected = header
        .len
        .checked_add(allotment_bytes(header.shares) as u64);
    if expected != Some(rest.len() as u64) {
        return Err(BridgeError::Malformed {
            what: "snapshot",
            detail: format!(
                "header says {} bytes and {} allotment entries, {} bytes follow",
                header.len,
                header.shares,
                rest.len()
            ),
        });
    }
    Ok((header, rest))
}

/// What a rollout host asks for when it joins.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub network_format: u32,
    /// How many workers the host will run.
    pub workers: u32,
}

/// The learner host's answer: the run, its resolved configuration and the host's part.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum JoinReply {
    Welcome(Welcome),
    /// Why the host was not taken (no free worker slots, another format).
    Refused(String),
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Welcome {
    /// The run's id (16 hex digits): it is in every key of the run.
    pub run_id: String,
    /// The run's name (its preset), for the joined host's output.
    pub preset: String,
    /// The run's resolved `config.toml`, as the learner host wrote it.
    pub config_toml: String,
    /// The number the learner host gave this host (1, 2, …; the learner host is 0).
    pub host: u32,
    /// The run's worker numbers this host runs.
    pub workers: Vec<u32>,
    /// Where each worker's episode indices start (a rejoined slot never repeats an index).
    pub first_episodes: Vec<u64>,
}

/// One worker's counts, as a rollout host forwards its report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkerCounts {
    pub worker: u32,
    pub closing: bool,
    pub published: u64,
    pub env_steps: u64,
    pub discarded: u64,
    pub in_flight: u64,
    /// Which start of the worker sent it: the learner hears of a replacement from it.
    pub incarnation: u64,
}

impl From<&WorkerReport> for WorkerCounts {
    fn from(report: &WorkerReport) -> Self {
        Self {
            worker: report.worker,
            closing: report.closing != 0,
            published: report.published,
            env_steps: report.env_steps,
            discarded: report.discarded,
            in_flight: report.in_flight,
            incarnation: report.incarnation,
        }
    }
}

impl From<&WorkerCounts> for WorkerReport {
    fn from(counts: &WorkerCounts) -> Self {
        Self {
            worker: counts.worker,
            closing: u8::from(counts.closing),
            published: counts.published,
            env_steps: counts.env_steps,
            discarded: counts.discarded,
            in_flight: counts.in_flight,
            incarnation: counts.incarnation,
            ..WorkerReport::default()
        }
    }
}

/// What a rollout host's bridge reports about itself, now and then and as it stops.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct HostReport {
    pub host: u32,
    /// Episodes the bridge took from its host's workers and put on the network.
    pub forwarded: u64,
    /// The latest report of each of the host's workers.
    pub workers: Vec<WorkerCounts>,
    /// True in the last report, sent once the host's workers have stopped.
    pub closing: bool,
}

/// A control message to every rollout host of a run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Control {
    /// The run reached its target: stop the workers, forward what they sent, report, exit.
    Stop,
    /// The run failed on the learner host (the reason): stop as for `Stop`, and fail.
    Failed(String),
}

/// A control message as JSON bytes.
pub fn to_json<T: Serialize>(message: &T) -> Vec<u8> {
    // Plain structs of numbers, strings and vectors: serialising them cannot fail.
    serde_json::to_vec(message).unwrap_or_default()
}

pub fn from_json<T: for<'de> Deserialize<'de>>(
    what: &'static str,
    bytes: &[u8],
) -> Result<T, BridgeError> {
    serde_json::from_slice(bytes).map_err(|err| BridgeError::Malformed {
        what,
        detail: err.to_string(),
    })
}

fn put_u32(out: &mut Vec<u8>, value: u32) {
    out.extend_from_slice(&value.to_le_bytes());
}

fn put_u64(out: &mut Vec<u8>, value: u64) {
    out.extend_from_slice(&value.to_le_bytes());
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], what: &'static str) -> Self {
        Self { bytes, at: 0, what }
    }

    fn malformed(&self, detail: String) -> BridgeError {
        BridgeError::Malformed {
            what: self.what,
            detail,
        }
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], BridgeError> {
        let end = self.at + N;
        let chunk = self
            .bytes
            .get(self.at..end)
            .ok_or_else(|| self.malformed(format!("ends after {} bytes", self.bytes.len())))?;
        self.at = end;
        let mut array = [0; N];
        array.copy_from_slice(chunk);
        Ok(array)
    }

    fn u8(&mut self) -> Result<u8, BridgeError> {
        Ok(self.take::<1>()?[0])
    }

    fn u32(&mut self) -> Result<u32, BridgeError> {
        self.take().map(u32::from_le_bytes)
    }

    fn u64(&mut self) -> Result<u64, BridgeError> {
        self.take().map(u64::from_le_bytes)
    }

    fn expect_tag(&mut self, tag: u32) -> Result<(), BridgeError> {
        let got = self.u32()?;
        if got != tag {
            return Err(self.malformed(format!("tag {got:08x}, expected {tag:08x}")));
        }
        let format = self.u32()?;
        if format != NETWORK_FORMAT {
            return Err(self.malformed(format!(
                "network format {format}, this gprl reads {NETWORK_FORMAT}"
            )));
        }
        Ok(())
    }

    fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }

    fn rest(&mut self) -> &'a [u8] {
        let rest = &self.bytes[self.at..];
        self.at = self.bytes.len();
        rest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An episode's header fields and values, as it lies in a batch.
    fn encode_episode(header: &EpisodeHeader, values: &[f64]) -> Vec<u8> {
        let mut out = Vec::with_capacity(EPISODE_HEADER_BYTES + 8 * values.len());
        write_episode(&mut out, header, values);
        out
    }

    fn episode() -> (EpisodeHeader, Vec<f64>) {
        let header = EpisodeHeader {
            format: gprl_wire::messages::EPISODE_FORMAT,
            run_id: 0xdead_beef_0123_4567,
            worker: 3,
            state_dim: 2,
            action_dim: 1,
            index: 1 << 33,
            policy_version: 17,
            len: 2,
            total_return: -2.0,
            env_seed: 99,
            terminated: 1,
            epoch: 0x0bad_cafe,
            batch: 18,
            incarnation: 2,
            slot: 5,
        };
        let values = vec![-0.5, 0.0, -0.49, 0.01, -0.47, 0.02, 2.0, 0.0, -1.0, -1.0];
        (header, values)
    }

    #[test]
    fn an_episode_crosses_bit_for_bit() {
        let (header, mut values) = episode();
        values[3] = f64::from_bits(0x3ff0_0000_0000_0001); // one ulp above 1
        let bytes = encode_episode(&header, &values);
        // The size docs/bridge.md plans with: a 101-byte header, then 8 bytes a value.
        assert_eq!(bytes.len(), EPISODE_HEADER_BYTES + 8 * values.len());
        let (back, back_values) = decode_episode(&bytes).unwrap();
        assert_eq!(back, header);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back_values), bits(&values));
    }

    #[test]
    fn a_cut_or_padded_episode_is_refused() {
        let (header, values) = episode();
        let bytes = encode_episode(&header, &values);
        for cut in [0, 3, 8, 40, bytes.len() - 1] {
            assert!(decode_episode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut padded = bytes.clone();
        padded.push(0);
        assert!(decode_episode(&padded).is_err());
        let mut other_format = bytes;
        other_format[4] = 9;
        assert!(decode_episode(&other_format).is_err());
    }

    #[test]
    fn a_batch_carries_its_episodes_in_order_and_stops_at_its_size() {
        let (header, values) = episode();
        let mut batch = EpisodeBatch::new();
        let mut headers = Vec::new();
        for i in 0..3 {
            assert!(batch.has_room_for(values.len()));
            let header = EpisodeHeader {
                index: header.index + i,
                ..header
            };
            batch.push(&header, &values);
            headers.push(header);
        }
        let (bytes, count) = batch.take();
        assert_eq!(count, 3);
        assert!(batch.is_empty(), "taking a batch empties it");
        assert_eq!(
            bytes.len(),
            BATCH_HEADER_BYTES + 3 * episode_bytes_on_network(values.len())
        );
        let episodes = split_batch(&bytes).unwrap();
        let back: Vec<_> = episodes
            .iter()
            .map(|range| decode_episode(&bytes[range.clone()]).unwrap())
            .collect();
        assert_eq!(
            back,
            headers
                .iter()
                .map(|h| (*h, values.clone()))
                .collect::<Vec<_>>()
        );

        // Filled to its size: the next episode would cross BATCH_BYTES.
        let big = vec![0.5; 1000];
        let mut full = EpisodeBatch::new();
        while full.has_room_for(big.len()) {
            full.push(&header, &big);
        }
        let (bytes, count) = full.take();
        assert!(bytes.len() <= BATCH_BYTES);
        assert!(bytes.len() + episode_bytes_on_network(big.len()) > BATCH_BYTES);
        assert_eq!(split_batch(&bytes).unwrap().len(), count as usize);
        // An episode larger than a batch goes alone.
        let huge = vec![0.0; BATCH_BYTES / 8];
        assert!(EpisodeBatch::new().has_room_for(huge.len()));
    }

    #[test]
    fn a_cut_or_padded_batch_is_refused_with_its_count() {
        let (header, values) = episode();
        let mut batch = EpisodeBatch::new();
        batch.push(&header, &values);
        batch.push(&header, &values);
        let (bytes, _) = batch.take();
        for cut in [BATCH_HEADER_BYTES + 2, bytes.len() - 1] {
            let refused = split_batch(&bytes[..cut]).unwrap_err();
            assert_eq!(refused.announced, 2, "cut at {cut}");
        }
        let mut padded = bytes.clone();
        padded.push(0);
        assert_eq!(split_batch(&padded).unwrap_err().announced, 2);
        assert_eq!(split_batch(&bytes[..5]).unwrap_err().announced, 1);
        let single = encode_episode(&header, &values);
        assert!(split_batch(&single).is_err(), "an episode is no batch");
    }

    #[test]
    fn a_snapshot_crosses_and_its_length_is_checked() {
        let header = SnapshotHeader {
            run_id: 7,
            version: 4,
            len: 5,
            epoch: 9,
            shares: 1,
        };
        let sample: Vec<u8> = (1..=5 + allotment_bytes(1) as u8).collect();
        let bytes = encode_snapshot(&header, &sample);
        let (back, payload) = decode_snapshot(&bytes).unwrap();
        assert_eq!((back, payload), (header, &sample[..]));
        assert!(decode_snapshot(&bytes[..bytes.len() - 1]).is_err());
        let no_allotment = SnapshotHeader {
            shares: 0,
            ..header
        };
        assert!(decode_snapshot(&encode_snapshot(&no_allotment, &sample)).is_err());
        assert!(decode_episode(&bytes).is_err(), "a snapshot is no episode");
    }

    #[test]
    fn control_messages_round_trip_and_garbage_is_refused() {
        let report = HostReport {
            host: 2,
            forwarded: 10,
            workers: vec![WorkerCounts {
                worker: 1,
                published: 10,
                ..Default::default()
            }],
            closing: true,
        };
        let back: HostReport = from_json("report", &to_json(&report)).unwrap();
        assert_eq!(back, report);
        assert!(from_json::<HostReport>("report", b"{\"host\": -1}").is_err());
        // A host of the same network format reads a failed run's reason, and `Stop` is
        // the bare word it always was on the network.
        let failed = Control::Failed("the worker 0 died".into());
        assert_eq!(
            from_json::<Control>("control", &to_json(&failed)).unwrap(),
            failed
        );
        assert_eq!(to_json(&Control::Stop), b"\"Stop\"");
    }
}
