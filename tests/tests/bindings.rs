//! The C, C++, Java and Python bindings against the real `libphilrio` and a real co-processor
//! service on loopback. Each test compiles its language's programs
//! (`rio-client/ffi/tests/programs/`), runs the drive script (wait for a pose, set the pose to
//! (1, 2, 0), drive 1 m straight along +x in 101 differential samples with explicit timestamps)
//! and compares the pose it read back with the Rust client running the same script on the same
//! service, and with the exact answer dead reckoning must give; then it runs the misuse program
//! (null handles, double start, feed after close, wrong team numbers, bad readings).
//!
//! Needs `cargo build --release -p phil-rio-ffi` (test.sh does it) besides the service binary.

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use phil_rio::ImuReading;
use phil_tests::*;
use phil_tools::coproc_process::CoprocService;
use phil_wire::{
    DriveReading, ImuSample, MAX_DATAGRAM_BYTES, Message, Pose2d, TeamFilter, TimeSyncReply,
    decode, encode_one, imu_valid,
};

type PoseLine = BTreeMap<String, f64>;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// `target/release` (this test binary lives in `target/release/deps`).
fn lib_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/release")
        .to_path_buf()
}

fn newest_mtime(dir: &Path) -> SystemTime {
    let mut newest = SystemTime::UNIX_EPOCH;
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        let t = if path.is_dir() {
            newest_mtime(&path)
        } else if path.extension().is_some_and(|e| e == "rs") {
            entry
                .metadata()
                .and_then(|m| m.modified())
                .unwrap_or(newest)
        } else {
            continue;
        };
        newest = newest.max(t);
    }
    newest
}

/// The built library, refusing one older than its sources (a stale library would test old code).
fn library(file: &str) -> PathBuf {
    let lib = lib_dir().join(file);
    let built = std::fs::metadata(&lib)
        .and_then(|m| m.modified())
        .unwrap_or_else(|_| {
            panic!(
                "{} not found: build it with `cargo build --release -p phil-rio-ffi`",
                lib.display()
            )
        });
    let root = repo_root();
    for src in ["rio-client/ffi/src", "rio-client/src", "wire/src"] {
        assert!(
            newest_mtime(&root.join(src)) <= built,
            "{} is older than {src}: rebuild it with `cargo build --release -p phil-rio-ffi`",
            lib.display()
        );
    }
    lib
}

fn programs() -> PathBuf {
    repo_root().join("rio-client/ffi/tests/programs")
}

fn include_dir() -> PathBuf {
    repo_root().join("rio-client/ffi/include")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("phil-bindings-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn run(cmd: &mut Command, what: &str) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: could not run {cmd:?}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{what} failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        out.status
    );
    if !stderr.trim().is_empty() {
        eprintln!("{what} stderr:\n{stderr}");
    }
    out
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A dead-reckoning service that records only when asked (the drive programs start and stop a
/// recording named "bindings"), and its recordings directory.
fn recording_service(tag: &str) -> (CoprocService, PathBuf) {
    let dir = scratch(&format!("{tag}-recordings"));
    let service = start_service_with(
        tag,
        &format!(
            "[fusion]\nestimator = \"dead_reckoning\"\n[record]\nenabled = true\n\
             start_on_launch = false\nflush_interval_ms = 50\ndirectory = \"{}\"\n",
            dir.display()
        ),
    );
    (service, dir)
}

/// `n` drive programs each started and stopped a recording "bindings" of their drive.
fn assert_recorded(dir: &Path, n: usize) {
    use phil_recording::{Data, Recording};
    let files = wait_for_some(Duration::from_secs(5), || {
        let mut f: Vec<PathBuf> = std::fs::read_dir(dir)
            .ok()?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.to_string_lossy().contains("-bindings."))
            .collect();
        f.sort();
        (f.len() == n).then_some(f)
    })
    .unwrap_or_else(|| panic!("not {n} recordings named \"bindings\" in {}", dir.display()));
    for f in files {
        let rec = wait_for_some(Duration::from_secs(5), || {
            let rec = Recording::open(&f).ok()?;
            rec.records
                .iter()
                .any(|r| matches!(&r.data, Data::Control(c) if !c.start))
                .then_some(rec)
        })
        .unwrap_or_else(|| panic!("{} never recorded the stop", f.display()));
        let drives = rec
            .records
            .iter()
            .filter(|r| matches!(r.data, Data::Drive(_)))
            .count();
        assert!(drives >= 100, "{}: {drives} drive samples", f.display());
    }
}

/// The `POSE k=v ...` line a drive program printed.
fn parse_pose(text: &str) -> PoseLine {
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("POSE "))
        .unwrap_or_else(|| panic!("no POSE line in:\n{text}"));
    line.split_whitespace()
        .map(|kv| {
            let (k, v) = kv.split_once('=').expect("k=v");
            (k.to_string(), v.parse::<f64>().expect("a number"))
        })
        .collect()
}

