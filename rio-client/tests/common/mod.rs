//! A stand-in co-processor for tests and the benchmark: a real UDP "gateway" socket that answers
//! time-sync requests, and a separate "publish" socket (another source port, as in the real
//! service) that sends a Pose back for every Drive sample.
#![allow(dead_code)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use phil_rio::monotonic_us;
use phil_wire::{
    ClockReport, DriveReading, Header, Kind, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, Pose2d,
    PoseEstimate, PushError, ServiceHealth, Stamp, TeamFilter, TeamKey, TimeSyncReply,
    decode_keyed, encode_one, encode_one_keyed,
};

pub const TEAM: u16 = 1234;

/// What the responder saw, for assertions.
#[derive(Default)]
pub struct Seen {
    pub sync_requests: AtomicU64,
    pub samples_datagrams: AtomicU64,
    /// Samples datagrams whose first message was not a ClockReport.
    pub clock_not_first: AtomicU64,
    pub drive_samples: AtomicU64,
    pub imu_samples: AtomicU64,
    pub set_poses: AtomicU64,
    pub vision_fixes: AtomicU64,
    pub non_finite_samples: AtomicU64,
    /// Samples stamped on a clock other than Robot.
    pub wrong_clock_samples: AtomicU64,
    pub poses_sent: AtomicU64,
    /// Seq numbers skipped on purpose (what the client should count as lost).
    pub seqs_skipped: AtomicU64,
    pub last_clock_synced: AtomicBool,
    pub last_clock_offset_us: AtomicI64,
    pub rejected: AtomicU64,
}

pub struct Options {
    /// The simulated co-processor clock is `monotonic_us() + offset`.
    pub coproc_offset_us: i64,
    /// Send a Pose for each Drive sample.
    pub echo_poses: bool,
    /// Skip one pose seq number after every this many poses (0 = never).
    pub skip_seq_every: u64,
    pub server_session: u32,
    /// The team key, as a keyed gateway has it: only datagrams whose MAC verifies are taken,
    /// and replies carry a MAC.
    pub key: Option<TeamKey>,
}

/// One message in a datagram, keyed when `key` is set.
fn encode<'a>(
    buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
    key: Option<&'a TeamKey>,
    session_id: u32,
    seq: u32,
    msg: &Message,
) -> Result<&'a [u8], PushError> {
    let header = Header {
        version: PROTOCOL_VERSION,
        kind: msg.kind(),
        team: TEAM,
        session_id,
        seq,
    };
    encode_one_keyed(buf, key, header, msg)
}

impl Default for Options {
    fn default() -> Self {
        Options {
            coproc_offset_us: 0,
            echo_poses: true,
            skip_seq_every: 0,
            server_session: 0xC0FFEE,
            key: None,
        }
    }
}

