//! The team key's cost per datagram: sealing (CRC + keyed BLAKE3) and decoding with and without
//! the key, for one robot loop's datagram (IMU + drive) and for a full 1200-byte batch. Prints
//! figures (ns); asserts nothing about timing.
//!
//! ```sh
//! cargo bench -p phil-wire --bench mac
//! ```

use std::hint::black_box;
use std::time::Instant;

use phil_wire::*;

fn loop_messages() -> Vec<Message> {
    vec![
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
    ]
}

fn encode(
    buf: &mut [u8; MAX_DATAGRAM_BYTES],
    msgs: &[Message],
    full: bool,
    key: Option<&TeamKey>,
) -> Vec<u8> {
    let mut w = DatagramWriter::with_key(
        buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: Kind::Samples,
            team: 254,
            session_id: 1,
            seq: 2,
        },
        key,
    );
    'fill: loop {
        for m in msgs {
            if w.push(m).is_err() {
                break 'fill;
            }
        }
        if !full {
            break;
        }
    }
    w.finish().to_vec()
}

fn time_ns(iters: u32, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters / 10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..iters {
        f();
    }
    t.elapsed().as_nanos() as f64 / iters as f64
}

fn main() {
    let key = TeamKey::from_passphrase("team 254 practice-field key");
    let msgs = loop_messages();
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    println!(
        "{:<28} {:>6} {:>12} {:>12} {:>7}",
        "datagram", "bytes", "plain ns", "keyed ns", "ratio"
    );
    for (name, full) in [("one loop (IMU + drive)", false), ("full batch", true)] {
        let plain = encode(&mut buf, &msgs, full, None);
        let keyed = encode(&mut buf, &msgs, full, Some(&key));
        let n = if full { 20_000 } else { 200_000 };
        let seal_plain = time_ns(n, || {
            black_box(encode(&mut buf, &msgs, full, None));
        });
        let seal_keyed = time_ns(n, || {
            black_box(encode(&mut buf, &msgs, full, Some(&key)));
        });
        let dec_plain = time_ns(n, || {
            black_box(decode(black_box(&plain), TeamFilter::Only(254)).is_ok());
        });
        let dec_keyed = time_ns(n, || {
            black_box(decode_keyed(black_box(&keyed), TeamFilter::Only(254), Some(&key)).is_ok());
        });
        println!(
            "{:<28} {:>6} {:>12.0} {:>12.0} {:>7.2}   encode + seal",
            name,
            keyed.len(),
            seal_plain,
            seal_keyed,
            seal_keyed / seal_plain
        );
        println!(
            "{:<28} {:>6} {:>12.0} {:>12.0} {:>7.2}   decode (+ verify)",
            "",
            plain.len(),
            dec_plain,
            dec_keyed,
            dec_keyed / dec_plain
        );
    }
}
