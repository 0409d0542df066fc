//! The writer and the reader against each other: exact round trips, views, truncation,
//! rotation.

use phil_recording::*;
use phil_wire::*;

fn pose(k: u64) -> PoseEstimate {
    PoseEstimate {
        stamp: Stamp::coproc(1_000_000 + k),
        pose: Pose2d::new(0.1 + k as f64 / 3.0, -1.0 / 7.0, std::f64::consts::PI / 3.0),
        covariance: [
            1e-300,
            2.0,
            f64::MIN_POSITIVE,
            -0.0,
            5.5,
            6.0,
            7.0,
            8.0,
            9.0,
        ],
        vx_mps: f64::EPSILON,
        vy_mps: -1e-17,
        omega_rad_s: 0.3,
        published_coproc_us: 1_002_000 + k,
        seq: k as u32,
        fusion_epoch: 77,
        flags: pose_flags::ABSOLUTE,
    }
}

fn all_kinds() -> Vec<Data> {
    let mut det = TagDetections {
        stamp: Stamp::coproc(5),
        count: 2,
        ..Default::default()
    };
    det.ids[0] = 3;
    det.ids[1] = 7;
    det.corners_px[1][2] = [123.456, 1.0 / 3.0];
    vec![
        Data::Config("[fusion]\nestimator = \"ekf\"\n".into()),
        Data::Imu(ImuSample {
            stamp: Stamp::coproc(10),
            valid: imu_valid::YAW | imu_valid::RATE,
            yaw_rad: 0.1 + 0.2,
            rate_rad_s: [1e-12, 0.0, -3.25],
            accel_m_s2: [0.0; 3],
            temperature_c: 0.0,
        }),
        Data::Drive(DriveSample {
            stamp: Stamp::coproc(11),
            reading: DriveReading::Differential {
                left_m: 1.0 / 3.0,
                right_m: 2.0 / 3.0,
                left_mps: 0.5,
                right_mps: 0.25,
            },
        }),
        Data::SetPose(SetPose {
            stamp: Stamp::coproc(12),
            pose: Pose2d::new(1.0, 2.0, 3.0),
        }),
        Data::Vision(VisionFix {
            stamp: Stamp::coproc(13),
            camera_id: 1,
            tags_used: 2,
            pose: Pose2d::new(4.0, 5.0, 0.7),
            covariance: [0.01; 9],
            ambiguity: 0.0,
        }),
        Data::Detections(Box::new(det)),
        Data::Pose(pose(1)),
        Data::Health(ServiceHealth {
            stamp: Stamp::coproc(14),
            datagrams_in: 99,
            ..Default::default()
        }),
        Data::Feed(FusionFeed {
            fusion_epoch: 77,
            seq: 3,
            event: FeedEvent::EndBatch { inputs: 2 },
        }),
        Data::Truth(pose(2)),
        Data::Control(RecordControl::new(Stamp::coproc(15), true, "auto")),
    ]
}

#[test]
fn every_phil_value_round_trips_bit_for_bit() {
    let mut w = RecordingWriter::new("phil test");
    let written = all_kinds();
    for (k, d) in written.iter().enumerate() {
        w.write(100 + k as u64, d);
    }
    let rec = Recording::from_bytes(w.bytes()).unwrap();
    assert_eq!(rec.extra_header, "phil test");
    assert_eq!(rec.truncated_bytes, 0);
    let phil: Vec<&Record> = rec
        .records
        .iter()
        .filter(|r| !r.entry.starts_with("/phil/view/") && !r.entry.starts_with("/.schema/"))
        .collect();
    assert_eq!(phil.len(), written.len());
    for (k, (r, d)) in phil.iter().zip(&written).enumerate() {
        assert_eq!(r.t_us, 100 + k as u64);
        assert_eq!(&r.data, d, "entry {}", r.entry);
    }
    // Bit for bit, not only ==: -0.0 and 1e-300 survive.
    let Data::Pose(p) = &phil[6].data else {
        panic!()
    };
    assert_eq!(p.covariance[3].to_bits(), (-0.0f64).to_bits());
    assert_eq!(rec.config(), Some("[fusion]\nestimator = \"ekf\"\n"));
}

