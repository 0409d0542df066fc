//! phil's robot-network tools, light enough to cross-build for the roboRIO and the SystemCore
//! (the wire format and the robot-side clock estimator, nothing of the co-processor service):
//!
//! - `phil-latency` ([`latency`]): the link and the clock offset between two machines, measured
//!   with phil's own time-sync datagrams;
//! - `phil-netem` ([`netem`]): a UDP relay that impairs a link (delay, jitter, loss, duplicates,
//!   reordering, blackouts, corruption), for rehearsing a bad network at the desk.

pub mod latency;
pub mod netem;
