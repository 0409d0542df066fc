//! Probe datagrams. A probe is an ordinary `TimeSyncRequest` datagram, so the real gateway
//! answers it exactly as it answers the robot; padding to the requested size is done with more
//! `TimeSyncRequest` messages, the only kind a time-sync datagram may hold.
//!
//! The gateway (and `--serve`, which behaves the same) answers *every* request message with its
//! own reply datagram, so a padded probe draws one real reply (sent first) plus one small reply
//! per padding message. Padding messages carry exchange [`PAD_EXCHANGE`], which no probe uses,
//! and `t1 = 0`, which the rio-client ignores; their replies are counted and dropped.

use phil_wire::{
    DatagramWriter, Header, Kind, MAC_BYTES, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, Reject,
    TeamFilter, TeamKey, TimeSyncReply, TimeSyncRequest, decode_keyed,
};

/// Exchange number of padding messages; real probes count from 1.
pub const PAD_EXCHANGE: u32 = 0;
/// Smallest `--size` accepted: header, CRC and the smallest message. A size below a probe's
/// natural size (about 26 bytes: the exchange number and t1 grow with time) sends it unpadded.
pub const MIN_PROBE_BYTES: usize = phil_wire::frame::HEADER_BYTES + phil_wire::frame::CRC_BYTES + 3;
/// The size of a typical sensor batch from the rio-client (a clock report, an IMU and a drive
/// sample): what the robot actually sends every loop.
pub const DEFAULT_PROBE_BYTES: usize = 96;
/// Largest padding message: tag, a 1-byte exchange and a 10-byte t1.
const MAX_PAD_MESSAGE: usize = 12;
const MIN_PAD_MESSAGE: usize = 3;

/// Encodes probe `exchange` sent at `t1_local_us`, padded to `size_bytes` (or within 2 bytes
/// below it where the exact size cannot be encoded). Returns the datagram.
/// With a team key (`key`), the datagram carries its MAC, counted in the size.
pub fn encode_probe<'a>(
    buf: &'a mut [u8; MAX_DATAGRAM_BYTES],
    key: Option<&'a TeamKey>,
    header: ProbeHeader,
    exchange: u32,
    t1_local_us: u64,
    size_bytes: usize,
) -> &'a [u8] {
    let mut w = DatagramWriter::with_key(
        buf,
        Header {
            version: PROTOCOL_VERSION,
            kind: Kind::TimeSyncRequest,
            team: header.team,
            session_id: header.session_id,
            seq: header.seq,
        },
        key,
    );
    let probe = Message::TimeSyncRequest(TimeSyncRequest {
        exchange,
        t1_robot_us: t1_local_us,
    });
    // An empty datagram always has room for one request.
    let _ = w.push(&probe);
    let used = w.len();
    let target = size_bytes.min(MAX_DATAGRAM_BYTES);
    let mac = if key.is_some() { MAC_BYTES } else { 0 };
    let fill = target.saturating_sub(used + phil_wire::frame::CRC_BYTES + mac);
    if fill >= MIN_PAD_MESSAGE {
        let n = fill.div_ceil(MAX_PAD_MESSAGE);
        for k in 0..n {
            // Spread `fill` evenly: every share is within 3..=12 bytes (see the tests).
            let share = fill / n + usize::from(k < fill % n);
            let pad = Message::TimeSyncRequest(TimeSyncRequest {
                exchange: PAD_EXCHANGE,
                t1_robot_us: filler(share - 2),
            });
            if w.push(&pad).is_err() {
                break;
            }
        }
    }
    w.finish()
}

/// What goes in the header of every probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProbeHeader {
    pub team: u16,
    pub session_id: u32,
    pub seq: u32,
}

/// The smallest u64 whose postcard varint takes `bytes` bytes (1..=10); 0 for 1 byte.
fn filler(bytes: usize) -> u64 {
    match bytes {
        0 | 1 => 0,
        b if b >= 10 => 1 << 63,
        b => 1u64 << (7 * (b - 1)),
    }
}

/// Replies found in one received datagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplyDatagram {
    pub team: u16,
    /// The responder's session (from the reply, equal to the header's for the gateway).
    pub server_session: u32,
    /// The first reply in it (the gateway and `--serve` send one per datagram).
    pub reply: TimeSyncReply,
    /// Further replies in the same datagram (not sent by phil's responders, but legal).
    pub extra_replies: usize,
}

/// Why a received datagram is not a reply.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotAReply {
    Rejected(Reject),
    /// A valid phil datagram of another kind (a pose, health): not for us.
    OtherKind(Kind),
}

/// Decodes a received datagram as a time-sync reply (its MAC verified against `key`, if any).
/// Never panics, for any input.
pub fn parse_reply(
    bytes: &[u8],
    team: TeamFilter,
    key: Option<&TeamKey>,
) -> Result<ReplyDatagram, NotAReply> {
    let d = decode_keyed(bytes, team, key).map_err(NotAReply::Rejected)?;
    if d.header.kind != Kind::TimeSyncReply {
        return Err(NotAReply::OtherKind(d.header.kind));
    }
    let mut replies = d.messages().filter_map(|m| match m {
        Message::TimeSyncReply(r) => Some(r),
        _ => None,
    });
    // decode() guarantees a non-empty body of this kind.
    let first = replies
        .next()
        .ok_or(NotAReply::Rejected(Reject::Malformed))?;
    Ok(ReplyDatagram {
        team: d.header.team,
        server_session: first.server_session,
        reply: first,
        extra_replies: replies.count(),
    })
}

