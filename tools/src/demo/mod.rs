//! The live demo's robot side (`phil-demo`): a simulated robot driving the 2026 field, fed
//! through the real roboRIO client to a running co-processor service, and the fused poses that
//! come back scored against the simulator's truth.
//!
//! - [`drive`]: the robot loop (warm-up, one tick per loop period, camera fixes, the
//!   dead-reckoning baseline beside it), returning [`Results`];
//! - [`report`]: the figures, as the text report and the `--json` line;
//! - [`practice_space`]: `--practice-space`: map an unsurveyed room from a recording, then
//!   localize on the map.
//!
//! Starting the service and the client is the binary's (`src/bin/phil-demo.rs`).

mod drive;
pub mod practice_space;
mod report;

pub use drive::{DriveOptions, drive};
pub use report::{RunInfo, report};

use crate::host_canary::{ComputeStalls, WakeupLateness};

/// Which camera fixes the demo drives with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vision {
    /// The service's synthetic camera through the camera process.
    Camera,
    /// Made-up fixes fed through the roboRIO client.
    Simulated,
    /// No camera fixes: wheels and gyro only.
    Off,
}

impl Vision {
    /// The name in the JSON report (`vision_source`).
    pub fn name(self) -> &'static str {
        match self {
            Vision::Camera => "camera",
            Vision::Simulated => "simulated",
            Vision::Off => "off",
        }
    }
}

/// What the demo measured.
#[derive(Default)]
pub struct Results {
    /// Cores the simulated robot ran on (`None`: wherever the kernel put it).
    pub robot_cores: Option<Vec<usize>>,
    /// The machine's own wake-up lateness over the run ([`crate::host_canary::HostCanary`]).
    pub host: Option<(WakeupLateness, ComputeStalls)>,
    pub duration_s: f64,
    pub samples_sent: u64,
    pub drive_samples_sent: u64,
    pub poses_received: u64,
    pub poses_lost: u64,
    /// Sensor read → fused pose back at the robot, per pose, µs.
    pub e2e_us: Vec<f64>,
    /// Sensor read → pose published by the fusion process (the rest is the way back).
    pub to_fusion_us: Vec<f64>,
    pub pos_err_m: Vec<f64>,
    pub yaw_err_rad: Vec<f64>,
    pub final_error_m: f64,
    /// The same readings through plain dead reckoning (wheels + gyro), run here in-process.
    pub baseline_pos_err_m: Vec<f64>,
    pub baseline_yaw_err_rad: Vec<f64>,
    pub vision_fixes_sent: u64,
    pub vision_outliers_sent: u64,
    pub offset_us: i64,
    pub rtt_us: Option<u32>,
    /// The gateway's last health said it holds the co-processor's CPUs out of deep idle.
    pub cpus_held_awake: bool,
    pub camera: CameraTotals,
    /// CPU time (user + system) of this process and of the service (all its processes), s.
    pub cpu_demo_s: f64,
    pub cpu_service_s: f64,
}

/// What the camera process and fusion reported over iceoryx2.
#[derive(Default)]
pub struct CameraTotals {
    /// Frames the camera process processed (one `camera/detections` record each); these totals,
    /// like fusion's, include the warm-up before the run.
    pub frames: u64,
    /// Of those, before the run started (for the frame rate over the run).
    pub frames_before_run: u64,
    /// Of those, with a fix published to fusion.
    pub fixes_published: u64,
    pub multi_tag_fixes: u64,
    /// Exposure → record published, per frame, µs.
    pub latency_us: Vec<f64>,
    /// Fusion's own totals.
    pub fusion: phil_wire::FusionCounters,
}
