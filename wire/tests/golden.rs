//! Golden bytes: one datagram of every message type (and every drive reading), encoded through
//! the public framing API with fixed, non-trivial field values, compared byte for byte with the
//! encoding written down below.
//!
//! Every target must produce exactly these bytes (the roboRIO's 32-bit ARM, the co-processor's
//! aarch64, the x86-64 development machine: `tests/aarch64.sh` runs this test under qemu), and any
//! change to a message's encoding (a field added, removed, reordered or retyped, a variant
//! moved, the header or CRC changed) fails here. Such a change breaks every deployed peer: bump
//! [`PROTOCOL_VERSION`] and update the bytes below together, deliberately.
//!
//! The hex is written `header | body | crc`: the 14-byte fixed header (magic "PH", version, kind,
//! team, session, sequence; see `phil_wire::frame`), the postcard body, the CRC-32. The values
//! are chosen to exercise each encoding: multi-byte varints, negative zigzag integers, `f64`s
//! with full mantissas, negative zero, `true`/`false`, enum variant indices other than 0.

use phil_wire::*;

const TEAM: u16 = 1234;
const SESSION: u32 = 0x8BAD_F00D;
const SEQ: u32 = 300;

/// A datagram as `header | body | crc` in lower-case hex.
fn hex(datagram: &[u8]) -> String {
    let h = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    let (head, rest) = datagram.split_at(14);
    let (body, crc) = rest.split_at(rest.len() - 4);
    format!("{} | {} | {}", h(head), h(body), h(crc))
}

fn unhex(text: &str) -> Vec<u8> {
    let digits: Vec<u8> = text.bytes().filter(u8::is_ascii_hexdigit).collect();
    assert!(
        digits.len().is_multiple_of(2),
        "odd number of hex digits in {text}"
    );
    digits
        .chunks(2)
        .map(|p| u8::from_str_radix(core::str::from_utf8(p).unwrap(), 16).unwrap())
        .collect()
}

fn imu() -> Message {
    Message::Imu(ImuSample {
        stamp: Stamp::robot(1_234_567_890_123),
        valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL | imu_valid::TEMPERATURE,
        yaw_rad: -1.234_567_890_123_456_7,
        rate_rad_s: [0.001, -0.02, 3.5],
        accel_m_s2: [0.125, -0.0, 9.806_65],
        temperature_c: 41.3,
    })
}

fn drive_differential() -> Message {
    Message::Drive(DriveSample {
        stamp: Stamp::robot(1_234_567_900_000),
        reading: DriveReading::Differential {
            left_m: 12.345_678,
            right_m: -0.75,
            left_mps: 2.5,
            right_mps: -1.0e-9,
        },
    })
}

fn drive_modules() -> Message {
    let m = |i: f64| ModuleState {
        distance_m: 1.5 * i,
        angle_rad: -0.25 * i,
        speed_mps: 0.1 * i,
    };
    Message::Drive(DriveSample {
        stamp: Stamp::coproc(42),
        reading: DriveReading::Modules {
            count: 3,
            modules: [m(1.0), m(2.0), m(3.0), m(0.0)],
        },
    })
}

fn drive_chassis_speeds() -> Message {
    Message::Drive(DriveSample {
        stamp: Stamp::robot(u64::MAX),
        reading: DriveReading::ChassisSpeeds {
            vx_mps: 4.2,
            vy_mps: -0.5,
            omega_rad_s: core::f64::consts::PI,
        },
    })
}

fn set_pose() -> Message {
    Message::SetPose(SetPose {
        stamp: Stamp::robot(127),
        pose: Pose2d::new(1.5, 5.547_5, -core::f64::consts::FRAC_PI_2),
    })
}

fn vision() -> Message {
    Message::Vision(VisionFix {
        stamp: Stamp::coproc(128),
        camera_id: 2,
        tags_used: 1,
        pose: Pose2d::new(14.2, 3.9, 2.8),
        covariance: [0.01, 0.001, 0.0, 0.001, 0.02, -0.003, 0.0, -0.003, 0.0004],
        ambiguity: 0.15,
    })
}

fn clock() -> Message {
    Message::Clock(ClockReport {
        offset_us: -2_714_893_721,
        uncertainty_us: 158,
        server_session: 0xCAFE_BABE,
        synced: true,
    })
}

fn time_sync_request() -> Message {
    Message::TimeSyncRequest(TimeSyncRequest {
        exchange: 65_536,
        t1_robot_us: 9_876_543_210,
    })
}

fn time_sync_reply() -> Message {
    Message::TimeSyncReply(TimeSyncReply {
        exchange: 65_536,
        t1_robot_us: 9_876_543_210,
        t2_coproc_us: 12_597_436_931_000,
        t3_coproc_us: 12_597_436_931_017,
        server_session: 0xCAFE_BABE,
    })
}