/// The team filter a prober or responder uses: 0 accepts any team (as the gateway's `team = 0`).
pub fn team_filter(team: u16) -> TeamFilter {
    if team == 0 {
        TeamFilter::Any
    } else {
        TeamFilter::Only(team)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::decode;

    const H: ProbeHeader = ProbeHeader {
        team: 0,
        session_id: 0xABCD_1234,
        seq: 7,
    };

    #[test]
    fn probes_are_padded_to_the_exact_size() {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        // t1 values of every varint width; exchanges small and large.
        for t1 in [1u64, 300, 5_000_000_000, u64::MAX] {
            for exchange in [1u32, 200, 70_000, u32::MAX] {
                let natural = encode_probe(&mut buf, None, H, exchange, t1, 0).len();
                for size in natural..=MAX_DATAGRAM_BYTES {
                    let d = encode_probe(&mut buf, None, H, exchange, t1, size);
                    let short = size - d.len();
                    assert!(
                        short == 0 || (short <= 2 && size - natural <= 2),
                        "size {size}: got {} (natural {natural})",
                        d.len()
                    );
                    let dg = decode(d, TeamFilter::Any).expect("valid");
                    let msgs: Vec<_> = dg.messages().collect();
                    assert_eq!(
                        msgs[0],
                        Message::TimeSyncRequest(TimeSyncRequest {
                            exchange,
                            t1_robot_us: t1
                        })
                    );
                    assert!(msgs[1..].iter().all(|m| matches!(
                        m,
                        Message::TimeSyncRequest(r) if r.exchange == PAD_EXCHANGE
                    )));
                }
            }
        }
        // Below the natural size: unpadded, a single message.
        let d = encode_probe(&mut buf, None, H, 5, 5_000_000_000, MIN_PROBE_BYTES);
        assert_eq!(decode(d, TeamFilter::Any).unwrap().messages().count(), 1);
    }

    #[test]
    fn replies_are_parsed_and_garbage_is_refused() {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let reply = TimeSyncReply {
            exchange: 3,
            t1_robot_us: 10,
            t2_coproc_us: 20,
            t3_coproc_us: 25,
            server_session: 99,
        };
        let d = phil_wire::encode_one(&mut buf, 1234, 99, 0, &Message::TimeSyncReply(reply))
            .unwrap()
            .to_vec();
        let r = parse_reply(&d, TeamFilter::Any, None).unwrap();
        assert_eq!((r.reply, r.team, r.extra_replies), (reply, 1234, 0));
        assert_eq!(
            parse_reply(&d, team_filter(254), None),
            Err(NotAReply::Rejected(Reject::WrongTeam))
        );
        let probe = encode_probe(&mut buf, None, H, 1, 5, 96).to_vec();
        assert_eq!(
            parse_reply(&probe, TeamFilter::Any, None),
            Err(NotAReply::OtherKind(Kind::TimeSyncRequest))
        );
        for junk in [&b""[..], b"PH", &[0xFFu8; 40], &d[..d.len() - 1]] {
            assert!(parse_reply(junk, TeamFilter::Any, None).is_err());
        }
    }

    #[test]
    fn a_keyed_probe_keeps_its_size_and_only_a_keyed_reply_parses() {
        let key = TeamKey::from_passphrase("probe test key");
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let d = encode_probe(&mut buf, Some(&key), H, 1, 5, 96).to_vec();
        assert!((94..=96).contains(&d.len()), "{}", d.len());
        assert!(decode_keyed(&d, TeamFilter::Any, Some(&key)).is_ok());
        let reply = TimeSyncReply {
            exchange: 1,
            t1_robot_us: 5,
            t2_coproc_us: 6,
            t3_coproc_us: 7,
            server_session: 99,
        };
        let header = Header {
            version: PROTOCOL_VERSION,
            kind: Kind::TimeSyncReply,
            team: 1234,
            session_id: 99,
            seq: 0,
        };
        let msg = Message::TimeSyncReply(reply);
        let keyed = phil_wire::encode_one_keyed(&mut buf, Some(&key), header, &msg)
            .unwrap()
            .to_vec();
        assert_eq!(
            parse_reply(&keyed, TeamFilter::Any, Some(&key))
                .unwrap()
                .reply,
            reply
        );
        assert_eq!(
            parse_reply(&keyed, TeamFilter::Any, None),
            Err(NotAReply::Rejected(Reject::Unauthenticated))
        );
        let plain = phil_wire::encode_one(&mut buf, 1234, 99, 0, &msg)
            .unwrap()
            .to_vec();
        assert_eq!(
            parse_reply(&plain, TeamFilter::Any, Some(&key)),
            Err(NotAReply::Rejected(Reject::Unauthenticated))
        );
    }
}
