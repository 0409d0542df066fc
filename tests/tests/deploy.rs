//! `deploy/rio.sh` and `deploy/coproc.sh`, for both robot controllers (roboRIO, SystemCore) and
//! the co-processor: shellcheck, their dry runs, and their prerequisite checks. Robots are not
//! available here, so the scripts run against stand-in `rustup`, `cargo`, linkers, `ssh` and
//! `scp` on a private PATH that record every call: the tests see exactly what a real run would
//! do, that a dry run does nothing, and that a missing prerequisite stops the script before
//! anything is built or contacted, saying what to install. With a fake root (`Fakes::root`) the
//! stand-in `ssh` also runs what it was asked to, there, and `scp` copies there (every robot path
//! moved under it; `sudo`, `systemctl` and `useradd` are stand-ins too), so a real run leaves the
//! installed files to look at: the config with the team in it, the binary, the unit.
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
    /// The system tools the scripts use, linked one by one: PATH holds nothing else, so what
    /// this machine happens to have installed (cross compilers, rustup, ssh) never leaks in.
    sys: PathBuf,
    log: PathBuf,
    target_dir: PathBuf,
    /// Where the stand-in ssh and scp put the robot's files (see the module notes).
    root: PathBuf,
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
        r#"echo "ssh $*" >> "$FAKE_LOG"
rc="${FAKE_SSH_RC:-0}"; [ "$rc" = 0 ] || exit "$rc"
[ -n "${FAKE_ROOT:-}" ] || exit 0
for cmd; do :; done
cmd=$(printf '%s' "$cmd" | sed -e "s#/tmp/phil-deploy#$FAKE_ROOT/tmp/phil-deploy#g" \
  -e "s#/etc/#$FAKE_ROOT/etc/#g" -e "s#/usr/local/#$FAKE_ROOT/usr/local/#g" \
  -e "s#/home/#$FAKE_ROOT/home/#g")
exec bash -c "$cmd""#,
    ),
    (
        "scp",
        r#"echo "scp $*" >> "$FAKE_LOG"
[ -n "${FAKE_ROOT:-}" ] || exit 0
srcs=""
while [ $# -gt 1 ]; do
  case "$1" in -o) shift 2 ;; *) srcs="$srcs $1"; shift ;; esac