fn service_addr(service: &CoprocService) -> String {
    service.addr.to_string()
}

/// The drive script with the Rust API, as the programs run it.
fn rust_reference(service: &CoprocService) -> PoseLine {
    let client = start_client(service);
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::new(1.0, 2.0, 0.0), None);
    let imu = ImuReading {
        yaw_rad: Some(0.0),
        rate_rad_s: Some([0.0; 3]),
        ..Default::default()
    };
    let t0 = client.now_us() + 1000;
    let mut t_last = 0;
    for i in 0..=100u64 {
        let t = t0 + i * 10_000;
        while client.now_us() < t {
            std::thread::sleep(Duration::from_micros(t - client.now_us()));
        }
        let d = i as f64 * 0.01;
        let drive = DriveReading::Differential {
            left_m: d,
            right_m: d,
            left_mps: 1.0,
            right_mps: 1.0,
        };
        client.feed(Some(t), Some(&imu), Some(&drive));
        t_last = t;
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    let p = loop {
        if let Some(p) = client
            .latest_pose()
            .filter(|p| p.t_robot_us.abs_diff(t_last) <= 2000)
        {
            break p;
        }
        assert!(
            Instant::now() < deadline,
            "Rust client: pose of the last sample never came"
        );
        std::thread::sleep(Duration::from_millis(2));
    };
    let mut m = PoseLine::new();
    m.insert("x".into(), p.pose.x_m);
    m.insert("y".into(), p.pose.y_m);
    m.insert("yaw".into(), p.pose.yaw_rad);
    for (k, i) in [("std_x", 0), ("std_y", 4), ("std_yaw", 8)] {
        m.insert(k.into(), p.covariance[i].sqrt());
    }
    for (i, c) in p.covariance.iter().enumerate() {
        m.insert(format!("cov{i}"), *c);
    }
    m
}

