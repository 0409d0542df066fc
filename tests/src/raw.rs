//! A stand-in for the roboRIO client that speaks raw phil-wire datagrams: for tests of the
//! gateway's and the service's own behaviour (malformed input, team filters, exact stamps),
//! where the real client ([`phil_rio::Client`]) would hide what is sent.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use phil_coproc::clock::monotonic_us;
use phil_wire::{
    ClockReport, DatagramWriter, DriveReading, DriveSample, Header, ImuSample, Kind,
    MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, PoseEstimate, ServiceHealth, Stamp, TeamFilter,
    TimeSyncReply, TimeSyncRequest, decode, encode_one, imu_valid,
};

/// A stand-in for the roboRIO client: one UDP socket, raw phil-wire datagrams.
pub struct Robot {
    pub socket: UdpSocket,
    pub server: SocketAddr,
    pub team: u16,
    pub session: u32,
    seq: u32,
}

impl Robot {
    pub fn new(server: SocketAddr, team: u16) -> Robot {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        Robot {
            socket,
            server,
            team,
            session: rand::random::<u32>() | 1,
            seq: 0,
        }
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.server).unwrap();
    }

    pub fn send(&mut self, kind: Kind, msgs: &[Message]) {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let mut w = DatagramWriter::new(
            &mut buf,
            Header {
                version: PROTOCOL_VERSION,
                kind,
                team: self.team,
                session_id: self.session,
                seq: self.seq,
            },
        );
        for m in msgs {
            w.push(m).unwrap();
        }
        self.seq += 1;
        let bytes = w.finish().to_vec();
        self.send_raw(&bytes);
    }

    /// Everything the service sent us within `timeout`.
    pub fn receive(&self, timeout: Duration) -> Vec<(Header, Message)> {
        let end = Instant::now() + timeout;
        let mut out = Vec::new();
        let mut buf = [0u8; 2048];
        while Instant::now() < end {
            if let Ok((n, _)) = self.socket.recv_from(&mut buf)
                && let Ok(d) = decode(&buf[..n], TeamFilter::Any)
            {
                for m in d.messages() {
                    out.push((d.header, m));
                }
            }
        }
        out
    }

    /// One time-sync exchange; retried until the gateway answers (it may still be starting).
    pub fn time_sync(&mut self, timeout: Duration) -> Option<(Header, TimeSyncReply, u64, u64)> {
        let end = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        let mut exchange = 0;
        while Instant::now() < end {
            exchange += 1;
            let t1 = monotonic_us();
            let req = Message::TimeSyncRequest(TimeSyncRequest {
                exchange,
                t1_robot_us: t1,
            });
            let mut out = [0u8; MAX_DATAGRAM_BYTES];
            let bytes = encode_one(&mut out, self.team, self.session, self.seq, &req).unwrap();
            self.seq += 1;
            self.socket.send_to(bytes, self.server).unwrap();
            let wait_end = Instant::now() + Duration::from_millis(200);
            while Instant::now() < wait_end {
                let Ok((n, _)) = self.socket.recv_from(&mut buf) else {
                    continue;
                };
                let t4 = monotonic_us();
                let Ok(d) = decode(&buf[..n], TeamFilter::Any) else {
                    continue;
                };
                for m in d.messages() {
                    if let Message::TimeSyncReply(r) = m
                        && r.exchange == exchange
                    {
                        return Some((d.header, r, t1, t4));
                    }
                }
            }
        }
        None
    }

    /// Poses received within `timeout`, in arrival order.
    pub fn poses(&self, timeout: Duration) -> Vec<PoseEstimate> {
        self.receive(timeout)
            .into_iter()
            .filter_map(|(_, m)| match m {
                Message::Pose(p) => Some(p),
                _ => None,
            })
            .collect()
    }

    /// Waits for a pose matching `pred`, collecting every pose seen on the way.
    pub fn wait_pose(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&PoseEstimate) -> bool,
    ) -> (Option<PoseEstimate>, Vec<PoseEstimate>) {
        let end = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < end {
            for p in self.poses(Duration::from_millis(50)) {
                seen.push(p);
                if pred(&p) {
                    return (Some(p), seen);
                }
            }
        }
        (None, seen)
    }

    /// Sends a stand-still drive sample at wheel distance `d_m` until its pose comes back: proves
    /// gateway, fusion and publish are all connected. Harmless to the estimate (no motion).
    pub fn wait_pipeline(&mut self, d_m: f64, timeout: Duration) -> Option<PoseEstimate> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            let t = monotonic_us();
            self.send(Kind::Samples, &[clock_synced(), tank(t, d_m, d_m)]);
            if let (Some(p), _) = self.wait_pose(Duration::from_millis(200), |p| p.stamp.t_us == t)
            {
                return Some(p);
            }
        }
        None
    }

    pub fn wait_health(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&ServiceHealth) -> bool,
    ) -> Option<ServiceHealth> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            for (_, m) in self.receive(Duration::from_millis(50)) {
                if let Message::Health(h) = m
                    && pred(&h)
                {
                    return Some(h);
                }
            }
        }
        None
    }
}

pub fn clock_synced() -> Message {
    Message::Clock(ClockReport {
        offset_us: 0,
        uncertainty_us: 50,
        server_session: 0,
        synced: true,
    })
}

pub fn imu_yaw(t_us: u64, yaw_rad: f64) -> Message {
    Message::Imu(ImuSample {
        stamp: Stamp::robot(t_us),
        valid: imu_valid::YAW,
        yaw_rad,
        ..Default::default()
    })
}

pub fn tank(t_us: u64, left_m: f64, right_m: f64) -> Message {
    Message::Drive(DriveSample {
        stamp: Stamp::robot(t_us),
        reading: DriveReading::Differential {
            left_m,
            right_m,
            left_mps: 0.0,
            right_mps: 0.0,
        },
    })
}

/// Drives straight ahead `metres` in `steps` datagrams (clock report, gyro, wheels), like a robot
/// at 50 Hz would, with stamps from `t0_us` (robot clock = co-processor clock here) and wheel
/// distances from `d0_m`. Returns the stamp of the last drive sample.
pub fn drive_from(
    robot: &mut Robot,
    t0_us: u64,
    d0_m: f64,
    metres: f64,
    steps: u64,
    gyro: f64,
) -> u64 {
    let mut t = t0_us;
    for i in 0..=steps {
        t = t0_us + i * 20_000;
        let d = d0_m + metres * i as f64 / steps as f64;
        robot.send(
            Kind::Samples,
            &[clock_synced(), imu_yaw(t, gyro), tank(t, d, d)],
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    t
}

/// [`drive_from`] wheel distance 0.
pub fn drive_straight(robot: &mut Robot, t0_us: u64, metres: f64, steps: u64, gyro: f64) -> u64 {
    drive_from(robot, t0_us, 0.0, metres, steps, gyro)
}
