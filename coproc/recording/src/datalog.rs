//! WPILib's DataLog format (`.wpilog`), written against its spec (wpiutil `doc/datalog.adoc`):
//!
//! - header: `WPILOG`, version `0x0100` (1.0) as u16 LE, u32 LE length of an extra header
//!   string, the string (UTF-8);
//! - then records: one header byte whose bits 0–1, 2–3 and 4–6 hold (length − 1) of the entry
//!   ID (1–4 bytes), payload size (1–4 bytes) and timestamp (1–8 bytes), then those three
//!   little-endian integers, then the payload. Timestamps are integer microseconds.
//! - entry ID 0 is a control record: first payload byte 0 = Start (u32 entry ID, then
//!   length-prefixed (u32 LE) name, type and metadata strings), 1 = Finish (u32 entry ID),
//!   2 = SetMetadata (u32 entry ID, length-prefixed metadata).
//!
//! The reader never panics: it stops at the first record that does not fit in the bytes it has
//! (a writer killed mid-write) and says how many bytes it left.

/// The file magic.
pub const MAGIC: &[u8; 6] = b"WPILOG";
/// Version 1.0, as the spec writes it (major in the high byte).
pub const VERSION: u16 = 0x0100;

const CONTROL_START: u8 = 0;
const CONTROL_FINISH: u8 = 1;
const CONTROL_SET_METADATA: u8 = 2;

/// Appends DataLog records to an in-memory buffer; the owner writes the buffer out.
#[derive(Debug)]
pub struct LogWriter {
    buf: Vec<u8>,
    next_id: u32,
}

/// Bytes needed for `v` as a little-endian integer, at least 1.
fn int_len(v: u64) -> usize {
    (8 - (v.leading_zeros() as usize / 8)).max(1)
}

impl LogWriter {
    /// A new log: the file header with `extra_header` is the buffer's first bytes.
    pub fn new(extra_header: &str) -> Self {
        let mut buf = Vec::with_capacity(64 * 1024);
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&(extra_header.len() as u32).to_le_bytes());
        buf.extend_from_slice(extra_header.as_bytes());
        Self { buf, next_id: 1 }
    }

    /// Starts an entry (a Start control record at `t_us`); returns its ID.
    pub fn start(&mut self, name: &str, type_name: &str, metadata: &str, t_us: u64) -> u32 {
        let id = self.next_id;
        self.next_id += 1;
        let mut p = Vec::with_capacity(17 + name.len() + type_name.len() + metadata.len());
        p.push(CONTROL_START);
        p.extend_from_slice(&id.to_le_bytes());
        for s in [name, type_name, metadata] {
            p.extend_from_slice(&(s.len() as u32).to_le_bytes());
            p.extend_from_slice(s.as_bytes());
        }
        self.record(0, t_us, &p);
        id
    }

    /// Finishes an entry (a Finish control record).
    pub fn finish(&mut self, id: u32, t_us: u64) {
        let mut p = [0u8; 5];
        p[0] = CONTROL_FINISH;
        p[1..].copy_from_slice(&id.to_le_bytes());
        self.record(0, t_us, &p);
    }

    /// Replaces an entry's metadata (a SetMetadata control record).
    pub fn set_metadata(&mut self, id: u32, metadata: &str, t_us: u64) {
        let mut p = Vec::with_capacity(9 + metadata.len());
        p.push(CONTROL_SET_METADATA);
        p.extend_from_slice(&id.to_le_bytes());
        p.extend_from_slice(&(metadata.len() as u32).to_le_bytes());
        p.extend_from_slice(metadata.as_bytes());
        self.record(0, t_us, &p);
    }

    /// One data record of entry `id`.
    pub fn append(&mut self, id: u32, t_us: u64, payload: &[u8]) {
        self.record(id, t_us, payload);
    }

    fn record(&mut self, id: u32, t_us: u64, payload: &[u8]) {
        let (il, sl, tl) = (
            int_len(id as u64).min(4),
            int_len(payload.len() as u64).min(4),
            int_len(t_us),
        );
        self.buf
            .push(((il - 1) | ((sl - 1) << 2) | ((tl - 1) << 4)) as u8);
        self.buf.extend_from_slice(&id.to_le_bytes()[..il]);
        self.buf
            .extend_from_slice(&(payload.len() as u32).to_le_bytes()[..sl]);
        self.buf.extend_from_slice(&t_us.to_le_bytes()[..tl]);
        self.buf.extend_from_slice(payload);
    }

    /// What was written since the last [`LogWriter::clear`] (the header first, in a new log).
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }

    /// Empties the buffer (after the owner wrote it out); entry IDs carry on.
    pub fn clear(&mut self) {
        self.buf.clear();
    }
}

