//! The demo's figures: one [`Figures`] computed from the [`Results`], printed as the text report
//! on stderr and, with `--json`, as one JSON line on stdout.

use phil_tools_common::stats::{percentile, rms};
use serde_json::{Value, json};

use super::{Results, Vision};
use crate::sim::{Drivetrain, SimConfig};

/// What the run was, beside what it measured.
pub struct RunInfo<'a> {
    pub sim: &'a SimConfig,
    pub vision: Vision,
    pub rate_hz: f64,
    /// The client's status at the end of the run.
    pub status: &'a phil_rio::Status,
    /// Print the JSON line.
    pub json: bool,
}

/// Prints the report on stderr and, if asked, the JSON line on stdout.
pub fn report(info: &RunInfo, r: &Results) {
    let f = Figures::of(r);
    print_text(info, r, &f);
    if info.json {
        println!("{}", to_json(info, r, &f));
    }
}

/// Percentiles and RMS of the run, computed once for both outputs.
struct Figures {
    e2e_p50: f64,
    e2e_p99: f64,
    e2e_max: f64,
    fusion_p50: f64,
    fusion_p99: f64,
    pos_rmse: f64,
    pos_max: f64,
    yaw_rmse_deg: f64,
    pose_ratio: f64,
    b_rmse: f64,
    b_max: f64,
    b_final: f64,
    b_yaw_deg: f64,
    camera_fps: f64,
    cam_p50: f64,
    cam_p99: f64,
}

impl Figures {
    fn of(r: &Results) -> Self {
        let pct = |v: &[f64], p| percentile(&mut v.to_vec(), p).unwrap_or(f64::NAN);
        let c = &r.camera;
        Self {
            e2e_p50: pct(&r.e2e_us, 50.0),
            e2e_p99: pct(&r.e2e_us, 99.0),
            e2e_max: pct(&r.e2e_us, 100.0),
            fusion_p50: pct(&r.to_fusion_us, 50.0),
            fusion_p99: pct(&r.to_fusion_us, 99.0),
            pos_rmse: rms(&r.pos_err_m).unwrap_or(f64::NAN),
            pos_max: r.pos_err_m.iter().copied().fold(0.0, f64::max),
            yaw_rmse_deg: rms(&r.yaw_err_rad).unwrap_or(f64::NAN).to_degrees(),
            pose_ratio: r.poses_received as f64 / r.drive_samples_sent.max(1) as f64,
            b_rmse: rms(&r.baseline_pos_err_m).unwrap_or(f64::NAN),
            b_max: r.baseline_pos_err_m.iter().copied().fold(0.0, f64::max),
            b_final: r.baseline_pos_err_m.last().copied().unwrap_or(f64::NAN),
            b_yaw_deg: rms(&r.baseline_yaw_err_rad)
                .unwrap_or(f64::NAN)
                .to_degrees(),
            camera_fps: (c.frames - c.frames_before_run) as f64 / r.duration_s.max(1e-3),
            cam_p50: pct(&c.latency_us, 50.0),
            cam_p99: pct(&c.latency_us, 99.0),
        }
    }
}

fn print_text(info: &RunInfo, r: &Results, f: &Figures) {
    eprintln!("phil-demo: {:.1} s on the 2026 field", r.duration_s);
    let sim = info.sim;
    match sim.drive {
        Drivetrain::Swerve => eprintln!(
            "  drive             swerve: {} modules at {:?} m, fed as module states (--drive)",
            sim.module_positions_m.len(),
            sim.module_positions_m
        ),
        Drivetrain::Differential => eprintln!(
            "  drive             differential: track {} m, fed as wheel distances (--drive)",
            sim.track_width_m
        ),
    }
    eprintln!(
        "  samples sent      {} ({} drive)   poses received {} ({:.1} %), lost {}",
        r.samples_sent,
        r.drive_samples_sent,
        r.poses_received,
        100.0 * f.pose_ratio,
        r.poses_lost
    );
    eprintln!(
        "  end-to-end        p50 {:.0} µs  p99 {:.0} µs  max {:.0} µs (sensor read → fused pose back at the robot)",
        f.e2e_p50, f.e2e_p99, f.e2e_max
    );
    eprintln!(
        "                    of which read → fused: p50 {:.0} µs  p99 {:.0} µs",
        f.fusion_p50, f.fusion_p99
    );
    print_host(r);
    eprintln!(
        "  position error    rmse {:.3} m  max {:.3} m  final {:.3} m",
        f.pos_rmse, f.pos_max, r.final_error_m
    );
    eprintln!("  heading error     rmse {:.2}°", f.yaw_rmse_deg);
    eprintln!(
        "  dead reckoning    rmse {:.3} m  max {:.3} m  final {:.3} m  heading {:.2}° (same readings, no camera)",
        f.b_rmse, f.b_max, f.b_final, f.b_yaw_deg
    );
    let c = &r.camera;
    match info.vision {
        Vision::Camera => eprintln!(
            "  camera            {} frames ({:.1} fps), {} fixes published ({} multi-tag), \
             exposure→fix p50 {:.1} ms p99 {:.1} ms",
            c.frames,
            f.camera_fps,
            c.fixes_published,
            c.multi_tag_fixes,
            f.cam_p50 / 1e3,
            f.cam_p99 / 1e3
        ),
        Vision::Simulated => eprintln!(
            "  camera fixes      {} simulated fixes sent ({} deliberately wrong)",
            r.vision_fixes_sent, r.vision_outliers_sent
        ),
        Vision::Off => eprintln!("  camera fixes      vision off"),
    }
    let fc = &c.fusion;
    eprintln!(
        "  fusion            vision fixes {} received, {} accepted, {} rejected, {} too old",
        fc.vision_received, fc.vision_accepted, fc.vision_rejected, fc.vision_too_old
    );
    eprintln!(
        "  cpu               demo {:.1} s, service {:.1} s ({:.0} % of one core over the run)",
        r.cpu_demo_s,
        r.cpu_service_s,
        100.0 * r.cpu_service_s / r.duration_s.max(1e-3)
    );
    eprintln!(
        "  clock             offset {} µs ± {} µs, best rtt {} µs, sends failed {}",
        r.offset_us,
        info.status.offset_uncertainty_us,
        r.rtt_us
            .map(|v| v.to_string())
            .unwrap_or_else(|| "-".into()),
        info.status.send_errors
    );
}

