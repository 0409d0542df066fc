//! The entry points of phil's fuzz targets, one per loader: bytes in, no panic out.
//!
//! Each function hands the bytes to the real parser a loader uses (the pure function its path
//! wrapper calls, no file I/O), checks what a successful parse promises, and returns whether the
//! input was accepted. The `cargo fuzz` targets (`fuzz_targets/*.rs`) call these; so does the
//! proptest fallback (`tests/tests/fuzz_fallback.rs`, which includes this file), so both throw
//! inputs at exactly the same code.
//!
//! | target         | entry point                                                          |
//! |----------------|----------------------------------------------------------------------|
//! | `datagram`     | `phil_wire::decode`, `decode_keyed`, `Datagram::messages`            |
//! | `config`       | `phil_coproc::config::Config::from_toml_str` (`Config::from_file`)    |
//! | `field_layout` | `phil_coproc::camera::field::FieldLayout::from_json_str` (`::load`)   |
//! | `calibration`  | `phil_coproc::camera::calib::parse` (`calib::load`)                   |
//! | `dataset`      | `phil_eval::dataset::Trial::parse` (`Trial::load`)             |
//!
//! Text loaders get the bytes as UTF-8 with invalid sequences replaced (as `read_to_string` would
//! refuse them, the parsers only ever see valid text).

use std::path::Path;
use std::sync::OnceLock;

use phil_coproc::camera::calib;
use phil_coproc::camera::field::FieldLayout;
use phil_coproc::config::Config;
use phil_eval::dataset::{Trial, TrialFiles};
use phil_wire::{
    ClockReport, Datagram, DatagramWriter, DriveReading, DriveSample, Header, ImuSample, Kind,
    MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, Pose2d, PoseEstimate, Reject, ServiceHealth,
    SetPose, Stamp, TeamFilter, TeamKey, TimeSyncReply, TimeSyncRequest, decode, decode_keyed,
    imu_valid,
};

/// The targets, in the order `fuzz/run.sh` runs them.
pub const TARGETS: [&str; 5] = [
    "datagram",
    "config",
    "field_layout",
    "calibration",
    "dataset",
];

/// Runs one target's entry point on `data`; true when the input was accepted.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "datagram" => datagram(data),
        "config" => config(data),
        "field_layout" => field_layout(data),
        "calibration" => calibration(data),
        "dataset" => dataset(data),
        other => panic!("no fuzz target {other:?}"),
    }
}

// ------------------------------------------------------------------------------------ datagram

/// The team key of keyed fuzz datagrams.
pub fn team_key() -> &'static TeamKey {
    static KEY: OnceLock<TeamKey> = OnceLock::new();
    KEY.get_or_init(|| TeamKey::from_passphrase("phil fuzz team key"))
}

/// How the `datagram` target reads its input: the first byte picks a mode, the rest is the
/// datagram (or, with [`Seal::Crc`], the datagram without its CRC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seal {
    /// The bytes as received: every check of the decoder, mostly rejections.
    Raw = 0,
    /// Magic and version forced, the CRC computed and appended: the body decoder gets bytes a
    /// fuzzer could not otherwise get past the CRC.
    Crc = 1,
}

/// `mode byte ++ bytes`: a `datagram` fuzz input.
pub fn datagram_input(seal: Seal, bytes: &[u8]) -> Vec<u8> {
    let mut v = vec![seal as u8];
    v.extend_from_slice(bytes);
    v
}

/// Decodes the input in every way a receiver does (no key, the team key, a team filter);
/// whatever is accepted must yield its messages, all of the header's kind, and re-encode (with
/// and without the key) to a datagram that decodes to the same messages.
pub fn datagram(data: &[u8]) -> bool {
    let Some((&mode, rest)) = data.split_first() else {
        return false;
    };
    let sealed;
    let bytes = if mode % 2 == Seal::Crc as u8 {
        sealed = seal_crc(rest);
        &sealed[..]
    } else {
        rest
    };
    let team = match bytes {
        [_, _, _, _, a, b, ..] => u16::from_le_bytes([*a, *b]),
        _ => 0,
    };
    let key = team_key();
    let other_key = TeamKey::from_passphrase("not the fuzz team key");
    let mut accepted = false;
    for (filter, k) in [
        (TeamFilter::Any, None),
        (TeamFilter::Only(team), None),
        (TeamFilter::Only(team.wrapping_add(1)), None),
        (TeamFilter::Any, Some(key)),
        (TeamFilter::Only(team), Some(&other_key)),
    ] {
        match decode_keyed(bytes, filter, k) {
            Ok(d) => {
                accepted = true;
                assert_ne!(filter, TeamFilter::Only(team.wrapping_add(1)));
                check_datagram(bytes, &d, k);
            }
            Err(Reject::NotTheRobot) => panic!("decode never judges the session"),
            Err(_) => {}
        }
    }
    accepted
}

