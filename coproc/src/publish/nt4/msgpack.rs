//! NT4 binary frames: a WebSocket binary frame holds one or more MessagePack arrays
//! `[id, timestamp_us, type, value]` (id = publisher id client→server, topic id server→client,
//! −1 for time sync; timestamps on the server's clock).
//!
//! Encoding writes exactly the subset NT4 defines. Decoding never panics and never trusts a length
//! the frame cannot hold: anything malformed is an [`DecodeError`] the caller counts.

use rmp::Marker;

/// NT4 data type ids (the third array element) and their type strings. The whole table, though
/// phil publishes only some of the types.
#[allow(dead_code)]
pub mod ty {
    pub const BOOLEAN: u8 = 0;
    pub const DOUBLE: u8 = 1;
    pub const INT: u8 = 2;
    pub const FLOAT: u8 = 3;
    pub const STRING: u8 = 4;
    /// `raw`, and every raw-encoded type string (`struct:…`, `structschema`, `msgpack`, …).
    pub const RAW: u8 = 5;
    pub const BOOLEAN_ARRAY: u8 = 16;
    pub const DOUBLE_ARRAY: u8 = 17;
    pub const INT_ARRAY: u8 = 18;
    pub const FLOAT_ARRAY: u8 = 19;
    pub const STRING_ARRAY: u8 = 20;
}

/// A value phil publishes.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Bool(bool),
    Double(f64),
    Int(i64),
    Str(String),
    Raw(Vec<u8>),
    DoubleArray(Vec<f64>),
}

impl Value {
    pub fn type_id(&self) -> u8 {
        match self {
            Value::Bool(_) => ty::BOOLEAN,
            Value::Double(_) => ty::DOUBLE,
            Value::Int(_) => ty::INT,
            Value::Str(_) => ty::STRING,
            Value::Raw(_) => ty::RAW,
            Value::DoubleArray(_) => ty::DOUBLE_ARRAY,
        }
    }
}

/// Appends one message `[id, timestamp_us, type, value]` to `out`.
pub fn encode(out: &mut Vec<u8>, id: i64, timestamp_us: u64, value: &Value) {
    // Writes into a Vec cannot fail.
    let _ = rmp::encode::write_array_len(out, 4);
    let _ = rmp::encode::write_sint(out, id);
    let _ = rmp::encode::write_uint(out, timestamp_us);
    let _ = rmp::encode::write_uint(out, value.type_id() as u64);
    match value {
        Value::Bool(b) => {
            let _ = rmp::encode::write_bool(out, *b);
        }
        Value::Double(v) => {
            let _ = rmp::encode::write_f64(out, *v);
        }
        Value::Int(v) => {
            let _ = rmp::encode::write_sint(out, *v);
        }
        Value::Str(s) => {
            let _ = rmp::encode::write_str(out, s);
        }
        Value::Raw(b) => {
            let _ = rmp::encode::write_bin(out, b);
        }
        Value::DoubleArray(a) => {
            let _ = rmp::encode::write_array_len(out, a.len() as u32);
            for v in a {
                let _ = rmp::encode::write_f64(out, *v);
            }
        }
    }
}

/// The time-sync request: `[-1, 0, int, client time]`.
pub fn encode_time_request(out: &mut Vec<u8>, local_us: u64) {
    encode(out, -1, 0, &Value::Int(local_us as i64));
}

/// One decoded message. Only what a publishing client needs is kept: the value is reduced to
/// an integer when it is one (time-sync replies carry the client's time as int or double).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Message {
    pub id: i64,
    pub timestamp_us: u64,
    pub type_id: u8,
    /// The value, if it is a number (ints as-is, floats truncated); `None` for other types.
    pub number: Option<i64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// The frame ends inside a message.
    Truncated,
    /// A message is not a 4-element array, or an element has the wrong MessagePack type.
    NotAMessage,
    /// Nesting deeper than NT4 values ever go.
    TooDeep,
}

/// Decodes every message of one binary frame.
pub fn decode_frame(mut bytes: &[u8]) -> Result<Vec<Message>, DecodeError> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        out.push(decode_message(&mut bytes)?);
    }
    Ok(out)
}

