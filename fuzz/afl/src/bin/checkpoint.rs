//! AFL entry of the `checkpoint` target (`gprl_fuzz::checkpoint`).
fn main() {
    afl::fuzz!(|bytes: &[u8]| {
        let _ = gprl_fuzz::checkpoint(bytes);
    });
}
