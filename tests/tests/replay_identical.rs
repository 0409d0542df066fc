//! Replay is the live filter: one input stream fed batch by batch to the live fusion process
//! over iceoryx2, and through `phil_fusion::replay` (phil-eval's path) in this process, gives
//! bit-identical poses.

use std::f64::consts::PI;
use std::time::{Duration, Instant};

use phil_coproc::config::Config;
use phil_coproc::ipc;
use phil_fusion::{EkfEstimator, Input, replay};
use phil_tests::*;
use phil_wire::{
    DriveReading, DriveSample, ImuSample, Pose2d, PoseEstimate, SetPose, Stamp, VisionFix,
    imu_valid,
};

const BASE_US: u64 = 5_000_000;
const PERIOD_US: u64 = 10_000;
const TRACK_M: f64 = 0.6;

/// 12 s of an S-curve at 2 m/s read at 100 Hz, with a gyro (whose zero is off by 0.4 rad) and
/// a camera fix every 100 ms that arrives 50 ms after its exposure, with the loop's reads. Every
/// batch (one arrival instant) holds exactly one drive sample, so the live process meets the
/// same batches whatever its scheduling.
fn stream() -> Vec<(u64, Input)> {
    let mut out = vec![(
        BASE_US,
        Input::SetPose(SetPose {
            stamp: Stamp::coproc(BASE_US),
            pose: Pose2d::new(2.0, 3.0, 0.5),
        }),
    )];
    let (mut x, mut y, mut yaw, mut left, mut right) = (2.0, 3.0, 0.5, 0.0, 0.0);
    let mut truth = Vec::new();
    for k in 0..1200u64 {
        let t_us = BASE_US + k * PERIOD_US;
        let t_s = k as f64 * PERIOD_US as f64 * 1e-6;
        let (v, w) = (2.0, 1.2 * (2.0 * PI * t_s / 6.0).sin());
        if k > 0 {
            let dt = PERIOD_US as f64 * 1e-6;
            let mid = yaw + 0.5 * w * dt;
            x += v * dt * mid.cos();
            y += v * dt * mid.sin();
            yaw += w * dt;
            left += (v - 0.5 * w * TRACK_M) * dt;
            right += (v + 0.5 * w * TRACK_M) * dt;
        }
        truth.push((t_us, Pose2d::new(x, y, yaw)));
        let stamp = Stamp::coproc(t_us);
        out.push((
            t_us,
            Input::Imu(ImuSample {
                stamp,
                valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
                yaw_rad: yaw - 0.4,
                rate_rad_s: [0.0, 0.0, w],
                accel_m_s2: [0.0, v * w, 9.80665],
                temperature_c: 30.0,
            }),
        ));
        out.push((
            t_us,
            Input::Drive(DriveSample {
                stamp,
                reading: DriveReading::Differential {
                    left_m: left,
                    right_m: right,
                    left_mps: v - 0.5 * w * TRACK_M,
                    right_mps: v + 0.5 * w * TRACK_M,
                },
            }),
        ));
        // The fix exposed 50 ms ago, a little off (deterministically), arrives now.
        if k % 10 == 5 {
            let (te, p) = truth[truth.len() - 6];
            let e = 0.02 * ((k as f64) * 0.7).sin();
            out.push((
                t_us,
                Input::Vision(VisionFix {
                    stamp: Stamp::coproc(te),
                    camera_id: 0,
                    tags_used: 2,
                    pose: Pose2d::new(p.x_m + e, p.y_m - e, p.yaw_rad + 0.2 * e),
                    covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
                    ambiguity: 0.0,
                }),
            ));
        }
    }
    out
}

/// The fields the filter computes (not the publisher's sequence, epoch and send time), as bits.
fn bits(p: &PoseEstimate) -> Vec<u64> {
    let mut v = vec![
        p.stamp.t_us,
        p.pose.x_m.to_bits(),
        p.pose.y_m.to_bits(),
        p.pose.yaw_rad.to_bits(),
        p.vx_mps.to_bits(),
        p.vy_mps.to_bits(),
        p.omega_rad_s.to_bits(),
        p.flags as u64,
    ];
    v.extend(p.covariance.iter().map(|c| c.to_bits()));
    v
}

