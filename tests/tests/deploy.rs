//! `deploy/rio.sh` and `deploy/coproc.sh`: shellcheck, their dry runs, and their prerequisite
//! checks. ARM targets and robots are not available here, so the scripts run against stand-in
//! `rustup`, `cargo`, linkers, `ssh` and `scp` on a private PATH that record every call: the tests
//! see exactly what a real run would do, that a dry run does nothing, and that a missing
//! prerequisite stops the script before anything is built or contacted, saying what to install.
//! (No test sends anything to a robot address: the stand-in `ssh` never opens a socket.)

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn script(name: &str) -> PathBuf {
    repo_root().join("deploy").join(name)
}

/// A private PATH of stand-in tools, a call log, and a target dir.
struct Fakes {
    dir: PathBuf,
    bin: PathBuf,
    log: PathBuf,
    target_dir: PathBuf,
    sysroot: PathBuf,
}

const FAKE_TOOLS: &[(&str, &str)] = &[
    (
        "rustup",
        r#"echo "rustup $*" >> "$FAKE_LOG"
if [ "$1 $2 $3" = "target list --installed" ]; then printf '%s\n' $FAKE_TARGETS; fi"#,
    ),
    (
        "cargo",
        r#"echo "cargo $* | arm-linker=${CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_LINKER:-} aarch64-linker=${CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER:-}" >> "$FAKE_LOG"
dir="$CARGO_TARGET_DIR/release"; pkg=""
while [ $# -gt 0 ]; do
  case "$1" in --target) dir="$CARGO_TARGET_DIR/$2/release"; shift ;; -p) pkg="$2"; shift ;; esac
  shift
done
mkdir -p "$dir"
case "$pkg" in
  phil-rio-ffi) : > "$dir/libphilrio.so" ;;
  phil-coproc) : > "$dir/phil-coproc"; chmod +x "$dir/phil-coproc" ;;
esac"#,
    ),
    (
        "ssh",
        r#"echo "ssh $*" >> "$FAKE_LOG"; exit "${FAKE_SSH_RC:-0}""#,
    ),
    ("scp", r#"echo "scp $*" >> "$FAKE_LOG""#),
    (
        "ldconfig",
        r#"echo "libclang-19.so.1 (libc6,x86-64) => /usr/lib/libclang-19.so.1""#,
    ),
    ("arm-linux-gnueabi-gcc", "exit 0"),
    ("aarch64-linux-gnu-gcc", "exit 0"),
];

