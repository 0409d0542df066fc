//! The entries phil records: their names, type strings, and how each is encoded.

use phil_wire::{
    DriveSample, FusionFeed, ImuSample, Pose2d, PoseEstimate, RecordControl, ServiceHealth,
    SetPose, TagDetections, VisionFix,
};
use serde::{Serialize, de::DeserializeOwned};

/// One recorded value, typed. The phil messages are exact (their postcard bytes); the
/// AdvantageScope views ([`Data::Pose2d`], [`Data::Double`], [`Data::Int64`],
/// [`Data::Int64Array`]) are derived from them for plotting.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    /// An IMU sample as the gateway published it (co-processor clock).
    Imu(ImuSample),
    /// A drive sample as the gateway published it.
    Drive(DriveSample),
    /// A pose reset as the gateway published it.
    SetPose(SetPose),
    /// A camera fix on its way to fusion (the camera process's and the robot's).
    Vision(VisionFix),
    /// One camera frame's tag detections, with corners, and its fix.
    Detections(Box<TagDetections>),
    /// A fused pose as fusion published it.
    Pose(PoseEstimate),
    /// The service's health as the gateway made it.
    Health(ServiceHealth),
    /// What fusion fed its estimator, event by event: what a replay runs.
    Feed(FusionFeed),
    /// The simulator's true pose (the demo publishes it).
    Truth(PoseEstimate),
    /// A start or stop request of the robot.
    Control(RecordControl),
    /// The service's effective config, TOML.
    Config(String),
    /// A WPILib `Pose2d` (a view for AdvantageScope).
    Pose2d(Pose2d),
    /// A double (a view for AdvantageScope).
    Double(f64),
    /// An integer (a view for AdvantageScope).
    Int64(i64),
    /// Integers (a view for AdvantageScope).
    Int64Array(Vec<i64>),
    /// A string entry phil does not define.
    String(String),
    /// Any other entry, or a phil entry whose payload does not decode: its type and bytes.
    Other { type_name: String, payload: Vec<u8> },
}

/// An entry's name and type string.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EntryDef {
    pub name: &'static str,
    pub type_name: &'static str,
}

const fn def(name: &'static str, type_name: &'static str) -> EntryDef {
    EntryDef { name, type_name }
}

/// The entries, one constant each (the one place their names are written).
pub mod entries {
    use super::{EntryDef, def};
    pub const IMU: EntryDef = def("/phil/imu", "phil.wire.ImuSample");
    pub const DRIVE: EntryDef = def("/phil/drive", "phil.wire.DriveSample");
    pub const SET_POSE: EntryDef = def("/phil/set_pose", "phil.wire.SetPose");
    pub const VISION: EntryDef = def("/phil/vision", "phil.wire.VisionFix");
    pub const DETECTIONS: EntryDef = def("/phil/camera/detections", "phil.wire.TagDetections");
    pub const POSE: EntryDef = def("/phil/pose", "phil.wire.PoseEstimate");
    pub const HEALTH: EntryDef = def("/phil/health", "phil.wire.ServiceHealth");
    pub const FEED: EntryDef = def("/phil/fusion/feed", "phil.wire.FusionFeed");
    pub const TRUTH: EntryDef = def("/phil/sim/truth", "phil.wire.PoseEstimate");
    pub const CONTROL: EntryDef = def("/phil/record/control", "phil.wire.RecordControl");
    pub const CONFIG: EntryDef = def("/phil/config", "string");

    // AdvantageScope views.
    pub const POSE_FIELD: EntryDef = def("/phil/view/pose", "struct:Pose2d");
    pub const POSE_LATENCY_MS: EntryDef = def("/phil/view/pose_latency_ms", "double");
    pub const TRUTH_FIELD: EntryDef = def("/phil/view/truth", "struct:Pose2d");
    pub const VISION_FIELD: EntryDef = def("/phil/view/vision", "struct:Pose2d");
    pub const IMU_YAW_RAD: EntryDef = def("/phil/view/imu_yaw_rad", "double");
    pub const TAG_IDS: EntryDef = def("/phil/view/tag_ids", "int64[]");
    pub const DATAGRAMS_IN: EntryDef = def("/phil/view/health/datagrams_in", "int64");
    pub const SAMPLES_REJECTED: EntryDef = def("/phil/view/health/samples_rejected", "int64");
    pub const VISION_ACCEPTED: EntryDef = def("/phil/view/health/vision_accepted", "int64");
    pub const VISION_REJECTED: EntryDef = def("/phil/view/health/vision_rejected", "int64");
    pub const PROCESS_RESTARTS: EntryDef = def("/phil/view/health/process_restarts", "int64");