fn pose() -> Message {
    Message::Pose(PoseEstimate {
        stamp: Stamp::coproc(12_597_436_931_017),
        pose: Pose2d::new(8.27, 4.105, -3.1),
        covariance: [
            0.0025, 0.0001, -0.0002, 0.0001, 0.0036, 0.0003, -0.0002, 0.0003, 0.0009,
        ],
        vx_mps: 1.25,
        vy_mps: -0.0625,
        omega_rad_s: 0.5,
        published_coproc_us: 12_597_436_931_250,
        seq: 150_000,
        fusion_epoch: 0x5eed_cafe,
        flags: pose_flags::ABSOLUTE,
    })
}

fn health() -> Message {
    let mut rejected = [0u32; Reject::COUNT];
    for (i, r) in rejected.iter_mut().enumerate() {
        *r = (i as u32 + 1) * 100 + i as u32;
    }
    Message::Health(ServiceHealth {
        stamp: Stamp::coproc(12_597_436_000_000),
        uptime_ms: 86_400_000,
        datagrams_in: 4_000_000_000,
        samples_in: 12_000_000_001,
        rejected,
        samples_rejected: 3,
        samples_unsynced: 0,
        process_restarts: 1,
        flags: health_flags::CLIENT_CLOCK_SYNCED | health_flags::CPUS_HELD_AWAKE,
        fusion: FusionCounters {
            published_coproc_us: 12_597_435_900_000,
            drive_received: 8_640_000,
            vision_received: 1_000_000,
            vision_accepted: 990_000,
            vision_rejected: 9_000,
            vision_too_old: 900,
            vision_invalid: 100,
            drive_rejected: 2,
            imu_rejected: 1,
            set_pose_rejected: 0,
            inputs_late: 300,
            inputs_dropped_late: 30,
            rebaselines: 4,
            recoveries: 0,
            resumed: 1,
        },
        record: RecordStatus {
            published_coproc_us: 12_597_435_950_000,
            recording: true,
            files_started: 3,
            bytes_written: 268_435_456,
            write_errors: 2,
            records_dropped: 1_500,
            files_rotated_out: 1,
        },
    })
}

/// (name, message, expected datagram as `header | body | crc`).
fn golden() -> Vec<(&'static str, Message, &'static str)> {
    vec![
        (
            "imu",
            imu(),
            "50480401d2040df0ad8b2c010000 | \
            00cb89ec8ff723000ffb598c42cac0f3bffca9f1d24d62503f7b14ae47e17a94 \
            bf0000000000000c40000000000000c03f000000000000008005a3923a019d23 \
            406666666666a64440 | 6fd8d78a",
        ),
        (
            "drive differential",
            drive_differential(),
            "50480401d2040df0ad8b2c010000 | \
            01e0d6ec8ff7230000b4e4f1b4fcb02840000000000000e8bf00000000000004 \
            4095d626e80b2e11be | c093fd6b",
        ),
        (
            "drive modules",
            drive_modules(),
            "50480401d2040df0ad8b2c010000 | \
            012a010103000000000000f83f000000000000d0bf9a9999999999b93f000000 \
            0000000840000000000000e0bf9a9999999999c93f0000000000001240000000 \
            000000e8bf343333333333d33f00000000000000000000000000000080000000 \
            0000000000 | 2cf1e483",
        ),
        (
            "drive chassis speeds",
            drive_chassis_speeds(),
            "50480401d2040df0ad8b2c010000 | \
            01ffffffffffffffffff010002cdcccccccccc1040000000000000e0bf182d44 \
            54fb210940 | 2df3e37b",
        ),
        (
            "set pose",
            set_pose(),
            "50480401d2040df0ad8b2c010000 | \
            027f00000000000000f83f713d0ad7a3301640182d4454fb21f9bf | 36883522",
        ),
        (
            "vision",
            vision(),
            "50480401d2040df0ad8b2c010000 | \
            0380010102016666666666662c403333333333330f4066666666666606407b14 \
            ae47e17a843ffca9f1d24d62503f0000000000000000fca9f1d24d62503f7b14 \
            ae47e17a943ffa7e6abc749368bf0000000000000000fa7e6abc749368bf2d43 \
            1cebe2363a3f333333333333c33f | d4aab97e",
        ),
        (
            "clock",
            clock(),
            "50480401d2040df0ad8b2c010000 | \
            04b1f68f9d149e01bef5fad70c01 | fd402f62",
        ),
        (
            "time sync request",
            time_sync_request(),
            "50480402d2040df0ad8b2c010000 | \
            05808004eaadc0e524 | 1a3acdea",
        ),
        (
            "time sync reply",
            time_sync_reply(),
            "50480403d2040df0ad8b2c010000 | \
            06808004eaadc0e524b8b7838ed1ee02c9b7838ed1ee02bef5fad70c | b5040b82",
        ),
        (
            "pose",
            pose(),
            "50480404d2040df0ad8b2c010000 | \
            07c9b7838ed1ee02010ad7a3703d8a2040ec51b81e856b1040cdcccccccccc08 \
            c07b14ae47e17a643f2d431cebe2361a3f2d431cebe2362abf2d431cebe2361a \
            3f92cb7f48bf7d6d3f613255302aa9333f2d431cebe2362abf613255302aa933 \
            3f92cb7f48bf7d4d3f000000000000f43f000000000000b0bf000000000000e0 \
            3fb2b9838ed1ee02f09309fe95b7f70501 | 488ccda6",
        ),
        (
            "health",
            health(),
            "50480405d2040df0ad8b2c010000 | \
            0880ceca8dd1ee020180b8992980d0acf30e81f085da2c64c901ae029303f803 \
            dd04c205a7068c07f10703000103e0c0c48dd1ee0280ac8f04c0843db0b63ca8 \
            46840764020100ac021e040001b0c7c78dd1ee020103808080800102dc0b01 | 21f4836a",
        ),
    ]
}

