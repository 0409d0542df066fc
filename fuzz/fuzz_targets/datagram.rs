//! `cargo +nightly fuzz run datagram`: see [`phil_fuzz::datagram`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    phil_fuzz::datagram(data);
});
