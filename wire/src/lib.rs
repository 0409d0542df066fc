//! # phil-wire
//!
//! The one definition of every message phil sends, and the UDP framing around them.
//!
//! - [`messages`]: sensor samples (IMU, drive), camera fixes, pose resets, the clock report and
//!   time sync, the fused pose, service health with fusion's counters, and the co-processor's
//!   internal messages (the client's endpoint, a camera frame's tag detections). The iceoryx2
//!   payloads are `#[repr(C)]` and `Copy`, so with the `iceoryx2` feature the very same types
//!   are zero-copy iceoryx2 payloads on the co-processor.
//! - [`frame`]: a fixed 14-byte header (magic, version, kind, team, session, sequence), a body of
//!   postcard-encoded messages, a CRC-32 and, with a team key, a keyed-BLAKE3 MAC.
//!   [`frame::decode`] never panics and names why it rejected a datagram.
//! - [`frc`]: FRC network conventions (team numbers and addresses, the default port).
//! - `clock` (feature `std`): `clock::monotonic_us`, the clock every phil timestamp is on.
//!
//! `no_std` and allocation-free (but for the `std` feature's clock), so the roboRIO client can
//! encode in its hot path.
#![no_std]
#![warn(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

#[cfg(feature = "std")]
pub mod clock;
pub mod frame;
pub mod frc;
pub mod messages;

pub use frame::{
    Datagram, DatagramWriter, Header, MAC_BYTES, MAX_DATAGRAM_BYTES, PROTOCOL_VERSION, PushError,
    Reject, RejectCounters, TeamFilter, TeamKey, decode, decode_keyed, encode_one,
    encode_one_keyed,
};
pub use messages::*;
