//! The one bincode configuration every decode of bytes from outside uses: bounded, so
//! that a length field that claims 2⁶⁰ elements is an error, not an allocation.
//!
//! bincode reads a string or byte buffer by allocating the length it claims before it
//! reads the bytes; its limit refuses any such claim over [`DECODE_LIMIT`] bytes. A
//! sequence (`Vec<f64>`, a GP's basis) is read through serde, which preallocates at most
//! 1 MiB whatever length the bytes claim, and grows only as elements actually arrive, so
//! a decode holds at most a small multiple of its input's size.

use bincode::config::{Configuration, Limit, LittleEndian, Varint};
use bincode::error::DecodeError;
use serde::de::DeserializeOwned;

/// The most bytes bincode may allocate for all the strings and byte buffers of one value
/// (every type gprl sends or saves holds a few short strings: a preset's name).
pub const DECODE_LIMIT: usize = 1 << 20;

/// bincode's standard configuration with [`DECODE_LIMIT`]; it reads what
/// `bincode::config::standard()` writes.
pub fn config() -> Configuration<LittleEndian, Varint, Limit<DECODE_LIMIT>> {
    bincode::config::standard().with_limit::<DECODE_LIMIT>()
}

/// A `T` from the front of `bytes`, with the bytes it used.
pub fn decode_prefix<T: DeserializeOwned>(bytes: &[u8]) -> Result<(T, usize), DecodeError> {
    bincode::serde::decode_from_slice(bytes, config())
}

/// What went wrong in a decode, in words (bincode's own for all but the limit).
pub fn describe(err: &DecodeError) -> String {
    match err {
        DecodeError::LimitExceeded => {
            format!("a length field claims more than the decode limit of {DECODE_LIMIT} bytes")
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
}