/// Feeds the stream to the service's fusion process in lockstep; its poses, and the service's
/// config.
fn run_live(service: &CoprocService, stream: &[(u64, Input)]) -> (Vec<PoseEstimate>, Config) {
    let instance = service.options.instance.clone();
    let config = Config::from_toml_str(&std::fs::read_to_string(service.config_path()).unwrap())
        .expect("the service's config");
    let node = ipc::create_node(&instance, "replay-test").expect("node");
    let imu = ipc::publisher(&node, &instance, &ipc::IMU).unwrap();
    let drive = ipc::publisher(&node, &instance, &ipc::DRIVE).unwrap();
    let set_pose = ipc::publisher(&node, &instance, &ipc::SET_POSE).unwrap();
    let vision = ipc::publisher(&node, &instance, &ipc::VISION).unwrap();
    let wake = ipc::notifier(&node, &instance, &ipc::FUSION_WAKE).unwrap();
    let poses = ipc::subscriber(&node, &instance, &ipc::POSE).unwrap();
    // Fusion must be subscribed before the first batch, or the topics' history would hand it
    // several batches at once.
    assert!(
        wait_for(Duration::from_secs(15), || {
            ipc::subscriber_count(&node, &instance, &ipc::DRIVE).unwrap_or(0) >= 1
                && ipc::subscriber_count(&node, &instance, &ipc::VISION).unwrap_or(0) >= 1
        }),
        "fusion never subscribed"
    );
    std::thread::sleep(Duration::from_millis(200));

    let mut live = Vec::new();
    let mut k = 0;
    while k < stream.len() {
        let arrival = stream[k].0;
        let mut drive_t = None;
        while k < stream.len() && stream[k].0 == arrival {
            match stream[k].1 {
                Input::Imu(s) => imu.send_copy(s).map(|_| ()),
                Input::Drive(s) => {
                    drive_t = Some(s.stamp.t_us);
                    drive.send_copy(s).map(|_| ())
                }
                Input::SetPose(s) => set_pose.send_copy(s).map(|_| ()),
                Input::Vision(s) => vision.send_copy(s).map(|_| ()),
            }
            .expect("publish");
            k += 1;
        }
        wake.notify().expect("wake fusion");
        // Lockstep: the batch's pose is out before the next batch goes in.
        let Some(t) = drive_t else { continue };
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(p) = poses.receive().expect("receive pose") {
                assert_eq!(p.stamp.t_us, t, "poses out of step");
                live.push(*p);
                break;
            }
            assert!(
                Instant::now() < deadline,
                "no pose for the drive sample at {t}"
            );
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    (live, config)
}

/// The first pose at which two runs differ in any bit.
fn first_difference(a: &[PoseEstimate], b: &[PoseEstimate]) -> Option<usize> {
    a.iter().zip(b).position(|(a, b)| bits(a) != bits(b))
}

#[test]
fn live_fusion_and_replay_give_bit_identical_poses() {
    let service = start_service("e2e-replay");
    let stream = stream();
    let (live, config) = run_live(&service, &stream);
    let mut ekf = EkfEstimator::new(config.effective_ekf()).unwrap();
    let mut replayed = Vec::new();
    replay(&mut ekf, &stream, |_, p| replayed.push(p));

    assert_eq!(live.len(), 1200);
    assert_eq!(replayed.len(), live.len());
    let differ = first_difference(&live, &replayed);
    assert!(
        differ.is_none(),
        "pose {} differs: live {:?} replay {:?}",
        differ.unwrap(),
        live[differ.unwrap()],
        replayed[differ.unwrap()]
    );
    let c = ekf.ekf_counters();
    eprintln!(
        "{} poses bit-identical; {} camera fixes accepted, final pose {:?}",
        live.len(),
        c.vision_accepted,
        live.last().unwrap().pose
    );
    assert!(c.vision_accepted > 50, "the fixes must take part");
}

/// With `[imu] calibration`, the live fusion process corrects every IMU sample exactly as
/// phil-eval's replay does (`ImuCalibration::apply` before feeding), and the correction matters.
#[test]
fn live_fusion_and_replay_apply_the_imu_calibration_alike() {
    use phil_fusion::imu_calibration::ImuCalibration;
    let mut cal = ImuCalibration::identity();
    cal.gyro.scale = [1.0, 1.0, 1.04];
    cal.gyro.bias_rad_s = [0.0, 0.0, 0.01];
    cal.accel.bias_g = [0.01, -0.02, 0.0];
    let path = std::env::temp_dir().join(format!("phil-replay-imu-{}.toml", std::process::id()));
    std::fs::write(&path, cal.to_toml_string()).unwrap();
    let mut options = ServiceOptions::unique("e2e-replay-imu", TEAM).expect("options");
    options.extra_toml = format!("[imu]\ncalibration = {:?}\n", path.display().to_string());
    let service = CoprocService::start(&coproc_bin(), options).expect("start phil-coproc");
    let stream = stream();
    let (live, config) = run_live(&service, &stream);
    let loaded = config
        .imu
        .load_calibration()
        .unwrap()
        .expect("the calibration");
    let _ = std::fs::remove_file(&path);
    assert_eq!(loaded, cal);

    let corrected: Vec<(u64, Input)> = stream
        .iter()
        .map(|(t, i)| match i {
            Input::Imu(s) => (*t, Input::Imu(loaded.apply(s))),
            other => (*t, *other),
        })
        .collect();
    let replay_with = |inputs: &[(u64, Input)]| {
        let mut ekf = EkfEstimator::new(config.effective_ekf()).unwrap();
        let mut out = Vec::new();
        replay(&mut ekf, inputs, |_, p| out.push(p));
        out
    };
    let replayed = replay_with(&corrected);
    assert_eq!(live.len(), 1200);
    assert_eq!(replayed.len(), live.len());
    let differ = first_difference(&live, &replayed);
    assert!(differ.is_none(), "pose {} differs", differ.unwrap());
    let uncorrected = replay_with(&stream);
    assert!(
        first_difference(&live, &uncorrected).is_some(),
        "the calibration changed nothing"
    );
    eprintln!(
        "{} poses bit-identical with the IMU calibration applied",
        live.len()
    );
}
