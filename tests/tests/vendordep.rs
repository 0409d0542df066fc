//! The vendordeps (`rio-client/vendordep/phil.json` for the 2027 season, SystemCore, and
//! `phil-2026.json` for the roboRIO) against real vendordeps of the same seasons, kept as
//! fixtures in `tests/fixtures/vendordeps/` (their sources: `rio-client/vendordep/README.md`):
//! same top-level keys and value types, same dependency-entry keys, the same year key and value,
//! platform names from the real files' vocabulary, each controller in its season's file. Then
//! that they agree with the code, and `deploy/vendordep.sh`: its dry run, and a real run that
//! builds the Maven repository with the natives this machine can build.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn load(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

fn fixture(name: &str) -> Value {
    load(&repo_root().join("tests/fixtures/vendordeps").join(name))
}

fn ours(name: &str) -> Value {
    load(&repo_root().join("rio-client/vendordep").join(name))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "boolean",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    }
}

fn obj(v: &Value) -> &serde_json::Map<String, Value> {
    v.as_object()
        .unwrap_or_else(|| panic!("not an object: {v}"))
}

fn list<'a>(v: &'a Value, key: &str) -> &'a Vec<Value> {
    v.get(key)
        .and_then(Value::as_array)
        .unwrap_or_else(|| panic!("{key} must be an array in {v}"))
}

fn string<'a>(v: &'a Value, key: &str) -> &'a str {
    v.get(key)
        .and_then(Value::as_str)
        .unwrap_or_else(|| panic!("{key} must be a string in {v}"))
}

const DEP_LISTS: [&str; 3] = ["javaDependencies", "jniDependencies", "cppDependencies"];
/// Where each dependency list names its platforms.
const PLATFORM_KEY: [(&str, &str); 2] = [
    ("jniDependencies", "validPlatforms"),
    ("cppDependencies", "binaryPlatforms"),
];
const YEAR_KEYS: [&str; 2] = ["frcYear", "wpilibYear"];

/// Every platform name a vendordep uses.
fn platforms(v: &Value) -> BTreeSet<String> {
    PLATFORM_KEY
        .iter()
        .flat_map(|(l, k)| list(v, l).iter().flat_map(move |d| list(d, k)))
        .map(|p| p.as_str().expect("platform names are strings").to_string())
        .collect()
}

/// The year key a vendordep carries and its value.
fn year(v: &Value) -> (&'static str, String) {
    let found: Vec<&str> = YEAR_KEYS
        .into_iter()
        .filter(|k| v.get(k).is_some())
        .collect();
    assert_eq!(
        found.len(),
        1,
        "one year key of {YEAR_KEYS:?}, not {found:?}"
    );
    (found[0], string(v, found[0]).to_string())
}

/// `ours` has `real`'s shape: top-level keys and value types, dependency-entry keys and types,
/// the year, and platform names from `vocabulary`.
fn check_shape(name: &str, ours: &Value, real: &Value, vocabulary: &BTreeSet<String>) {
    let keys = |v: &Value| -> BTreeMap<String, &'static str> {
        obj(v).iter().map(|(k, x)| (k.clone(), kind(x))).collect()
    };
    assert_eq!(
        keys(ours),
        keys(real),
        "{name}: top-level keys and types differ from the real vendordep's"
    );
    assert_eq!(year(ours), year(real), "{name}: the season's year");
    for l in DEP_LISTS {
        // The entry shapes the real file uses in this list (REVLib's C++ entries come with and
        // without headerClassifier); each of ours must be one of them, types included.
        let shapes: Vec<BTreeMap<String, &'static str>> = list(real, l).iter().map(keys).collect();
        assert!(!shapes.is_empty(), "the fixture has no {l}");
        let entries = list(ours, l);
        assert!(!entries.is_empty(), "{name}: {l} is empty");
        for e in entries {
            assert!(
                shapes.contains(&keys(e)),
                "{name}: {l} entry {e} has keys {:?}, the real file's are {shapes:?}",
                keys(e)
            );
        }
    }
    let used = platforms(ours);
    let unknown: Vec<&String> = used.difference(vocabulary).collect();
    assert!(
        unknown.is_empty(),
        "{name}: platforms {unknown:?} are not in the real files' vocabulary {vocabulary:?}"
    );
    // One library serves Java (JNI) and C++: both lists name the same platforms.
    let jni: BTreeSet<&str> = list(&list(ours, "jniDependencies")[0], "validPlatforms")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let cpp: BTreeSet<&str> = list(&list(ours, "cppDependencies")[0], "binaryPlatforms")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert_eq!(jni, cpp, "{name}: JNI and C++ platforms differ");
}