/// A control record's meaning.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Control<'a> {
    Start {
        id: u32,
        name: &'a str,
        type_name: &'a str,
        metadata: &'a str,
    },
    Finish {
        id: u32,
    },
    SetMetadata {
        id: u32,
        metadata: &'a str,
    },
}

/// One record as stored: entry 0 is control.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawRecord<'a> {
    pub id: u32,
    pub t_us: u64,
    pub payload: &'a [u8],
}

impl<'a> RawRecord<'a> {
    /// The control record this is, if it is a well-formed one.
    pub fn control(&self) -> Option<Control<'a>> {
        if self.id != 0 {
            return None;
        }
        let mut r = Cursor(self.payload);
        let kind = r.u8()?;
        let id = r.u32()?;
        match kind {
            CONTROL_START => {
                let name = r.string()?;
                let type_name = r.string()?;
                let metadata = r.string()?;
                Some(Control::Start {
                    id,
                    name,
                    type_name,
                    metadata,
                })
            }
            CONTROL_FINISH => Some(Control::Finish { id }),
            CONTROL_SET_METADATA => Some(Control::SetMetadata {
                id,
                metadata: r.string()?,
            }),
            _ => None,
        }
    }
}

struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn uint(&mut self, n: usize) -> Option<u64> {
        let b = self.take(n)?;
        let mut v = [0u8; 8];
        v[..n].copy_from_slice(b);
        Some(u64::from_le_bytes(v))
    }
    fn string(&mut self) -> Option<&'a str> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).ok()
    }
}

/// Why bytes are not a DataLog.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FormatError {
    /// Shorter than the header, or not starting with `WPILOG`.
    NotWpilog,
    /// A version other than 1.0.
    Version(u16),
}

impl std::fmt::Display for FormatError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FormatError::NotWpilog => write!(f, "not a WPILib DataLog (no WPILOG header)"),
            FormatError::Version(v) => write!(
                f,
                "DataLog version {}.{} (only 1.0 is supported)",
                v >> 8,
                v & 0xff
            ),
        }
    }
}

impl std::error::Error for FormatError {}

/// A parsed DataLog.
#[derive(Clone, Debug)]
pub struct Parsed<'a> {
    pub extra_header: &'a str,
    pub records: Vec<RawRecord<'a>>,
    /// Bytes at the end that do not form a whole record (a writer killed mid-write): 0 for a
    /// complete file.
    pub truncated_bytes: usize,
}

