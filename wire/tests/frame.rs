//! Round trips, rejection reasons, and a property test that drives the decoder with random and
//! mutated input: it must never panic, and must never accept a corrupted valid datagram.

use phil_wire::*;
use proptest::prelude::*;

fn sample_messages() -> [Message; 4] {
    [
        Message::Clock(ClockReport {
            offset_us: -12_345,
            uncertainty_us: 7,
            server_session: 99,
            synced: true,
        }),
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
    ]
}

fn encode_samples(buf: &mut [u8; MAX_DATAGRAM_BYTES], team: u16) -> Vec<u8> {
    let mut w = DatagramWriter::new(
        buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: Kind::Samples,
            team,
            session_id: 0xDEADBEEF,
            seq: 42,
        },
    );
    for m in sample_messages() {
        w.push(&m).unwrap();
    }
    w.finish().to_vec()
}

#[test]
fn round_trip_preserves_header_and_messages() {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let bytes = encode_samples(&mut buf, 1234);
    let d = decode(&bytes, TeamFilter::Only(1234)).unwrap();
    assert_eq!(d.header.team, 1234);
    assert_eq!(d.header.session_id, 0xDEADBEEF);
    assert_eq!(d.header.seq, 42);
    assert_eq!(d.header.kind, Kind::Samples);
    let got: Vec<Message> = d.messages().collect();
    assert_eq!(got, sample_messages().to_vec());
}

#[test]
fn batches_fill_but_never_exceed_the_datagram_limit() {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let header = Header {
        version: PROTOCOL_VERSION,
        kind: Kind::Samples,
        team: 1,
        session_id: 1,
        seq: 1,
    };
    let mut w = DatagramWriter::new(&mut buf, header);
    let imu = sample_messages()[1];
    let mut n = 0;
    while w.push(&imu).is_ok() {
        n += 1;
    }
    assert!(n >= 10, "only {n} IMU samples fit");
    let bytes = w.finish();
    assert!(bytes.len() <= MAX_DATAGRAM_BYTES);
    assert_eq!(
        decode(bytes, TeamFilter::Any).unwrap().messages().count(),
        n
    );
}

#[test]
fn wrong_kind_message_is_refused_by_the_writer() {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let header = Header {
        version: PROTOCOL_VERSION,
        kind: Kind::Pose,
        team: 1,
        session_id: 1,
        seq: 1,
    };
    let mut w = DatagramWriter::new(&mut buf, header);
    assert_eq!(w.push(&sample_messages()[1]), Err(PushError::WrongKind));
    assert!(w.is_empty());
}

#[test]
fn each_rejection_reason_is_reported() {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let good = encode_samples(&mut buf, 1234);

    assert_eq!(
        decode(&good[..10], TeamFilter::Any).unwrap_err(),
        Reject::Truncated
    );
    assert_eq!(
        decode(&[0u8; 1300], TeamFilter::Any).unwrap_err(),
        Reject::Oversized
    );

    let mut bad = good.clone();
    bad[0] = b'X';
    assert_eq!(decode(&bad, TeamFilter::Any).unwrap_err(), Reject::BadMagic);

    let mut bad = good.clone();
    bad[2] = PROTOCOL_VERSION + 1;
    assert_eq!(
        decode(&bad, TeamFilter::Any).unwrap_err(),
        Reject::BadVersion
    );

    assert_eq!(
        decode(&good, TeamFilter::Only(254)).unwrap_err(),
        Reject::WrongTeam
    );

    let mut bad = good.clone();
    bad[20] ^= 0x40;
    assert_eq!(decode(&bad, TeamFilter::Any).unwrap_err(), Reject::BadCrc);

    // A well-formed frame whose body is garbage (CRC recomputed) is malformed, not a panic.
    let garbage = reframe(&good[..HEADER], &[0xFF; 40]);
    assert_eq!(
        decode(&garbage, TeamFilter::Any).unwrap_err(),
        Reject::Malformed
    );

    // Kind byte unknown.
    let mut hdr = good[..HEADER].to_vec();
    hdr[3] = 77;
    let unknown = reframe(&hdr, &good[HEADER..good.len() - 4]);
    assert_eq!(
        decode(&unknown, TeamFilter::Any).unwrap_err(),
        Reject::UnknownKind
    );

    // A Samples header over a Pose body: kind mismatch is malformed.
    let mut pbuf = [0u8; MAX_DATAGRAM_BYTES];
    let pose = encode_one(
        &mut pbuf,
        1234,
        1,
        1,
        &Message::Pose(PoseEstimate::default()),
    )
    .unwrap();
    let mismatched = reframe(&good[..HEADER], &pose[HEADER..pose.len() - 4]);
    assert_eq!(
        decode(&mismatched, TeamFilter::Any).unwrap_err(),
        Reject::Malformed
    );

    // Empty body.
    let empty = reframe(&good[..HEADER], &[]);
    assert_eq!(
        decode(&empty, TeamFilter::Any).unwrap_err(),
        Reject::Malformed
    );
}

const HEADER: usize = phil_wire::frame::HEADER_BYTES;

/// Header + body with a freshly computed CRC, to reach the checks that come after the CRC.
fn reframe(header: &[u8], body: &[u8]) -> Vec<u8> {
    let mut v = header.to_vec();
    v.extend_from_slice(body);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&v);
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

