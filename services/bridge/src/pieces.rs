//! Messages larger than one zenoh message may be, cut into pieces and put back together.
//!
//! A rollout host's episodes go on a session of zenoh's low-latency transport: a
//! publication is written to the TCP socket by the thread that publishes, with no queue
//! and no I/O thread between (`docs/bridge.md`, "Numbers"). That transport does not
//! fragment: a message must fit in the link's batch, which zenoh sizes from the TCP
//! connection's MSS — at least ~32.7 KB whatever the MSS, 48 KiB on this machine's
//! loopback — and a peer that receives a larger one closes the link. So every message, on
//! every session (one rule for all), is at most [`MESSAGE_BYTES`]; a larger one (a GP
//! snapshot is up to 732 KB, a long episode 32 KB or more) goes as pieces, each marked
//! with its place and their count in its attachment, and the receiver joins them per key.
//!
//! On one key, pieces come from one publisher, in order (one TCP link, one publishing
//! thread): a piece out of order means the message broke off (its publisher died and a
//! replacement started a new one), and it is dropped with a [`Broken`] that says so.

use std::collections::HashMap;

/// The most bytes one zenoh message carries: under the smallest batch zenoh gives a TCP
/// link (~32 700 bytes), with room for zenoh's own headers and the key.
pub const MESSAGE_BYTES: usize = 32_000;
/// The most pieces one message may have (~1 GB): a bound on what a receiver holds.
pub const MOST_PIECES: u32 = 32_768;
/// The size of a piece's mark (its attachment): its index and the count, 4 bytes each.
pub const MARK_BYTES: usize = 8;

/// `bytes` cut into pieces of at most [`MESSAGE_BYTES`], each with its mark; one piece
/// only if it fits (callers send such a message whole, without a mark).
pub fn cut(bytes: &[u8]) -> impl Iterator<Item = (&[u8], [u8; MARK_BYTES])> {
    let count = bytes.len().div_ceil(MESSAGE_BYTES).max(1) as u32;
    bytes
        .chunks(MESSAGE_BYTES)
        .chain(bytes.is_empty().then_some(&[][..]))
        .enumerate()
        .map(move |(index, piece)| (piece, mark(index as u32, count)))
}

fn mark(index: u32, count: u32) -> [u8; MARK_BYTES] {
    let mut out = [0; MARK_BYTES];
    out[..4].copy_from_slice(&index.to_le_bytes());
    out[4..].copy_from_slice(&count.to_le_bytes());
    out
}

/// A piece that does not continue the message it should: what was dropped.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Broken {
    pub key: String,
    pub reason: String,
}

impl std::fmt::Display for Broken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "a message in pieces on {}: {}", self.key, self.reason)
    }
}

/// The messages being joined, one per key.
#[derive(Default)]
pub struct Joiner {
    open: HashMap<String, Partial>,
}

struct Partial {
    count: u32,
    next: u32,
    bytes: Vec<u8>,
}