/// Standard CRC-32 (ISO-HDLC, the wire format's): written out here so the harness needs no crate
/// beyond phil's own; the fallback test checks it against `encode_one`'s output.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// `bytes` with phil's magic and version and its CRC appended (bit 7 of the kind cleared: the
/// MAC cannot be forged here, keyed datagrams come from re-encoding).
pub fn seal_crc(bytes: &[u8]) -> Vec<u8> {
    let mut v = bytes.to_vec();
    for (i, b) in [b'P', b'H', PROTOCOL_VERSION].into_iter().enumerate() {
        if let Some(x) = v.get_mut(i) {
            *x = b;
        }
    }
    if let Some(kind) = v.get_mut(3) {
        *kind &= 0x7f;
    }
    let crc = crc32(&v);
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

fn check_datagram(bytes: &[u8], d: &Datagram<'_>, key: Option<&TeamKey>) {
    let msgs: Vec<Message> = d.messages().collect();
    assert!(!msgs.is_empty(), "accepted a datagram without messages");
    for m in &msgs {
        assert_eq!(m.kind(), d.header.kind, "message of another kind accepted");
    }
    assert_eq!(d.header.version, PROTOCOL_VERSION);
    assert_eq!(bytes[3] & 0x80 != 0, key.is_some(), "keyed bit vs key");
    // Whatever was accepted can be sent again, keyed or not, and reads back the same.
    let plain = encode(d.header, &msgs, None).expect("an accepted body fits unkeyed");
    let again = decode(&plain, TeamFilter::Only(d.header.team)).expect("re-encoded decodes");
    assert_eq!(again.header, d.header);
    let msgs_again: Vec<Message> = again.messages().collect();
    assert_eq!(msgs_again.len(), msgs.len());
    assert_eq!(
        encode(again.header, &msgs_again, None).as_deref(),
        Some(&plain[..])
    );
    let k = team_key();
    if let Some(keyed) = encode(d.header, &msgs, Some(k)) {
        let dk = decode_keyed(&keyed, TeamFilter::Any, Some(k)).expect("keyed re-encoding");
        assert_eq!(dk.messages().count(), msgs.len());
        assert_eq!(
            decode(&keyed, TeamFilter::Any).err(),
            Some(Reject::Unauthenticated)
        );
        let mut flipped = keyed.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        assert_eq!(
            decode_keyed(&flipped, TeamFilter::Any, Some(k)).err(),
            Some(Reject::Unauthenticated)
        );
    }
}

/// A datagram of `msgs` (None: they do not fit).
pub fn encode(header: Header, msgs: &[Message], key: Option<&TeamKey>) -> Option<Vec<u8>> {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let mut w = DatagramWriter::with_key(&mut buf, header, key);
    for m in msgs {
        w.push(m).ok()?;
    }
    Some(w.finish().to_vec())
}

/// Valid datagrams of every kind, for seeds.
pub fn sample_datagrams() -> Vec<(&'static str, Vec<u8>)> {
    let header = |kind| Header {
        version: PROTOCOL_VERSION,
        kind,
        team: 254,
        session_id: 0x5EED_0001,
        seq: 7,
    };
    let samples = [
        Message::Imu(ImuSample {
            stamp: Stamp::robot(1_000_000),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: 1.25,
            rate_rad_s: [0.0, 0.01, -0.5],
            accel_m_s2: [0.1, -0.2, 9.81],
            temperature_c: 0.0,
        }),
        Message::Drive(DriveSample {
            stamp: Stamp::robot(1_000_100),
            reading: DriveReading::Differential {
                left_m: 1.5,
                right_m: 1.75,
                left_mps: 2.0,
                right_mps: 2.1,
            },
        }),
        Message::SetPose(SetPose {
            stamp: Stamp::robot(5),
            pose: Pose2d::new(1.0, 2.0, 3.0),
        }),
        Message::Clock(ClockReport {
            offset_us: -12_345,
            uncertainty_us: 7,
            server_session: 99,
            synced: true,
        }),
    ];
    let request = Message::TimeSyncRequest(TimeSyncRequest {
        exchange: 3,
        t1_robot_us: 123_456,
    });
    let reply = Message::TimeSyncReply(TimeSyncReply {
        exchange: 3,
        t1_robot_us: 123_456,
        t2_coproc_us: 200_000,
        t3_coproc_us: 200_050,
        server_session: 42,
    });
    let pose = Message::Pose(PoseEstimate {
        pose: Pose2d::new(3.0, 4.0, -0.5),
        covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001],
        seq: 9,
        ..PoseEstimate::default()
    });
    let health = Message::Health(ServiceHealth::default());
    let mut out = vec![(
        "samples",
        encode(header(Kind::Samples), &samples, None).unwrap_or_default(),
    )];
    out.push((
        "samples_keyed",
        encode(header(Kind::Samples), &samples, Some(team_key())).unwrap_or_default(),
    ));
    for (name, kind, m) in [
        ("time_sync_request", Kind::TimeSyncRequest, request),
        ("time_sync_reply", Kind::TimeSyncReply, reply),
        ("pose", Kind::Pose, pose),
        ("health", Kind::Health, health),
    ] {
        out.push((name, encode(header(kind), &[m], None).unwrap_or_default()));
    }
    out
}

