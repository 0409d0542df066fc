//! Reading a recording back.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use crate::datalog::{self, Control, FormatError};
use crate::schema::{self, Data};

/// One record, in file order.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// The record's timestamp, co-processor clock, µs.
    pub t_us: u64,
    /// Its entry's name (e.g. `/phil/pose`).
    pub entry: Arc<str>,
    /// Its value, typed.
    pub data: Data,
}

/// A whole recording (or what a killed writer left of it).
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// The file header's extra string.
    pub extra_header: String,
    /// Every data record, in file order (control records are structure, not returned).
    pub records: Vec<Record>,
    /// Bytes at the end that are not a whole record: a writer killed mid-write (0 when whole).
    pub truncated_bytes: usize,
    /// Records of an entry that was never started (skipped).
    pub orphan_records: u64,
}

/// Why a recording cannot be read.
#[derive(Debug)]
pub enum ReadError {
    Io(std::path::PathBuf, std::io::Error),
    Format(std::path::PathBuf, FormatError),
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Io(p, e) => write!(f, "cannot read {}: {e}", p.display()),
            ReadError::Format(p, e) => write!(f, "{}: {e}", p.display()),
        }
    }
}

impl std::error::Error for ReadError {}

impl Recording {
    /// Reads a `.wpilog` file.
    pub fn open(path: impl AsRef<Path>) -> Result<Recording, ReadError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| ReadError::Io(path.into(), e))?;
        Self::from_bytes(&bytes).map_err(|e| ReadError::Format(path.into(), e))
    }

    /// Parses a recording held in memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<Recording, FormatError> {
        let parsed = datalog::parse(bytes)?;
        let mut entries: HashMap<u32, (Arc<str>, String)> = HashMap::new();
        let mut out = Recording {
            extra_header: parsed.extra_header.to_string(),
            records: Vec::with_capacity(parsed.records.len()),
            truncated_bytes: parsed.truncated_bytes,
            orphan_records: 0,
        };
        for r in &parsed.records {
            if r.id == 0 {
                match r.control() {
                    Some(Control::Start {
                        id,
                        name,
                        type_name,
                        ..
                    }) => {
                        entries.insert(id, (Arc::from(name), type_name.to_string()));
                    }
                    Some(Control::Finish { id }) => {
                        entries.remove(&id);
                    }
                    _ => {}
                }
                continue;
            }
            let Some((name, type_name)) = entries.get(&r.id) else {
                out.orphan_records += 1;
                continue;
            };
            out.records.push(Record {
                t_us: r.t_us,
                entry: name.clone(),
                data: schema::decode(name, type_name, r.payload),
            });
        }
        Ok(out)
    }

    /// The records of one entry, in file order.
    pub fn entry<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Record> + 'a {
        self.records.iter().filter(move |r| &*r.entry == name)
    }

    /// The effective config the service ran with (the first one recorded).
    pub fn config(&self) -> Option<&str> {
        self.records.iter().find_map(|r| match &r.data {
            Data::Config(s) => Some(s.as_str()),
            _ => None,
        })
    }
}
