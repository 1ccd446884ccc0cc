//! The one bincode configuration every decode of bytes from outside uses: bounded, so
//! that a length field that claims 2⁶⁰ elements is an error, not an allocation.
//!
//! bincode counts every byte it decodes against its limit — each number at its size in
//! memory, each string or byte buffer at the length it claims, before it allocates it —
//! and stops at the limit. A legitimate value takes at most 8 times its encoded size in
//! memory (varint encoding writes a small `u64` in one byte), so the limit is the
//! smallest power of two of at least 8 × the input's length (1 MiB at the least): a
//! checkpoint of a 4096-vector GP (268 MB) decodes, and no decode claims more than
//! 8 × its input plus 1 MiB. A sequence (`Vec<f64>`, a GP's basis) is read through
//! serde, which preallocates at most 1 MiB whatever length the bytes claim, and grows
//! only as elements actually arrive.

use bincode::config::{Configuration, Limit, LittleEndian, Varint};
use bincode::error::DecodeError;
use serde::de::DeserializeOwned;

/// The smallest decode limit: every message of a run fits in it.
pub const MIN_DECODE_LIMIT: usize = 1 << 20;

/// bincode's standard configuration with limit `LIMIT`; it reads what
/// `bincode::config::standard()` writes.
fn config<const LIMIT: usize>() -> Configuration<LittleEndian, Varint, Limit<LIMIT>> {
    bincode::config::standard().with_limit::<LIMIT>()
}

/// The limit a decode of `length` bytes runs with (see the module's documentation).
pub fn decode_limit(length: usize) -> usize {
    length
        .saturating_mul(8)
        .max(MIN_DECODE_LIMIT)
        .checked_next_power_of_two()
        .unwrap_or(usize::MAX)
}

/// A `T` from the front of `bytes`, with the bytes it used.
pub fn decode_prefix<T: DeserializeOwned>(bytes: &[u8]) -> Result<(T, usize), DecodeError> {
    // bincode's limit is a type parameter: one instance per power of two from 1 MiB.
    macro_rules! with_limit_of {
        ($($shift:literal)*) => {
            match decode_limit(bytes.len()) {
                $(limit if limit == 1 << $shift => {
                    bincode::serde::decode_from_slice(bytes, config::<{ 1 << $shift }>())
                })*
                _ => Err(DecodeError::LimitExceeded),
            }
        };
    }
    with_limit_of!(20 21 22 23 24 25 26 27 28 29 30 31 32 33 34 35)
}

/// What went wrong in a decode, in words (bincode's own for all but the limit).
pub fn describe(err: &DecodeError) -> String {
    match err {
        DecodeError::LimitExceeded => {
            "a length field claims more than the decode limit (8 times the input's size, \
             1 MiB at the least)"
                .to_owned()
        }
        other => other.to_string(),
    }
}

/// A `T` that takes exactly `bytes`: trailing bytes are an error.
pub fn decode_exact<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    let (value, used) = decode_prefix(bytes).map_err(|err| describe(&err))?;
    if used != bytes.len() {
        return Err(format!("{} trailing bytes", bytes.len() - used));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_claimed_length_beyond_the_limit_is_an_error_not_an_allocation() {
        // A String that claims 2^60 bytes: varint tag 253 (u64 follows), then the length.
        let mut bytes = vec![253];
        bytes.extend_from_slice(&(1u64 << 60).to_le_bytes());
        bytes.extend_from_slice(b"short");
        let err = decode_exact::<String>(&bytes).expect_err("refused");
        assert!(err.contains("decode limit"), "{err}");
        // A vector that claims 2^60 f64s holds 1: serde preallocates 1 MiB at most.
        let err = decode_exact::<Vec<f64>>(&bytes).expect_err("refused");
        assert!(!err.is_empty());
        let good = bincode::serde::encode_to_vec(
            ("pole-gp-reinforce".to_owned(), vec![1.5f64; 3]),
            bincode::config::standard(),
        )
        .expect("encodes");
        assert_eq!(
            decode_exact::<(String, Vec<f64>)>(&good).expect("decodes"),
            ("pole-gp-reinforce".to_owned(), vec![1.5; 3])
        );
        assert!(
            decode_exact::<(String, Vec<f64>)>(&[good.clone(), vec![0]].concat())
                .expect_err("trailing")
                .contains("1 trailing")
        );
    }

    #[test]
    fn a_value_larger_than_the_smallest_limit_decodes() {
        // 300 000 f64s (2.4 MB, a GP of about 550 basis vectors' covariance): more than
        // MIN_DECODE_LIMIT, and small varint numbers at 8 times their encoded size too.
        let big = (vec![0.25f64; 300_000], vec![1u64; 200_000]);
        let bytes =
            bincode::serde::encode_to_vec(&big, bincode::config::standard()).expect("encodes");
        assert!(bytes.len() > MIN_DECODE_LIMIT);
        assert_eq!(
            decode_exact::<(Vec<f64>, Vec<u64>)>(&bytes).expect("decodes"),
            big
        );
        assert_eq!(decode_limit(0), MIN_DECODE_LIMIT);
        assert_eq!(
            decode_limit(bytes.len()),
            (8 * bytes.len()).next_power_of_two()
        );
    }
}
