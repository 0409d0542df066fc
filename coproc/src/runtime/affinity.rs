//! Which CPU cores each process runs on, and at what priority.
//!
//! The supervisor first confines itself to `[supervisor] cores` at `[supervisor] nice`
//! ([`confine`]); every process it starts inherits both, so on a controller that also runs the
//! robot program no part of the service, camera threads included, ever runs on the robot's core.
//! Within those cores:
//!
//! Every pose is two hand-offs inside the co-processor (gateway → fusion → publish) after the
//! datagram's arrival. On one core a hand-off is a plain context switch with warm caches; across
//! cores it is a wake-up of another core, which on VMs and on ARM boards with deep idle states
//! costs from tens of µs to milliseconds. So by default the pose path shares one core (the last
//! one this process may use) and cameras get the others, where their detection work cannot
//! delay it. Measured on the 2-core development VM: see the README ("Latency and CPU cores").

use std::fmt;
use std::sync::OnceLock;

use anyhow::{Result, bail};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `[supervisor] pipeline_core`: where gateway, fusion and publish run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PipelineCore {
    /// The highest-numbered core this process may use; cameras on the rest. Nothing is pinned
    /// on a single-core machine.
    #[default]
    Auto,
    /// Let the kernel place every process.
    Off,
    /// This core; cameras on the rest.
    Core(usize),
}

impl fmt::Display for PipelineCore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PipelineCore::Auto => f.write_str("auto"),
            PipelineCore::Off => f.write_str("off"),
            PipelineCore::Core(c) => write!(f, "{c}"),
        }
    }
}

impl std::str::FromStr for PipelineCore {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "auto" => Ok(PipelineCore::Auto),
            "off" => Ok(PipelineCore::Off),
            n => n
                .parse()
                .map(PipelineCore::Core)
                .map_err(|_| format!("expected \"auto\", \"off\" or a core number, not {n:?}")),
        }
    }
}

impl Serialize for PipelineCore {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            PipelineCore::Core(c) => s.serialize_u64(*c as u64),
            other => s.serialize_str(&other.to_string()),
        }
    }
}

impl<'de> Deserialize<'de> for PipelineCore {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Core(u64),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Core(c) => Ok(PipelineCore::Core(c as usize)),
            Raw::Word(w) if w == "auto" => Ok(PipelineCore::Auto),
            Raw::Word(w) if w == "off" => Ok(PipelineCore::Off),
            Raw::Word(w) => Err(serde::de::Error::custom(format!(
                "pipeline_core must be \"auto\", \"off\" or a core number, not {w:?}"
            ))),
        }
    }
}

/// What a process is, for placement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    /// Gateway, fusion, publish.
    PosePath,
    Camera,
}

/// The cores this process may run on now (its affinity mask, which `taskset`, cgroups or
/// systemd's `CPUAffinity=` may already have narrowed).
pub fn allowed_cores() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity writes at most its size.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: i < CPU_SETSIZE.
        .filter(|&i| unsafe { libc::CPU_ISSET(i, &set) })
        .collect()
}

/// The cores a process of this kind should run on, given the allowed ones; `None`: leave it.
pub fn plan(setting: PipelineCore, allowed: &[usize], what: Placement) -> Option<Vec<usize>> {
    let pipeline = match setting {
        PipelineCore::Off => return None,
        PipelineCore::Auto if allowed.len() < 2 => return None,
        PipelineCore::Auto => *allowed.last()?,
        PipelineCore::Core(c) => c,
    };
    match what {
        Placement::PosePath => Some(vec![pipeline]),
        // Even a single remaining core: a real camera's capture costs little next to detection,
        // and keeping the pose path's core free of it is the point.
        Placement::Camera => {
            let rest: Vec<usize> = allowed.iter().copied().filter(|&c| c != pipeline).collect();
            (!rest.is_empty()).then_some(rest)
        }
    }
}

/// Refuses a `[supervisor] cores` list naming a core this process may not use.
pub fn validate_cores(cores: &[usize]) -> Result<()> {
    let allowed = allowed_cores();
    if let Some(c) = cores
        .iter()
        .find(|c| !allowed.is_empty() && !allowed.contains(c))
    {
        bail!("key `supervisor.cores`: core {c} is not one this process may run on ({allowed:?})");
    }
    Ok(())
}

/// Confines the calling process (and every process it starts from now on) to `cores` (empty:
/// leave the mask) at nice `nice`. Returns what it did, for the log.
pub fn confine(cores: &[usize], nice: i32) -> Result<String> {
    let mut did = Vec::new();
    if !cores.is_empty() {
        pin_calling_thread(cores)?;
        did.push(format!("confined to cores {cores:?}"));
    }
    if nice != 0 {
        set_nice(nice)?;
        did.push(format!("at nice {nice}"));
    }
    Ok(did.join(", "))
}

