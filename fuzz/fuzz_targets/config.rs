//! `cargo +nightly fuzz run config`: see [`phil_fuzz::config`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    phil_fuzz::config(data);
});
