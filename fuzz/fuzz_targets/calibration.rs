//! `cargo +nightly fuzz run calibration`: see [`phil_fuzz::calibration`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    phil_fuzz::calibration(data);
});