/// setpriority(2) on the calling thread (on Linux, `who = 0` is this thread; threads and
/// processes started from it inherit the value).
pub fn set_nice(nice: i32) -> Result<()> {
    // SAFETY: plain setpriority(2) on the calling thread.
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if r != 0 {
        bail!(
            "cannot set nice {nice}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Refuses a core this machine (or this process's mask) does not have.
pub fn validate(setting: PipelineCore) -> Result<()> {
    if let PipelineCore::Core(c) = setting {
        let allowed = allowed_cores();
        if !allowed.is_empty() && !allowed.contains(&c) {
            bail!(
                "supervisor.pipeline_core = {c}, but this process may only run on cores {allowed:?} \
                 (use \"auto\", \"off\" or one of those)"
            );
        }
    }
    Ok(())
}

/// Where [`apply`] put a pose-path process: the setting and the cores it was allowed before.
static POSE_PATH_PINNED: OnceLock<(PipelineCore, Vec<usize>)> = OnceLock::new();

/// Pins the calling process (all threads it starts from now on) as [`plan`] says. Returns the
/// cores it now runs on, or `None` if it was left alone.
pub fn apply(setting: PipelineCore, what: Placement) -> Result<Option<Vec<usize>>> {
    let allowed = allowed_cores();
    let Some(cores) = plan(setting, &allowed, what) else {
        return Ok(None);
    };
    pin_calling_thread(&cores)?;
    if what == Placement::PosePath {
        let _ = POSE_PATH_PINNED.set((setting, allowed));
    }
    Ok(Some(cores))
}

/// Moves the calling thread of a pinned pose-path process to the cores the cameras get, for
/// work that must not wake the pose path's core (the NT client polls every few ms). Returns
/// those cores, or `None` if the process was not pinned or there is no other core.
pub fn leave_pose_core() -> Result<Option<Vec<usize>>> {
    let Some((setting, allowed)) = POSE_PATH_PINNED.get() else {
        return Ok(None);
    };
    let Some(cores) = plan(*setting, allowed, Placement::Camera) else {
        return Ok(None);
    };
    pin_calling_thread(&cores)?;
    Ok(Some(cores))
}

/// `sched_setaffinity` for the calling thread (and the threads it starts later).
fn pin_calling_thread(cores: &[usize]) -> Result<()> {
    // SAFETY: as in `allowed_cores`; every index is below CPU_SETSIZE (they came from a set, or
    // were validated against one).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cores {
        if c >= libc::CPU_SETSIZE as usize {
            bail!("core {c} is beyond what this system can address");
        }
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        bail!(
            "cannot pin to cores {cores:?}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_puts_the_pose_path_on_the_last_core_and_cameras_elsewhere() {
        let four = [0, 1, 2, 3];
        assert_eq!(
            plan(PipelineCore::Auto, &four, Placement::PosePath),
            Some(vec![3])
        );
        assert_eq!(
            plan(PipelineCore::Auto, &four, Placement::Camera),
            Some(vec![0, 1, 2])
        );
        // A mask narrowed by taskset or systemd is respected.
        assert_eq!(
            plan(PipelineCore::Auto, &[2, 5], Placement::PosePath),
            Some(vec![5])
        );
        assert_eq!(
            plan(PipelineCore::Auto, &[2, 5, 7], Placement::Camera),
            Some(vec![2, 5])
        );
        assert_eq!(
            plan(PipelineCore::Auto, &[2, 5], Placement::Camera),
            Some(vec![2])
        );
        // One core: nothing to separate.
        assert_eq!(plan(PipelineCore::Auto, &[0], Placement::PosePath), None);
        assert_eq!(plan(PipelineCore::Off, &four, Placement::PosePath), None);
        assert_eq!(
            plan(PipelineCore::Core(1), &four, Placement::Camera),
            Some(vec![0, 2, 3])
        );
    }

    #[test]
    fn setting_reads_words_and_numbers_and_refuses_others() {
        #[derive(Deserialize)]
        struct T {
            c: PipelineCore,
        }
        let p = |s: &str| toml::from_str::<T>(s).map(|t| t.c);
        assert_eq!(p("c = \"auto\"").unwrap(), PipelineCore::Auto);
        assert_eq!(p("c = \"off\"").unwrap(), PipelineCore::Off);
        assert_eq!(p("c = 2").unwrap(), PipelineCore::Core(2));
        let e = p("c = \"fast\"").unwrap_err().to_string();
        assert!(e.contains("pipeline_core must be"), "{e}");
    }

    #[test]
    fn a_core_this_machine_lacks_is_a_clear_error() {
        let e = validate(PipelineCore::Core(100_000))
            .unwrap_err()
            .to_string();
        assert!(e.contains("pipeline_core = 100000"), "{e}");
        validate(PipelineCore::Auto).unwrap();
    }
}