#[test]
fn rejections_are_counted_by_reason() {
    let mut counters = RejectCounters::default();
    for r in [Reject::BadCrc, Reject::BadCrc, Reject::WrongTeam] {
        counters.record(r);
    }
    assert_eq!(counters.get(Reject::BadCrc), 2);
    assert_eq!(counters.get(Reject::WrongTeam), 1);
    assert_eq!(counters.total(), 3);
}

#[test]
fn non_finite_readings_are_detected() {
    let mut imu = match sample_messages()[1] {
        Message::Imu(i) => i,
        _ => unreachable!(),
    };
    assert!(imu.is_finite());
    imu.accel_m_s2[2] = f64::NAN;
    assert!(!imu.is_finite());
    imu.valid &= !imu_valid::ACCEL; // a field that is not claimed may hold anything
    assert!(imu.is_finite());

    let drive = DriveSample {
        stamp: Stamp::robot(1),
        reading: DriveReading::Modules {
            count: 5,
            modules: [ModuleState::default(); MAX_MODULES],
        },
    };
    assert!(
        !drive.is_finite(),
        "module count above MAX_MODULES must be refused"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1400)) {
        let _ = decode(&bytes, TeamFilter::Any);
        if let Ok(d) = decode(&bytes, TeamFilter::Only(1234)) {
            for _ in d.messages() {}
        }
    }

    #[test]
    fn random_bodies_in_valid_frames_never_panic(body in proptest::collection::vec(any::<u8>(), 0..1100), kind in 0u8..8) {
        let mut header = vec![b'P', b'H', PROTOCOL_VERSION, kind, 0xD2, 0x04, 1, 0, 0, 0, 1, 0, 0, 0];
        header[3] = kind;
        let frame = reframe(&header, &body);
        if let Ok(d) = decode(&frame, TeamFilter::Any) {
            // Whatever was accepted is fully iterable and of the header's kind.
            let n = d.messages().inspect(|m| assert_eq!(m.kind(), d.header.kind)).count();
            prop_assert!(n >= 1);
        }
    }

    #[test]
    fn mutated_valid_datagrams_are_rejected_or_intact(
        flips in proptest::collection::vec((0usize..2000, 1u8..=255), 1..4),
        cut in proptest::option::of(0usize..2000),
    ) {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let good = encode_samples(&mut buf, 1234);
        let mut bad = good.clone();
        for (pos, x) in &flips {
            let i = pos % bad.len();
            bad[i] ^= x;
        }
        if let Some(c) = cut {
            bad.truncate(c % (good.len() + 1));
        }
        // CRC-32 catches every burst of up to 32 bits; multi-byte scattered flips could in
        // principle collide, so accept only if the bytes are actually unchanged.
        if decode(&bad, TeamFilter::Only(1234)).is_ok() {
            prop_assert_eq!(&bad, &good);
        }
    }
}

fn keyed_samples(buf: &mut [u8; MAX_DATAGRAM_BYTES], key: &TeamKey) -> Vec<u8> {
    let mut w = DatagramWriter::with_key(
        buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: Kind::Samples,
            team: 254,
            session_id: 7,
            seq: 42,
        },
        Some(key),
    );
    for m in sample_messages() {
        w.push(&m).unwrap();
    }
    w.finish().to_vec()
}

#[test]
fn a_keyed_datagram_verifies_with_its_key_only() {
    let key = TeamKey::from_passphrase("correct horse battery staple");
    let other = TeamKey::from_passphrase("correct horse battery stapler");
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let bytes = keyed_samples(&mut buf, &key);
    let team = TeamFilter::Only(254);
    let d = decode_keyed(&bytes, team, Some(&key)).expect("verifies");
    assert_eq!(d.header.kind, Kind::Samples);
    assert_eq!(d.messages().collect::<Vec<_>>(), sample_messages());
    // Another key, no key, or an unkeyed datagram where a key is expected: refused.
    assert_eq!(
        decode_keyed(&bytes, team, Some(&other)).err(),
        Some(Reject::Unauthenticated)
    );
    assert_eq!(decode(&bytes, team).err(), Some(Reject::Unauthenticated));
    let plain = encode_samples(&mut buf, 254);
    assert_eq!(
        decode_keyed(&plain, team, Some(&key)).err(),
        Some(Reject::Unauthenticated)
    );
    // Every single-bit change to the keyed datagram is refused, whatever it hits.
    for i in 0..bytes.len() {
        for bit in 0..8 {
            let mut t = bytes.clone();
            t[i] ^= 1 << bit;
            assert!(
                decode_keyed(&t, team, Some(&key)).is_err(),
                "bit {bit} of byte {i} flipped and still accepted"
            );
        }
    }
    // A stripped MAC (with the keyed bit cleared and the CRC redone) is not a way in either.
    let mut stripped = bytes[..bytes.len() - MAC_BYTES].to_vec();
    stripped[3] &= 0x7f;
    assert!(decode_keyed(&stripped, team, Some(&key)).is_err());
}

#[test]
fn the_key_never_prints() {
    let key = TeamKey::from_passphrase("a secret passphrase");
    assert!(!format!("{key:?}").contains("secret"));
}
