//! `cargo +nightly fuzz run field_layout`: see [`phil_fuzz::field_layout`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    phil_fuzz::field_layout(data);
});