impl Fakes {
    fn new(name: &str) -> Fakes {
        let dir = std::env::temp_dir().join(format!("phil-deploy-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let bin = dir.join("bin");
        std::fs::create_dir_all(&bin).unwrap();
        for (tool, body) in FAKE_TOOLS {
            let p = bin.join(tool);
            std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
            let status = Command::new("chmod").arg("+x").arg(&p).status().unwrap();
            assert!(status.success());
        }
        let sysroot = dir.join("sysroot");
        std::fs::create_dir_all(sysroot.join("include/linux")).unwrap();
        std::fs::write(sysroot.join("include/linux/videodev2.h"), "").unwrap();
        let log = dir.join("calls.log");
        std::fs::write(&log, "").unwrap();
        Fakes {
            target_dir: dir.join("target"),
            dir,
            bin,
            log,
            sysroot,
        }
    }

    fn remove(&self, tool: &str) {
        std::fs::remove_file(self.bin.join(tool)).unwrap();
    }

    /// Runs a deploy script on the private PATH with `targets` "installed".
    fn run(&self, name: &str, args: &[&str], targets: &str, ssh_rc: i32) -> Run {
        let out = Command::new("bash")
            .arg(script(name))
            .args(args)
            .env_clear()
            .env("PATH", format!("{}:/usr/bin:/bin", self.bin.display()))
            .env("HOME", &self.dir)
            .env("FAKE_LOG", &self.log)
            .env("FAKE_TARGETS", targets)
            .env("FAKE_SSH_RC", ssh_rc.to_string())
            .env("CARGO_TARGET_DIR", &self.target_dir)
            .env("PHIL_AARCH64_SYSROOT", &self.sysroot)
            .output()
            .expect("bash");
        Run::new(out, std::fs::read_to_string(&self.log).unwrap())
    }
}

impl Drop for Fakes {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    /// Every stand-in call except the harmless `rustup target list`.
    calls: Vec<String>,
}

impl Run {
    fn new(out: Output, log: String) -> Run {
        let r = Run {
            code: out.status.code(),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            calls: log
                .lines()
                .filter(|l| !l.starts_with("rustup target list"))
                .map(str::to_string)
                .collect(),
        };
        eprintln!(
            "exit {:?}\n--- stdout\n{}--- stderr\n{}--- calls\n{}",
            r.code,
            r.stdout,
            r.stderr,
            r.calls.join("\n")
        );
        r
    }

    /// The printed steps, with the shell quoting (backslashes) taken out for matching.
    fn steps(&self) -> Vec<String> {
        self.stdout
            .lines()
            .filter_map(|l| l.strip_prefix("+ "))
            .map(|s| s.replace('\\', ""))
            .collect()
    }

    fn has_step(&self, parts: &[&str]) -> bool {
        self.steps()
            .iter()
            .any(|s| parts.iter().all(|p| s.contains(p)))
    }
}

const RIO_TARGET: &str = "arm-unknown-linux-gnueabi";
const COPROC_TARGET: &str = "aarch64-unknown-linux-gnu";

#[test]
fn shellcheck_passes() {
    let root = repo_root();
    let out = Command::new("shellcheck")
        .arg("-x")
        .args([
            "deploy/rio.sh",
            "deploy/coproc.sh",
            "deploy/common.sh",
            "deploy/vendordep.sh",
        ])
        .current_dir(&root)
        .output()
        .unwrap_or_else(|e| {
            panic!("shellcheck not found ({e}): apt-get install shellcheck (test.sh installs it)")
        });
    assert!(
        out.status.success(),
        "shellcheck:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn rio_dry_run_prints_every_step_and_does_nothing() {
    let f = Fakes::new("rio-dry");
    // Nothing installed: the dry run still shows the whole plan and what is missing.
    f.remove("arm-linux-gnueabi-gcc");
    let r = f.run("rio.sh", &["--team", "1234", "--dry-run"], "", 0);
    assert_eq!(r.code, Some(0));
    assert!(r.calls.is_empty(), "a dry run ran {:?}", r.calls);
    assert!(
        r.stdout
            .contains(&format!("MISSING rust target {RIO_TARGET}"))
    );
    assert!(r.stdout.contains("MISSING linker"));
    assert!(
        r.stdout.contains("roborio-1234-frc.local 10.12.34.2"),
        "both addresses tried"
    );
    assert!(r.has_step(&[
        "cargo build",
        "--release",
        &format!("--target {RIO_TARGET}"),
        "-p phil-rio-ffi"
    ]));
    assert!(r.has_step(&["CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABI_LINKER="]));
    assert!(r.has_step(&[
        "ssh",
        "lvuser@roborio-1234-frc.local",
        "mkdir -p /home/lvuser/phil/lib"
    ]));
    assert!(r.has_step(&[
        "scp",
        &format!("{RIO_TARGET}/release/libphilrio.so"),
        "lvuser@roborio-1234-frc.local:/home/lvuser/phil/lib/libphilrio.so"
    ]));
    assert!(r.has_step(&[
        "scp",
        "rio-client/python/phil_rio.py",
        ":/home/lvuser/phil/python/"
    ]));
    assert_eq!(r.steps().len(), 4, "build, mkdir, two copies");
    assert!(r.stdout.contains("nothing was built, copied or contacted"));

    // On this machine's own PATH, too (whatever is installed here).
    let out = Command::new("bash")
        .arg(script("rio.sh"))
        .args([
            "--team",
            "254",
            "--host",
            "roborio-254-frc.local",
            "--dry-run",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("lvuser@roborio-254-frc.local:/home/lvuser/phil/lib/libphilrio.so"),
        "{text}"
    );
}

#[test]
fn rio_real_run_stops_on_missing_prerequisites_saying_what_to_install() {
    let f = Fakes::new("rio-missing");
    f.remove("arm-linux-gnueabi-gcc");
    let r = f.run("rio.sh", &["--team", "1234"], "x86_64-unknown-linux-gnu", 0);
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr
            .contains(&format!("rustup target add {RIO_TARGET}")),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("installRoboRioToolchain") && r.stderr.contains("PHIL_RIO_LINKER"));
    assert!(r.stderr.contains("nothing was built or copied"));
    assert!(
        r.calls.is_empty(),
        "ran {:?} despite missing prerequisites",
        r.calls
    );

    // Only the linker missing.
    let r = f.run("rio.sh", &["--team", "1234"], RIO_TARGET, 0);
    assert_eq!(r.code, Some(1));
    assert!(!r.stderr.contains("rustup target add"));
    assert!(r.stderr.contains("linker for arm-unknown-linux-gnueabi"));
    assert!(r.calls.is_empty());

    // A named linker that does not exist.
    let out = Command::new("bash")
        .arg(script("rio.sh"))
        .args(["--team", "1234"])
        .env("PATH", format!("{}:/usr/bin:/bin", f.bin.display()))
        .env("FAKE_LOG", &f.log)
        .env("FAKE_TARGETS", RIO_TARGET)
        .env("PHIL_RIO_LINKER", "no-such-gcc")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("PHIL_RIO_LINKER=no-such-gcc is not on PATH")
    );
}

#[test]
fn rio_unreachable_robot_is_a_clear_error_before_building() {
    let f = Fakes::new("rio-unreachable");
    let r = f.run("rio.sh", &["--team", "1234"], RIO_TARGET, 255);
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr
            .contains("cannot reach lvuser@roborio-1234-frc.local or lvuser@10.12.34.2"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("without a password"));
    // Both addresses were tried (by the stand-in ssh), nothing was built.
    assert_eq!(r.calls.len(), 2, "{:?}", r.calls);
    assert!(r.calls[0].contains("lvuser@roborio-1234-frc.local true"));
    assert!(r.calls[1].contains("lvuser@10.12.34.2 true"));
    assert!(r.calls.iter().all(|c| c.starts_with("ssh ")));
}

#[test]
fn rio_real_run_builds_and_copies() {
    let f = Fakes::new("rio-ok");
    let r = f.run(
        "rio.sh",
        &["--team", "1234", "--host", "172.22.11.2"],
        RIO_TARGET,
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let calls = &r.calls;
    assert_eq!(calls.len(), 5, "{calls:?}");
    assert!(
        calls[0].starts_with("ssh -o BatchMode=yes -o ConnectTimeout=5 lvuser@172.22.11.2 true")
    );
    assert!(calls[1].starts_with(&format!(
        "cargo build --manifest-path {}",
        repo_root().join("Cargo.toml").display()
    )));
    assert!(calls[1].contains(&format!("--release --target {RIO_TARGET} -p phil-rio-ffi")));
    assert!(
        calls[1].contains("arm-linker=arm-linux-gnueabi-gcc"),
        "{}",
        calls[1]
    );
    assert!(
        calls[2].ends_with(
            "lvuser@172.22.11.2 mkdir -p /home/lvuser/phil/lib /home/lvuser/phil/python"
        )
    );
    assert!(
        calls[3].starts_with("scp ")
            && calls[3].ends_with("lvuser@172.22.11.2:/home/lvuser/phil/lib/libphilrio.so")
    );
    assert!(
        calls[3].contains(
            &f.target_dir
                .join(RIO_TARGET)
                .join("release/libphilrio.so")
                .display()
                .to_string()
        )
    );
    assert!(calls[4].ends_with("lvuser@172.22.11.2:/home/lvuser/phil/python/phil_rio.py"));
}

#[test]
fn bad_arguments_are_refused() {
    let f = Fakes::new("args");
    for team in ["0", "25600", "12a", ""] {
        for s in ["rio.sh", "coproc.sh"] {
            let r = f.run(s, &["--team", team, "--dry-run"], "", 0);
            assert_eq!(r.code, Some(1), "{s} --team {team:?}");
            assert!(
                r.stderr.contains("1..=25599")
                    || r.stderr.contains("say which")
                    || r.stderr.contains("say where"),
                "{s}: {}",
                r.stderr
            );
        }
    }
    let r = f.run("rio.sh", &[], "", 0);
    assert!(r.code == Some(1) && r.stderr.contains("--team NUMBER"));
    let r = f.run("coproc.sh", &[], "", 0);
    assert!(r.code == Some(1) && r.stderr.contains("--local"));
    let r = f.run("coproc.sh", &["--bogus"], "", 0);
    assert!(r.code == Some(1) && r.stderr.contains("unknown argument '--bogus'"));
    assert!(
        f.run("rio.sh", &["--help"], "", 0)
            .stdout
            .contains("--dry-run")
    );
    assert!(f.calls_empty());
}

impl Fakes {
    fn calls_empty(&self) -> bool {
        std::fs::read_to_string(&self.log)
            .unwrap()
            .lines()
            .all(|l| l.starts_with("rustup target list"))
    }
}

const INSTALL_STEPS: &[&[&str]] = &[
    &["useradd --system", "phil"],
    &[
        "install -m 0755",
        "phil-coproc",
        "/usr/local/bin/phil-coproc",
    ],
    &["install -d -m 0755 /etc/phil"],
    &["test -e /etc/phil/phil.toml", "/etc/phil/phil.toml"],
    &[
        "install -m 0644",
        "phil-coproc.service",
        "/etc/systemd/system/phil-coproc.service",
    ],
    &["systemctl daemon-reload"],
    &["systemctl enable phil-coproc.service"],
    &["systemctl restart phil-coproc.service"],
    &["systemctl is-active phil-coproc.service"],
];

#[test]
fn coproc_dry_runs_print_every_step_and_do_nothing() {
    let f = Fakes::new("coproc-dry");
    f.remove("aarch64-linux-gnu-gcc");
    let r = f.run("coproc.sh", &["--team", "1234", "--dry-run"], "", 0);
    assert_eq!(r.code, Some(0));
    assert!(r.calls.is_empty(), "a dry run ran {:?}", r.calls);
    assert!(
        r.stdout
            .contains(&format!("MISSING rust target {COPROC_TARGET}"))
    );
    assert!(r.stdout.contains("MISSING linker aarch64-linux-gnu-gcc"));
    assert!(r.has_step(&[
        "cargo build",
        &format!("--target {COPROC_TARGET}"),
        "-p phil-coproc",
        "--bin phil-coproc"
    ]));
    assert!(r.has_step(&[
        "scp",
        "phil-coproc",
        "coproc/config/phil.toml",
        "deploy/systemd/phil-coproc.service",
        "pi@10.12.34.11:/tmp/phil-deploy/"
    ]));
    let steps = r.steps();
    for want in INSTALL_STEPS {
        let i = steps
            .iter()
            .position(|s| want.iter().all(|p| s.contains(p)))
            .unwrap_or_else(|| panic!("no step {want:?}"));
        assert!(
            steps[i].starts_with("ssh ") && steps[i].contains("pi@10.12.34.11 sudo "),
            "{}",
            steps[i]
        );
    }
    assert_eq!(
        steps.len(),
        3 + INSTALL_STEPS.len(),
        "build, mkdir, copy, installs"
    );
    // --replace-config overwrites instead of keeping an existing config.
    let r = f.run(
        "coproc.sh",
        &["--host", "10.2.54.11", "--replace-config", "--dry-run"],
        "",
        0,
    );
    assert!(r.has_step(&["sudo install -m 0644 /tmp/phil-deploy/phil.toml /etc/phil/phil.toml"]));
    assert!(!r.has_step(&["test -e /etc/phil/phil.toml"]));

    // On the co-processor itself.
    let r = f.run("coproc.sh", &["--local", "--dry-run"], "", 0);
    assert_eq!(r.code, Some(0));
    assert!(r.calls.is_empty());
    assert!(r.has_step(&["cargo build", "--release -p phil-coproc --bin phil-coproc"]));
    assert!(!r.has_step(&["--target"]) && !r.has_step(&["ssh"]) && !r.has_step(&["scp"]));
    for want in INSTALL_STEPS {
        assert!(r.has_step(want), "no local step {want:?}");
    }
}

#[test]
fn coproc_real_run_stops_on_missing_prerequisites() {
    let f = Fakes::new("coproc-missing");
    f.remove("aarch64-linux-gnu-gcc");
    f.remove("ldconfig");
    std::fs::remove_file(f.sysroot.join("include/linux/videodev2.h")).unwrap();
    let r = f.run("coproc.sh", &["--team", "1234"], "", 0);
    assert_eq!(r.code, Some(1));
    for hint in [
        "rustup target add aarch64-unknown-linux-gnu",
        "apt-get install gcc-aarch64-linux-gnu",
        "apt-get install linux-libc-dev-arm64-cross",
        "apt-get install libclang-dev",
    ] {
        assert!(r.stderr.contains(hint), "no hint {hint:?} in {}", r.stderr);
    }
    assert!(r.calls.is_empty(), "{:?}", r.calls);

    // Everything local is there, the co-processor does not answer.
    let f = Fakes::new("coproc-unreachable");
    let r = f.run("coproc.sh", &["--team", "1234"], COPROC_TARGET, 255);
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr.contains("cannot reach pi@10.12.34.11"),
        "{}",
        r.stderr
    );
    assert_eq!(r.calls.len(), 1);
}

#[test]
fn coproc_real_run_installs_enables_and_starts_over_ssh() {
    let f = Fakes::new("coproc-ok");
    let r = f.run(
        "coproc.sh",
        &["--team", "1234", "--user", "orangepi"],
        COPROC_TARGET,
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let calls = &r.calls;
    assert!(calls[0].ends_with("orangepi@10.12.34.11 true"));
    assert!(calls[1].ends_with("orangepi@10.12.34.11 sudo -n true && command -v systemctl"));
    assert!(
        calls[2].starts_with("cargo build")
            && calls[2].contains("aarch64-linker=aarch64-linux-gnu-gcc")
    );
    assert!(calls[3].ends_with("mkdir -p /tmp/phil-deploy"));
    assert!(
        calls[4].starts_with("scp ")
            && calls[4].ends_with("orangepi@10.12.34.11:/tmp/phil-deploy/")
    );
    let remote: Vec<&str> = calls[5..]
        .iter()
        .map(|c| c.split_once("orangepi@10.12.34.11 ").unwrap().1)
        .collect();
    assert_eq!(remote.len(), INSTALL_STEPS.len(), "{remote:?}");
    for (cmd, want) in remote.iter().zip(INSTALL_STEPS) {
        assert!(cmd.starts_with("sudo "), "{cmd}");
        // What the remote shell gets is quoted once: unquote to compare.
        let plain = cmd.replace('\\', "");
        assert!(want.iter().all(|p| plain.contains(p)), "{cmd} vs {want:?}");
    }
    assert_eq!(remote[6], "sudo systemctl enable phil-coproc.service");
    assert_eq!(remote[7], "sudo systemctl restart phil-coproc.service");
}

#[test]
fn systemd_unit_runs_the_supervisor_with_the_installed_config() {
    let root = repo_root();
    let unit = std::fs::read_to_string(root.join("deploy/systemd/phil-coproc.service")).unwrap();
    let exec: Vec<&str> = unit
        .lines()
        .filter(|l| l.starts_with("ExecStart="))
        .collect();
    assert_eq!(
        exec,
        ["ExecStart=/usr/local/bin/phil-coproc run --config /etc/phil/phil.toml"],
        "one unit, the supervisor"
    );
    for key in [
        "[Unit]",
        "[Service]",
        "[Install]",
        "WantedBy=multi-user.target",
        "KillMode=mixed",
        "Restart=",
    ] {
        assert!(unit.contains(key), "unit has no {key}");
    }
    let coproc = std::fs::read_to_string(root.join("deploy/coproc.sh")).unwrap();
    assert!(
        coproc.contains("/usr/local/bin/phil-coproc") && coproc.contains("/etc/phil/phil.toml")
    );
    let units: Vec<_> = std::fs::read_dir(root.join("deploy/systemd"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "service"))
        .collect();
    assert_eq!(units.len(), 1, "the supervisor is the one unit");

    // systemd's own check, with the paths pointed at this checkout's binary and config.
    let Ok(probe) = Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!("systemd-analyze not installed: skipping `systemd-analyze verify`");
        return;
    };
    assert!(probe.status.success());
    let binary = phil_tools::coproc_process::find_coproc_binary()
        .expect("phil-coproc binary (cargo build --release --bins)");
    let dir = std::env::temp_dir().join(format!("phil-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let local = unit
        .replace("/usr/local/bin/phil-coproc", &binary.display().to_string())
        .replace(
            "/etc/phil/phil.toml",
            &root.join("coproc/config/phil.toml").display().to_string(),
        );
    let path = dir.join("phil-coproc.service");
    std::fs::write(&path, local).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        out.status.success(),
        "systemd-analyze verify:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