#[test]
fn phil_json_has_the_shape_of_the_real_2027_vendordeps() {
    let revlib = fixture("REVLib-2027.0.0-alpha-8.json");
    let photon = fixture("photonlib-v2027.0.0-alpha-2.json");
    // The two real 2027 files agree on the year key and value, and name SystemCore.
    assert_eq!(year(&revlib), ("wpilibYear", "2027_alpha7".to_string()));
    assert_eq!(year(&photon), year(&revlib));
    let vocabulary: BTreeSet<String> = platforms(&revlib)
        .union(&platforms(&photon))
        .cloned()
        .collect();
    assert!(vocabulary.contains("linuxsystemcore"));
    assert!(
        !vocabulary.contains("linuxathena"),
        "no 2027 vendordep builds for the roboRIO"
    );
    let phil = ours("phil.json");
    check_shape("phil.json", &phil, &revlib, &vocabulary);
    let used = platforms(&phil);
    for p in [
        "linuxsystemcore",
        "linuxarm64",
        "linuxx86-64",
        "windowsx86-64",
        "osxuniversal",
    ] {
        assert!(used.contains(p), "phil.json lacks {p}");
    }
}

#[test]
fn phil_2026_json_has_the_shape_of_the_real_2026_vendordep() {
    let revlib = fixture("REVLib-2026.0.0.json");
    assert_eq!(year(&revlib), ("frcYear", "2026".to_string()));
    let vocabulary = platforms(&revlib);
    let phil = ours("phil-2026.json");
    check_shape("phil-2026.json", &phil, &revlib, &vocabulary);
    let used = platforms(&phil);
    for p in [
        "linuxathena",
        "linuxarm64",
        "linuxx86-64",
        "windowsx86-64",
        "osxuniversal",
    ] {
        assert!(used.contains(p), "phil-2026.json lacks {p}");
    }
}

