//! The fuzz targets' fallback without nightly: proptest throws random, mutated-valid and deeply
//! nested inputs at the same five entry points `cargo fuzz` drives (`fuzz/src/lib.rs`, included
//! below), which must never panic (a parse may fail; a successful one must keep its promises).
//! Also checks the committed seeds (`fuzz/seeds/`) are the generated ones and all valid, and the
//! harness's CRC against the wire format's.
//!
//! `fuzz/run.sh` runs this when no nightly toolchain is installed. More cases:
//! `PROPTEST_CASES=20000 cargo test --release -p phil-tests --test fuzz_fallback`.
//! Rewrite the seeds after a format change: `PHIL_WRITE_FUZZ_SEEDS=1 cargo test ... seeds`.

#[path = "../../fuzz/src/lib.rs"]
#[allow(dead_code)]
mod harness;

use std::path::{Path, PathBuf};

use harness::{Seal, TARGETS};
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every seed of a target, named: the generated ones and the shipped files.
fn all_seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let mut out = harness::seeds(target);
    for dir in harness::shipped_seed_dirs(target) {
        for e in std::fs::read_dir(repo_root().join(dir)).unwrap() {
            let p = e.unwrap().path();
            if matches!(
                p.extension().and_then(|x| x.to_str()),
                Some("toml" | "json")
            ) {
                out.push((p.display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out
}

#[test]
fn seeds_are_committed_and_valid() {
    let write = std::env::var_os("PHIL_WRITE_FUZZ_SEEDS").is_some_and(|v| v == "1");
    for t in TARGETS {
        let dir = repo_root().join("fuzz/seeds").join(t);
        let seeds = harness::seeds(t);
        if write {
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            for (name, bytes) in &seeds {
                std::fs::write(dir.join(name), bytes).unwrap();
            }
        }
        let mut committed: Vec<String> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        committed.sort();
        let mut expected: Vec<String> = seeds.iter().map(|s| s.0.clone()).collect();
        expected.sort();
        assert_eq!(
            committed, expected,
            "fuzz/seeds/{t}: stale files (PHIL_WRITE_FUZZ_SEEDS=1 rewrites them)"
        );
        for (name, bytes) in &seeds {
            let on_disk = std::fs::read(dir.join(name)).unwrap();
            assert!(
                on_disk == *bytes,
                "fuzz/seeds/{t}/{name} differs from the generated seed (PHIL_WRITE_FUZZ_SEEDS=1)"
            );
            assert!(harness::run(t, bytes), "seed {t}/{name} is not accepted");
        }
        // The shipped files are seeds too; they need not all be valid here (systemcore.toml
        // names cores 1..=3, which a 2-core machine does not have), only not crash.
        for (_, bytes) in all_seeds(t) {
            harness::run(t, &bytes);
        }
    }
    let total: u64 = TARGETS
        .iter()
        .flat_map(|t| std::fs::read_dir(repo_root().join("fuzz/seeds").join(t)).unwrap())
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(total < 50_000, "fuzz/seeds is {total} bytes; keep it small");
}

#[test]
fn harness_crc_is_the_wire_formats() {
    for (name, bytes) in harness::sample_datagrams() {
        assert!(harness::datagram(&harness::datagram_input(
            Seal::Raw,
            &bytes
        )));
        if name.ends_with("keyed") {
            continue;
        }
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        assert_eq!(harness::crc32(body).to_le_bytes(), crc, "{name}");
        assert_eq!(harness::seal_crc(body), bytes, "{name}");
    }
}

/// Deterministic mutations of a valid input, the kinds libFuzzer makes: bit flips, byte sets,
/// inserted / deleted / duplicated runs, truncation, and splicing in structural characters.
#[derive(Clone, Debug)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Duplicate(usize, usize, usize),
    Truncate(usize),
    Token(usize, &'static str),
}

const TOKENS: &[&str] = &[
    "[",
    "]",
    "{",
    "}",
    ":",
    ",",
    "\n",
    "\"",
    "'",
    "#",
    "\0",
    "=",
    "[[",
    "]]",
    " ",
    "-",
    "1e999",
    "NaN",
    "inf",
    "-0",
    "!!",
    "%",
    "\r\n",
    "\u{feff}",
    "é",
    "\u{10ffff}",
    "99999999999999999999",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (any::<usize>(), 1usize..64, any::<usize>())
            .prop_map(|(i, n, j)| Mutation::Duplicate(i, n, j)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), prop::sample::select(TOKENS)).prop_map(|(i, t)| Mutation::Token(i, t)),
    ]
}

fn mutate(mut v: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        let n = v.len();
        let at = |i: usize| if n == 0 { 0 } else { i % (n + 1) };
        match m {
            Mutation::Flip(i, b) if n > 0 => v[i % n] ^= 1 << b,
            Mutation::Set(i, b) if n > 0 => v[i % n] = *b,
            Mutation::Insert(i, bytes) => {
                let i = at(*i);
                v.splice(i..i, bytes.iter().copied());
            }
            Mutation::Delete(i, len) if n > 0 => {
                let i = i % n;
                v.drain(i..(i + len).min(n));
            }
            Mutation::Duplicate(i, len, j) if n > 0 => {
                let i = i % n;
                let run = v[i..(i + len).min(n)].to_vec();
                let j = at(*j);
                v.splice(j..j, run);
            }
            Mutation::Truncate(i) => v.truncate(at(*i)),
            Mutation::Token(i, t) => {
                let i = at(*i);
                v.splice(i..i, t.bytes());
            }
            _ => {}
        }
    }
    v
}

fn config() -> ProptestConfig {
    // PROPTEST_CASES, if set, wins (ProptestConfig::default reads it); else 512.
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(512);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A target name and one of its seeds.
fn target_and_seed() -> impl Strategy<Value = (&'static str, Vec<u8>)> {
    prop::sample::select(TARGETS.to_vec()).prop_flat_map(|t| {
        let seeds: Vec<Vec<u8>> = all_seeds(t).into_iter().map(|s| s.1).collect();
        (Just(t), prop::sample::select(seeds))
    })
}

/// Text made of the characters the parsers care about.
fn structural_text() -> impl Strategy<Value = String> {
    prop::collection::vec(
        prop_oneof![
            prop::sample::select(TOKENS).prop_map(str::to_string),
            "[a-zA-Z_]{1,8}",
            "-?[0-9]{1,4}(\\.[0-9]{1,3})?",
        ],
        0..200,
    )
    .prop_map(|v| v.concat())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_bytes_never_panic(target in prop::sample::select(TARGETS.to_vec()),
                                mode in any::<u8>(),
                                bytes in prop::collection::vec(any::<u8>(), 0..1500)) {
        let mut input = vec![mode];
        input.extend(bytes);
        harness::run(target, &input);
    }

    #[test]
    fn random_structured_text_never_panics(target in prop::sample::select(TARGETS.to_vec()),
                                           mode in 0u8..7,
                                           text in structural_text()) {
        // The mode byte matters to datagram and dataset only; the text loaders read it as text.
        let mut input = vec![mode];
        input.extend(text.bytes());
        harness::run(target, &input);
        harness::run(target, text.as_bytes());
    }

    #[test]
    fn mutated_seeds_never_panic((target, seed) in target_and_seed(),
                                 mutations in prop::collection::vec(mutation(), 1..8)) {
        let input = mutate(seed, &mutations);
        harness::run(target, &input);
        if target == "datagram" && !input.is_empty() {
            // The same bytes with their CRC recomputed: the body decoder sees the mutation.
            let mut sealed = input.clone();
            sealed[0] = Seal::Crc as u8;
            let body_end = sealed.len().saturating_sub(4).max(1);
            harness::run(target, &sealed[..body_end]);
        }
    }

    #[test]
    fn deep_nesting_never_overflows(target in prop::sample::select(TARGETS.to_vec()),
                                    open in prop::sample::select(vec!["[", "{", "{a:", "{\"a\":", "[[", "a=[", "{a={"]),
                                    depth in 1usize..60_000,
                                    prefix in prop::sample::select(vec!["", "K: ", "x = ", "{\"tags\":", "camera_matrix:\n  data: "])) {
        let text = format!("{prefix}{}1{}", open.repeat(depth), "]}".repeat(depth));
        harness::run(target, text.as_bytes());
        let mut input = vec![0u8];
        input.extend(text.bytes());
        harness::run(target, &input);
    }
}
