//! What the gateway does with one received datagram, without sockets or IPC.
//!
//! Kept apart from the process so every decision (reject, drop unsynced, convert clocks, track the
//! client) is unit tested with plain bytes.

use std::net::SocketAddr;

use phil_wire::{
    ClientEndpoint, Clock, ClockReport, Datagram, DriveSample, ImuSample, Kind, Message,
    RecordControl, Reject, RejectCounters, SetPose, Stamp, TeamFilter, TeamKey, TimeSyncRequest,
    VisionFix, decode_keyed,
};

/// Where [`Ingest`] sends what it accepted.
pub trait Sink {
    /// Answer this request now (the reply's t3 is taken by the sink, just before sending).
    fn time_sync(&mut self, to: SocketAddr, team: u16, request: TimeSyncRequest, t2_coproc_us: u64);
    fn imu(&mut self, sample: ImuSample);
    fn drive(&mut self, sample: DriveSample);
    fn set_pose(&mut self, set_pose: SetPose);
    fn vision(&mut self, fix: VisionFix);
    /// The robot asks to start or stop recording (its stamp on the co-processor clock).
    fn record_control(&mut self, control: RecordControl);
}

/// Counters for [`phil_wire::ServiceHealth`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub datagrams_in: u64,
    /// Samples (IMU, drive, SetPose, vision) in accepted datagrams, whatever became of them.
    pub samples_in: u64,
    /// Datagrams rejected, by reason. A valid datagram of a kind the gateway never receives
    /// (pose, health, time-sync reply) counts as [`Reject::UnknownKind`].
    pub rejects: RejectCounters,
    /// Samples dropped for non-finite values or a clock offset that overflows.
    pub samples_rejected: u32,
    /// Samples dropped because the client's clock was not synced yet.
    pub samples_unsynced: u32,
}

/// What one datagram changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Handled {
    /// Samples handed to the sink.
    pub samples: usize,
    /// The client's address, session or team is new: tell the publish process now.
    pub endpoint_changed: bool,
}

/// How long the robot's session must have sent no samples before another session may take over.
pub const TAKEOVER_SILENCE_US: u64 = 500_000;
/// Samples datagrams a new session must send, over at least [`TAKEOVER_BURST_US`], to take over.
pub const TAKEOVER_DATAGRAMS: u32 = 10;
pub const TAKEOVER_BURST_US: u64 = 100_000;

/// A session that is sending samples but is not (yet) the robot.
#[derive(Clone, Copy, Debug)]
struct Contender {
    session_id: u32,
    datagrams: u32,
    first_us: u64,
    /// Its newest clock report, so it is synced the moment it takes over.
    clock: Option<ClockReport>,
}

/// The gateway's receive-side state.
///
/// **Who is the robot.** The robot is one client session (its random session id) at one address.
/// - The first session to send samples becomes the robot (a session known only from time sync,
///   such as `phil-latency` probing a gateway nobody streams to, gives way to it at once).
/// - Samples datagrams of the robot's session move its address (a new port after a network
///   change); time-sync requests never move it, from anyone.
/// - Another session's samples are dropped and counted ([`Reject::NotTheRobot`]), its clock
///   reports ignored, its time-sync requests answered. It takes over only once the robot's
///   session has sent no samples for [`TAKEOVER_SILENCE_US`] and it has sent
///   [`TAKEOVER_DATAGRAMS`] samples datagrams over at least [`TAKEOVER_BURST_US`]: a restarted
///   robot program (the old session went quiet) is the robot again within ~0.1 s of streaming;
///   a same-team program on the network can neither steal the endpoint nor get its samples fused
///   while the robot streams.
#[derive(Clone, Debug)]
pub struct Ingest {
    filter: TeamFilter,
    key: Option<TeamKey>,
    counters: Counters,
    client: Option<ClientEndpoint>,
    /// When the robot's session last sent samples (`None`: never; known from time sync only).
    robot_samples_us: Option<u64>,
    contender: Option<Contender>,
    /// The newest clock report of the robot's session.
    clock: Option<(u32, ClockReport)>,
}

impl Ingest {
    /// `team` 0 accepts any team. (Without a key: the tests' shorthand.)
    #[cfg(test)]
    pub fn new(team: u16) -> Self {
        Self::with_key(team, None)
    }