/// Both controllers are covered: the roboRIO by the 2026 file, SystemCore by the 2027 one, from
/// one Maven repository (the same artifacts), and the fields GradleRIO reads agree with the code.
#[test]
fn vendordeps_cover_both_controllers_and_agree_with_the_code() {
    let root = repo_root();
    let files = [
        ("phil.json", "linuxsystemcore"),
        ("phil-2026.json", "linuxathena"),
    ];
    let cargo = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let ws_version = cargo
        .lines()
        .find_map(|l| l.strip_prefix("version = "))
        .map(|v| v.trim_matches('"').to_string())
        .expect("workspace version");
    let ffi_toml = std::fs::read_to_string(root.join("rio-client/ffi/Cargo.toml")).unwrap();
    let phil_java = std::fs::read_to_string(
        root.join("rio-client/java/src/main/java/org/philfrc/phil/Phil.java"),
    )
    .unwrap();
    let mut artifacts = Vec::new();
    for (file, controller) in files {
        let v = ours(file);
        assert!(
            platforms(&v).contains(controller),
            "{file} must carry {controller}"
        );
        // GradleRIO names the file in vendordeps/ by fileName: one phil per project.
        assert_eq!(string(&v, "fileName"), "phil.json");
        assert_eq!(string(&v, "name"), "phil");
        let uuid = string(&v, "uuid");
        let groups: Vec<usize> = uuid.split('-').map(str::len).collect();
        assert!(
            groups == [8, 4, 4, 4, 12] && uuid.chars().all(|c| c == '-' || c.is_ascii_hexdigit()),
            "uuid {uuid}"
        );
        assert_eq!(
            string(&v, "version"),
            ws_version,
            "{file}: the crates' version"
        );
        for u in list(&v, "mavenUrls") {
            assert!(u.as_str().is_some_and(|u| u.starts_with("https://")), "{u}");
        }
        assert!(
            string(&v, "jsonUrl").ends_with(&format!("/{file}")),
            "{file}: jsonUrl must name this file"
        );
        let mut arts = Vec::new();
        for l in DEP_LISTS {
            for d in list(&v, l) {
                assert_eq!(string(d, "groupId"), "org.philfrc");
                assert!(string(d, "artifactId").starts_with("phil-"));
                assert_eq!(string(d, "version"), ws_version, "{file}: {d}");
                arts.push(string(d, "artifactId").to_string());
            }
        }
        artifacts.push(arts);
        let jni = &list(&v, "jniDependencies")[0];
        assert_eq!(
            jni["isJar"],
            Value::Bool(false),
            "the JNI library ships as zips"
        );
        let cpp = &list(&v, "cppDependencies")[0];
        assert_eq!(string(cpp, "headerClassifier"), "headers");
        let lib_name = string(cpp, "libName");
        assert!(
            ffi_toml.contains(&format!("name = \"{lib_name}\"")),
            "crate lib name != {lib_name}"
        );
        assert!(phil_java.contains(&format!("System.loadLibrary(\"{lib_name}\")")));
        for (l, k) in PLATFORM_KEY {
            assert_eq!(
                list(&v, l)[0]["skipInvalidPlatforms"],
                Value::Bool(true),
                "{l}.{k}"
            );
        }
    }
    assert_eq!(
        artifacts[0], artifacts[1],
        "one Maven repository serves both files"
    );
    assert_eq!(ours("phil.json")["uuid"], ours("phil-2026.json")["uuid"]);
    assert!(phil_java.starts_with("package org.philfrc.phil;"));
}

// ---- deploy/vendordep.sh