done
exec cp $srcs "$FAKE_ROOT${1#*:}""#,
    ),
    // What the stand-in ssh runs there.
    ("sudo", r#"[ "$1" = -n ] && shift; exec "$@""#),
    (
        "systemctl",
        r#"echo "systemctl $*" >> "$FAKE_ROOT/remote.log"; [ "$1" = is-active ] && echo active; exit 0"#,
    ),
    ("useradd", r#"echo "useradd $*" >> "$FAKE_ROOT/remote.log""#),
    ("arm-linux-gnueabi-gcc", "exit 0"),
    ("aarch64-linux-gnu-gcc", "exit 0"),
];

/// Plain system tools the scripts and the stand-ins run.
const SYSTEM_TOOLS: &[&str] = &[
    "bash", "sh", "env", "sed", "grep", "awk", "head", "cat", "cp", "mkdir", "install", "id", "rm",
    "basename", "dirname", "uname", "chmod", "test", "true", "mv", "tr",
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
        let sys = dir.join("sys");
        std::fs::create_dir_all(&sys).unwrap();
        for tool in SYSTEM_TOOLS {
            let found = ["/usr/bin", "/bin"]
                .iter()
                .map(|d| Path::new(d).join(tool))
                .find(|p| p.exists())
                .unwrap_or_else(|| panic!("no {tool} in /usr/bin or /bin"));
            std::os::unix::fs::symlink(found, sys.join(tool)).unwrap();
        }
        let root = dir.join("root");
        for d in ["usr/local/bin", "etc/systemd/system", "home", "tmp"] {
            std::fs::create_dir_all(root.join(d)).unwrap();
        }
        std::fs::write(root.join("remote.log"), "").unwrap();
        let log = dir.join("calls.log");
        std::fs::write(&log, "").unwrap();
        Fakes {
            target_dir: dir.join("target"),
            dir,
            bin,
            sys,
            log,
            root,
        }
    }

    fn path(&self) -> String {
        format!("{}:{}", self.bin.display(), self.sys.display())
    }

    fn remove(&self, tool: &str) {
        std::fs::remove_file(self.bin.join(tool)).unwrap();
    }

    /// Runs a deploy script on the private PATH with `targets` "installed".
    fn run(&self, name: &str, args: &[&str], targets: &str, ssh_rc: i32) -> Run {
        self.run_in(name, args, targets, ssh_rc, false)
    }

    /// The same, the stand-in ssh and scp acting on the fake root.
    fn run_rooted(&self, name: &str, args: &[&str], targets: &str) -> Run {
        self.run_in(name, args, targets, 0, true)
    }

    fn run_in(&self, name: &str, args: &[&str], targets: &str, ssh_rc: i32, rooted: bool) -> Run {
        let mut cmd = Command::new("bash");
        cmd.arg(script(name))
            .args(args)
            .env_clear()
            .env("PATH", self.path())
            .env("HOME", &self.dir)
            .env("FAKE_LOG", &self.log)
            .env("FAKE_TARGETS", targets)
            .env("FAKE_SSH_RC", ssh_rc.to_string())
            .env("CARGO_TARGET_DIR", &self.target_dir);
        if rooted {
            cmd.env("FAKE_ROOT", &self.root);
        }
        let out = cmd.output().expect("bash");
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
            "fuzz/run.sh",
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
        .env("PATH", f.path())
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

const SC_HOSTS: &str = "robot.local 10.12.34.2 172.29.0.1 172.28.0.1 172.30.0.1";

/// `--controller systemcore`: the aarch64 build, SystemCore's addresses, its user and home.
#[test]
fn rio_dry_runs_print_each_controllers_target_hosts_and_paths() {
    let f = Fakes::new("rio-sc-dry");
    f.remove("aarch64-linux-gnu-gcc");
    let r = f.run(
        "rio.sh",
        &["--controller", "systemcore", "--team", "1234", "--dry-run"],
        "",
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.calls.is_empty(), "a dry run ran {:?}", r.calls);
    assert!(r.stdout.contains(&format!(
        "controller: SystemCore (systemcore), target {COPROC_TARGET}, \
         systemcore@{{{SC_HOSTS}}}:/home/systemcore/phil"
    )));
    assert!(r.stdout.contains(&format!("trying: {SC_HOSTS}")));
    assert!(
        r.stdout
            .contains(&format!("MISSING rust target {COPROC_TARGET}"))
    );
    assert!(
        r.stdout
            .contains(&format!("MISSING linker for {COPROC_TARGET}"))
    );
    assert!(r.has_step(&[
        "CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc",
        &format!("--release --target {COPROC_TARGET} -p phil-rio-ffi"),
    ]));
    assert!(r.has_step(&[
        "ssh",
        "systemcore@robot.local",
        "mkdir -p /home/systemcore/phil/lib /home/systemcore/phil/python"
    ]));
    assert!(r.has_step(&[
        "scp",
        &format!("{COPROC_TARGET}/release/libphilrio.so"),
        "systemcore@robot.local:/home/systemcore/phil/lib/libphilrio.so"
    ]));
    assert!(r.has_step(&[
        "scp",
        "rio-client/python/phil_rio.py",
        "systemcore@robot.local:/home/systemcore/phil/python/phil_rio.py"
    ]));
    assert_eq!(r.steps().len(), 4, "build, mkdir, two copies");
    assert!(!r.stdout.contains("lvuser") && !r.stdout.contains(RIO_TARGET));
    // No team needed: its own name, USB and Wi-Fi.
    let r = f.run(
        "rio.sh",
        &["--controller", "systemcore", "--dry-run"],
        "",
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains(
        "systemcore@{robot.local 172.29.0.1 172.28.0.1 172.30.0.1}:/home/systemcore/phil"
    ));
    // The roboRIO stays the default, and says so.
    for args in [
        &["--team", "1234", "--dry-run"][..],
        &["--controller", "roborio", "--team", "1234", "--dry-run"][..],
    ] {
        let r = f.run("rio.sh", args, "", 0);
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        assert!(r.stdout.contains(&format!(
            "controller: roboRIO (roborio), target {RIO_TARGET}, \
             lvuser@{{roborio-1234-frc.local 10.12.34.2}}:/home/lvuser/phil"
        )));
        assert!(r.has_step(&[&format!("--target {RIO_TARGET}")]));
        assert!(!r.stdout.contains("systemcore"));
    }
    let r = f.run("rio.sh", &["--controller", "athena", "--dry-run"], "", 0);
    assert!(r.code == Some(1) && r.stderr.contains("unknown controller 'athena'"));
    assert!(f.calls_empty());
}

/// Real runs for both controllers against the fake root: built for the right target, installed
/// in the right home.
#[test]
fn rio_real_runs_install_in_each_controllers_home() {
    let f = Fakes::new("rio-sc-ok");
    let r = f.run_rooted(
        "rio.sh",
        &["--controller", "systemcore", "--team", "1234"],
        COPROC_TARGET,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.calls[0].ends_with("systemcore@robot.local true"),
        "{:?}",
        r.calls
    );
    assert!(r.calls[1].contains(&format!(
        "--release --target {COPROC_TARGET} -p phil-rio-ffi"
    )));
    assert!(
        r.calls[1].contains("aarch64-linker=aarch64-linux-gnu-gcc"),
        "{}",
        r.calls[1]
    );
    let home = f.root.join("home/systemcore/phil");
    assert!(home.join("lib/libphilrio.so").is_file());
    let py = std::fs::read(home.join("python/phil_rio.py")).unwrap();
    assert_eq!(
        py,
        std::fs::read(repo_root().join("rio-client/python/phil_rio.py")).unwrap()
    );

    let f = Fakes::new("rio-rio-ok");
    let r = f.run_rooted("rio.sh", &["--team", "1234"], RIO_TARGET);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.calls[0].ends_with("lvuser@roborio-1234-frc.local true"));
    assert!(r.calls[1].contains("arm-linker=arm-linux-gnueabi-gcc"));
    assert!(f.root.join("home/lvuser/phil/lib/libphilrio.so").is_file());
    assert!(f.root.join("home/lvuser/phil/python/phil_rio.py").is_file());
    assert!(!f.root.join("home/systemcore").exists());

    // A SystemCore that answers nowhere: every address, in order, then a clear error.
    let f = Fakes::new("rio-sc-unreachable");
    let r = f.run(
        "rio.sh",
        &["--controller", "systemcore", "--team", "1234"],
        COPROC_TARGET,
        255,
    );
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr
            .contains("cannot reach systemcore@robot.local or systemcore@10.12.34.2")
    );
    assert!(r.stderr.contains("is the SystemCore on"), "{}", r.stderr);
    let tried: Vec<&str> = r
        .calls
        .iter()
        .map(|c| c.rsplit(' ').nth(1).unwrap())
        .collect();
    let want: Vec<String> = SC_HOSTS
        .split(' ')
        .map(|h| format!("systemcore@{h}"))
        .collect();
    assert_eq!(tried, want);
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

/// The install steps on the target, in order; the team step only with `--team`.
const INSTALL_STEPS: &[&[&str]] = &[
    &["useradd --system", "phil"],
    &[
        "install -m 0755",
        "phil-coproc",
        "/usr/local/bin/phil-coproc",
    ],
    &["install -d -m 0755 /etc/phil"],
    &["test -e /etc/phil/phil.toml", "/etc/phil/phil.toml"],
    TEAM_STEP,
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
const TEAM_STEP: &[&str] = &["/etc/phil/phil.toml", "s/^team *=.*/team = "];

fn install_steps(team: bool) -> Vec<&'static [&'static str]> {
    INSTALL_STEPS
        .iter()
        .copied()
        .filter(|s| team || *s != TEAM_STEP)
        .collect()
}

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
    assert!(r.stdout.contains(
        "controller: co-processor (coproc), target aarch64-unknown-linux-gnu, pi@{10.12.34.11}, \
         config coproc/config/phil.toml with team = 1234"
    ));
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
    for want in install_steps(true) {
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
    assert!(r.has_step(&["s/^team *=.*/team = 1234/"]));
    assert_eq!(
        steps.len(),
        3 + INSTALL_STEPS.len(),
        "build, mkdir, copy, installs"
    );
    // --replace-config overwrites instead of keeping an existing config; no team, no team step.
    let r = f.run(
        "coproc.sh",
        &["--host", "10.2.54.11", "--replace-config", "--dry-run"],
        "",
        0,
    );
    assert!(r.has_step(&["sudo install -m 0644 /tmp/phil-deploy/phil.toml /etc/phil/phil.toml"]));
    assert!(!r.has_step(&["test -e /etc/phil/phil.toml"]));
    assert!(!r.has_step(TEAM_STEP));

    // On the co-processor itself.
    let r = f.run("coproc.sh", &["--local", "--dry-run"], "", 0);
    assert_eq!(r.code, Some(0));
    assert!(r.calls.is_empty());
    assert!(r.has_step(&["cargo build", "--release -p phil-coproc --bin phil-coproc"]));
    assert!(!r.has_step(&["--target"]) && !r.has_step(&["ssh"]) && !r.has_step(&["scp"]));
    for want in install_steps(false) {
        assert!(r.has_step(want), "no local step {want:?}");
    }
    assert!(!r.has_step(TEAM_STEP));
}

/// `--controller systemcore`: the service on the robot controller itself, with its config, at
/// its addresses, as its user.
#[test]
fn coproc_systemcore_dry_run_installs_on_the_controller_with_its_config() {
    let f = Fakes::new("coproc-sc-dry");
    let r = f.run(
        "coproc.sh",
        &["--controller", "systemcore", "--team", "1234", "--dry-run"],
        COPROC_TARGET,
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.calls.is_empty(), "a dry run ran {:?}", r.calls);
    assert!(r.stdout.contains(
        "controller: SystemCore (systemcore), target aarch64-unknown-linux-gnu, \
         systemcore@{robot.local 10.12.34.2 172.29.0.1 172.28.0.1 172.30.0.1}, \
         config coproc/config/systemcore.toml with team = 1234"
    ));
    assert!(
        r.stdout
            .contains("trying: robot.local 10.12.34.2 172.29.0.1 172.28.0.1 172.30.0.1")
    );
    assert!(r.has_step(&[
        "CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc",
        &format!("--target {COPROC_TARGET}"),
        "-p phil-coproc"
    ]));
    assert!(r.has_step(&[
        "scp",
        "coproc/config/systemcore.toml",
        "deploy/systemd/phil-coproc.service",
        "systemcore@robot.local:/tmp/phil-deploy/"
    ]));
    assert!(r.has_step(&[
        "systemcore@robot.local sudo sh -c test -e /etc/phil/phil.toml",
        "install -m 0644 '/tmp/phil-deploy/systemcore.toml' /etc/phil/phil.toml"
    ]));
    for want in install_steps(true) {
        assert!(
            r.steps()
                .iter()
                .any(|s| s.contains("systemcore@robot.local sudo ")
                    && want.iter().all(|p| s.contains(p))),
            "no step {want:?}"
        );
    }
    assert!(r.stdout.contains("phil.start(TEAM, \"127.0.0.1\")"));
    // Without a team: robot.local, USB and Wi-Fi; --host and --user pick others.
    let r = f.run(
        "coproc.sh",
        &["--controller", "systemcore", "--dry-run"],
        COPROC_TARGET,
        0,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.stdout
            .contains("systemcore@{robot.local 172.29.0.1 172.28.0.1 172.30.0.1}")
    );
    assert!(!r.has_step(TEAM_STEP));
    let r = f.run(
        "coproc.sh",
        &[
            "--controller",
            "systemcore",
            "--host",
            "172.29.0.1",
            "--user",
            "admin",
            "--replace-config",
            "--dry-run",
        ],
        COPROC_TARGET,
        0,
    );
    assert!(r.has_step(&[
        "admin@172.29.0.1 sudo install -m 0644 /tmp/phil-deploy/systemcore.toml /etc/phil/phil.toml"
    ]));
    let r = f.run(
        "coproc.sh",
        &["--controller", "roborio", "--dry-run"],
        "",
        0,
    );
    assert!(r.code == Some(1) && r.stderr.contains("unknown controller 'roborio'"));
}

#[test]
fn coproc_real_run_stops_on_missing_prerequisites() {
    let f = Fakes::new("coproc-missing");
    f.remove("aarch64-linux-gnu-gcc");
    let r = f.run("coproc.sh", &["--team", "1234"], "", 0);
    assert_eq!(r.code, Some(1));
    for hint in [
        "rustup target add aarch64-unknown-linux-gnu",
        "apt-get install gcc-aarch64-linux-gnu",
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

    // A SystemCore that answers nowhere: every address tried, in order, nothing built.
    let f = Fakes::new("coproc-sc-unreachable");
    let r = f.run(
        "coproc.sh",
        &["--controller", "systemcore", "--team", "254"],
        COPROC_TARGET,
        255,
    );
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr.contains(
            "cannot reach systemcore@robot.local or systemcore@10.2.54.2 or \
             systemcore@172.29.0.1 or systemcore@172.28.0.1 or systemcore@172.30.0.1"
        ),
        "{}",
        r.stderr
    );
    let tried: Vec<&str> = r
        .calls
        .iter()
        .map(|c| c.rsplit(' ').nth(1).unwrap())
        .collect();
    assert_eq!(
        tried,
        [
            "systemcore@robot.local",
            "systemcore@10.2.54.2",
            "systemcore@172.29.0.1",
            "systemcore@172.28.0.1",
            "systemcore@172.30.0.1"
        ]
    );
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
    assert_eq!(remote[7], "sudo systemctl enable phil-coproc.service");
    assert_eq!(remote[8], "sudo systemctl restart phil-coproc.service");
}

/// The line `team = N` of a config (panics if there is none or several).
fn team_line(config: &str) -> String {
    let lines: Vec<&str> = config
        .lines()
        .filter(|l| l.starts_with("team ") || l.starts_with("team="))
        .collect();
    assert_eq!(lines.len(), 1, "one team line: {lines:?}");
    lines[0].to_string()
}

/// The real run against the fake root: what ends up installed, the team in the config first.
#[test]
fn coproc_real_run_writes_the_team_into_the_installed_config() {
    let f = Fakes::new("coproc-team");
    let installed = f.root.join("etc/phil/phil.toml");
    let r = f.run_rooted("coproc.sh", &["--team", "1234"], COPROC_TARGET);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let config = std::fs::read_to_string(&installed).expect("the installed config");
    assert_eq!(team_line(&config), "team = 1234");
    // The rest is the shipped config, and the service reads it back with the team.
    let shipped = std::fs::read_to_string(repo_root().join("coproc/config/phil.toml")).unwrap();
    assert_eq!(config.replace("team = 1234", "team = 0"), shipped);
    let parsed = phil_coproc::config::Config::from_toml_str(&config).expect("a valid config");
    assert_eq!(parsed.team, 1234);
    assert!(f.root.join("usr/local/bin/phil-coproc").is_file());
    assert!(
        f.root
            .join("etc/systemd/system/phil-coproc.service")
            .is_file()
    );
    let remote = std::fs::read_to_string(f.root.join("remote.log")).unwrap();
    for want in [
        "useradd --system",
        "systemctl daemon-reload",
        "systemctl enable phil-coproc.service",
        "systemctl restart phil-coproc.service",
    ] {
        assert!(remote.contains(want), "{want} not run: {remote}");
    }

    // A kept config (someone's own settings) gets the new team and keeps the rest.
    let own = "# tuned on the practice field\nteam = 99\n\n[drive]\ntrack_width_m = 0.55\n";
    std::fs::write(&installed, own).unwrap();
    let r = f.run_rooted("coproc.sh", &["--team", "254"], COPROC_TARGET);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let config = std::fs::read_to_string(&installed).unwrap();
    assert_eq!(config, own.replace("team = 99", "team = 254"));
    // One without a team line gets one, before any section.
    std::fs::write(&installed, "[drive]\ntrack_width_m = 0.55\n").unwrap();
    let r = f.run_rooted("coproc.sh", &["--team", "3015"], COPROC_TARGET);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let config = std::fs::read_to_string(&installed).unwrap();
    assert_eq!(config, "team = 3015\n[drive]\ntrack_width_m = 0.55\n");
    let parsed = phil_coproc::config::Config::from_toml_str(&config).unwrap();
    assert_eq!((parsed.team, parsed.drive.track_width_m), (3015, 0.55));
    // --host without --team leaves the team alone.
    let r = f.run_rooted("coproc.sh", &["--host", "10.30.15.11"], COPROC_TARGET);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(std::fs::read_to_string(&installed).unwrap(), config);
}

/// The same onto a SystemCore: its config, with the team, in the controller's /etc.
#[test]
fn coproc_systemcore_real_run_installs_its_config_with_the_team() {
    let f = Fakes::new("coproc-sc-ok");
    let r = f.run_rooted(
        "coproc.sh",
        &["--controller", "systemcore", "--team", "1234"],
        COPROC_TARGET,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.calls[0].ends_with("systemcore@robot.local true"),
        "{:?}",
        r.calls
    );
    assert!(
        r.calls
            .iter()
            .all(|c| !c.starts_with("ssh ") || c.contains("systemcore@robot.local"))
    );
    let config = std::fs::read_to_string(f.root.join("etc/phil/phil.toml")).unwrap();
    assert_eq!(team_line(&config), "team = 1234");
    let shipped =
        std::fs::read_to_string(repo_root().join("coproc/config/systemcore.toml")).unwrap();
    assert_eq!(config.replace("team = 1234", "team = 0"), shipped);
    assert!(config.contains("bind = \"127.0.0.1:5808\""));
    assert!(f.root.join("usr/local/bin/phil-coproc").is_file());
    assert!(
        f.root
            .join("etc/systemd/system/phil-coproc.service")
            .is_file()
    );
}

/// `coproc/config/systemcore.toml` is phil.toml's structure with the controller's values: the
/// gateway and NT on loopback, and the service off the robot program's core, behind it.
#[test]
fn systemcore_config_keeps_the_service_off_the_robot_core() {
    let root = repo_root();
    let text = std::fs::read_to_string(root.join("coproc/config/systemcore.toml")).unwrap();
    let phil = std::fs::read_to_string(root.join("coproc/config/phil.toml")).unwrap();
    // The same keys and sections, in the same order.
    let keys = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| l.starts_with('[') || l.contains(" = ") && !l.starts_with('#'))
            .map(|l| l.split(" = ").next().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        keys(&text),
        keys(&phil),
        "systemcore.toml must have phil.toml's keys"
    );
    // This machine may have fewer than four cores: check the rest with the cores left open, then
    // the cores themselves.
    let cores_line = "cores = [1, 2, 3]";
    assert!(text.contains(cores_line));
    let c = phil_coproc::config::Config::from_toml_str(&text.replace(cores_line, "cores = []"))
        .expect("systemcore.toml is a valid config");
    assert_eq!(c.gateway.bind, "127.0.0.1:5808".parse().unwrap());
    assert_eq!(c.nt.server, "127.0.0.1");
    assert!(c.supervisor.nice > 0, "behind the robot program");
    assert_eq!(
        c.supervisor.pipeline_core,
        phil_coproc::affinity::PipelineCore::Auto
    );
    match phil_coproc::config::Config::from_toml_str(&text) {
        Ok(c) => assert_eq!(c.supervisor.cores, [1, 2, 3]),
        Err(e) => {
            // Only the cores may be refused, and only on a machine without them.
            let e = format!("{e:#}");
            assert!(e.contains("supervisor.cores"), "{e}");
            assert!(phil_coproc::affinity::allowed_cores().len() < 4, "{e}");
        }
    }
    // The robot program's core (0) is never the service's.
    assert!(!text.contains("cores = [0") && !text.contains(", 0,"));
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