/// The language's pose must be the Rust client's and the exact dead-reckoning answer.
fn assert_matches(lang: &str, got: &PoseLine, reference: &PoseLine) {
    let dx = (got["x"] - reference["x"]).abs();
    let dy = (got["y"] - reference["y"]).abs();
    let dyaw = (got["yaw"] - reference["yaw"]).abs();
    println!(
        "{lang:<24} x {:.12} y {:.12} yaw {:.3e} std (x, y, yaw) ({:.6e}, {:.6e}, {:.6e}) | \
         Rust x {:.12} y {:.12} std_yaw {:.6e} | |Δ| x {dx:.1e} y {dy:.1e} yaw {dyaw:.1e}",
        got["x"],
        got["y"],
        got["yaw"],
        got["std_x"],
        got["std_y"],
        got["std_yaw"],
        reference["x"],
        reference["y"],
        reference["std_yaw"],
    );
    // Exact for perfect readings: 1 m along +x from (1, 2).
    for (k, want) in [("x", 2.0), ("y", 2.0), ("yaw", 0.0)] {
        assert!(
            (got[k] - want).abs() < 1e-9,
            "{lang}: {k} = {}, dead reckoning must give {want}",
            got[k]
        );
    }
    assert!(
        dx < 1e-9 && dy < 1e-9 && dyaw < 1e-9,
        "{lang}: pose differs from the Rust client's: {got:?} vs {reference:?}"
    );
    // Position covariance depends on the distances only: identical. The yaw variance grows with
    // the time between samples, which the FPGA-clock conversion may shift by a few µs.
    for k in ["std_x", "std_y"] {
        assert!(
            (got[k] - reference[k]).abs() < 1e-12,
            "{lang}: {k} {} vs Rust {}",
            got[k],
            reference[k]
        );
    }
    let rel = (got["std_yaw"] - reference["std_yaw"]).abs() / reference["std_yaw"];
    assert!(
        rel < 1e-3,
        "{lang}: std_yaw {} vs Rust {}",
        got["std_yaw"],
        reference["std_yaw"]
    );
    for i in 0..9 {
        let k = format!("cov{i}");
        if let Some(v) = got.get(&k) {
            let r = reference[&k];
            assert!(
                (v - r).abs() <= 1e-3 * r.abs() + 1e-15,
                "{lang}: {k} {v} vs Rust {r}"
            );
        }
    }
    if let (Some(t), Some(want)) = (got.get("t_fpga"), got.get("expected_t_fpga")) {
        let err_us = (t - want).abs() * 1e6;
        println!(
            "{lang:<24} pose timestamp on the FPGA clock: {t:.6} s, expected {want:.6} s, |Δ| {err_us:.1} µs"
        );
        assert!(
            err_us < 1000.0,
            "{lang}: pose FPGA timestamp {t} s, expected {want} s"
        );
    }
    if let (Some(t), Some(want)) = (got.get("t_robot_us"), got.get("t_last_us")) {
        assert!(
            (t - want).abs() <= 2000.0,
            "{lang}: t_robot_us {t} vs {want}"
        );
    }
}

/// The C compiler (`cc`) or C++ compiler (`c++`) the programs are built with; `PHIL_CC` and
/// `PHIL_CXX` override them. A cross build sets them to the library's target (`tests/aarch64.sh`:
/// `aarch64-linux-gnu-gcc` / `-g++`) and the programs then run through binfmt_misc and qemu.
fn compiler(var: &str, default: &str) -> Command {
    Command::new(std::env::var_os(var).unwrap_or_else(|| default.into()))
}

fn cc(out: &Path, src: &Path, link_static: bool) {
    let lib = lib_dir();
    let mut cmd = compiler("PHIL_CC", "cc");
    cmd.args([
        "-std=c11",
        "-D_POSIX_C_SOURCE=200809L",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-pedantic",
    ])
    .arg("-I")
    .arg(include_dir())
    .arg(src)
    .arg("-o")
    .arg(out);
    if link_static {
        cmd.arg(library("libphilrio.a"))
            .args(["-lpthread", "-ldl", "-lm"]);
    } else {
        library("libphilrio.so");
        cmd.arg("-L")
            .arg(&lib)
            .arg("-lphilrio")
            .arg(format!("-Wl,-rpath,{}", lib.display()))
            .args(["-lpthread", "-lm"]);
    }
    run(&mut cmd, &format!("cc {}", src.display()));
}

#[test]
fn c_abi_shared_and_static_match_the_rust_client_and_survive_misuse() {
    let dir = scratch("c");
    let drive_so = dir.join("drive-shared");
    let drive_a = dir.join("drive-static");
    let misuse = dir.join("misuse");
    cc(&drive_so, &programs().join("drive.c"), false);
    cc(&drive_a, &programs().join("drive.c"), true);
    cc(&misuse, &programs().join("misuse.c"), false);

    let (service, recordings) = recording_service("bind-c");
    let addr = service_addr(&service);
    let reference = rust_reference(&service);

    let got = parse_pose(&stdout(&run(
        Command::new(&drive_so).arg(&addr).arg("robot"),
        "C drive (libphilrio.so, robot clock)",
    )));
    assert_matches("C, .so, robot clock", &got, &reference);
    let got = parse_pose(&stdout(&run(
        Command::new(&drive_a).arg(&addr).arg("fpga"),
        "C drive (libphilrio.a, FPGA clock)",
    )));
    assert_matches("C, .a, FPGA clock", &got, &reference);
    assert_recorded(&recordings, 2);

    let out = stdout(&run(Command::new(&misuse).arg(&addr), "C misuse"));
    println!("{out}");
    assert!(
        out.contains("misuse: ") && out.contains(", 0 failed"),
        "{out}"
    );
    assert!(!out.contains("FAIL"), "{out}");
    let passed: u32 = out
        .lines()
        .find_map(|l| l.strip_prefix("misuse: "))
        .and_then(|l| l.split_whitespace().next()?.parse().ok())
        .unwrap();
    assert!(passed >= 50, "only {passed} misuse checks ran");
}

