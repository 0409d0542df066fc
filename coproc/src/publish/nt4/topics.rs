//! What phil puts on NetworkTables, and in which shape WPILib tools expect it.
//!
//! Under the table (default `/phil`):
//!
//! | topic | type | value |
//! | --- | --- | --- |
//! | `pose` | `struct:Pose2d` | x_m, y_m, rotation_rad: 24 bytes, little-endian f64; stamped with the pose's capture time on the server's clock |
//! | `pose_stddevs` | `double[]` | √diag(covariance): σx_m, σy_m, σyaw_rad (what `addVisionMeasurement` takes) |
//! | `pose_covariance` | `double[]` | row-major 3×3 covariance of (x_m, y_m, yaw_rad) |
//! | `Field/.type`, `Field/Robot` | `string`, `double[]` | a Field2d: `"Field2d"`, [x_m, y_m, yaw_deg] |
//! | `health/…` | numbers, boolean | sample rates, rejected counts, clock sync, CPUs held awake, restarts, NT client state, recording and its write errors |
//!
//! plus the struct schemas `/.schema/struct:Pose2d`, `…Translation2d`, `…Rotation2d`, and, when
//! `nt.limelight_table` is set, `/<limelight_table>/botpose_wpiblue` in Limelight's array layout.

use phil_wire::{Clock, PoseEstimate, ServiceHealth, health_flags};

use super::msgpack::Value;

/// One topic phil publishes; its publisher id (pubuid) is its index in [`Layout::topics`].
#[derive(Clone, Debug, PartialEq)]
pub struct TopicSpec {
    pub name: String,
    /// The NT4 type string, e.g. `struct:Pose2d`, `double[]`.
    pub type_str: &'static str,
}

/// WPILib's struct schemas for `Pose2d` and what it is made of (the text `wpimath` itself
/// publishes), as `(type name, schema)`.
pub const SCHEMAS: [(&str, &str); 3] = [
    ("Pose2d", "Translation2d translation;Rotation2d rotation"),
    ("Translation2d", "double x;double y"),
    ("Rotation2d", "double value"),
];

/// `struct:Pose2d`: x, y, rotation (radians), little-endian doubles.
pub fn pose2d_struct(x_m: f64, y_m: f64, rotation_rad: f64) -> [u8; 24] {
    let mut b = [0u8; 24];
    b[..8].copy_from_slice(&x_m.to_le_bytes());
    b[8..16].copy_from_slice(&y_m.to_le_bytes());
    b[16..].copy_from_slice(&rotation_rad.to_le_bytes());
    b
}

/// The topic list for one config, with each topic's publisher id.
#[derive(Clone, Debug)]
pub struct Layout {
    /// The table, without a trailing `/`.
    pub table: String,
    pub topics: Vec<TopicSpec>,
    pub pose: usize,
    pub stddevs: usize,
    pub covariance: usize,
    pub field_type: usize,
    pub field_robot: usize,
    /// Schema topics, in [`SCHEMAS`] order.
    pub schemas: [usize; 3],
    pub limelight: Option<usize>,
    pub health: HealthIds,
}

/// Publisher ids of the health topics.
#[derive(Clone, Copy, Debug)]
pub struct HealthIds {
    pub uptime_s: usize,
    pub datagram_rate_hz: usize,
    pub sample_rate_hz: usize,
    pub pose_rate_hz: usize,
    pub samples_in: usize,
    pub datagrams_rejected: usize,
    pub samples_rejected: usize,
    pub samples_unsynced: usize,
    pub robot_clock_synced: usize,
    pub cpus_held_awake: usize,
    pub process_restarts: usize,
    pub nt_server_offset_us: usize,
    pub nt_rtt_us: usize,
    pub nt_connects: usize,
    pub nt_dropped: usize,
    pub nt_rejected_frames: usize,
    pub fusion_inputs_rejected: usize,
    pub fusion_inputs_late: usize,
    pub fusion_vision_accepted: usize,
    pub fusion_vision_rejected: usize,
    pub fusion_rebaselines: usize,
    pub fusion_recoveries: usize,
    pub fusion_resumed: usize,
    pub recording: usize,
    pub record_write_errors: usize,
    pub record_records_dropped: usize,
}