// ------------------------------------------------------------------------------------ config

/// `Config::from_toml_str`; an accepted config must survive the round trip the supervisor
/// makes when it hands the effective config to its children as TOML.
pub fn config(data: &[u8]) -> bool {
    let text = String::from_utf8_lossy(data);
    let Ok(c) = Config::from_toml_str(&text) else {
        return false;
    };
    let again = Config::from_toml_str(&c.to_toml_string())
        .unwrap_or_else(|e| panic!("a valid config does not re-parse: {e:#}"));
    assert_eq!(again, c, "config round trip");
    let _ = c.team_key();
    let _ = c.effective_ekf();
    let _ = c.dead_reckoning_params();
    true
}

/// A config with cameras (the `[[camera]]` example of phil.toml, uncommented), `[ekf]` and
/// non-default sections.
pub const CONFIG_WITH_CAMERAS: &str = r#"instance = "fuzz-seed"
team = 254
team_key = "correct horse battery"

[gateway]
health_period_ms = 100

[drive]
track_width_m = 0.6

[ekf]
history_s = 1.5

[[camera]]
name = "front"
source = "synthetic"
width_px = 640
height_px = 480
fps = 30.0
field = "2026-welded"
tag_size_m = 0.1651
mount_translation_m = [0.3, 0.0, 0.5]
mount_rotation_rad = [0.0, -0.2, 0.0]

[camera.detector]
decimate = 2.0
max_hamming = 1

[camera.pose]
max_ambiguity = 0.2
use_gyro = true

[camera.synthetic]
fixed_robot_pose = [2.0, 4.0, 0.0]
hfov_deg = 70.0
seed = 1

[[camera]]
source = "files"
device = "frames/"
fps = 0.0
loop_files = true
calibration = "calib.yaml"
field = "layout.json"

[nt]
enabled = false
"#;

// ------------------------------------------------------------------------------------ field

/// `FieldLayout::from_json_str`; every tag of an accepted layout can be looked up.
pub fn field_layout(data: &[u8]) -> bool {
    let text = String::from_utf8_lossy(data);
    let Ok(layout) = FieldLayout::from_json_str(&text) else {
        return false;
    };
    assert!(!layout.tags.is_empty());
    for t in &layout.tags {
        assert_eq!(layout.tag(t.id), Some(t));
        assert!(layout.corners(t.id, 0.1651).is_some());
    }
    let _ = layout.on_field(1.0, 1.0, 0.5);
    true
}

/// A two-tag layout with a field size.
pub const FIELD_SMALL: &str = r#"{"tags":[
 {"ID":1,"pose":{"translation":{"x":0.5,"y":1.0,"z":0.3},"rotation":{"quaternion":{"W":1.0,"X":0.0,"Y":0.0,"Z":0.0}}}},
 {"ID":586,"pose":{"translation":{"x":4.0,"y":2.5,"z":1.2},"rotation":{"quaternion":{"W":0.7071068,"X":0.0,"Y":0.0,"Z":0.7071068}}}}],
 "field":{"length":8.0,"width":4.0}}
"#;