fn script() -> PathBuf {
    repo_root().join("deploy/vendordep.sh")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-vendordep-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn stand_in(dir: &Path, tool: &str, body: &str) {
    let p = dir.join(tool);
    std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
    assert!(
        Command::new("chmod")
            .arg("+x")
            .arg(&p)
            .status()
            .unwrap()
            .success()
    );
}

#[test]
fn vendordep_script_dry_run_prints_the_plan_and_writes_nothing() {
    let dir = scratch("dry");
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let log = dir.join("calls.log");
    stand_in(
        &bin,
        "rustup",
        r#"echo "rustup $*" >> "$FAKE_LOG"
if [ "$1 $2 $3" = "target list --installed" ]; then printf '%s\n' $FAKE_TARGETS; fi"#,
    );
    for tool in ["cargo", "javac", "jar", "python3"] {
        stand_in(&bin, tool, &format!(r#"echo "{tool} $*" >> "$FAKE_LOG""#));
    }
    stand_in(&bin, "aarch64-linux-gnu-gcc", "exit 0");
    let out_dir = dir.join("maven");
    let run = |targets: &str| {
        std::fs::write(&log, "").unwrap();
        let out = Command::new("bash")
            .arg(script())
            .arg("--dry-run")
            .arg("--out")
            .arg(&out_dir)
            .env_clear()
            .env("PATH", format!("{}:/usr/bin:/bin", bin.display()))
            .env("HOME", &dir)
            .env("FAKE_LOG", &log)
            .env("FAKE_TARGETS", targets)
            .env("CARGO_TARGET_DIR", dir.join("target"))
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success());
        let calls: Vec<String> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with("rustup target list"))
            .map(str::to_string)
            .collect();
        assert!(calls.is_empty(), "a dry run ran {calls:?}");
        assert!(!out_dir.exists(), "a dry run wrote {}", out_dir.display());
        assert!(!dir.join("target").exists());
        stdout
    };
    // Nothing cross installed: the host's natives only (on an x86-64 Linux host), and what to
    // install for the rest.
    let s = run("x86_64-unknown-linux-gnu");
    if !host_is_x86_64_linux() {
        assert!(s.contains("skip    linuxx86-64"), "{s}");
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    assert!(s.contains("+ cargo build --manifest-path") && s.contains("--release -p phil-rio-ffi"));
    assert!(!s.contains("--target aarch64"));
    assert!(s.contains(
        "skip    linuxarm64, linuxsystemcore: rustup target add aarch64-unknown-linux-gnu"
    ));
    assert!(s.contains("skip    linuxathena: rustup target add arm-unknown-linux-gnueabi"));
    assert!(s.contains("skip    windowsx86-64") && s.contains("skip    osxuniversal"));
    assert!(s.contains("phil-driver-0.1.0-linuxx86-64.zip"));
    assert!(s.contains("phil.json (platforms: linuxx86-64)"), "{s}");
    // With the aarch64 target: SystemCore and arm64 from one aarch64 build.
    let s = run("x86_64-unknown-linux-gnu aarch64-unknown-linux-gnu");
    assert!(s.contains(
        "CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc cargo build"
    ));
    assert!(s.contains("--target aarch64-unknown-linux-gnu -p phil-rio-ffi"));
    for p in ["linuxarm64", "linuxsystemcore"] {
        assert!(s.contains(&format!("phil-driver-0.1.0-{p}.zip")), "{p}");
        assert!(s.contains(&format!("phil-cpp-0.1.0-{p}static.zip")), "{p}");
    }
    assert!(s.contains("/linux/systemcore/shared/libphilrio.so"));
    assert!(
        s.contains("phil.json (platforms: linuxx86-64 linuxarm64 linuxsystemcore)"),
        "{s}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// What vendordep.sh asks (`uname`): the host build is linuxx86-64 only there.
fn host_is_x86_64_linux() -> bool {
    Command::new("uname")
        .args(["-s", "-m"])
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "Linux x86_64")
}

/// The names in a zip or jar (`jar --list`, from the JDK the script needs anyway).
fn zip_names(path: &Path) -> BTreeSet<String> {
    assert!(path.is_file(), "{} missing", path.display());
    let out = Command::new("jar")
        .arg("--list")
        .arg("--file")
        .arg(path)
        .output()
        .expect("jar");
    assert!(out.status.success(), "{}", path.display());
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.ends_with('/'))
        .map(str::to_string)
        .collect()
}

/// The ELF machine of one file inside a zip (62 x86-64, 183 aarch64, 40 arm).
fn elf_machine_in(zip: &Path, entry: &str, scratch: &Path) -> u16 {
    let out = Command::new("jar")
        .arg("--extract")
        .arg("--file")
        .arg(zip)
        .arg(entry)
        .current_dir(scratch)
        .status()
        .expect("jar");
    assert!(out.success());
    let bytes = std::fs::read(scratch.join(entry)).unwrap();
    assert_eq!(
        &bytes[..4],
        b"\x7fELF",
        "{entry} in {} is not ELF",
        zip.display()
    );
    u16::from_le_bytes([bytes[18], bytes[19]])
}

/// The aarch64 Rust target and its linker are installed (vendordep.sh then builds for it).
fn aarch64_ready() -> bool {
    Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
        .is_ok_and(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l == "aarch64-unknown-linux-gnu")
        })
        && Command::new("sh")
            .args(["-c", "command -v aarch64-linux-gnu-gcc"])
            .output()
            .is_ok_and(|o| o.status.success())
}

