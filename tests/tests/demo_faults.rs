//! The demo notices a dead service: it exits non-zero and says why, rather than printing a
//! healthy-looking RMSE over the poses it got before the service died.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phil_tests::process::children_of;

#[test]
fn the_demo_fails_when_its_service_is_killed() {
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .expect("phil-coproc (cargo build --release --bins)")
        .with_file_name("phil-demo");
    let child = Command::new(&demo)
        .args(["--duration", "6", "--json", "--no-vision"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start phil-demo");
    // The supervisor is the demo's child; kill the whole service 2 s into the run.
    let deadline = Instant::now() + Duration::from_secs(10);
    let supervisor = loop {
        if let Some(&pid) = children_of(child.id()).first() {
            break pid;
        }
        assert!(Instant::now() < deadline, "the demo started no service");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_secs(2));
    let grandchildren = children_of(supervisor);
    for pid in std::iter::once(supervisor).chain(grandchildren) {
        // SAFETY: kill(2) on processes this test's child started.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    let out = child.wait_with_output().expect("demo output");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "the demo exited 0 after its service was killed:\n{stderr}"
    );
    assert!(
        stderr.contains("the co-processor service exited during the run")
            || stderr.contains("poses stopped arriving"),
        "no reason given:\n{stderr}"
    );
}
