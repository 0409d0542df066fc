//! Encodes [`Data`] into DataLog records: the phil message itself and its AdvantageScope views.

use std::collections::HashMap;

use crate::datalog::LogWriter;
use crate::schema::{
    Data, EntryDef, STRUCT_SCHEMA_TYPE, STRUCT_SCHEMAS, entries, pack_pose2d, postcard_bytes,
};

/// A recording being written, in memory: write [`Data`] in, take the bytes out.
#[derive(Debug)]
pub struct RecordingWriter {
    log: LogWriter,
    /// Started entries by name.
    ids: HashMap<&'static str, u32>,
    schemas_started: bool,
    scratch: Vec<u8>,
    /// Records buffered since the last [`RecordingWriter::clear`].
    buffered: u64,
}

impl RecordingWriter {
    /// A new recording; `extra_header` goes into the file header (phil writes its version).
    pub fn new(extra_header: &str) -> Self {
        Self {
            log: LogWriter::new(extra_header),
            ids: HashMap::new(),
            schemas_started: false,
            scratch: Vec::with_capacity(1024),
            buffered: 0,
        }
    }

    fn id(&mut self, e: EntryDef, t_us: u64) -> u32 {
        if let Some(&id) = self.ids.get(e.name) {
            return id;
        }
        if e.type_name.starts_with("struct:") && !self.schemas_started {
            self.schemas_started = true;
            for (name, schema) in STRUCT_SCHEMAS {
                let entry = format!("/.schema/struct:{name}");
                let id = self.log.start(&entry, STRUCT_SCHEMA_TYPE, "", t_us);
                self.log.append(id, t_us, schema.as_bytes());
            }
        }
        let id = self
            .log
            .start(e.name, e.type_name, "{\"source\":\"phil\"}", t_us);
        self.ids.insert(e.name, id);
        id
    }

    fn put(&mut self, e: EntryDef, t_us: u64, payload: &[u8]) {
        let id = self.id(e, t_us);
        self.log.append(id, t_us, payload);
        self.buffered += 1;
    }

    fn message<T: serde::Serialize>(&mut self, e: EntryDef, t_us: u64, v: &T) {
        let mut b = std::mem::take(&mut self.scratch);
        postcard_bytes(v, &mut b);
        self.put(e, t_us, &b);
        self.scratch = b;
    }

    /// Writes one value at `t_us` (co-processor clock), with its views.
    pub fn write(&mut self, t_us: u64, data: &Data) {
        use entries::*;
        match data {
            Data::Imu(s) => {
                self.message(IMU, t_us, s);
                if s.has(phil_wire::imu_valid::YAW) {
                    self.put(IMU_YAW_RAD, t_us, &s.yaw_rad.to_le_bytes());
                }
            }
            Data::Drive(s) => self.message(DRIVE, t_us, s),
            Data::SetPose(s) => self.message(SET_POSE, t_us, s),
            Data::Vision(s) => {
                self.message(VISION, t_us, s);
                self.put(VISION_FIELD, t_us, &pack_pose2d(&s.pose));
            }
            Data::Detections(d) => {
                self.message(DETECTIONS, t_us, d.as_ref());
                let n = (d.count as usize).min(d.ids.len());
                let ids: Vec<u8> = d.ids[..n]
                    .iter()
                    .flat_map(|&i| (i as i64).to_le_bytes())
                    .collect();
                self.put(TAG_IDS, t_us, &ids);
            }
            Data::Pose(p) => {
                self.message(POSE, t_us, p);
                self.put(POSE_FIELD, t_us, &pack_pose2d(&p.pose));
                let latency_ms = p.published_coproc_us.saturating_sub(p.stamp.t_us) as f64 * 1e-3;
                self.put(POSE_LATENCY_MS, t_us, &latency_ms.to_le_bytes());
            }
            Data::Health(h) => {
                self.message(HEALTH, t_us, h);
                for (e, v) in [
                    (DATAGRAMS_IN, h.datagrams_in),
                    (SAMPLES_REJECTED, h.samples_rejected as u64),
                    (VISION_ACCEPTED, h.fusion.vision_accepted),
                    (VISION_REJECTED, h.fusion.vision_rejected),
                    (PROCESS_RESTARTS, h.process_restarts as u64),
                ] {
                    self.put(e, t_us, &(v as i64).to_le_bytes());
                }
            }
            Data::Feed(f) => self.message(FEED, t_us, f),
            Data::Truth(p) => {
                self.message(TRUTH, t_us, p);
                self.put(TRUTH_FIELD, t_us, &pack_pose2d(&p.pose));
            }
            Data::Control(c) => self.message(CONTROL, t_us, c),
            Data::Config(s) => self.put(CONFIG, t_us, s.as_bytes()),
            // Views and foreign values are not phil's to write.
            Data::Pose2d(_)
            | Data::Double(_)
            | Data::Int64(_)
            | Data::Int64Array(_)
            | Data::String(_)
            | Data::Other { .. } => {}
        }
    }

    /// The bytes written since the last clear (the file header first, in a new recording).
    pub fn bytes(&self) -> &[u8] {
        self.log.bytes()
    }

    /// Records written since the last clear.
    pub fn buffered_records(&self) -> u64 {
        self.buffered
    }

    /// Empties the buffer after its bytes were stored.
    pub fn clear(&mut self) {
        self.log.clear();
        self.buffered = 0;
    }

    /// Empties the buffer after its bytes were lost (a failed write): the entries it started
    /// are started again by the next records that need them.
    pub fn discard(&mut self) {
        self.clear();
        self.ids.clear();
        self.schemas_started = false;
    }
}
