//! `cargo +nightly fuzz run dataset`: see [`phil_fuzz::dataset`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    phil_fuzz::dataset(data);
});