impl Layout {
    /// `table` like `/phil` (no trailing `/`); `limelight_table` empty for none.
    pub fn new(table: &str, limelight_table: &str) -> Layout {
        let mut topics = Vec::new();
        let mut add = |name: String, type_str: &'static str| {
            topics.push(TopicSpec { name, type_str });
            topics.len() - 1
        };
        let t = table.trim_end_matches('/');
        let pose = add(format!("{t}/pose"), "struct:Pose2d");
        let stddevs = add(format!("{t}/pose_stddevs"), "double[]");
        let covariance = add(format!("{t}/pose_covariance"), "double[]");
        let field_type = add(format!("{t}/Field/.type"), "string");
        let field_robot = add(format!("{t}/Field/Robot"), "double[]");
        let schemas = SCHEMAS.map(|(n, _)| add(format!("/.schema/struct:{n}"), "structschema"));
        let limelight = (!limelight_table.is_empty()).then(|| {
            add(
                format!("/{}/botpose_wpiblue", limelight_table.trim_matches('/')),
                "double[]",
            )
        });
        let mut h = |n: &str, ty: &'static str| add(format!("{t}/health/{n}"), ty);
        let health = HealthIds {
            uptime_s: h("uptime_s", "double"),
            datagram_rate_hz: h("datagram_rate_hz", "double"),
            sample_rate_hz: h("sample_rate_hz", "double"),
            pose_rate_hz: h("pose_rate_hz", "double"),
            samples_in: h("samples_in", "int"),
            datagrams_rejected: h("datagrams_rejected", "int"),
            samples_rejected: h("samples_rejected", "int"),
            samples_unsynced: h("samples_unsynced", "int"),
            robot_clock_synced: h("robot_clock_synced", "boolean"),
            cpus_held_awake: h("cpus_held_awake", "boolean"),
            process_restarts: h("process_restarts", "int"),
            nt_server_offset_us: h("nt_server_offset_us", "int"),
            nt_rtt_us: h("nt_rtt_us", "int"),
            nt_connects: h("nt_connects", "int"),
            nt_dropped: h("nt_dropped", "int"),
            nt_rejected_frames: h("nt_rejected_frames", "int"),
            fusion_inputs_rejected: h("fusion_inputs_rejected", "int"),
            fusion_inputs_late: h("fusion_inputs_late", "int"),
            fusion_vision_accepted: h("fusion_vision_accepted", "int"),
            fusion_vision_rejected: h("fusion_vision_rejected", "int"),
            fusion_rebaselines: h("fusion_rebaselines", "int"),
            fusion_recoveries: h("fusion_recoveries", "int"),
            fusion_resumed: h("fusion_resumed", "boolean"),
            recording: h("recording", "boolean"),
            record_write_errors: h("record_write_errors", "int"),
            record_records_dropped: h("record_records_dropped", "int"),
        };
        Layout {
            table: t.to_string(),
            topics,
            pose,
            stddevs,
            covariance,
            field_type,
            field_robot,
            schemas,
            limelight,
            health,
        }
    }

    /// Values sent once per connection, as soon as their topics are announced.
    pub fn static_values(&self) -> Vec<(usize, Value)> {
        let mut v = vec![(self.field_type, Value::Str("Field2d".into()))];
        for (id, (_, schema)) in self.schemas.iter().zip(SCHEMAS) {
            v.push((*id, Value::Raw(schema.as_bytes().to_vec())));
        }
        v
    }

    /// A fused pose's values, stamped with `t_local_us` on the co-processor clock (returned).
    /// `now_local_us` is for the Limelight latency field.
    pub fn pose_values(&self, p: &PoseEstimate, now_local_us: u64) -> (u64, Vec<(usize, Value)>) {
        // Fusion stamps poses on the co-processor clock; anything else has no known relation to
        // the NT server's clock, so it goes out stamped "now".
        let t_local_us = match p.stamp.clock {
            Clock::Coproc => p.stamp.t_us,
            Clock::Robot => now_local_us,
        };
        let (x, y, yaw) = (p.pose.x_m, p.pose.y_m, p.pose.yaw_rad);
        let c = &p.covariance;
        let sd = |v: f64| if v > 0.0 { v.sqrt() } else { 0.0 };
        let mut v = vec![
            (self.pose, Value::Raw(pose2d_struct(x, y, yaw).to_vec())),
            (
                self.stddevs,
                Value::DoubleArray(vec![sd(c[0]), sd(c[4]), sd(c[8])]),
            ),
            (self.covariance, Value::DoubleArray(c.to_vec())),
            (
                self.field_robot,
                Value::DoubleArray(vec![x, y, yaw.to_degrees()]),
            ),
        ];
        if let Some(id) = self.limelight {
            // Limelight's botpose layout: x, y, z (m), roll, pitch, yaw (deg), total latency (ms),
            // tag count, tag span, average tag distance, average tag area (unknown here: 0).
            let latency_ms = now_local_us.saturating_sub(t_local_us) as f64 / 1000.0;
            v.push((
                id,
                Value::DoubleArray(vec![
                    x,
                    y,
                    0.0,
                    0.0,
                    0.0,
                    yaw.to_degrees(),
                    latency_ms,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ]),
            ));
        }
        (t_local_us, v)
    }
}