#[test]
fn cpp_wrapper_matches_the_rust_client() {
    let dir = scratch("cpp");
    let exe = dir.join("drive-cpp");
    let lib = lib_dir();
    library("libphilrio.so");
    run(
        compiler("PHIL_CXX", "c++")
            .args(["-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic"])
            .arg("-I")
            .arg(include_dir())
            .arg(programs().join("drive.cpp"))
            .arg("-o")
            .arg(&exe)
            .arg("-L")
            .arg(&lib)
            .arg("-lphilrio")
            .arg(format!("-Wl,-rpath,{}", lib.display())),
        "c++ drive.cpp",
    );
    let (service, recordings) = recording_service("bind-cpp");
    let reference = rust_reference(&service);
    let got = parse_pose(&stdout(&run(
        Command::new(&exe).arg(service_addr(&service)),
        "C++ drive",
    )));
    assert_matches("C++ (phil_rio.hpp)", &got, &reference);
    assert_recorded(&recordings, 1);
}

#[test]
fn java_binding_matches_the_rust_client_and_survives_misuse() {
    let dir = scratch("java");
    let classes = dir.join("classes");
    library("libphilrio.so");
    let root = repo_root();
    let java_src = root.join("rio-client/java/src/main/java/org/philfrc/phil");
    let mut javac = Command::new("javac");
    javac
        .args(["-Xlint:all", "-Werror", "--release", "17", "-d"])
        .arg(&classes);
    for f in ["Phil.java", "PhilException.java"] {
        javac.arg(java_src.join(f));
    }
    for f in ["DriveTest.java", "MisuseTest.java"] {
        javac.arg(programs().join("java").join(f));
    }
    run(
        &mut javac,
        "javac (install a JDK 17+: apt-get install openjdk-17-jdk-headless)",
    );
    let java = |main: &str, addr: &str| {
        let mut cmd = Command::new("java");
        cmd.arg(format!("-Djava.library.path={}", lib_dir().display()))
            .arg("-cp")
            .arg(&classes)
            .arg(main)
            .arg(addr);
        cmd
    };

    let (service, recordings) = recording_service("bind-java");
    let addr = service_addr(&service);
    let reference = rust_reference(&service);
    let got = parse_pose(&stdout(&run(
        &mut java("DriveTest", &addr),
        "java DriveTest",
    )));
    assert_matches("Java (JNI, FPGA clock)", &got, &reference);
    assert_recorded(&recordings, 1);

    let out = stdout(&run(&mut java("MisuseTest", &addr), "java MisuseTest"));
    println!("{out}");
    assert!(
        out.contains("java misuse: ") && out.contains(", 0 failed"),
        "{out}"
    );
    assert!(!out.contains("FAIL"), "{out}");
}

#[test]
fn python_binding_matches_the_rust_client_and_survives_misuse() {
    let lib = library("libphilrio.so");
    let root = repo_root();
    let python = |script: &str, addr: &str| {
        let mut cmd = Command::new("python3");
        cmd.env("PHIL_RIO_LIB", &lib)
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .env("PYTHONPATH", root.join("rio-client/python"))
            .arg(programs().join("python").join(script))
            .arg(addr);
        cmd
    };
    let (service, recordings) = recording_service("bind-py");
    let addr = service_addr(&service);
    let reference = rust_reference(&service);
    let got = parse_pose(&stdout(&run(
        &mut python("drive.py", &addr),
        "python drive.py",
    )));
    assert_matches("Python (ctypes, FPGA)", &got, &reference);
    assert_recorded(&recordings, 1);

    let out = stdout(&run(&mut python("misuse.py", &addr), "python misuse.py"));
    println!("{out}");
    assert!(
        out.contains("python misuse: ") && out.contains(", 0 failed"),
        "{out}"
    );
    assert!(!out.contains("FAIL"), "{out}");
}

