//! UDP datagram framing.
//!
//! ```text
//! offset  size  field
//! 0       2     magic "PH"
//! 2       1     protocol version (PROTOCOL_VERSION)
//! 3       1     kind (Kind); bit 7 set: the datagram carries a team-key MAC
//! 4       2     team number, little-endian
//! 6       4     session id, little-endian (random, chosen when the sender started)
//! 10      4     sequence number, little-endian (per session, +1 per datagram)
//! 14      n     body: one or more postcard-encoded `Message`s, back to back
//! 14+n    4     CRC-32 (ISO-HDLC) of bytes 0..14+n, little-endian
//! 18+n    32    only with bit 7 of kind: keyed BLAKE3 of bytes 0..18+n (the team key's MAC)
//! ```
//!
//! The team key is optional, and set on both sides (robot and co-processor) or neither. With a
//! key, a receiver takes only datagrams whose MAC verifies (compared in constant time); without
//! one, it refuses keyed datagrams, so a one-sided key shows up as counted rejections
//! ([`Reject::Unauthenticated`]) instead of silently working half-way.
//!
//! The header is fixed-layout (not postcard) so that a receiver can check the version before it
//! tries to understand the body. Encoding and decoding never allocate.

use crate::messages::{Kind, Message};

/// The first two bytes of every phil datagram.
pub const MAGIC: [u8; 2] = *b"PH";
/// The protocol version this build speaks; a datagram with another is rejected
/// ([`Reject::BadVersion`]), so both sides must run builds of the same version.
pub const PROTOCOL_VERSION: u8 = 4;
/// Datagrams stay under a typical path MTU, fragment-free on the robot network.
pub const MAX_DATAGRAM_BYTES: usize = 1200;
/// Size of the fixed header (see the module docs' layout).
pub const HEADER_BYTES: usize = 14;
/// Size of the CRC-32 after the body.
pub const CRC_BYTES: usize = 4;
/// The team-key MAC, when there is one.
pub const MAC_BYTES: usize = 32;
/// Bit 7 of the kind byte: a MAC follows the CRC.
const KEYED: u8 = 0x80;

/// A team's shared secret for the datagram MAC, derived from the passphrase both sides are
/// configured with.
#[derive(Clone, PartialEq, Eq)]
pub struct TeamKey([u8; 32]);

impl TeamKey {
    /// The shortest passphrase phil's configs accept (a long random one is best).
    pub const MIN_PASSPHRASE_CHARS: usize = 8;

    /// The key of a passphrase (any length; configs require [`Self::MIN_PASSPHRASE_CHARS`]).
    pub fn from_passphrase(passphrase: &str) -> TeamKey {
        TeamKey(blake3::derive_key(
            "phil 2027 datagram MAC team key",
            passphrase.as_bytes(),
        ))
    }

    fn mac(&self, bytes: &[u8]) -> blake3::Hash {
        blake3::keyed_hash(&self.0, bytes)
    }
}

impl core::fmt::Debug for TeamKey {
    /// Never prints the key.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("TeamKey(…)")
    }
}

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The fixed datagram header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Protocol version; senders write [`PROTOCOL_VERSION`].
    pub version: u8,
    /// What the body carries. On the wire, bit 7 of this byte marks a keyed datagram; it is not
    /// part of the kind.
    pub kind: Kind,
    /// The sender's FRC team number.
    pub team: u16,
    /// Random id the sender chose when it started: a new one means a restarted sender.
    pub session_id: u32,
    /// Datagram counter within the session, +1 per datagram.
    pub seq: u32,
}

/// Why a datagram was rejected. Every rejection is counted by reason; see [`RejectCounters`].
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// Shorter than a header plus CRC.
    Truncated = 0,
    /// Longer than [`MAX_DATAGRAM_BYTES`].
    Oversized = 1,
    /// Does not start with "PH": not ours.
    BadMagic = 2,
    /// A protocol version we do not speak.
    BadVersion = 3,
    /// Sent by (or to) a different team.
    WrongTeam = 4,
    /// CRC mismatch: corrupted in transit.
    BadCrc = 5,
    /// Unknown kind byte.
    UnknownKind = 6,
    /// The body is not a sequence of valid messages, is empty, or holds a message of another kind.
    Malformed = 7,
    /// Samples from a client session that is not the robot's (another program on the network
    /// with the same team number, or a new robot program before it has taken over): dropped.
    NotTheRobot = 8,
    /// The team key's MAC is missing, wrong, or present while this side has no key.
    Unauthenticated = 9,
}

impl Reject {
    /// Number of reasons: the length of every per-reason array.
    pub const COUNT: usize = 10;
    /// Every reason, in discriminant order (`ALL[r as usize] == r`).
    pub const ALL: [Reject; Reject::COUNT] = [
        Reject::Truncated,
        Reject::Oversized,
        Reject::BadMagic,
        Reject::BadVersion,
        Reject::WrongTeam,
        Reject::BadCrc,
        Reject::UnknownKind,
        Reject::Malformed,
        Reject::NotTheRobot,
        Reject::Unauthenticated,
    ];