// ------------------------------------------------------------------------------------ calibration

/// `calib::parse` (OpenCV / ROS YAML, OpenCV or PhotonVision JSON); an accepted model is valid
/// and can undistort its principal point.
pub fn calibration(data: &[u8]) -> bool {
    let text = String::from_utf8_lossy(data);
    let Ok(model) = calib::parse(&text) else {
        return false;
    };
    model.validate().expect("parse returns valid models");
    let _ = model.undistort([model.cx_px, model.cy_px]);
    let _ = model.undistort([0.0, 0.0]);
    let _ = model.scaled_to(model.width_px.div_ceil(2), model.height_px.div_ceil(2));
    true
}

/// OpenCV `cv::FileStorage` YAML.
pub const CALIB_OPENCV_YAML: &str = "%YAML:1.0\n---\ncalibration_time: \"Mon 01 Jan\"\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 6.0e+02, 0., 3.2e+02, 0., 6.01e+02,\n       2.4e+02, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.28, 0.09, 1.0e-03, -5.0e-04, -0.012 ]\navg_reprojection_error: 0.21 # px\n";
/// ROS `camera_info` YAML.
pub const CALIB_ROS_YAML: &str = "image_width: 800\nimage_height: 600\ncamera_name: c\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [538.6, 0, 457.7, 0, 539.7, 297.0, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.3, 0.08, 0.0028, -0.00015, 0]\nrectification_matrix: {rows: 3, cols: 3, data: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}\n";
/// PhotonVision's calibration JSON export.
pub const CALIB_PHOTONVISION_JSON: &str = r#"{"resolution":{"width":1280.0,"height":800.0},
 "cameraIntrinsics":{"rows":3,"cols":3,"type":6,"data":[910.1,0.0,640.2,0.0,909.8,401.3,0.0,0.0,1.0]},
 "distCoeffs":{"rows":1,"cols":8,"type":6,"data":[0.05,-0.08,0.0001,0.0002,0.02,-0.001,0.003,0.01]},
 "observations":[],"calobjectWarp":[0.0,0.0],"lensmodel":"LENSMODEL_OPENCV"}
"#;

// ------------------------------------------------------------------------------------ dataset

/// The files of a `phil-eval-v1` trial, in the order of a `dataset` input.
pub const TRIAL_FILES: [&str; 6] = [
    "meta.json",
    "imu.csv",
    "wheels.csv",
    "truth.csv",
    "tags.csv",
    "field.json",
];

/// A small valid trial (made-up numbers in the layout of `shared/datasets`): the files the
/// `dataset` target does not take from its input.
pub const TRIAL: [&str; 6] = [
    r#"{"format":"phil-eval-v1","trial":{"name":"fuzz_seed"},
 "robot":{"drive":"differential","track_width_m":0.23},
 "imu":{"name":"navX","has_gyro":true,"axes":"sensor frame; +x ~ robot left, +y ~ robot backward, +z up"},
 "cameras":[
  {"id":1,"name":"C920","fx":620.0,"fy":622.0,"robot_to_camera":{"x":0.22,"y":-0.26,"z":0.29,"roll":0.16,"pitch":-0.05,"yaw":0.19}},
  {"id":2,"fx":532.0,"fy":533.0,"robot_to_camera":{"x":0.18,"y":0.0,"z":0.25,"R_robot_optical":[[0,0,1],[-1,0,0],[0,-1,0]]}}],
 "tags":{"family":"ARUCO_MIP_16h3","size_m":0.085}}
"#,
    "t,yaw,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n-0.03,0.04,0.0,-0.002,0.0,-0.1,-0.17,9.92\n0.0,0.0,0.001,-0.002,0.0,-0.12,-0.16,9.97\n0.02,,,,,,,\n0.04,0.01,0.0,0.0,0.1,,,\n",
    "t,left,right\n0.15,0.0,0.0\n0.2,0.001,0.0012\n0.25,0.004,0.005\n",
    "t,x,y,yaw\n0.00,-0.75,0.61,-1.70\n0.01,-0.75,0.61,-1.70\n0.02,-0.749,0.611,-1.69\n",
    "t,camera,id,tx,ty,tz,rx,ry,rz\n0.1,2,10,0.2,0.14,1.3,2.59,0.076,-0.12\n0.1,2,8,0.012,0.14,1.33,2.57,0.0115,-0.22\n0.12,1,10,0.2,0.14,1.31,2.59,0.076,-0.12\n",
    r#"{"tags":[
 {"ID":8,"pose":{"translation":{"x":-0.9,"y":-0.86,"z":0.15},"rotation":{"quaternion":{"W":0.7071068,"X":0.0,"Y":0.0,"Z":0.7071068}}}},
 {"ID":10,"pose":{"translation":{"x":-1.1,"y":-0.86,"z":0.15},"rotation":{"quaternion":{"W":0.74085,"X":0.13568,"Y":-0.2181,"Z":0.62061}}}}],
 "field":{"length":3.4,"width":3.9}}