/// Where the latency tail may be the machine's: its wake-up lateness, the robot's cores, and
/// whether the co-processor's CPUs were held out of deep idle.
fn print_host(r: &Results) {
    if let Some((h, c)) = &r.host {
        eprintln!(
            "                    this machine: 10 ms sleeps woke p50 {:.0} µs, p99 {:.0} µs late, \
             {} of {} over 1 ms;",
            h.p50_us, h.p99_us, h.over_1ms, h.wakeups
        );
        eprintln!(
            "                    {:.0} µs of plain computation after each took p50 {:.0} µs, \
             p99 {:.0} µs, {} of {} over 1 ms",
            c.work_us, c.p50_us, c.p99_us, c.over_1ms, c.runs
        );
    }
    eprintln!(
        "                    robot on {} (--robot-core)",
        match &r.robot_cores {
            Some(c) => format!("core {c:?}, with the service's pose path"),
            None => "any core".to_string(),
        }
    );
    eprintln!(
        "                    co-processor CPUs {} (gateway.keep_cpus_awake)",
        if r.cpus_held_awake {
            "held out of deep idle while streaming"
        } else {
            "free to idle deeply"
        }
    );
}

fn to_json(info: &RunInfo, r: &Results, f: &Figures) -> Value {
    let c = &r.camera;
    let fc = &c.fusion;
    json!({
        "samples_sent": r.samples_sent,
        "drive_samples_sent": r.drive_samples_sent,
        "poses_received": r.poses_received,
        "poses_lost": r.poses_lost,
        "e2e_latency_us": { "p50": f.e2e_p50, "p99": f.e2e_p99, "max": f.e2e_max },
        "to_fusion_latency_us": { "p50": f.fusion_p50, "p99": f.fusion_p99 },
        "position_rmse_m": f.pos_rmse,
        "position_max_m": f.pos_max,
        "final_error_m": r.final_error_m,
        "heading_rmse_deg": f.yaw_rmse_deg,
        "duration_s": r.duration_s,
        "drive": info.sim.drive.name(),
        "baseline": {
            "position_rmse_m": f.b_rmse,
            "position_max_m": f.b_max,
            "final_error_m": f.b_final,
            "heading_rmse_deg": f.b_yaw_deg,
        },
        "vision_fixes_sent": r.vision_fixes_sent,
        "vision_outliers_sent": r.vision_outliers_sent,
        "vision_source": info.vision.name(),
        "robot_cores": r.robot_cores,
        "coproc_cpus_held_awake": r.cpus_held_awake,
        "host_wakeup_late": r.host.map(|h| h.0),
        "host_compute_stalls": r.host.map(|h| h.1),
        "camera_frames": c.frames,
        "camera_fps": f.camera_fps,
        "camera_fixes_published": c.fixes_published,
        "camera_multi_tag_fixes": c.multi_tag_fixes,
        "camera_latency_us": { "p50": f.cam_p50, "p99": f.cam_p99 },
        "fusion_vision_received": fc.vision_received,
        "fusion_vision_accepted": fc.vision_accepted,
        "fusion_vision_rejected": fc.vision_rejected,
        "cpu_s": { "demo": r.cpu_demo_s, "service": r.cpu_service_s },
        "clock_offset_us": r.offset_us,
        "rate_hz": info.rate_hz,
        "seed": info.sim.seed,
    })
}