pub struct Responder {
    /// The gateway address to give the client.
    pub addr: SocketAddr,
    pub seen: Arc<Seen>,
    /// Change these while running to simulate a co-processor restart.
    pub offset_us: Arc<AtomicI64>,
    pub server_session: Arc<AtomicU32>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// The simulated co-processor clock.
pub fn coproc_now(offset: i64) -> u64 {
    (monotonic_us() as i64 + offset) as u64
}

impl Responder {
    pub fn start(opts: Options) -> Responder {
        let gw = UdpSocket::bind("127.0.0.1:0").unwrap();
        gw.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
        let publish = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = gw.local_addr().unwrap();
        let seen = Arc::new(Seen::default());
        let stop = Arc::new(AtomicBool::new(false));
        let offset_us = Arc::new(AtomicI64::new(opts.coproc_offset_us));
        let server_session = Arc::new(AtomicU32::new(opts.server_session));
        let thread = {
            let (seen, stop, offset, session) = (
                seen.clone(),
                stop.clone(),
                offset_us.clone(),
                server_session.clone(),
            );
            std::thread::spawn(move || {
                serve(gw, publish, &opts, &seen, &stop, &offset, &session);
            })
        };
        Responder {
            addr,
            seen,
            offset_us,
            server_session,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Responder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

// Long on purpose: the stand-in co-processor's one receive loop, a `match` over every message
// the client can send, kept whole so the protocol it answers reads top to bottom.
fn serve(
    gw: UdpSocket,
    publish: UdpSocket,
    opts: &Options,
    seen: &Seen,
    stop: &AtomicBool,
    offset: &AtomicI64,
    session: &AtomicU32,
) {
    let mut rx = [0u8; 2048];
    let mut tx = [0u8; MAX_DATAGRAM_BYTES];
    let mut tx_seq = 0u32;
    let mut pose_seq = 0u32;
    let pub_session = 0xBEEF;
    while !stop.load(Ordering::Acquire) {
        let Ok((n, from)) = gw.recv_from(&mut rx) else {
            continue;
        };
        let t2 = coproc_now(offset.load(Ordering::Relaxed));
        let Ok(dg) = decode_keyed(&rx[..n], TeamFilter::Only(TEAM), opts.key.as_ref()) else {
            seen.rejected.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        match dg.header.kind {
            Kind::TimeSyncRequest => {
                seen.sync_requests.fetch_add(1, Ordering::Relaxed);
                for m in dg.messages() {
                    if let Message::TimeSyncRequest(r) = m {
                        let reply = Message::TimeSyncReply(TimeSyncReply {
                            exchange: r.exchange,
                            t1_robot_us: r.t1_robot_us,
                            t2_coproc_us: t2,
                            t3_coproc_us: coproc_now(offset.load(Ordering::Relaxed)),
                            server_session: session.load(Ordering::Relaxed),
                        });
                        tx_seq += 1;
                        if let Ok(b) = encode(&mut tx, opts.key.as_ref(), 77, tx_seq, &reply) {
                            let _ = gw.send_to(b, from);
                        }
                    }
                }
            }
            Kind::Samples => {
                seen.samples_datagrams.fetch_add(1, Ordering::Relaxed);
                let mut clock: Option<ClockReport> = None;
                for (i, m) in dg.messages().enumerate() {
                    let stamp = match m {
                        Message::Clock(c) => {
                            if i != 0 {
                                seen.clock_not_first.fetch_add(1, Ordering::Relaxed);
                            }
                            clock = Some(c);
                            seen.last_clock_synced.store(c.synced, Ordering::Relaxed);
                            seen.last_clock_offset_us
                                .store(c.offset_us, Ordering::Relaxed);
                            continue;
                        }
                        Message::Imu(s) => {
                            seen.imu_samples.fetch_add(1, Ordering::Relaxed);
                            if !s.is_finite() {
                                seen.non_finite_samples.fetch_add(1, Ordering::Relaxed);
                            }
                            s.stamp
                        }
                        Message::SetPose(s) => {
                            seen.set_poses.fetch_add(1, Ordering::Relaxed);
                            s.stamp
                        }
                        Message::Vision(s) => {
                            seen.vision_fixes.fetch_add(1, Ordering::Relaxed);
                            s.stamp
                        }
                        Message::Drive(s) => {
                            seen.drive_samples.fetch_add(1, Ordering::Relaxed);
                            if !s.is_finite() {
                                seen.non_finite_samples.fetch_add(1, Ordering::Relaxed);
                            }
                            if opts.echo_poses {
                                let id = match s.reading {
                                    DriveReading::ChassisSpeeds { vx_mps, .. } => vx_mps,
                                    _ => -1.0,
                                };
                                // The pose describes the sample's instant, on the coproc clock
                                // as the real gateway computes it: robot time + the offset the
                                // client reported.
                                let off = clock.map_or(0, |c| c.offset_us);
                                let t = (s.stamp.t_us as i64 + off) as u64;
                                pose_seq += 1;
                                if opts.skip_seq_every > 0
                                    && u64::from(pose_seq) % opts.skip_seq_every == 0
                                {
                                    pose_seq += 1;
                                    seen.seqs_skipped.fetch_add(1, Ordering::Relaxed);
                                }
                                let pose = Message::Pose(PoseEstimate {
                                    stamp: Stamp::coproc(t),
                                    pose: Pose2d::new(id, 2.0, 0.5),
                                    covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001],
                                    vx_mps: id,
                                    vy_mps: 0.0,
                                    omega_rad_s: 0.0,
                                    published_coproc_us: coproc_now(offset.load(Ordering::Relaxed)),
                                    seq: pose_seq,
                                    fusion_epoch: 1,
                                    flags: 0,
                                });
                                tx_seq += 1;
                                if let Ok(b) =
                                    encode(&mut tx, opts.key.as_ref(), pub_session, tx_seq, &pose)
                                {
                                    let _ = publish.send_to(b, from);
                                    seen.poses_sent.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                            s.stamp
                        }
                        _ => continue,
                    };
                    if stamp.clock != phil_wire::Clock::Robot {
                        seen.wrong_clock_samples.fetch_add(1, Ordering::Relaxed);
                    }
                }
                if clock.is_none() {
                    seen.clock_not_first.fetch_add(1, Ordering::Relaxed);
                }
            }
            _ => {}
        }
    }
}

/// Sends a Health message from yet another socket (the publish process's role).
pub fn send_health(to: SocketAddr, team: u16) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let h = Message::Health(ServiceHealth {
        stamp: Stamp::coproc(1),
        uptime_ms: 4242,
        ..ServiceHealth::default()
    });
    let b = encode_one(&mut buf, team, 99, 1, &h).unwrap();
    s.send_to(b, to).unwrap();
}

/// Where to send datagrams so the client receives them.
pub fn client_target(client: &phil_rio::Client) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], client.local_addr().port()))
}

/// A loopback port nobody listens on.
pub fn dead_port() -> SocketAddr {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap()
}

/// Polls `f` until it is true or `timeout` passes.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    f()
}

pub fn config(coproc: SocketAddr) -> phil_rio::Config {
    phil_rio::Config::for_team(u32::from(TEAM))
        .unwrap()
        .with_coproc(coproc)
        .with_bind("127.0.0.1:0".parse().unwrap())
}

pub fn drive(id: f64) -> DriveReading {
    DriveReading::ChassisSpeeds {
        vx_mps: id,
        vy_mps: 0.0,
        omega_rad_s: 0.0,
    }
}