/// A stand-in co-processor that answers time sync (clients send samples only once synced) and
/// keeps every IMU sample a client sends it.
struct ImuListener {
    addr: String,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<ImuSample>>>,
}

impl ImuListener {
    fn start() -> ImuListener {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind a loopback port");
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let addr = sock.local_addr().unwrap().to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut imu = Vec::new();
            let mut buf = [0u8; 2048];
            while !flag.load(Ordering::Relaxed) {
                let Ok((n, from)) = sock.recv_from(&mut buf) else {
                    continue;
                };
                let t2_coproc_us = phil_rio::monotonic_us();
                if let Ok(d) = decode(&buf[..n], TeamFilter::Any) {
                    for m in d.messages() {
                        match m {
                            Message::Imu(s) => imu.push(s),
                            Message::TimeSyncRequest(req) => {
                                let reply = Message::TimeSyncReply(TimeSyncReply {
                                    exchange: req.exchange,
                                    t1_robot_us: req.t1_robot_us,
                                    t2_coproc_us,
                                    t3_coproc_us: phil_rio::monotonic_us(),
                                    server_session: 0x1157_e4e7,
                                });
                                let mut out = [0u8; MAX_DATAGRAM_BYTES];
                                let (team, seq) = (d.header.team, d.header.seq);
                                if let Ok(bytes) =
                                    encode_one(&mut out, team, 0x1157_e4e7, seq, &reply)
                                {
                                    let _ = sock.send_to(bytes, from);
                                }
                            }
                            _ => {}
                        }
                    }
                }
            }
            imu
        });
        ImuListener {
            addr,
            stop,
            thread: Some(thread),
        }
    }

    /// Waits for stragglers, then every IMU sample received.
    fn finish(mut self) -> Vec<ImuSample> {
        std::thread::sleep(Duration::from_millis(200));
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

const LOOPS: usize = 40;

/// What a `robot_loop` program (Java, Python, C++) printed, checked: every loop ran, nothing
/// failed, and stderr holds exactly one warning without the library and none with it.
fn check_robot_loop(lang: &str, out: &Output, with_library: bool) {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!(
        "{lang}, library {with_library}:\n--- stdout (last line)\n{}\n--- stderr\n{stderr}",
        stdout.lines().last().unwrap_or("")
    );
    assert!(
        out.status.success(),
        "{lang}: the robot program died ({}):\n{stdout}\n{stderr}",
        out.status
    );
    let loops_run = stdout.lines().filter(|l| l.starts_with("loop ")).count();
    assert_eq!(
        loops_run, LOOPS,
        "{lang}: only {loops_run} loops ran:\n{stdout}"
    );
    let done = stdout
        .lines()
        .find_map(|l| l.strip_prefix("DONE "))
        .unwrap_or_else(|| panic!("{lang}: no DONE line:\n{stdout}"));
    let field = |k: &str| -> String {
        done.split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("{lang}: no {k} in {done}"))
            .to_string()
    };
    assert_eq!(field("failed"), "0", "{lang}: {stdout}");
    assert_eq!(
        field("available"),
        with_library.to_string(),
        "{lang}: {done}"
    );
    let (fed, no_library) = if with_library { (LOOPS, 0) } else { (0, LOOPS) };
    assert_eq!(field("fed"), fed.to_string(), "{lang}: {done}");
    assert_eq!(
        field("no_library"),
        no_library.to_string(),
        "{lang}: {done}"
    );
    assert_eq!(
        field("poses"),
        "0",
        "{lang}: a pose without a co-processor: {done}"
    );
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.contains("WARNING")).collect();
    if with_library {
        assert!(warnings.is_empty(), "{lang}: {warnings:?}");
    } else {
        assert_eq!(warnings.len(), 1, "{lang}: one warning, not {warnings:?}");
        assert!(
            warnings[0].contains("phil") && warnings[0].contains("not loaded"),
            "{lang}: unclear warning {:?}",
            warnings[0]
        );
        let other: Vec<&str> = stderr
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.contains("WARNING"))
            .collect();
        assert!(other.is_empty(), "{lang}: more on stderr: {other:?}");
    }
}