    /// The reason in snake_case, as `Display` prints it.
    pub fn name(self) -> &'static str {
        match self {
            Reject::Truncated => "truncated",
            Reject::Oversized => "oversized",
            Reject::BadMagic => "bad_magic",
            Reject::BadVersion => "bad_version",
            Reject::WrongTeam => "wrong_team",
            Reject::BadCrc => "bad_crc",
            Reject::UnknownKind => "unknown_kind",
            Reject::Malformed => "malformed",
            Reject::NotTheRobot => "not_the_robot",
            Reject::Unauthenticated => "unauthenticated",
        }
    }
}

impl core::fmt::Display for Reject {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Rejections counted by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RejectCounters {
    /// Rejections per reason, indexed by `Reject as usize`.
    pub by_reason: [u32; Reject::COUNT],
}

impl RejectCounters {
    /// Counts one rejection (saturating).
    pub fn record(&mut self, reason: Reject) {
        let c = &mut self.by_reason[reason as usize];
        *c = c.saturating_add(1);
    }

    /// Rejections for `reason` so far.
    pub fn get(&self, reason: Reject) -> u32 {
        self.by_reason[reason as usize]
    }

    /// Rejections for all reasons together.
    pub fn total(&self) -> u64 {
        self.by_reason.iter().map(|&c| c as u64).sum()
    }
}

/// Why [`DatagramWriter::push`] refused a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PushError {
    /// No room left: send this datagram and start a new one.
    Full,
    /// The message belongs in a datagram of another [`Kind`].
    WrongKind,
}

/// Builds one datagram in a caller-owned buffer, without allocating.
pub struct DatagramWriter<'a> {
    buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
    /// Seals the datagram at [`Self::finish`]; room for its MAC is kept free.
    key: Option<&'a TeamKey>,
    len: usize,
    kind: Kind,
    messages: usize,
}

impl<'a> DatagramWriter<'a> {
    /// A datagram without a team key.
    pub fn new(buf: &'a mut [u8; MAX_DATAGRAM_BYTES], header: Header) -> Self {
        Self::with_key(buf, header, None)
    }

    /// A datagram sealed with `key` (if any) when finished: its MAC's room is kept free.
    pub fn with_key(
        buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
        header: Header,
        key: Option<&'a TeamKey>,
    ) -> Self {
        buf[0..2].copy_from_slice(&MAGIC);
        buf[2] = header.version;
        buf[3] = header.kind as u8;
        buf[4..6].copy_from_slice(&header.team.to_le_bytes());
        buf[6..10].copy_from_slice(&header.session_id.to_le_bytes());
        buf[10..14].copy_from_slice(&header.seq.to_le_bytes());
        Self {
            buf,
            key,
            len: HEADER_BYTES,
            kind: header.kind,
            messages: 0,
        }
    }

    /// Appends a message, or refuses it and leaves the datagram as it was.
    pub fn push(&mut self, msg: &Message) -> Result<(), PushError> {
        if msg.kind() != self.kind {
            return Err(PushError::WrongKind);
        }
        let room = MAX_DATAGRAM_BYTES - CRC_BYTES - self.mac_bytes();
        match postcard::to_slice(msg, &mut self.buf[self.len..room]) {
            Ok(written) => {
                self.len += written.len();
                self.messages += 1;
                Ok(())
            }
            Err(_) => Err(PushError::Full),
        }
    }

    /// Bytes written so far: the header and the messages (no CRC or MAC yet).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Messages pushed so far.
    pub fn message_count(&self) -> usize {
        self.messages
    }

    /// No message pushed yet.
    pub fn is_empty(&self) -> bool {
        self.messages == 0
    }

    /// Bytes the next message can use.
    pub fn remaining(&self) -> usize {
        MAX_DATAGRAM_BYTES - CRC_BYTES - self.mac_bytes() - self.len
    }

    fn mac_bytes(&self) -> usize {
        if self.key.is_some() { MAC_BYTES } else { 0 }
    }

    /// Appends the CRC and, with a team key, marks the datagram keyed and appends its MAC;
    /// returns the finished datagram.
    pub fn finish(self) -> &'a [u8] {
        let key = self.key;
        if key.is_some() {
            self.buf[3] |= KEYED;
        }
        let crc = CRC32.checksum(&self.buf[..self.len]);
        let mut end = self.len + CRC_BYTES;
        self.buf[self.len..end].copy_from_slice(&crc.to_le_bytes());
        if let Some(key) = key {
            let mac = key.mac(&self.buf[..end]);
            self.buf[end..end + MAC_BYTES].copy_from_slice(mac.as_bytes());
            end += MAC_BYTES;
        }
        &self.buf[..end]
    }
}

