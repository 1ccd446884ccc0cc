//! AFL entry of the `episode` target (`gprl_fuzz::episode`).
fn main() {
    afl::fuzz!(|bytes: &[u8]| {
        let _ = gprl_fuzz::episode(bytes);
    });
}