/// A real run (real cargo, javac, jar): the Maven layout, each platform's natives where WPILib
/// looks for them, and vendordep files naming exactly what the repository holds.
// Long on purpose: one real script run whose output tree every check below reads.
#[test]
fn vendordep_script_builds_the_maven_repository_with_this_machines_natives() {
    let dir = scratch("real");
    let maven = dir.join("maven");
    // Something an earlier run left in the stage must not end up in a zip.
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target"));
    let stale = target.join("vendordep/stage/linuxx86-64/linux/x86-64/shared/stale.so");
    std::fs::create_dir_all(stale.parent().unwrap()).unwrap();
    std::fs::write(&stale, "old").unwrap();
    let out = Command::new("bash")
        .arg(script())
        .arg("--out")
        .arg(&maven)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "vendordep.sh failed");

    let v = "0.1.0";
    let g = maven.join("org/philfrc");
    let java = zip_names(&g.join(format!("phil-java/{v}/phil-java-{v}.jar")));
    assert!(java.contains("org/philfrc/phil/Phil.class"), "{java:?}");
    assert!(java.contains("org/philfrc/phil/PhilException.class"));
    let sources = zip_names(&g.join(format!("phil-java/{v}/phil-java-{v}-sources.jar")));
    assert!(
        sources.contains("org/philfrc/phil/Phil.java"),
        "{sources:?}"
    );
    let headers = zip_names(&g.join(format!("phil-cpp/{v}/phil-cpp-{v}-headers.zip")));
    assert_eq!(
        headers,
        BTreeSet::from(["phil_rio.h".to_string(), "phil_rio.hpp".to_string()])
    );
    for a in ["phil-java", "phil-driver", "phil-cpp"] {
        let pom = std::fs::read_to_string(g.join(format!("{a}/{v}/{a}-{v}.pom"))).unwrap();
        assert!(pom.contains(&format!("<artifactId>{a}</artifactId>")) && pom.contains(v));
    }

    // Which platforms this machine builds, and where each one's library lives in its zip.
    let mut expect = Vec::new();
    if host_is_x86_64_linux() {
        expect.push(("linuxx86-64", "linux/x86-64", 62u16));
    }
    let aarch64 = aarch64_ready();
    if aarch64 {
        expect.push(("linuxarm64", "linux/arm64", 183));
        expect.push(("linuxsystemcore", "linux/systemcore", 183));
    } else {
        assert!(stdout.contains("skip    linuxarm64, linuxsystemcore"));
    }
    let x = dir.join("x");
    std::fs::create_dir_all(&x).unwrap();
    for (p, path, machine) in &expect {
        let shared = format!("{path}/shared/libphilrio.so");
        for zip in [
            g.join(format!("phil-driver/{v}/phil-driver-{v}-{p}.zip")),
            g.join(format!("phil-cpp/{v}/phil-cpp-{v}-{p}.zip")),
        ] {
            assert_eq!(zip_names(&zip), BTreeSet::from([shared.clone()]), "{p}");
        }
        assert_eq!(
            elf_machine_in(
                &g.join(format!("phil-driver/{v}/phil-driver-{v}-{p}.zip")),
                &shared,
                &x
            ),
            *machine,
            "{p}: wrong architecture"
        );
        let st = g.join(format!("phil-cpp/{v}/phil-cpp-{v}-{p}static.zip"));
        assert_eq!(
            zip_names(&st),
            BTreeSet::from([format!("{path}/static/libphilrio.a")]),
            "{p}"
        );
    }
    let built: BTreeSet<String> = expect.iter().map(|(p, _, _)| p.to_string()).collect();

    // The published vendordeps: the checked-in ones with their platforms cut to what was built,
    // and every (artifact, platform) they name is in the repository.
    for file in ["phil.json", "phil-2026.json"] {
        let published = load(&maven.join(file));
        let mut want = ours(file);
        for (l, k) in PLATFORM_KEY {
            for d in want[l].as_array_mut().unwrap() {
                let kept: Vec<Value> = d[k]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|p| built.contains(p.as_str().unwrap()))
                    .cloned()
                    .collect();
                d[k] = Value::Array(kept);
            }
        }
        assert_eq!(published, want, "{file}");
        for (l, k) in PLATFORM_KEY {
            for d in list(&published, l) {
                let a = string(d, "artifactId");
                for p in list(d, k) {
                    let p = p.as_str().unwrap();
                    let zip = g.join(format!("{a}/{v}/{a}-{v}-{p}.zip"));
                    assert!(zip.is_file(), "{file} names {}, missing", zip.display());
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