/// Encodes a datagram holding a single message.
pub fn encode_one<'a>(
    buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
    team: u16,
    session_id: u32,
    seq: u32,
    msg: &Message,
) -> Result<&'a [u8], PushError> {
    let mut w = DatagramWriter::new(
        buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: msg.kind(),
            team,
            session_id,
            seq,
        },
    );
    w.push(msg)?;
    Ok(w.finish())
}

/// [`encode_one`], sealed with the team key when there is one.
pub fn encode_one_keyed<'a>(
    buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
    key: Option<&'a TeamKey>,
    header: Header,
    msg: &Message,
) -> Result<&'a [u8], PushError> {
    let mut w = DatagramWriter::with_key(buf, header, key);
    w.push(msg)?;
    Ok(w.finish())
}

/// A validated datagram, borrowing the received bytes.
#[derive(Clone, Copy, Debug)]
pub struct Datagram<'a> {
    /// The validated header.
    pub header: Header,
    body: &'a [u8],
}

impl<'a> Datagram<'a> {
    /// The messages, in the order they were pushed. The body was fully checked by [`decode`],
    /// so this yields every message.
    pub fn messages(&self) -> Messages<'a> {
        Messages { rest: self.body }
    }
}

/// Iterator over the messages of a [`Datagram`].
pub struct Messages<'a> {
    rest: &'a [u8],
}

impl Iterator for Messages<'_> {
    type Item = Message;
    fn next(&mut self) -> Option<Message> {
        if self.rest.is_empty() {
            return None;
        }
        match postcard::take_from_bytes::<Message>(self.rest) {
            Ok((msg, rest)) => {
                self.rest = rest;
                Some(msg)
            }
            Err(_) => {
                self.rest = &[];
                None
            }
        }
    }
}

/// Which team's datagrams to accept.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeamFilter {
    /// Any team number (a gateway configured with team 0, tools that listen to any robot).
    Any,
    /// Only this team number's; others are [`Reject::WrongTeam`].
    Only(u16),
}

/// Validates a received datagram without a team key: size, magic, version, CRC, team, kind, and
/// that the body is a non-empty sequence of messages of the header's kind. Never panics, for
/// any input.
pub fn decode(bytes: &[u8], team: TeamFilter) -> Result<Datagram<'_>, Reject> {
    decode_keyed(bytes, team, None)
}

/// [`decode`] with the receiver's team key, if it has one: then only datagrams whose MAC
/// verifies pass; without one, keyed datagrams are refused.
pub fn decode_keyed<'a>(
    bytes: &'a [u8],
    team: TeamFilter,
    key: Option<&TeamKey>,
) -> Result<Datagram<'a>, Reject> {
    if bytes.len() > MAX_DATAGRAM_BYTES {
        return Err(Reject::Oversized);
    }
    if bytes.len() < HEADER_BYTES + CRC_BYTES {
        return Err(Reject::Truncated);
    }
    if bytes[0..2] != MAGIC {
        return Err(Reject::BadMagic);
    }
    if bytes[2] != PROTOCOL_VERSION {
        return Err(Reject::BadVersion);
    }
    let keyed = bytes[3] & KEYED != 0;
    let bytes = match (keyed, key) {
        (false, None) => bytes,
        (true, Some(key)) => {
            if bytes.len() < HEADER_BYTES + CRC_BYTES + MAC_BYTES {
                return Err(Reject::Truncated);
            }
            let (signed, mac) = bytes.split_at(bytes.len() - MAC_BYTES);
            let mut got = [0u8; MAC_BYTES];
            got.copy_from_slice(mac);
            // blake3::Hash's equality is constant time.
            if key.mac(signed) != blake3::Hash::from(got) {
                return Err(Reject::Unauthenticated);
            }
            signed
        }
        _ => return Err(Reject::Unauthenticated),
    };
    let (payload, crc_bytes) = bytes.split_at(bytes.len() - CRC_BYTES);
    let crc = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    if CRC32.checksum(payload) != crc {
        return Err(Reject::BadCrc);
    }
    let team_no = u16::from_le_bytes([bytes[4], bytes[5]]);
    if let TeamFilter::Only(t) = team
        && t != team_no
    {
        return Err(Reject::WrongTeam);
    }
    let kind = Kind::from_u8(bytes[3] & !KEYED).ok_or(Reject::UnknownKind)?;
    let header = Header {
        version: bytes[2],
        kind,
        team: team_no,
        session_id: u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]),
        seq: u32::from_le_bytes([bytes[10], bytes[11], bytes[12], bytes[13]]),
    };
    let body = &payload[HEADER_BYTES..];
    if body.is_empty() {
        return Err(Reject::Malformed);
    }
    let mut rest = body;
    while !rest.is_empty() {
        match postcard::take_from_bytes::<Message>(rest) {
            Ok((msg, r)) if msg.kind() == kind => rest = r,
            _ => return Err(Reject::Malformed),
        }
    }
    Ok(Datagram { header, body })
}