#[test]
fn views_carry_what_advantagescope_plots() {
    let mut w = RecordingWriter::new("");
    w.write(5, &Data::Pose(pose(4)));
    let rec = Recording::from_bytes(w.bytes()).unwrap();
    let view = rec.entry(entries::POSE_FIELD.name).next().unwrap();
    assert_eq!(view.data, Data::Pose2d(pose(4).pose));
    let lat = rec.entry(entries::POSE_LATENCY_MS.name).next().unwrap();
    assert_eq!(lat.data, Data::Double(2.0));
    let schema: Vec<_> = rec
        .records
        .iter()
        .filter(|r| r.entry.starts_with("/.schema/"))
        .map(|r| (r.entry.to_string(), r.data.clone()))
        .collect();
    assert_eq!(
        schema,
        STRUCT_SCHEMAS
            .iter()
            .map(|(n, s)| (
                format!("/.schema/struct:{n}"),
                Data::Other {
                    type_name: STRUCT_SCHEMA_TYPE.into(),
                    payload: s.as_bytes().to_vec()
                }
            ))
            .collect::<Vec<_>>()
    );
}

#[test]
fn a_payload_that_does_not_decode_is_kept_as_other() {
    let mut log = datalog::LogWriter::new("");
    let id = log.start(entries::POSE.name, entries::POSE.type_name, "", 0);
    log.append(id, 1, &[0xff; 3]);
    log.append(99, 2, &[1]);
    let rec = Recording::from_bytes(log.bytes()).unwrap();
    assert!(
        matches!(&rec.records[0].data, Data::Other { type_name, .. } if type_name == "phil.wire.PoseEstimate")
    );
    assert_eq!(rec.orphan_records, 1);
}

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("phil-recording-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn files_rotate_at_the_size_cap_and_keep_the_newest() {
    let dir = temp_dir("rotate");
    let mut sink = FileSink::new(FileOptions {
        directory: dir.clone(),
        max_file_bytes: 4096,
        files_kept: 3,
        extra_header: "phil".into(),
        config_toml: "instance = \"t\"\n".into(),
    });
    sink.start("unit test", 0);
    let mut written = 0u64;
    for k in 0..400u64 {
        sink.write(k, &Data::Pose(pose(k)));
        written += 1;
        if k % 10 == 0 {
            sink.flush();
        }
    }
    sink.stop(400);
    let stats = sink.stats();
    assert_eq!(stats.write_errors, 0);
    assert!(stats.files_started > 3, "{stats:?}");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3, "{files:?}");
    assert_eq!(stats.files_rotated_out, stats.files_started - 3);
    let mut seqs = Vec::new();
    for f in &files {
        assert!(f.to_str().unwrap().contains("unit_test"), "{f:?}");
        assert!(std::fs::metadata(f).unwrap().len() <= 4096 + 1024);
        let rec = Recording::open(f).unwrap();
        assert_eq!(rec.truncated_bytes, 0);
        // Every file is readable on its own: it starts with the config.
        assert_eq!(rec.config(), Some("instance = \"t\"\n"));
        seqs.extend(rec.entry(entries::POSE.name).map(|r| match &r.data {
            Data::Pose(p) => p.seq,
            _ => panic!(),
        }));
    }
    // The newest files hold the newest poses, contiguous up to the last one.
    assert_eq!(*seqs.last().unwrap() as u64, written - 1);
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_in_a_missing_place_is_a_counted_error() {
    let mut sink = FileSink::new(FileOptions {
        directory: "/proc/phil-cannot-be-here".into(),
        max_file_bytes: 1 << 20,
        files_kept: 2,
        extra_header: String::new(),
        config_toml: String::new(),
    });
    sink.start("x", 0);
    assert!(!sink.is_recording());
    sink.write(1, &Data::Pose(pose(1)));
    sink.flush();
    assert_eq!(sink.stats().write_errors, 1);
    assert!(
        sink.take_error()
            .unwrap()
            .contains("/proc/phil-cannot-be-here")
    );
}

#[test]
fn two_recordings_of_one_label_in_one_second_keep_both() {
    let dir = temp_dir("same-name");
    let mut sink = FileSink::new(FileOptions {
        directory: dir.clone(),
        max_file_bytes: 1 << 20,
        files_kept: 5,
        extra_header: String::new(),
        config_toml: String::new(),
    });
    for k in 0..3 {
        sink.start("auto", 0);
        sink.write(k, &Data::Pose(pose(k)));
        sink.stop(0);
    }
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(files, 3);
    let _ = std::fs::remove_dir_all(&dir);
}