/// The IMU samples of a robot loop with the library: one per loop, gyro and accelerometer as fed.
fn check_imu_samples(lang: &str, imu: &[ImuSample]) {
    println!("{lang}: {} IMU samples, first {:?}", imu.len(), imu.first());
    assert!(
        imu.len() >= LOOPS * 9 / 10,
        "{lang}: {} of {LOOPS} IMU samples arrived",
        imu.len()
    );
    for s in imu {
        assert!(
            s.has(imu_valid::YAW) && s.has(imu_valid::RATE) && s.has(imu_valid::ACCEL),
            "{lang}: {s:?}"
        );
        assert_eq!(
            s.accel_m_s2,
            [0.25, -0.5, 9.75],
            "{lang}: accelerometer {s:?}"
        );
        assert_eq!(s.rate_rad_s[2], 0.05, "{lang}: yaw rate {s:?}");
    }
}

/// An empty directory: a library path with no libphilrio in it.
fn empty_dir(name: &str) -> PathBuf {
    let d = scratch(name).join("empty");
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn compile_java(name: &str) -> PathBuf {
    let classes = scratch(name).join("classes");
    let java_src = repo_root().join("rio-client/java/src/main/java/org/philfrc/phil");
    let mut javac = Command::new("javac");
    javac
        .args(["-Xlint:all", "-Werror", "--release", "17", "-d"])
        .arg(&classes)
        .arg(java_src.join("Phil.java"))
        .arg(java_src.join("PhilException.java"))
        .arg(programs().join("java/RobotLoop.java"));
    run(&mut javac, "javac RobotLoop (a JDK 17+)");
    classes
}

/// Desktop simulation, or a robot without the library deployed: the Java robot program keeps
/// running every loop and says once why phil is off. With the library, every loop's feed
/// carries gyro and accelerometer to the co-processor.
#[test]
fn java_robot_loop_runs_without_the_library_and_feeds_the_imu_with_it() {
    let classes = compile_java("java-loop");
    let java = |lib_path: &Path, addr: &str| {
        let mut cmd = Command::new("java");
        cmd.env_remove("LD_LIBRARY_PATH")
            .arg(format!("-Djava.library.path={}", lib_path.display()))
            .arg("-cp")
            .arg(&classes)
            .arg("RobotLoop")
            .arg(addr)
            .arg(LOOPS.to_string());
        cmd
    };
    let empty = empty_dir("java-loop");
    let out = java(&empty, "127.0.0.1:9").output().expect("java");
    check_robot_loop("Java", &out, false);

    library("libphilrio.so");
    let listener = ImuListener::start();
    let out = java(&lib_dir(), &listener.addr).output().expect("java");
    check_robot_loop("Java", &out, true);
    check_imu_samples("Java", &listener.finish());
}

#[test]
fn python_robot_loop_runs_without_the_library_and_feeds_the_imu_with_it() {
    let root = repo_root();
    let py_dir = root.join("rio-client/python");
    assert!(
        !py_dir.join("libphilrio.so").exists(),
        "a library next to phil_rio.py would be found"
    );
    let python = |lib: Option<&Path>, addr: &str| {
        let mut cmd = Command::new("python3");
        cmd.env_remove("PHIL_RIO_LIB")
            .env_remove("LD_LIBRARY_PATH")
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .env("PYTHONPATH", &py_dir)
            .arg(programs().join("python/robot_loop.py"))
            .arg(addr)
            .arg(LOOPS.to_string());
        if let Some(l) = lib {
            cmd.env("PHIL_RIO_LIB", l);
        }
        cmd
    };
    // Nothing anywhere it looks, then PHIL_RIO_LIB naming a file that is not there.
    let out = python(None, "127.0.0.1:9").output().expect("python3");
    check_robot_loop("Python", &out, false);
    let missing = empty_dir("py-loop").join("libphilrio.so");
    let out = python(Some(&missing), "127.0.0.1:9")
        .output()
        .expect("python3");
    check_robot_loop("Python (PHIL_RIO_LIB)", &out, false);

    let lib = library("libphilrio.so");
    let listener = ImuListener::start();
    let out = python(Some(&lib), &listener.addr)
        .output()
        .expect("python3");
    check_robot_loop("Python", &out, true);
    check_imu_samples("Python", &listener.finish());
}

/// C++ through `phil_rio.hpp` with `PHIL_RIO_RUNTIME_LOAD` (not linked against libphilrio).
#[test]
fn cpp_runtime_loading_runs_without_the_library_and_feeds_the_imu_with_it() {
    let exe = scratch("cpp-loop").join("robot_loop");
    run(
        compiler("PHIL_CXX", "c++")
            .args(["-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic"])
            .arg("-DPHIL_RIO_RUNTIME_LOAD")
            .arg("-I")
            .arg(include_dir())
            .arg(programs().join("robot_loop.cpp"))
            .arg("-o")
            .arg(&exe)
            .arg("-ldl"),
        "c++ robot_loop.cpp (runtime loading)",
    );
    let prog = |lib: Option<&Path>, addr: &str| {
        let mut cmd = Command::new(&exe);
        cmd.env_remove("PHIL_RIO_LIB")
            .env_remove("LD_LIBRARY_PATH")
            .arg(addr)
            .arg(LOOPS.to_string());
        if let Some(l) = lib {
            cmd.env("PHIL_RIO_LIB", l);
        }
        cmd
    };
    let out = prog(None, "127.0.0.1:9").output().expect("robot_loop");
    check_robot_loop("C++ (runtime loading)", &out, false);

    let lib = library("libphilrio.so");
    let listener = ImuListener::start();
    let out = prog(Some(&lib), &listener.addr)
        .output()
        .expect("robot_loop");
    check_robot_loop("C++ (runtime loading)", &out, true);
    check_imu_samples("C++ (runtime loading)", &listener.finish());
}

/// The Rust side of the same handle API, with a real service: FPGA timestamps in, FPGA
/// timestamps out, offset learned by the min filter.
#[test]
fn handle_learns_the_fpga_offset_from_feeds() {
    use philrio::{Handle, PHIL_OK, build_config};
    let service = start_dead_reckoning_service("bind-fpga");
    let h = Handle::new();
    let cfg = build_config(
        TEAM as u32,
        Some(&service_addr(&service)),
        None,
        0,
        0,
        0,
        None,
    )
    .unwrap();
    assert_eq!(h.start(cfg), Ok(PHIL_OK));
    // An FPGA clock 5000 s behind (at most half the time since boot: FPGA times are never
    // negative); every feed is stamped 0–3 ms late (the read happened earlier).
    let behind_us = 5_000_000_000u64.min(phil_rio::monotonic_us() / 2);
    let deadline = Instant::now() + Duration::from_secs(15);
    let drive = DriveReading::Differential {
        left_m: 0.0,
        right_m: 0.0,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    let mut i = 0u64;
    let pose = loop {
        let late_us = (i % 4) * 1000;
        let fpga_s = (phil_rio::monotonic_us() - behind_us - late_us) as f64 / 1e6;
        let _ = h.feed_fpga(fpga_s, None, Some(&drive));
        i += 1;
        if i > 20
            && let Ok(p) = h.latest_pose()
        {
            break p;
        }
        assert!(Instant::now() < deadline, "no pose within 15 s");
        std::thread::sleep(Duration::from_millis(10));
    };
    let d = h.fpga_clock().estimate_us().unwrap();
    // The estimate is the smallest observed offset: at most the call's own delay above truth
    // (the observations 3 ms late never win).
    let err = d - behind_us as i64;
    println!("FPGA offset estimate error {err} µs after {i} feeds");
    assert!((0..=500).contains(&err), "estimate off by {err} µs");
    let want = (pose.fused.t_robot_us - behind_us) as f64 / 1e6;
    assert!(
        (pose.timestamp_fpga_s - want).abs() < 0.004,
        "{} vs {want}",
        pose.timestamp_fpga_s
    );
    h.close().unwrap();
}