"#,
];

/// `mode byte ++ rest`. Mode 0 (mod 7): `rest` is all six files (see [`TRIAL_FILES`]) separated
/// by NUL bytes (fewer parts: the missing CSVs are empty, no tags.csv / field.json). Mode k in
/// 1..=6: `rest` is file k, the others are [`TRIAL`]'s, so every file gets fuzzed on its own.
pub fn dataset_input(mode: u8, rest: &[u8]) -> Vec<u8> {
    let mut v = vec![mode];
    v.extend_from_slice(rest);
    v
}

/// `Trial::parse` on the files the input makes (see [`dataset_input`]).
pub fn dataset(data: &[u8]) -> bool {
    let Some((&mode, rest)) = data.split_first() else {
        return false;
    };
    let rest = String::from_utf8_lossy(rest);
    let mut files: [Option<&str>; 6] = TRIAL.map(Some);
    match mode % 7 {
        0 => {
            let mut parts = rest.split('\0');
            for f in files.iter_mut() {
                *f = parts.next();
            }
        }
        k => files[k as usize - 1] = Some(&rest),
    }
    let files = TrialFiles {
        meta: files[0].unwrap_or(""),
        imu: files[1].unwrap_or(""),
        wheels: files[2].unwrap_or(""),
        truth: files[3].unwrap_or(""),
        tags: files[4],
        field: files[5],
    };
    let Ok(trial) = Trial::parse(Path::new("fuzz-trial"), &files) else {
        return false;
    };
    assert!(trial.wheels.len() >= 2 && trial.truth.len() >= 2);
    for t in &trial.tags {
        assert!(trial.meta.cameras.iter().any(|c| c.id == t.camera));
    }
    true
}

// ------------------------------------------------------------------------------------ seeds

/// Every target's seed inputs, as committed under `fuzz/seeds/<target>/` (the fallback test
/// checks they match, and rewrites them with `PHIL_WRITE_FUZZ_SEEDS=1`). The shipped configs
/// (`coproc/config/`) and field layouts (`coproc/fields/`) are seeds too, read from where they
/// are.
pub fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let text = |name: &str, t: &str| (name.to_string(), t.as_bytes().to_vec());
    match target {
        "datagram" => sample_datagrams()
            .into_iter()
            .flat_map(|(name, bytes)| {
                let mut out = vec![(format!("{name}.bin"), datagram_input(Seal::Raw, &bytes))];
                if !name.ends_with("keyed") {
                    let body = &bytes[..bytes.len().saturating_sub(4)];
                    out.push((format!("{name}.crc.bin"), datagram_input(Seal::Crc, body)));
                }
                out
            })
            .collect(),
        "config" => vec![text("cameras.toml", CONFIG_WITH_CAMERAS)],
        "field_layout" => vec![text("small.json", FIELD_SMALL)],
        "calibration" => vec![
            text("opencv.yaml", CALIB_OPENCV_YAML),
            text("ros.yaml", CALIB_ROS_YAML),
            text("photonvision.json", CALIB_PHOTONVISION_JSON),
        ],
        "dataset" => {
            let mut out = vec![(
                "trial.bin".to_string(),
                dataset_input(0, TRIAL.join("\0").as_bytes()),
            )];
            for (k, (name, t)) in TRIAL_FILES.iter().zip(TRIAL).enumerate() {
                out.push((
                    format!("{name}.bin"),
                    dataset_input(k as u8 + 1, t.as_bytes()),
                ));
            }
            out
        }
        other => panic!("no fuzz target {other:?}"),
    }
}

/// Seed directories of a target besides `fuzz/seeds/<target>/`, relative to the repository.
pub fn shipped_seed_dirs(target: &str) -> &'static [&'static str] {
    match target {
        "config" => &["coproc/config"],
        "field_layout" => &["coproc/fields"],
        _ => &[],
    }
}
