//! AFL entry of the `snapshot` target (`gprl_fuzz::snapshot`).
fn main() {
    afl::fuzz!(|bytes: &[u8]| {
        let _ = gprl_fuzz::snapshot(bytes);
    });
}
