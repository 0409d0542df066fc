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
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use phil_wire::{
    ClientEndpoint, FusionCounters, Header, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION,
    PoseEstimate, RecordStatus, ServiceHealth, TeamKey, encode_one_keyed,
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

/// The publish process between rounds: its ports, the sender, and where the robot is.
struct Publish {
    poses: Subscriber<Ipc, PoseEstimate, ()>,
    last_pose: Publisher<Ipc, PoseEstimate, ()>,
    last_pose_errors: u64,
    endpoints: Subscriber<Ipc, ClientEndpoint, ()>,
    health: Subscriber<Ipc, ServiceHealth, ()>,
    fusion_counters: Subscriber<Ipc, FusionCounters, ()>,
    fusion_latest: FusionCounters,
    record_status: Subscriber<Ipc, RecordStatus, ()>,
    record_latest: RecordStatus,
    sender: Sender,
    client: Option<ClientEndpoint>,
    nt: Option<NtHandle>,
}

/// Runs the publish process until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "publish")?;
    let poses = ipc::subscriber(&node, inst, &ipc::POSE)?;
    let last_pose = ipc::publisher(&node, inst, &ipc::LAST_POSE)?;
    let endpoints = ipc::subscriber(&node, inst, &ipc::CLIENT_ENDPOINT)?;
    let health = ipc::subscriber(&node, inst, &ipc::HEALTH)?;
    let fusion_counters = ipc::subscriber(&node, inst, &ipc::FUSION_COUNTERS)?;
    let record_status = ipc::subscriber(&node, inst, &ipc::RECORD_STATUS)?;
    let wakeups = ipc::Wakeups::listen(&node, inst, &ipc::PUBLISH_WAKE)?;

    let sender = Sender {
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
    let nt = start_nt(config, log)?;
    let mut publish = Publish {
        poses,
        last_pose,
        last_pose_errors: 0,
        endpoints,
        health,
        fusion_counters,
        fusion_latest: FusionCounters::default(),
        record_status,
        record_latest: RecordStatus::default(),
        sender,
        client: None,
        nt,
    };
    log.say(format_args!("ready"));
    wakeups.serve(signals, HOUSEKEEPING, || publish.round())?;
    publish.report_stop(log);
    Ok(())
}

/// The NT client, when the config names a server (or a team, for the roboRIO's address).
fn start_nt(config: &Config, log: &Log) -> Result<Option<NtHandle>> {
    Ok(match config.nt.server_address(config.team) {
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
    })
}

impl Publish {
    /// Everything that arrived since the last round, out to the robot and NT.
    fn round(&mut self) -> Result<()> {
        // The address first, so poses already go to a robot that just moved.
        while let Some(e) = self
            .endpoints
            .receive()
            .context("receiving client endpoint")?
        {
            self.client = Some(*e);
        }
        while let Some(c) = self
            .fusion_counters
            .receive()
            .context("receiving fusion counters")?
        {
            self.fusion_latest = *c;
        }
        while let Some(r) = self
            .record_status
            .receive()
            .context("receiving record status")?
        {
            self.record_latest = *r;
        }
        while let Some(h) = self.health.receive().context("receiving health")? {
            // The gateway's view, with fusion's newest totals: one health report for the robot.
            let h = ServiceHealth {
                fusion: self.fusion_latest,
                record: self.record_latest,
                ..*h
            };
            self.sender.send(self.client.as_ref(), &Message::Health(h));
            if let Some(nt) = &self.nt {
                nt.offer(Update::Health(h));
            }
        }
        let mut newest = None;
        while let Some(p) = self.poses.receive().context("receiving pose")? {
            self.sender.send(self.client.as_ref(), &Message::Pose(*p));
            if let Some(nt) = &self.nt {
                nt.offer(Update::Pose(*p));
            }
            newest = Some(*p);
        }
        if let Some(p) = newest {
            self.last_pose_errors += self.last_pose.send_copy(p).is_err() as u64;
        }
        // Hands the last pose to a fusion process that restarted since the last round.
        self.last_pose_errors += self.last_pose.update_connections().is_err() as u64;
        Ok(())
    }

    fn report_stop(&self, log: &Log) {
        let sender = &self.sender;
        log.say(format_args!(
            "stopping: {} datagrams sent, {} dropped without a client, {} send errors, {} \
             last-pose errors",
            sender.sent, sender.dropped_no_client, sender.errors, self.last_pose_errors
        ));
        if let Some(nt) = &self.nt {
            log.say(format_args!(
                "nt: {} connections to {}, {} updates dropped, {} bad frames from the server",
                nt.connects(),
                nt.server,
                nt.dropped(),
                nt.rejected_frames()
            ));
        }
    }
}