    /// With a team key, only datagrams whose MAC verifies are taken; the rest are counted
    /// ([`Reject::Unauthenticated`]).
    pub fn with_key(team: u16, key: Option<TeamKey>) -> Self {
        Self {
            key,
            filter: if team == 0 {
                TeamFilter::Any
            } else {
                TeamFilter::Only(team)
            },
            counters: Counters::default(),
            client: None,
            robot_samples_us: None,
            contender: None,
            clock: None,
        }
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The robot, as last heard from.
    pub fn client(&self) -> Option<ClientEndpoint> {
        self.client
    }

    /// The client's newest clock report says it is synced.
    pub fn client_synced(&self) -> bool {
        self.clock.is_some_and(|(_, c)| c.synced)
    }

    /// Handles one datagram received from `from` at `t_recv_us` (co-processor clock).
    pub fn handle(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        t_recv_us: u64,
        sink: &mut impl Sink,
    ) -> Handled {
        self.counters.datagrams_in += 1;
        let datagram = match decode_keyed(bytes, self.filter, self.key.as_ref()) {
            Ok(d) => d,
            Err(reason) => {
                self.counters.rejects.record(reason);
                return Handled::default();
            }
        };
        let header = datagram.header;
        if !matches!(header.kind, Kind::Samples | Kind::TimeSyncRequest) {
            self.counters.rejects.record(Reject::UnknownKind);
            return Handled::default();
        }
        let is_robot = self
            .client
            .is_some_and(|c| c.session_id == header.session_id);
        let names_client = match header.kind {
            // A sync request alone names the client only while none is known (so a starting
            // client gets health at once): a `phil-latency` probe must not divert the poses.
            Kind::TimeSyncRequest => self.client.is_none(),
            _ if is_robot => true,
            _ => self.takes_over(header.session_id, &datagram, t_recv_us),
        };
        if header.kind == Kind::Samples && !names_client {
            // Not the robot: answer its time sync (a starting robot program needs it to take
            // over), drop everything else.
            self.counters.rejects.record(Reject::NotTheRobot);
            for msg in datagram.messages() {
                if let Message::TimeSyncRequest(req) = msg {
                    sink.time_sync(from, header.team, req, t_recv_us);
                }
            }
            return Handled::default();
        }
        if header.kind == Kind::Samples {
            self.robot_samples_us = Some(t_recv_us);
            // A contender's burst counts only once the robot has gone quiet.
            self.contender = None;
        }
        let mut handled = Handled {
            samples: 0,
            endpoint_changed: names_client
                && self.saw_client(header.team, header.session_id, from, t_recv_us),
        };
        for msg in datagram.messages() {
            match msg {
                Message::TimeSyncRequest(req) => sink.time_sync(from, header.team, req, t_recv_us),
                Message::Clock(report) => self.clock = Some((header.session_id, report)),
                Message::Imu(mut s) => {
                    if self.admit(header.session_id, s.is_finite(), &mut s.stamp) {
                        sink.imu(s);
                        handled.samples += 1;
                    }
                }
                Message::Drive(mut s) => {
                    if self.admit(header.session_id, s.is_finite(), &mut s.stamp) {
                        sink.drive(s);
                        handled.samples += 1;
                    }
                }
                Message::SetPose(mut s) => {
                    if self.admit(header.session_id, s.pose.is_finite(), &mut s.stamp) {
                        sink.set_pose(s);
                        handled.samples += 1;
                    }
                }
                Message::Vision(mut s) => {
                    if self.admit(header.session_id, s.is_finite(), &mut s.stamp) {
                        sink.vision(s);
                        handled.samples += 1;
                    }
                }
                Message::RecordControl(mut c) => {
                    if self.admit(header.session_id, true, &mut c.stamp) {
                        sink.record_control(c);
                    }
                }
                // decode() guarantees every message matches the datagram kind.
                Message::TimeSyncReply(_) | Message::Pose(_) | Message::Health(_) => {}
            }
        }
        handled
    }

    /// Whether a Samples datagram of a session other than the robot's makes it the robot (see
    /// [`Ingest`]); keeps count of the contender otherwise.
    fn takes_over(&mut self, session_id: u32, datagram: &Datagram<'_>, t_us: u64) -> bool {
        let Some(robot_us) = self.robot_samples_us else {
            // No robot yet, or only a time-sync prober: the first streaming session is it.
            self.contender = None;
            self.clock = None;
            return true;
        };
        let clock = datagram.messages().find_map(|m| match m {
            Message::Clock(c) => Some(c),
            _ => None,
        });
        let c = match &mut self.contender {
            Some(c) if c.session_id == session_id => {
                c.datagrams += 1;
                c.clock = clock.or(c.clock);
                *c
            }
            other => {
                *other = Some(Contender {
                    session_id,
                    datagrams: 1,
                    first_us: t_us,
                    clock,
                });
                other.unwrap()
            }
        };
        let takes = t_us.saturating_sub(robot_us) >= TAKEOVER_SILENCE_US
            && c.datagrams >= TAKEOVER_DATAGRAMS
            && t_us.saturating_sub(c.first_us) >= TAKEOVER_BURST_US;
        if takes {
            self.contender = None;
            self.clock = c.clock.map(|report| (session_id, report));
        }
        takes
    }

    /// Counts a sample and decides whether it goes on, moving its stamp to the co-processor clock.
    fn admit(&mut self, session_id: u32, finite: bool, stamp: &mut Stamp) -> bool {
        self.counters.samples_in += 1;
        let offset_us = match self.clock {
            Some((s, c)) if s == session_id && c.synced => c.offset_us,
            _ => {
                self.counters.samples_unsynced = self.counters.samples_unsynced.saturating_add(1);
                return false;
            }
        };
        let converted = match stamp.clock {
            Clock::Coproc => Some(*stamp),
            Clock::Robot => stamp.t_us.checked_add_signed(offset_us).map(Stamp::coproc),
        };
        match converted {
            Some(s) if finite => {
                *stamp = s;
                true
            }
            _ => {
                self.counters.samples_rejected = self.counters.samples_rejected.saturating_add(1);
                false
            }
        }
    }

    /// Records the client's address; true if it differs from what the publish process knows.
    fn saw_client(&mut self, team: u16, session_id: u32, from: SocketAddr, t_us: u64) -> bool {
        let new = ClientEndpoint::new(team, session_id, from, Stamp::coproc(t_us));
        let changed = self.client.is_none_or(|old| {
            (old.team, old.session_id, old.ip, old.is_ipv6, old.port)
                != (new.team, new.session_id, new.ip, new.is_ipv6, new.port)
        });
        self.client = Some(new);
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::{DatagramWriter, Header, MAX_DATAGRAM_BYTES, PROTOCOL_VERSION, Pose2d};

    #[derive(Default)]
    struct Collect {
        syncs: Vec<(SocketAddr, u16, TimeSyncRequest, u64)>,
        imu: Vec<ImuSample>,
        drive: Vec<DriveSample>,
        set_pose: Vec<SetPose>,
        vision: Vec<VisionFix>,
        controls: Vec<RecordControl>,
    }

    impl Sink for Collect {
        fn time_sync(&mut self, to: SocketAddr, team: u16, r: TimeSyncRequest, t2: u64) {
            self.syncs.push((to, team, r, t2));
        }
        fn imu(&mut self, s: ImuSample) {
            self.imu.push(s);
        }
        fn drive(&mut self, s: DriveSample) {
            self.drive.push(s);
        }
        fn set_pose(&mut self, s: SetPose) {
            self.set_pose.push(s);
        }
        fn vision(&mut self, s: VisionFix) {
            self.vision.push(s);
        }
        fn record_control(&mut self, c: RecordControl) {
            self.controls.push(c);
        }
    }

    fn datagram(team: u16, session: u32, kind: Kind, msgs: &[Message]) -> Vec<u8> {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let mut w = DatagramWriter::new(
            &mut buf,
            Header {
                version: PROTOCOL_VERSION,
                kind,
                team,
                session_id: session,
                seq: 0,
            },
        );
        for m in msgs {
            w.push(m).unwrap();
        }
        w.finish().to_vec()
    }

    fn clock(offset_us: i64, synced: bool) -> Message {
        Message::Clock(ClockReport {
            offset_us,
            uncertainty_us: 100,
            server_session: 1,
            synced,
        })
    }

    fn drive(t_us: u64, left_m: f64) -> Message {
        Message::Drive(DriveSample {
            stamp: Stamp::robot(t_us),
            reading: phil_wire::DriveReading::Differential {
                left_m,
                right_m: 0.0,
                left_mps: 0.0,
                right_mps: 0.0,
            },
        })
    }

    const FROM: &str = "10.2.54.2:40000";

    #[test]
    fn converts_synced_samples_and_counts_the_rest() {
        let mut ing = Ingest::new(254);
        let mut sink = Collect::default();
        let from: SocketAddr = FROM.parse().unwrap();

        // Not synced yet: dropped and counted.
        let d = datagram(254, 7, Kind::Samples, &[clock(0, false), drive(10, 0.0)]);
        let h = ing.handle(&d, from, 1, &mut sink);
        assert!(h.endpoint_changed);
        assert_eq!(ing.counters().samples_unsynced, 1);

        // Synced: converted; the NaN sample is dropped but the rest of the datagram is delivered.
        let set = Message::SetPose(SetPose {
            stamp: Stamp::robot(1_000),
            pose: Pose2d::new(1.0, 2.0, 0.5),
        });
        let d = datagram(
            254,
            7,
            Kind::Samples,
            &[
                clock(5_000, true),
                drive(1_000, f64::NAN),
                drive(1_020, 0.1),
                set,
            ],
        );
        let h = ing.handle(&d, from, 2, &mut sink);
        assert_eq!(
            h,
            Handled {
                samples: 2,
                endpoint_changed: false
            }
        );
        assert_eq!(sink.drive.len(), 1);
        assert_eq!(sink.drive[0].stamp, Stamp::coproc(6_020));
        assert_eq!(sink.set_pose[0].stamp, Stamp::coproc(6_000));
        assert_eq!(ing.counters().samples_rejected, 1);
        assert_eq!(ing.counters().samples_in, 4);
        assert!(ing.client_synced());

        // A negative offset that would go below zero is rejected, not wrapped.
        let d = datagram(
            254,
            7,
            Kind::Samples,
            &[clock(-5_000, true), drive(10, 0.0)],
        );
        ing.handle(&d, from, 3, &mut sink);
        assert_eq!(ing.counters().samples_rejected, 2);

        // A new client session (the robot program restarted: session 7 went quiet) takes over
        // once it has streamed for a while, and must send its own clock report first.
        let t0 = 3 + TAKEOVER_SILENCE_US;
        let d = datagram(254, 8, Kind::Samples, &[drive(2_000, 0.0)]);
        let step = TAKEOVER_BURST_US.div_ceil(u64::from(TAKEOVER_DATAGRAMS - 1));
        for i in 0..u64::from(TAKEOVER_DATAGRAMS - 1) {
            let h = ing.handle(&d, from, t0 + i * step, &mut sink);
            assert!(!h.endpoint_changed, "took over after {} datagrams", i + 1);
        }
        let last = t0 + u64::from(TAKEOVER_DATAGRAMS - 1) * step;
        let h = ing.handle(&d, from, last, &mut sink);
        assert!(h.endpoint_changed);
        assert_eq!(ing.client().unwrap().session_id, 8);
        assert_eq!(ing.counters().samples_unsynced, 2);
        assert_eq!(
            ing.counters().rejects.get(Reject::NotTheRobot),
            TAKEOVER_DATAGRAMS - 1
        );
    }

    /// A robot streaming at 100 Hz and a same-team program on the network streaming its own
    /// samples (and clock reports) at 50 Hz from another socket.
    #[test]
    fn a_same_team_spoofer_neither_steals_the_endpoint_nor_gets_fused() {
        let mut ing = Ingest::new(254);
        let mut sink = Collect::default();
        let robot: SocketAddr = "10.2.54.2:40000".parse().unwrap();
        let spoofer: SocketAddr = "10.2.54.99:40001".parse().unwrap();
        let (mut robot_fed, mut spoofed) = (0, 0);
        for tick in 0..1_000u64 {
            let t = 1_000_000 + tick * 10_000;
            let d = datagram(254, 7, Kind::Samples, &[clock(100, true), drive(t, 1.0)]);
            ing.handle(&d, robot, t, &mut sink);
            robot_fed += 1;
            if tick % 2 == 0 {
                let d = datagram(254, 66, Kind::Samples, &[clock(-999, true), drive(t, 25.0)]);
                assert!(!ing.handle(&d, spoofer, t + 1, &mut sink).endpoint_changed);
                spoofed += 1;
            }
            assert_eq!(ing.client().unwrap().socket_addr(), robot);
        }
        assert_eq!(sink.drive.len(), robot_fed, "every robot sample fused");
        assert!(sink.drive.iter().all(|s| s.reading == drive_reading(1.0)));
        assert!(ing.client_synced());
        assert_eq!(ing.counters().rejects.get(Reject::NotTheRobot), spoofed);
        // The robot stops (unplugged, crashed): only now, and only after a burst, may another
        // session take over.
        let t = 1_000_000 + 1_000 * 10_000 + TAKEOVER_SILENCE_US;
        let mut took = None;
        for i in 0..20u64 {
            let d = datagram(254, 66, Kind::Samples, &[clock(0, true), drive(t, 25.0)]);
            if ing
                .handle(&d, spoofer, t + i * 20_000, &mut sink)
                .endpoint_changed
            {
                took = Some(i);
                break;
            }
        }
        assert_eq!(took, Some(TAKEOVER_DATAGRAMS as u64 - 1));
    }

    fn drive_reading(left_m: f64) -> phil_wire::DriveReading {
        match drive(0, left_m) {
            Message::Drive(d) => d.reading,
            _ => unreachable!(),
        }
    }

    #[test]
    fn time_sync_is_forwarded_with_receive_time() {
        let mut ing = Ingest::new(0);
        let mut sink = Collect::default();
        let req = TimeSyncRequest {
            exchange: 3,
            t1_robot_us: 99,
        };
        let d = datagram(
            1234,
            1,
            Kind::TimeSyncRequest,
            &[Message::TimeSyncRequest(req)],
        );
        ing.handle(&d, FROM.parse().unwrap(), 555, &mut sink);
        assert_eq!(sink.syncs, vec![(FROM.parse().unwrap(), 1234, req, 555)]);
        let c = ing.client().unwrap();
        assert_eq!(c.socket_addr(), FROM.parse::<SocketAddr>().unwrap());
        assert_eq!((c.team, c.last_seen), (1234, Stamp::coproc(555)));
    }

    #[test]
    fn a_sync_only_prober_does_not_take_the_robots_poses() {
        let mut ing = Ingest::new(0);
        let mut sink = Collect::default();
        let robot: SocketAddr = FROM.parse().unwrap();
        let d = datagram(1234, 1, Kind::Samples, &[clock(0, true), drive(10, 0.0)]);
        assert!(ing.handle(&d, robot, 1, &mut sink).endpoint_changed);

        // A laptop running phil-latency against the live gateway: answered, not the client.
        let probe: SocketAddr = "10.12.34.5:50000".parse().unwrap();
        let req = TimeSyncRequest {
            exchange: 1,
            t1_robot_us: 5,
        };
        let d = datagram(
            1234,
            99,
            Kind::TimeSyncRequest,
            &[Message::TimeSyncRequest(req)],
        );
        assert!(!ing.handle(&d, probe, 2, &mut sink).endpoint_changed);
        assert_eq!(sink.syncs.len(), 1);
        assert_eq!(ing.client().unwrap().socket_addr(), robot);

        // The robot's next samples from a new address (a re-plugged cable, DHCP) do move it.
        let moved: SocketAddr = "10.12.34.2:40001".parse().unwrap();
        let d = datagram(1234, 1, Kind::Samples, &[clock(0, true), drive(20, 0.0)]);
        assert!(ing.handle(&d, moved, 3, &mut sink).endpoint_changed);
        assert_eq!(ing.client().unwrap().socket_addr(), moved);
    }

    #[test]
    fn rejects_are_counted_by_reason() {
        let mut ing = Ingest::new(254);
        let mut sink = Collect::default();
        let from = FROM.parse().unwrap();
        ing.handle(b"garbage", from, 0, &mut sink);
        ing.handle(&[0u8; 2000], from, 0, &mut sink);
        let wrong_team = datagram(1, 1, Kind::Samples, &[clock(0, true)]);
        ing.handle(&wrong_team, from, 0, &mut sink);
        let mut corrupt = datagram(254, 1, Kind::Samples, &[clock(0, true)]);
        corrupt[15] ^= 0xff;
        ing.handle(&corrupt, from, 0, &mut sink);
        let pose = datagram(
            254,
            1,
            Kind::Pose,
            &[Message::Pose(phil_wire::PoseEstimate::default())],
        );
        ing.handle(&pose, from, 0, &mut sink);
        let r = ing.counters().rejects;
        assert_eq!(r.get(Reject::Truncated), 1);
        assert_eq!(r.get(Reject::Oversized), 1);
        assert_eq!(r.get(Reject::WrongTeam), 1);
        assert_eq!(r.get(Reject::BadCrc), 1);
        assert_eq!(r.get(Reject::UnknownKind), 1);
        assert_eq!(ing.counters().datagrams_in, 5);
        assert!(ing.client().is_none());
    }
}