    /// The phil messages, whose type strings the reader decodes.
    pub const MESSAGES: [EntryDef; 10] = [
        IMU, DRIVE, SET_POSE, VISION, DETECTIONS, POSE, HEALTH, FEED, TRUTH, CONTROL,
    ];
}

/// The WPILib struct schemas `struct:Pose2d` needs, published under `/.schema/struct:<Name>`
/// (type `structschema`), nested types first.
pub const STRUCT_SCHEMAS: [(&str, &str); 3] = [
    ("Translation2d", "double x;double y"),
    ("Rotation2d", "double value"),
    ("Pose2d", "Translation2d translation;Rotation2d rotation"),
];

/// The schema entries' type string.
pub const STRUCT_SCHEMA_TYPE: &str = "structschema";

pub(crate) fn postcard_bytes<T: Serialize>(v: &T, out: &mut Vec<u8>) {
    out.clear();
    // Plain structs of numbers into a Vec: cannot fail.
    if let Ok(v) = postcard::to_extend(v, std::mem::take(out)) {
        *out = v;
    }
}

fn from_postcard<T: DeserializeOwned>(b: &[u8]) -> Option<T> {
    postcard::from_bytes(b).ok()
}

/// `Pose2d` as WPILib packs it: x, y, rotation (radians), f64 LE each.
pub fn pack_pose2d(p: &Pose2d) -> [u8; 24] {
    let mut b = [0u8; 24];
    b[..8].copy_from_slice(&p.x_m.to_le_bytes());
    b[8..16].copy_from_slice(&p.y_m.to_le_bytes());
    b[16..].copy_from_slice(&p.yaw_rad.to_le_bytes());
    b
}

fn f64_at(b: &[u8], i: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
}

/// Decodes a payload by its entry's type string (and name, for the two phil entries that
/// share one type).
pub(crate) fn decode(name: &str, type_name: &str, payload: &[u8]) -> Data {
    use entries::*;
    let other = || Data::Other {
        type_name: type_name.to_string(),
        payload: payload.to_vec(),
    };
    let phil = match type_name {
        t if t == IMU.type_name => from_postcard(payload).map(Data::Imu),
        t if t == DRIVE.type_name => from_postcard(payload).map(Data::Drive),
        t if t == SET_POSE.type_name => from_postcard(payload).map(Data::SetPose),
        t if t == VISION.type_name => from_postcard(payload).map(Data::Vision),
        t if t == DETECTIONS.type_name => {
            from_postcard(payload).map(|d| Data::Detections(Box::new(d)))
        }
        t if t == POSE.type_name && name == TRUTH.name => from_postcard(payload).map(Data::Truth),
        t if t == POSE.type_name => from_postcard(payload).map(Data::Pose),
        t if t == HEALTH.type_name => from_postcard(payload).map(Data::Health),
        t if t == FEED.type_name => from_postcard(payload).map(Data::Feed),
        t if t == CONTROL.type_name => from_postcard(payload).map(Data::Control),
        "string" | "json" if name == CONFIG.name => std::str::from_utf8(payload)
            .ok()
            .map(|s| Data::Config(s.to_string())),
        "string" | "json" => std::str::from_utf8(payload)
            .ok()
            .map(|s| Data::String(s.to_string())),
        "struct:Pose2d" if payload.len() == 24 => Some(Data::Pose2d(Pose2d::new(
            f64_at(payload, 0).unwrap_or(0.0),
            f64_at(payload, 8).unwrap_or(0.0),
            f64_at(payload, 16).unwrap_or(0.0),
        ))),
        "double" => f64_at(payload, 0).map(Data::Double),
        "int64" => payload
            .get(..8)
            .map(|b| Data::Int64(i64::from_le_bytes(b.try_into().unwrap_or([0; 8])))),
        "int64[]" if payload.len().is_multiple_of(8) => Some(Data::Int64Array(
            payload
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
                .collect(),
        )),
        _ => None,
    };
    phil.unwrap_or_else(other)
}