/// The NT client's own counters, published with health.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClientState {
    pub server_offset_us: Option<i64>,
    pub rtt_us: Option<u64>,
    pub connects: u64,
    pub dropped: u64,
    pub rejected_frames: u64,
}

/// Turns successive health reports (cumulative counters) into rates.
#[derive(Clone, Debug, Default)]
pub struct Rates {
    last: Option<ServiceHealth>,
    poses_since: u64,
}

impl Rates {
    pub fn on_pose(&mut self) {
        self.poses_since += 1;
    }

    /// Health values for one report; rates are over the time since the previous report.
    pub fn health_values(
        &mut self,
        ids: &HealthIds,
        h: &ServiceHealth,
        nt: &ClientState,
    ) -> Vec<(usize, Value)> {
        let (mut datagram_hz, mut sample_hz, mut pose_hz) = (0.0, 0.0, 0.0);
        if let Some(prev) = self.last
            && h.stamp.t_us > prev.stamp.t_us
            && h.stamp.clock == prev.stamp.clock
        {
            let dt_s = (h.stamp.t_us - prev.stamp.t_us) as f64 / 1e6;
            datagram_hz = h.datagrams_in.saturating_sub(prev.datagrams_in) as f64 / dt_s;
            sample_hz = h.samples_in.saturating_sub(prev.samples_in) as f64 / dt_s;
            pose_hz = self.poses_since as f64 / dt_s;
        }
        self.last = Some(*h);
        self.poses_since = 0;
        let rejected: u64 = h.rejected.iter().map(|&r| r as u64).sum();
        let int = |v: u64| Value::Int(v.min(i64::MAX as u64) as i64);
        vec![
            (ids.uptime_s, Value::Double(h.uptime_ms as f64 / 1000.0)),
            (ids.datagram_rate_hz, Value::Double(datagram_hz)),
            (ids.sample_rate_hz, Value::Double(sample_hz)),
            (ids.pose_rate_hz, Value::Double(pose_hz)),
            (ids.samples_in, int(h.samples_in)),
            (ids.datagrams_rejected, int(rejected)),
            (ids.samples_rejected, int(h.samples_rejected as u64)),
            (ids.samples_unsynced, int(h.samples_unsynced as u64)),
            (
                ids.robot_clock_synced,
                Value::Bool(h.flags & health_flags::CLIENT_CLOCK_SYNCED != 0),
            ),
            (
                ids.cpus_held_awake,
                Value::Bool(h.flags & health_flags::CPUS_HELD_AWAKE != 0),
            ),
            (ids.process_restarts, int(h.process_restarts as u64)),
            (
                ids.nt_server_offset_us,
                Value::Int(nt.server_offset_us.unwrap_or(0)),
            ),
            (ids.nt_rtt_us, int(nt.rtt_us.unwrap_or(0))),
            (ids.nt_connects, int(nt.connects)),
            (ids.nt_dropped, int(nt.dropped)),
            (ids.fusion_inputs_rejected, int(h.fusion.inputs_rejected())),
            (ids.fusion_inputs_late, int(h.fusion.inputs_late)),
            (ids.fusion_vision_accepted, int(h.fusion.vision_accepted)),
            (
                ids.fusion_vision_rejected,
                int(h.fusion.vision_not_applied()),
            ),
            (ids.fusion_rebaselines, int(h.fusion.rebaselines)),
            (ids.fusion_recoveries, int(h.fusion.recoveries)),
            (ids.fusion_resumed, Value::Bool(h.fusion.resumed > 0)),
            (ids.recording, Value::Bool(h.record.recording)),
            (ids.record_write_errors, int(h.record.write_errors)),
            (ids.record_records_dropped, int(h.record.records_dropped)),
            (ids.nt_rejected_frames, int(nt.rejected_frames)),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::{Pose2d, Stamp};

    #[test]
    fn pose2d_struct_is_wpilib_layout() {
        let b = pose2d_struct(1.5, -2.25, std::f64::consts::FRAC_PI_2);
        assert_eq!(f64::from_le_bytes(b[..8].try_into().unwrap()), 1.5);
        assert_eq!(f64::from_le_bytes(b[8..16].try_into().unwrap()), -2.25);
        assert_eq!(
            f64::from_le_bytes(b[16..].try_into().unwrap()),
            std::f64::consts::FRAC_PI_2
        );
    }

    #[test]
    fn layout_names_and_ids() {
        let l = Layout::new("/phil", "limelight");
        assert_eq!(l.topics[l.pose].name, "/phil/pose");
        assert_eq!(l.topics[l.pose].type_str, "struct:Pose2d");
        assert_eq!(l.topics[l.schemas[0]].name, "/.schema/struct:Pose2d");
        assert_eq!(
            l.topics[l.limelight.unwrap()].name,
            "/limelight/botpose_wpiblue"
        );
        assert!(Layout::new("/phil", "").limelight.is_none());
        let names: std::collections::HashSet<_> = l.topics.iter().map(|t| &t.name).collect();
        assert_eq!(names.len(), l.topics.len(), "names are unique");
    }

    #[test]
    fn pose_values_carry_capture_time_and_stddevs() {
        let l = Layout::new("/phil", "ll");
        let p = PoseEstimate {
            stamp: Stamp::coproc(1_000_000),
            pose: Pose2d::new(1.0, 2.0, std::f64::consts::PI),
            covariance: [0.04, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.0, 0.0001],
            ..Default::default()
        };
        let (t, v) = l.pose_values(&p, 1_020_000);
        assert_eq!(t, 1_000_000);
        let get = |id: usize| v.iter().find(|(i, _)| *i == id).unwrap().1.clone();
        match get(l.stddevs) {
            Value::DoubleArray(s) => {
                assert!((s[0] - 0.2).abs() < 1e-12 && (s[1] - 0.3).abs() < 1e-12);
                assert!((s[2] - 0.01).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
        match get(l.field_robot) {
            Value::DoubleArray(r) => assert_eq!(r, vec![1.0, 2.0, 180.0]),
            other => panic!("{other:?}"),
        }
        match get(l.limelight.unwrap()) {
            Value::DoubleArray(r) => assert_eq!((r.len(), r[5], r[6]), (11, 180.0, 20.0)),
            other => panic!("{other:?}"),
        }
    }
}