/// Parses a whole DataLog, stopping at a record cut short.
pub fn parse(bytes: &[u8]) -> Result<Parsed<'_>, FormatError> {
    let mut c = Cursor(bytes);
    if c.take(6) != Some(MAGIC.as_slice()) {
        return Err(FormatError::NotWpilog);
    }
    let version = c.take(2).ok_or(FormatError::NotWpilog)?;
    let version = u16::from_le_bytes([version[0], version[1]]);
    if version != VERSION {
        return Err(FormatError::Version(version));
    }
    let n = c.u32().ok_or(FormatError::NotWpilog)? as usize;
    let extra = c.take(n).ok_or(FormatError::NotWpilog)?;
    let extra_header = std::str::from_utf8(extra).unwrap_or("");
    let mut records = Vec::new();
    loop {
        let rest = c.0;
        if rest.is_empty() {
            break;
        }
        let mut r = Cursor(rest);
        let Some(rec) = (|| {
            let h = r.u8()?;
            let il = (h & 0x3) as usize + 1;
            let sl = ((h >> 2) & 0x3) as usize + 1;
            let tl = ((h >> 4) & 0x7) as usize + 1;
            let id = r.uint(il)? as u32;
            let size = r.uint(sl)? as usize;
            let t_us = r.uint(tl)?;
            let payload = r.take(size)?;
            Some(RawRecord { id, t_us, payload })
        })() else {
            return Ok(Parsed {
                extra_header,
                records,
                truncated_bytes: rest.len(),
            });
        };
        records.push(rec);
        c = r;
    }
    Ok(Parsed {
        extra_header,
        records,
        truncated_bytes: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_the_specs() {
        let w = LogWriter::new("phil");
        assert_eq!(w.bytes(), b"WPILOG\x00\x01\x04\x00\x00\x00phil");
    }

    /// The spec's own example: entry 1 at 1 s with a 4-byte payload is
    /// `0x20 0x01 0x04 0x40 0x42 0x0F` then the payload.
    #[test]
    fn record_header_uses_minimal_lengths() {
        let mut w = LogWriter::new("");
        w.clear();
        w.append(1, 1_000_000, &[1, 2, 3, 4]);
        assert_eq!(w.bytes(), &[0x20, 0x01, 0x04, 0x40, 0x42, 0x0f, 1, 2, 3, 4]);
        w.clear();
        w.append(0x1_0000, u64::MAX, &[0; 300]);
        assert_eq!(w.bytes()[0], 0b0111_0110);
        assert_eq!(w.bytes().len(), 1 + 3 + 2 + 8 + 300);
    }

    #[test]
    fn control_records_round_trip() {
        let mut w = LogWriter::new("x");
        let id = w.start("/a", "double", "{\"u\":1}", 5);
        w.set_metadata(id, "m2", 6);
        w.append(id, 7, &2.5f64.to_le_bytes());
        w.finish(id, 8);
        let p = parse(w.bytes()).unwrap();
        assert_eq!(p.extra_header, "x");
        assert_eq!(p.truncated_bytes, 0);
        assert_eq!(
            p.records[0].control(),
            Some(Control::Start {
                id,
                name: "/a",
                type_name: "double",
                metadata: "{\"u\":1}"
            })
        );
        assert_eq!(
            p.records[1].control(),
            Some(Control::SetMetadata { id, metadata: "m2" })
        );
        assert_eq!(p.records[2].payload, 2.5f64.to_le_bytes());
        assert_eq!(p.records[2].t_us, 7);
        assert_eq!(p.records[3].control(), Some(Control::Finish { id }));
    }

    /// Cut anywhere, the file reads up to its last whole record and never panics.
    #[test]
    fn every_truncation_reads_its_whole_records() {
        let mut w = LogWriter::new("h");
        let mut ends = vec![w.bytes().len()];
        let id = w.start("/a", "raw", "", 1);
        ends.push(w.bytes().len());
        for k in 0..20u64 {
            w.append(id, k * 1000, &vec![k as u8; k as usize * 7]);
            ends.push(w.bytes().len());
        }
        let all = w.bytes().to_vec();
        let header = 6 + 2 + 4 + 1;
        for cut in header..=all.len() {
            let p = parse(&all[..cut]).unwrap();
            let whole = ends.iter().filter(|&&e| e <= cut).count() - 1;
            assert_eq!(p.records.len(), whole, "cut at {cut}");
            let used = ends[whole];
            assert_eq!(p.truncated_bytes, cut - used);
        }
        for cut in 0..header {
            assert!(parse(&all[..cut]).is_err());
        }
    }

    #[test]
    fn garbage_is_a_clear_error() {
        assert_eq!(parse(b"hello world").unwrap_err(), FormatError::NotWpilog);
        assert_eq!(
            parse(b"WPILOG\x00\x02\x00\x00\x00\x00").unwrap_err(),
            FormatError::Version(0x0200)
        );
    }
}