impl Joiner {
    /// Take the piece `bytes` marked `mark` on `key`: the whole message once this was its
    /// last piece. A piece that does not continue the open message drops that message
    /// (and itself, unless it starts a new one). A mark counts at least 2 pieces: a
    /// message that fits goes whole, unmarked.
    pub fn add(&mut self, key: &str, mark: &[u8], bytes: &[u8]) -> Result<Option<Vec<u8>>, Broken> {
        let broken = |reason: String| Broken {
            key: key.to_owned(),
            reason,
        };
        let [i0, i1, i2, i3, c0, c1, c2, c3] = *mark else {
            self.open.remove(key);
            return Err(broken(format!("a mark of {} bytes, not 8", mark.len())));
        };
        let (index, count) = (
            u32::from_le_bytes([i0, i1, i2, i3]),
            u32::from_le_bytes([c0, c1, c2, c3]),
        );
        if !(2..=MOST_PIECES).contains(&count) || index >= count {
            self.open.remove(key);
            return Err(broken(format!("piece {index} of {count}")));
        }
        let mut dropped = None;
        if let Some(open) = self.open.get(key) {
            if index != open.next || count != open.count {
                dropped = Some(format!(
                    "piece {index} of {count} came after piece {} of {}: the message broke \
                     off and is dropped",
                    open.next - 1,
                    open.count
                ));
                self.open.remove(key);
            }
        }
        if !self.open.contains_key(key) {
            if index != 0 {
                return Err(broken(dropped.unwrap_or_else(|| {
                    format!("piece {index} of {count} without the pieces before it: dropped")
                })));
            }
            self.open.insert(
                key.to_owned(),
                Partial {
                    count,
                    next: 0,
                    bytes: Vec::with_capacity(count as usize * MESSAGE_BYTES),
                },
            );
        }
        let open = self.open.get_mut(key).expect("opened above");
        open.bytes.extend_from_slice(bytes);
        open.next += 1;
        let whole = (open.next == open.count).then(|| {
            self.open
                .remove(key)
                .map(|partial| partial.bytes)
                .unwrap_or_default()
        });
        match dropped {
            // The new message started; the old one is reported (this one goes on).
            Some(reason) => Err(broken(reason)),
            None => Ok(whole),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn join_all(joiner: &mut Joiner, key: &str, bytes: &[u8]) -> Option<Vec<u8>> {
        let mut whole = None;
        for (piece, mark) in cut(bytes) {
            assert!(piece.len() <= MESSAGE_BYTES);
            assert!(whole.is_none(), "a message came out before its last piece");
            whole = joiner.add(key, &mark, piece).unwrap();
        }
        whole
    }

    #[test]
    fn a_message_cut_and_joined_is_what_it_was() {
        // What fits is one piece (and goes whole, unmarked).
        for len in [0, 1, MESSAGE_BYTES] {
            assert_eq!(cut(&vec![0; len]).count(), 1, "{len}");
        }
        let mut joiner = Joiner::default();
        for len in [MESSAGE_BYTES + 1, 3 * MESSAGE_BYTES, 732_325] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 7 % 251) as u8).collect();
            assert_eq!(cut(&bytes).count(), len.div_ceil(MESSAGE_BYTES), "{len}");
            assert_eq!(join_all(&mut joiner, "k", &bytes), Some(bytes), "{len}");
        }
        assert!(joiner.open.is_empty());
    }

    #[test]
    fn keys_are_joined_apart() {
        let (a, b) = (
            vec![1u8; 2 * MESSAGE_BYTES + 5],
            vec![2u8; MESSAGE_BYTES + 9],
        );
        let (pa, pb): (Vec<_>, Vec<_>) = (cut(&a).collect(), cut(&b).collect());
        let mut joiner = Joiner::default();
        assert_eq!(joiner.add("a", &pa[0].1, pa[0].0), Ok(None));
        assert_eq!(joiner.add("b", &pb[0].1, pb[0].0), Ok(None));
        assert_eq!(joiner.add("a", &pa[1].1, pa[1].0), Ok(None));
        assert_eq!(joiner.add("b", &pb[1].1, pb[1].0), Ok(Some(b)));
        assert_eq!(joiner.add("a", &pa[2].1, pa[2].0), Ok(Some(a)));
    }

    #[test]
    fn a_message_that_broke_off_is_dropped_and_the_next_one_arrives() {
        let old = vec![3u8; 3 * MESSAGE_BYTES];
        let new = vec![4u8; 2 * MESSAGE_BYTES];
        let (po, pn): (Vec<_>, Vec<_>) = (cut(&old).collect(), cut(&new).collect());
        let mut joiner = Joiner::default();
        joiner.add("k", &po[0].1, po[0].0).unwrap();
        joiner.add("k", &po[1].1, po[1].0).unwrap();
        // The old publisher died; its replacement starts a message of its own.
        let broken = joiner.add("k", &pn[0].1, pn[0].0).unwrap_err();
        assert!(broken.reason.contains("broke off"), "{broken}");
        assert_eq!(joiner.add("k", &pn[1].1, pn[1].0), Ok(Some(new)));
        // A piece without its beginning is dropped, and nothing stays open.
        assert!(joiner.add("k", &po[2].1, po[2].0).is_err());
        assert!(joiner.open.is_empty());
    }

    #[test]
    fn bad_marks_are_refused() {
        let mut joiner = Joiner::default();
        assert!(joiner.add("k", &[0; 4], b"x").is_err());
        assert!(joiner.add("k", &mark(2, 2), b"x").is_err());
        assert!(joiner.add("k", &mark(0, 0), b"x").is_err());
        assert!(joiner.add("k", &mark(0, 1), b"x").is_err());
        assert!(joiner.add("k", &mark(0, MOST_PIECES + 1), b"x").is_err());
        assert!(joiner.open.is_empty());
    }
}