/// One `Samples` datagram batching every robot → co-processor message, as the client sends them.
const BATCH: &str = "50480401d2040df0ad8b2d010000 | \
    04b1f68f9d149e01bef5fad70c0100cb89ec8ff723000ffb598c42cac0f3bffc \
    a9f1d24d62503f7b14ae47e17a94bf0000000000000c40000000000000c03f00 \
    0000000000008005a3923a019d23406666666666a6444001e0d6ec8ff7230000 \
    b4e4f1b4fcb02840000000000000e8bf000000000000044095d626e80b2e11be \
    012a010103000000000000f83f000000000000d0bf9a9999999999b93f000000 \
    0000000840000000000000e0bf9a9999999999c93f0000000000001240000000 \
    000000e8bf343333333333d33f00000000000000000000000000000080000000 \
    000000000001ffffffffffffffffff010002cdcccccccccc1040000000000000 \
    e0bf182d4454fb210940027f00000000000000f83f713d0ad7a3301640182d44 \
    54fb21f9bf0380010102016666666666662c403333333333330f406666666666 \
    6606407b14ae47e17a843ffca9f1d24d62503f0000000000000000fca9f1d24d \
    62503f7b14ae47e17a943ffa7e6abc749368bf0000000000000000fa7e6abc74 \
    9368bf2d431cebe2363a3f333333333333c33f | 462b7f7e";

/// Compares an encoded datagram with its golden hex; on a mismatch, says where and shows both.
fn check(name: &str, got: &[u8], want: &str) -> Option<String> {
    let want_bytes = unhex(want);
    if got == want_bytes.as_slice() {
        return None;
    }
    let at = got
        .iter()
        .zip(&want_bytes)
        .position(|(a, b)| a != b)
        .unwrap_or(got.len().min(want_bytes.len()));
    Some(format!(
        "{name}: first difference at byte {at} (the body starts at 14), {} bytes vs {} expected\n  \
         want {}\n  got  {}",
        got.len(),
        want_bytes.len(),
        hex(&want_bytes),
        hex(got)
    ))
}

#[test]
fn every_message_type_encodes_to_its_golden_bytes() {
    let mut mismatches = Vec::new();
    for (name, msg, want) in golden() {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let got = encode_one(&mut buf, TEAM, SESSION, SEQ, &msg).expect("encodes");
        mismatches.extend(check(name, got, want));
    }
    assert!(
        mismatches.is_empty(),
        "the wire encoding changed (if intended: bump PROTOCOL_VERSION and update the bytes):\n{}",
        mismatches.join("\n")
    );
}

#[test]
fn a_batched_samples_datagram_encodes_to_its_golden_bytes() {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let mut w = DatagramWriter::new(
        &mut buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: Kind::Samples,
            team: TEAM,
            session_id: SESSION,
            seq: SEQ + 1,
        },
    );
    for msg in batch() {
        w.push(&msg).expect("fits");
    }
    if let Some(m) = check("batch", w.finish(), BATCH) {
        panic!(
            "the wire encoding changed (if intended: bump PROTOCOL_VERSION and update the bytes):\n{m}"
        );
    }
}

fn batch() -> [Message; 7] {
    [
        clock(),
        imu(),
        drive_differential(),
        drive_modules(),
        drive_chassis_speeds(),
        set_pose(),
        vision(),
    ]
}

/// The golden bytes decode, on every target, to exactly the messages they were made from.
#[test]
fn golden_bytes_decode_to_the_same_messages() {
    for (name, msg, want) in golden() {
        let bytes = unhex(want);
        let d = decode(&bytes, TeamFilter::Only(TEAM)).unwrap_or_else(|r| panic!("{name}: {r}"));
        assert_eq!(
            d.header,
            Header {
                version: PROTOCOL_VERSION,
                kind: msg.kind(),
                team: TEAM,
                session_id: SESSION,
                seq: SEQ,
            },
            "{name}"
        );
        let got: Vec<Message> = d.messages().collect();
        assert_eq!(got, [msg], "{name}");
    }
    let bytes = unhex(BATCH);
    let d = decode(&bytes, TeamFilter::Only(TEAM)).expect("batch decodes");
    assert_eq!(d.header.seq, SEQ + 1);
    let got: Vec<Message> = d.messages().collect();
    assert_eq!(got, batch());
}