fn decode_message(r: &mut &[u8]) -> Result<Message, DecodeError> {
    match marker(r)? {
        Marker::FixArray(4) => {}
        Marker::Array16 if take_uint(r, 2)? == 4 => {}
        Marker::Array32 if take_uint(r, 4)? == 4 => {}
        _ => return Err(DecodeError::NotAMessage),
    }
    let id = match read_number(r)? {
        Number::Int(i) => i,
        _ => return Err(DecodeError::NotAMessage),
    };
    let timestamp_us = match read_number(r)? {
        Number::Int(i) if i >= 0 => i as u64,
        _ => return Err(DecodeError::NotAMessage),
    };
    let type_id = match read_number(r)? {
        Number::Int(i) if (0..=255).contains(&i) => i as u8,
        _ => return Err(DecodeError::NotAMessage),
    };
    let number = match read_number(r)? {
        Number::Int(i) => Some(i),
        Number::Float(f) if f.is_finite() => Some(f as i64),
        _ => None,
    };
    Ok(Message {
        id,
        timestamp_us,
        type_id,
        number,
    })
}

enum Number {
    Int(i64),
    Float(f64),
    /// Any other value, skipped.
    Other,
}

fn marker(r: &mut &[u8]) -> Result<Marker, DecodeError> {
    let (&b, rest) = r.split_first().ok_or(DecodeError::Truncated)?;
    *r = rest;
    Ok(Marker::from_u8(b))
}

fn take<'a>(r: &mut &'a [u8], n: usize) -> Result<&'a [u8], DecodeError> {
    if r.len() < n {
        return Err(DecodeError::Truncated);
    }
    let (head, rest) = r.split_at(n);
    *r = rest;
    Ok(head)
}

/// A big-endian unsigned integer of `n` ≤ 8 bytes.
fn take_uint(r: &mut &[u8], n: usize) -> Result<u64, DecodeError> {
    Ok(take(r, n)?
        .iter()
        .fold(0u64, |acc, &b| (acc << 8) | b as u64))
}

/// Reads one value: numbers are returned, anything else is skipped.
fn read_number(r: &mut &[u8]) -> Result<Number, DecodeError> {
    let m = marker(r)?;
    Ok(match m {
        Marker::FixPos(v) => Number::Int(v as i64),
        Marker::FixNeg(v) => Number::Int(v as i64),
        Marker::U8 => Number::Int(take_uint(r, 1)? as i64),
        Marker::U16 => Number::Int(take_uint(r, 2)? as i64),
        Marker::U32 => Number::Int(take_uint(r, 4)? as i64),
        Marker::U64 => match i64::try_from(take_uint(r, 8)?) {
            Ok(v) => Number::Int(v),
            Err(_) => Number::Other,
        },
        Marker::I8 => Number::Int(take_uint(r, 1)? as u8 as i8 as i64),
        Marker::I16 => Number::Int(take_uint(r, 2)? as u16 as i16 as i64),
        Marker::I32 => Number::Int(take_uint(r, 4)? as u32 as i32 as i64),
        Marker::I64 => Number::Int(take_uint(r, 8)? as i64),
        Marker::F32 => Number::Float(f32::from_bits(take_uint(r, 4)? as u32) as f64),
        Marker::F64 => Number::Float(f64::from_bits(take_uint(r, 8)?)),
        other => {
            skip_rest(r, other, 0)?;
            Number::Other
        }
    })
}

