//! The gateway process: the robot's UDP datagrams in, typed samples on iceoryx2 out.
//!
//! It also answers time-sync requests on the spot (the reply's timing is the whole point, so it
//! never waits for another process) and publishes where the robot is and how the service is doing.

pub mod ingest;

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use phil_wire::{
    ClientEndpoint, DriveSample, Header, ImuSample, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION,
    RecordControl, ServiceHealth, SetPose, Stamp, TeamKey, TimeSyncReply, TimeSyncRequest,
    VisionFix, encode_one_keyed, health_flags,
};
use socket2::{Domain, Protocol, Socket, Type};

use crate::runtime::clock::monotonic_us;
use crate::runtime::config::Config;
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;
use crate::runtime::wake_latency::{self, WakeLatencyCap};
use ingest::{Ingest, Sink};

/// Longest the socket wait may block, so a signal that lands between the shutdown check and the
/// `recv` still stops the process promptly. (A signal during `recv` interrupts it at once.)
const MAX_RECV_WAIT: Duration = Duration::from_millis(250);

/// Binds the robot-facing socket with a big receive buffer, so bursts queue instead of dropping.
///
/// Deliberately without SO_REUSEADDR: UDP has no TIME_WAIT, so a restarted gateway rebinds at once
/// anyway, and on Linux the option would let a second service bind the same port and silently
/// take part of the robot's traffic.
pub fn bind_socket(addr: SocketAddr, recv_buffer_bytes: usize) -> Result<UdpSocket> {
    let socket = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))
        .context("cannot create UDP socket")?;
    // The kernel may cap the buffer (net.core.rmem_max); a smaller one still works.
    let _ = socket.set_recv_buffer_size(recv_buffer_bytes);
    socket
        .bind(&addr.into())
        .with_context(|| format!("cannot bind UDP {addr}"))?;
    Ok(socket.into())
}

/// Publishes what [`Ingest`] accepts and answers time sync.
struct Outputs<'a> {
    socket: &'a UdpSocket,
    key: Option<TeamKey>,
    server_session: u32,
    reply_seq: u32,
    imu: Publisher<Ipc, ImuSample, ()>,
    drive: Publisher<Ipc, DriveSample, ()>,
    set_pose: Publisher<Ipc, SetPose, ()>,
    vision: Publisher<Ipc, VisionFix, ()>,
    record_control: Publisher<Ipc, RecordControl, ()>,
    /// iceoryx2 or socket failures; reported at the health period, never fatal.
    errors: u64,
}

impl Outputs<'_> {
    /// Hands each topic's history to a fusion process that (re)started since the last round.
    /// iceoryx2 delivers history when the publisher updates its connections, which `send` does
    /// too; but a SetPose (or a camera fix) may be the last one for minutes, and one sent while
    /// fusion was starting or restarting must still reach it. A cheap change-counter check
    /// unless a subscriber came or went.
    fn update_connections(&mut self) {
        let failed = [
            self.imu.update_connections().is_err(),
            self.drive.update_connections().is_err(),
            self.set_pose.update_connections().is_err(),
            self.vision.update_connections().is_err(),
        ];
        self.errors += failed.iter().filter(|f| **f).count() as u64;
    }
}

impl Sink for Outputs<'_> {
    fn time_sync(&mut self, to: SocketAddr, team: u16, req: TimeSyncRequest, t2_coproc_us: u64) {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let mut reply = TimeSyncReply {
            exchange: req.exchange,
            t1_robot_us: req.t1_robot_us,
            t2_coproc_us,
            t3_coproc_us: 0,
            server_session: self.server_session,
        };
        reply.t3_coproc_us = monotonic_us();
        let msg = Message::TimeSyncReply(reply);
        let seq = self.reply_seq;
        self.reply_seq = self.reply_seq.wrapping_add(1);
        let header = Header {
            version: PROTOCOL_VERSION,
            kind: msg.kind(),
            team,
            session_id: self.server_session,
            seq,
        };
        match encode_one_keyed(&mut buf, self.key.as_ref(), header, &msg) {
            Ok(bytes) => {
                if self.socket.send_to(bytes, to).is_err() {
                    self.errors += 1;
                }
            }
            Err(_) => self.errors += 1,
        }
    }
    fn imu(&mut self, s: ImuSample) {
        self.errors += self.imu.send_copy(s).is_err() as u64;
    }
    fn drive(&mut self, s: DriveSample) {
        self.errors += self.drive.send_copy(s).is_err() as u64;
    }
    fn set_pose(&mut self, s: SetPose) {
        self.errors += self.set_pose.send_copy(s).is_err() as u64;
    }
    fn vision(&mut self, s: VisionFix) {
        self.errors += self.vision.send_copy(s).is_err() as u64;
    }
    fn record_control(&mut self, c: RecordControl) {
        self.errors += self.record_control.send_copy(c).is_err() as u64;
    }
}

