//! The publish process: fused poses and service health out to the robot over UDP, and onto
//! NetworkTables ([`nt4`], this process's own NT client).
//!
//! A process of its own so that sending (and a slow or unreachable robot) can never delay fusion
//! or the gateway's time-sync replies. The NT client is a thread behind a bounded queue: the UDP
//! send comes first, then one non-blocking hand-off to NT.

mod nt4;

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use phil_wire::{
    ClientEndpoint, Header, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, ServiceHealth, TeamKey,
    encode_one_keyed,
};

use crate::runtime::config::Config;
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;
use nt4::{NtHandle, Update};

/// Wake at least this often, to pick up inputs published before our listener existed, and to
/// hand the last pose to a restarted fusion process soon (fusion wakes us while it runs).
const HOUSEKEEPING: Duration = Duration::from_millis(50);

/// Sends datagrams to the robot with this process's own session and sequence.
struct Sender {
    v4: Option<UdpSocket>,
    v6: Option<UdpSocket>,
    session_id: u32,
    seq: u32,
    /// The team key: every datagram to the robot is sealed with it.
    key: Option<TeamKey>,
    sent: u64,
    dropped_no_client: u64,
    errors: u64,
}

impl Sender {
    /// An ephemeral socket per address family, opened on first use.
    fn socket(&mut self, to: &SocketAddr) -> Option<&UdpSocket> {
        let (slot, any) = if to.is_ipv4() {
            (&mut self.v4, "0.0.0.0:0")
        } else {
            (&mut self.v6, "[::]:0")
        };
        if slot.is_none() {
            *slot = UdpSocket::bind(any).ok();
        }
        slot.as_ref()
    }

    fn send(&mut self, client: Option<&ClientEndpoint>, msg: &Message) {
        let Some(client) = client else {
            self.dropped_no_client += 1;
            return;
        };
        let to = client.socket_addr();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let seq = self.seq;
        let (team, session_id) = (client.team, self.session_id);
        let header = Header {
            version: PROTOCOL_VERSION,
            kind: msg.kind(),
            team,
            session_id,
            seq,
        };
        let key = self.key.clone();
        let Ok(bytes) = encode_one_keyed(&mut buf, key.as_ref(), header, msg) else {
            self.errors += 1;
            return;
        };
        let ok = match self.socket(&to) {
            Some(s) => s.send_to(bytes, to).is_ok(),
            None => false,
        };
        if ok {
            self.seq = self.seq.wrapping_add(1);
            self.sent += 1;
        } else {
            self.errors += 1;
        }
    }
}

/// Runs the publish process until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "publish")?;
    let poses = ipc::subscriber(&node, inst, &ipc::POSE)?;
    let last_pose = ipc::publisher(&node, inst, &ipc::LAST_POSE)?;
    let mut last_pose_errors: u64 = 0;
    let endpoints = ipc::subscriber(&node, inst, &ipc::CLIENT_ENDPOINT)?;
    let health = ipc::subscriber(&node, inst, &ipc::HEALTH)?;
    let fusion_counters = ipc::subscriber(&node, inst, &ipc::FUSION_COUNTERS)?;
    let mut fusion_latest = phil_wire::FusionCounters::default();
    let wake = ipc::listener(&node, inst, ipc::PUBLISH_WAKE)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .context("cannot create iceoryx2 WaitSet")?;
    let wake_guard = waitset
        .attach_notification(&wake)
        .context("cannot attach listener to WaitSet")?;
    let signal_guard = waitset
        .attach_notification(signals.wake_fd())
        .context("cannot attach signal pipe to WaitSet")?;
    let wakeups = ipc::Wakeups {
        waitset: &waitset,
        wake: &wake,
        wake_guard: &wake_guard,
        signal_guard: &signal_guard,
    };

    let mut sender = Sender {
        v4: None,
        v6: None,
        session_id: loop {
            let s: u32 = rand::random();
            if s != 0 {
                break s;
            }
        },
        seq: 0,
        key: config.team_key(),
        sent: 0,
        dropped_no_client: 0,
        errors: 0,
    };
    let mut client: Option<ClientEndpoint> = None;
    let nt = match config.nt.server_address(config.team) {
        Some(server) => {
            log.say(format_args!(
                "nt: publishing under {} to {server}",
                config.nt.table
            ));
            Some(NtHandle::start(&config.nt, server, log)?)
        }
        None => {
            if config.nt.enabled {
                log.say(format_args!(
                    "nt: off (no nt.server and team = 0, so no roboRIO address)"
                ));
            }
            None
        }
    };
    log.say(format_args!("ready"));

    while !signals.terminate_requested() {
        wakeups.wait(signals, HOUSEKEEPING)?;

        // The address first, so poses already go to a robot that just moved.
        while let Some(e) = endpoints.receive().context("receiving client endpoint")? {
            client = Some(*e);
        }
        while let Some(c) = fusion_counters
            .receive()
            .context("receiving fusion counters")?
        {
            fusion_latest = *c;
        }
        while let Some(h) = health.receive().context("receiving health")? {
            // The gateway's view, with fusion's newest totals: one health report for the robot.
            let h = ServiceHealth {
                fusion: fusion_latest,
                ..*h
            };
            sender.send(client.as_ref(), &Message::Health(h));
            if let Some(nt) = &nt {
                nt.offer(Update::Health(h));
            }
        }
        let mut newest = None;
        while let Some(p) = poses.receive().context("receiving pose")? {
            sender.send(client.as_ref(), &Message::Pose(*p));
            if let Some(nt) = &nt {
                nt.offer(Update::Pose(*p));
            }
            newest = Some(*p);
        }
        if let Some(p) = newest {
            last_pose_errors += last_pose.send_copy(p).is_err() as u64;
        }
        // Hands the last pose to a fusion process that restarted since the last round.
        last_pose_errors += last_pose.update_connections().is_err() as u64;
    }
    log.say(format_args!(
        "stopping: {} datagrams sent, {} dropped without a client, {} send errors, {} last-pose \
         errors",
        sender.sent, sender.dropped_no_client, sender.errors, last_pose_errors
    ));
    if let Some(nt) = &nt {
        log.say(format_args!(
            "nt: {} connections to {}, {} updates dropped, {} bad frames from the server",
            nt.connects(),
            nt.server,
            nt.dropped(),
            nt.rejected_frames()
        ));
    }
    Ok(())
}