/// Skips the body of a value whose marker was already read.
fn skip_rest(r: &mut &[u8], m: Marker, depth: u32) -> Result<(), DecodeError> {
    if depth > 4 {
        return Err(DecodeError::TooDeep);
    }
    let skip = |r: &mut &[u8], n: u64| -> Result<(), DecodeError> {
        take(r, usize::try_from(n).map_err(|_| DecodeError::Truncated)?).map(|_| ())
    };
    let items = |r: &mut &[u8], n: u64, per: u64| -> Result<(), DecodeError> {
        // Every element takes at least one byte: a count the frame cannot hold is truncation,
        // found before looping over it.
        if n.saturating_mul(per) > r.len() as u64 {
            return Err(DecodeError::Truncated);
        }
        for _ in 0..n * per {
            let m = marker(r)?;
            skip_rest(r, m, depth + 1)?;
        }
        Ok(())
    };
    match m {
        Marker::Null | Marker::True | Marker::False | Marker::FixPos(_) | Marker::FixNeg(_) => {
            Ok(())
        }
        Marker::U8 | Marker::I8 => skip(r, 1),
        Marker::U16 | Marker::I16 => skip(r, 2),
        Marker::U32 | Marker::I32 | Marker::F32 => skip(r, 4),
        Marker::U64 | Marker::I64 | Marker::F64 => skip(r, 8),
        Marker::FixStr(n) => skip(r, n as u64),
        Marker::Str8 | Marker::Bin8 => {
            let n = take_uint(r, 1)?;
            skip(r, n)
        }
        Marker::Str16 | Marker::Bin16 => {
            let n = take_uint(r, 2)?;
            skip(r, n)
        }
        Marker::Str32 | Marker::Bin32 => {
            let n = take_uint(r, 4)?;
            skip(r, n)
        }
        Marker::FixArray(n) => items(r, n as u64, 1),
        Marker::Array16 => {
            let n = take_uint(r, 2)?;
            items(r, n, 1)
        }
        Marker::Array32 => {
            let n = take_uint(r, 4)?;
            items(r, n, 1)
        }
        Marker::FixMap(n) => items(r, n as u64, 2),
        Marker::Map16 => {
            let n = take_uint(r, 2)?;
            items(r, n, 2)
        }
        Marker::Map32 => {
            let n = take_uint(r, 4)?;
            items(r, n, 2)
        }
        Marker::FixExt1 => skip(r, 2),
        Marker::FixExt2 => skip(r, 3),
        Marker::FixExt4 => skip(r, 5),
        Marker::FixExt8 => skip(r, 9),
        Marker::FixExt16 => skip(r, 17),
        Marker::Ext8 => {
            let n = take_uint(r, 1)?;
            skip(r, n + 1)
        }
        Marker::Ext16 => {
            let n = take_uint(r, 2)?;
            skip(r, n + 1)
        }
        Marker::Ext32 => {
            let n = take_uint(r, 4)?;
            skip(r, n + 1)
        }
        Marker::Reserved => Err(DecodeError::NotAMessage),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_example_double() {
        // The spec's example: id 50, t = 2 min, double 0.1234 is 17 bytes.
        let mut out = Vec::new();
        encode(&mut out, 50, 120_000_000, &Value::Double(0.1234));
        assert_eq!(
            out,
            [
                0x94, 0x32, 0xCE, 0x07, 0x27, 0x0E, 0x00, 0x01, 0xCB, 0x3F, 0xBF, 0x97, 0x24, 0x74,
                0x53, 0x8E, 0xF3
            ]
        );
    }

    #[test]
    fn round_trip_several_messages_in_one_frame() {
        let mut out = Vec::new();
        encode_time_request(&mut out, 123_456_789);
        encode(&mut out, 3, 7, &Value::Raw(vec![1, 2, 3]));
        encode(&mut out, 4, 8, &Value::DoubleArray(vec![1.0, -2.5]));
        encode(&mut out, 5, 9, &Value::Str("Field2d".into()));
        encode(&mut out, 6, 10, &Value::Bool(true));
        encode(&mut out, 7, 11, &Value::Int(-40));
        let m = decode_frame(&out).unwrap();
        assert_eq!(m.len(), 6);
        assert_eq!(
            m[0],
            Message {
                id: -1,
                timestamp_us: 0,
                type_id: ty::INT,
                number: Some(123_456_789)
            }
        );
        assert_eq!((m[1].id, m[1].timestamp_us, m[1].type_id), (3, 7, ty::RAW));
        assert_eq!(m[2].type_id, ty::DOUBLE_ARRAY);
        assert_eq!(m[4].number, None);
        assert_eq!(m[5].number, Some(-40));
    }

    #[test]
    fn malformed_frames_are_errors_not_panics() {
        let mut good = Vec::new();
        encode(&mut good, 1, 2, &Value::DoubleArray(vec![1.0; 8]));
        // Every truncation of a valid frame.
        for n in 1..good.len() {
            assert!(decode_frame(&good[..n]).is_err(), "prefix {n}");
        }
        // Not an array, wrong arity, absurd lengths, deep nesting.
        assert_eq!(decode_frame(&[0x01]), Err(DecodeError::NotAMessage));
        assert_eq!(
            decode_frame(&[0x93, 1, 2, 3]),
            Err(DecodeError::NotAMessage)
        );
        assert!(decode_frame(&[0x94, 1, 2, 5, 0xC6, 0xFF, 0xFF, 0xFF, 0xFF]).is_err());
        assert!(decode_frame(&[0x94, 1, 2, 17, 0xDD, 0xFF, 0xFF, 0xFF, 0xFF]).is_err());
        assert!(decode_frame(&[0x94, 1, 2, 17, 0x91, 0x91, 0x91, 0x91, 0x91, 0x91, 0x91]).is_err());
        assert_eq!(
            decode_frame(&[0x94, 0xA1, b'x', 2, 3, 4]),
            Err(DecodeError::NotAMessage)
        );
        assert!(
            decode_frame(&[0x94, 1, 0xFF, 3, 4]).is_err(),
            "negative timestamp"
        );
        // Arbitrary bytes never panic.
        let mut x: u32 = 0x1234_5678;
        for _ in 0..20_000 {
            let len = (x % 24) as usize;
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            let _ = decode_frame(&bytes);
        }
    }
}
