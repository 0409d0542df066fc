//! # phil-recording
//!
//! phil's recordings: everything that flows through the co-processor service, in one WPILib
//! DataLog file (`.wpilog`) that AdvantageScope opens beside the robot's own logs, and that
//! `phil-eval` replays through the filter exactly as live.
//!
//! - [`datalog`]: the DataLog format itself (writer, and a reader that tolerates a file cut
//!   short by a killed writer), written against its spec (wpiutil `doc/datalog.adoc`). The
//!   Rust crates for it (`wpilog`, `wpilog-rs`, 2023) are barely documented and run their own
//!   daemon thread; the format is small.
//! - [`RecordingWriter`]: phil's values into records; [`FileSink`]: the files on disk (size cap,
//!   rotation, flushes, disk errors counted, never a corrupt file).
//! - [`Recording`]: a file read back, record by record, typed ([`Data`]).
//!
//! ## Schema
//!
//! Every timestamp is on the co-processor clock (µs, `CLOCK_MONOTONIC`): a sample's or pose's
//! own stamp, the recorder's time for the rest. The phil entries store each message as its
//! postcard bytes (exact: every f64 round-trips bit for bit); their type string names the
//! `phil_wire` type:
//!
//! | entry | type | what |
//! |---|---|---|
//! | `/phil/config` | `string` | the effective config (TOML), first record of every file |
//! | `/phil/imu` | `phil.wire.ImuSample` | IMU samples from the gateway |
//! | `/phil/drive` | `phil.wire.DriveSample` | drive samples from the gateway |
//! | `/phil/set_pose` | `phil.wire.SetPose` | pose resets |
//! | `/phil/vision` | `phil.wire.VisionFix` | camera fixes on their way to fusion |
//! | `/phil/camera/detections` | `phil.wire.TagDetections` | each frame's tags, corners, fix |
//! | `/phil/pose` | `phil.wire.PoseEstimate` | fused poses as published |
//! | `/phil/health` | `phil.wire.ServiceHealth` | service health |
//! | `/phil/fusion/feed` | `phil.wire.FusionFeed` | what fusion fed its filter, round by round |
//! | `/phil/sim/truth` | `phil.wire.PoseEstimate` | the simulator's truth (demo) |
//! | `/phil/record/control` | `phil.wire.RecordControl` | the robot's start/stop requests |
//!
//! Views for AdvantageScope (derived, not needed for replay): `/phil/view/pose`,
//! `/phil/view/truth`, `/phil/view/vision` (`struct:Pose2d`, schemas under
//! `/.schema/struct:Pose2d`, `…Translation2d`, `…Rotation2d`), `/phil/view/pose_latency_ms`,
//! `/phil/view/imu_yaw_rad` (`double`), `/phil/view/tag_ids` (`int64[]`) and
//! `/phil/view/health/*` (`int64`).
//!
//! ## Reading
//!
//! ```no_run
//! use phil_recording::{Data, Recording};
//! let rec = Recording::open("phil-1766000000-auto.wpilog")?;
//! for r in &rec.records {
//!     if let Data::Pose(p) = &r.data {
//!         println!("{} µs: {:?}", r.t_us, p.pose);
//!     }
//! }
//! # Ok::<(), phil_recording::ReadError>(())
//! ```

pub mod datalog;
mod files;
mod recording;
mod schema;
mod writer;

pub use files::{FILE_EXTENSION, FILE_PREFIX, FileOptions, FileSink, SinkStats};
pub use recording::{ReadError, Record, Recording};
pub use schema::{Data, EntryDef, STRUCT_SCHEMA_TYPE, STRUCT_SCHEMAS, entries, pack_pose2d};
pub use writer::RecordingWriter;