/// The gateway between datagrams: [`Ingest`] and its outputs, the health period, and the CPU
/// wake-latency hold.
struct Gateway<'a> {
    socket: &'a UdpSocket,
    log: &'a Log,
    ingest: Ingest,
    out: Outputs<'a>,
    endpoint_pub: Publisher<Ipc, ClientEndpoint, ()>,
    health_pub: Publisher<Ipc, ServiceHealth, ()>,
    restarts_sub: Subscriber<Ipc, u64, ()>,
    wake_fusion: Notifier<Ipc>,
    wake_publish: Notifier<Ipc>,
    started_us: u64,
    period_us: u64,
    next_tick_us: u64,
    timeout_step_us: u64,
    timeout_set: Option<Duration>,
    restarts: u64,
    reported_errors: u64,
    wake_cap: WakeLatencyCap,
    /// Whether to try holding it: a failure is logged once and not retried.
    want_wake_cap: bool,
    samples_this_period: bool,
}

/// Runs the gateway until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let started_us = crate::runtime::launch::service_started_us();
    let socket = bind_socket(config.gateway.bind, config.gateway.recv_buffer_bytes)?;
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "gateway")?;
    let endpoint_pub = ipc::publisher(&node, inst, &ipc::CLIENT_ENDPOINT)?;
    let health_pub = ipc::publisher(&node, inst, &ipc::HEALTH)?;
    let restarts_sub = ipc::subscriber(&node, inst, &ipc::RESTARTS)?;
    let wake_fusion = ipc::notifier(&node, inst, &ipc::FUSION_WAKE)?;
    let wake_publish = ipc::notifier(&node, inst, &ipc::PUBLISH_WAKE)?;
    let server_session = loop {
        let s: u32 = rand::random();
        if s != 0 {
            break s;
        }
    };
    let out = Outputs {
        socket: &socket,
        key: config.team_key(),
        server_session,
        reply_seq: 0,
        imu: ipc::publisher(&node, inst, &ipc::IMU)?,
        drive: ipc::publisher(&node, inst, &ipc::DRIVE)?,
        set_pose: ipc::publisher(&node, inst, &ipc::SET_POSE)?,
        record_control: ipc::publisher(&node, inst, &ipc::RECORD_CONTROL)?,
        vision: ipc::publisher(&node, inst, &ipc::VISION)?,
        errors: 0,
    };
    let period_us = config.gateway.health_period_ms.saturating_mul(1000);
    let mut gateway = Gateway {
        socket: &socket,
        log,
        ingest: Ingest::with_key(config.team, config.team_key()),
        out,
        endpoint_pub,
        health_pub,
        restarts_sub,
        wake_fusion,
        wake_publish,
        started_us,
        period_us,
        next_tick_us: monotonic_us(),
        timeout_step_us: (period_us / 8).max(1000),
        timeout_set: None,
        restarts: 0,
        reported_errors: 0,
        wake_cap: WakeLatencyCap::new(),
        want_wake_cap: config.gateway.keep_cpus_awake,
        samples_this_period: false,
    };
    log.say(format_args!(
        "listening on udp {} (team filter {}, server session {server_session:08x})",
        socket.local_addr().unwrap_or(config.gateway.bind),
        match config.team {
            0 => "any".to_string(),
            t => t.to_string(),
        }
    ));

    // Longer than any valid datagram, so oversized ones are seen as such rather than truncated.
    let mut buf = [0u8; 2 * MAX_DATAGRAM_BYTES];
    while !signals.terminate_requested() {
        let now_us = monotonic_us();
        if now_us >= gateway.next_tick_us {
            gateway.tick(now_us);
        }
        gateway.wait_until_tick();
        // Hands the last endpoint to a publish process that (re)started since the last round:
        // a cheap check of a change counter unless a subscriber came or went.
        gateway.out.errors += gateway.endpoint_pub.update_connections().is_err() as u64;
        gateway.out.update_connections();
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => gateway.on_datagram(&buf[..n], from, monotonic_us()),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(_) => {
                // Unexpected socket error: do not spin on it.
                gateway.out.errors += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    let c = gateway.ingest.counters();
    log.say(format_args!(
        "stopping: {} datagrams, {} samples, {} rejected datagrams",
        c.datagrams_in,
        c.samples_in,
        c.rejects.total()
    ));
    Ok(())
}

impl Gateway<'_> {
    /// One received datagram: into [`Ingest`], which publishes its samples and answers time
    /// sync; then wakes fusion, and tells publish when the robot moved.
    fn on_datagram(&mut self, datagram: &[u8], from: SocketAddr, t_recv_us: u64) {
        let handled = self.ingest.handle(datagram, from, t_recv_us, &mut self.out);
        if handled.samples > 0 {
            self.out.errors += self.wake_fusion.notify().is_err() as u64;
            self.samples_this_period = true;
            if self.want_wake_cap && !self.wake_cap.is_held() {
                self.hold_cpus_awake();
            }
        }
        if handled.endpoint_changed
            && let Some(e) = self.ingest.client()
        {
            self.log.say(format_args!(
                "client team {} session {:08x} at {}",
                e.team,
                e.session_id,
                e.socket_addr()
            ));
            self.out.errors += self.endpoint_pub.send_copy(e).is_err() as u64;
            self.out.errors += self.wake_publish.notify().is_err() as u64;
        }
    }

    /// The robot streams: keep the CPUs out of deep idle (tried once; a failure is logged).
    fn hold_cpus_awake(&mut self) {
        match self.wake_cap.hold() {
            Ok(()) => self.log.say(format_args!(
                "robot streaming: CPUs held out of deep idle ({})",
                wake_latency::DEVICE
            )),
            Err(e) => {
                self.want_wake_cap = false;
                self.log.say(format_args!(
                    "cannot keep CPUs out of deep idle: {}: {e} (needs root; wake-ups may be \
                     slower)",
                    wake_latency::DEVICE
                ));
            }
        }
    }

    /// Once per health period: health and the robot's endpoint out, publish woken, the CPU hold
    /// released when the robot went quiet, new send errors logged.
    fn tick(&mut self, now_us: u64) {
        while let Ok(Some(s)) = self.restarts_sub.receive() {
            self.restarts = *s;
        }
        // A whole period without samples: the robot stopped, let the CPUs sleep.
        if !self.samples_this_period && self.wake_cap.is_held() {
            self.wake_cap.release();
            self.log
                .say(format_args!("robot quiet: CPUs may idle deeply again"));
        }
        self.samples_this_period = false;
        let mut flags = 0;
        if self.ingest.client_synced() {
            flags |= health_flags::CLIENT_CLOCK_SYNCED;
        }
        if self.wake_cap.is_held() {
            flags |= health_flags::CPUS_HELD_AWAKE;
        }
        let c = self.ingest.counters();
        let health = ServiceHealth {
            stamp: Stamp::coproc(now_us),
            uptime_ms: now_us.saturating_sub(self.started_us) / 1000,
            datagrams_in: c.datagrams_in,
            samples_in: c.samples_in,
            rejected: c.rejects.by_reason,
            samples_rejected: c.samples_rejected,
            samples_unsynced: c.samples_unsynced,
            process_restarts: self.restarts.min(u32::MAX as u64) as u32,
            flags,
            // Fusion's counters and the recorder's status: publish fills them in.
            fusion: Default::default(),
            record: Default::default(),
        };
        let out = &mut self.out;
        out.errors += self.health_pub.send_copy(health).is_err() as u64;
        if let Some(e) = self.ingest.client() {
            out.errors += self.endpoint_pub.send_copy(e).is_err() as u64;
        }
        out.errors += self.wake_publish.notify().is_err() as u64;
        if out.errors != self.reported_errors {
            self.log.say(format_args!(
                "{} send errors so far (iceoryx2 or UDP)",
                out.errors
            ));
            self.reported_errors = out.errors;
        }
        // Skip missed ticks instead of bursting after a stall.
        self.next_tick_us = self.next_tick_us.saturating_add(self.period_us).max(now_us);
    }

    /// Sets the socket's receive timeout so `recv` blocks until the next tick at the latest.
    /// The wait is rounded down to steps of an eighth of the period (exact in the last step),
    /// so the socket option changes a few times per period instead of once per datagram (a
    /// syscall each). Rounding down only makes the loop come round early, never a tick late.
    fn wait_until_tick(&mut self) {
        let left_us = self.next_tick_us.saturating_sub(monotonic_us());
        let stepped_us = left_us - left_us % self.timeout_step_us;
        let wait_us = if stepped_us > 0 { stepped_us } else { left_us }.max(1000);
        let wait = Duration::from_micros(wait_us).min(MAX_RECV_WAIT);
        if self.timeout_set != Some(wait) {
            match self.socket.set_read_timeout(Some(wait)) {
                Ok(()) => self.timeout_set = Some(wait),
                Err(_) => self.out.errors += 1,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_taken_port_is_an_error_not_a_shared_socket() {
        let first = bind_socket("127.0.0.1:0".parse().unwrap(), 1 << 16).unwrap();
        let addr = first.local_addr().unwrap();
        let e = bind_socket(addr, 1 << 16).unwrap_err();
        assert!(format!("{e:#}").contains(&addr.to_string()), "{e:#}");
        drop(first);
        // Free again: rebinding works at once (what a restarted gateway does).
        bind_socket(addr, 1 << 16).unwrap();
    }
}
