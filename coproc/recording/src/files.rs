//! Recording files on disk: one open file at a time, a size cap with rotation, a bounded number
//! of files kept, and writes that fail (disk full) without corrupting what is already stored.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::schema::Data;
use crate::writer::RecordingWriter;

/// How recording files are laid out and bounded.
#[derive(Clone, Debug, PartialEq)]
pub struct FileOptions {
    /// Where the files go (created if missing).
    pub directory: PathBuf,
    /// A file reaching this size is closed and the next one started.
    pub max_file_bytes: u64,
    /// At most this many recording files stay in `directory`; older ones are removed.
    pub files_kept: usize,
    /// The file header's extra string.
    pub extra_header: String,
    /// Written as the first record of every file (the service's effective config).
    pub config_toml: String,
}

/// What the sink did so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SinkStats {
    pub files_started: u32,
    pub files_rotated_out: u32,
    pub bytes_written: u64,
    /// Failed writes, syncs or file creations (each loses the records buffered then).
    pub write_errors: u64,
    /// Records lost to failed writes.
    pub records_dropped: u64,
}

struct Open {
    file: File,
    path: PathBuf,
    /// Bytes stored (written and accepted) in this file.
    stored: u64,
    writer: RecordingWriter,
    /// The config record must (again) be the first thing of what is stored next.
    config_pending: bool,
}

/// The recording files of one recorder.
pub struct FileSink {
    options: FileOptions,
    open: Option<Open>,
    label: String,
    part: u32,
    stats: SinkStats,
    last_error: Option<String>,
}

/// File names: `phil-<unix seconds>-<label>[.<part>][-<n>].wpilog` (`n` when that name is
/// taken), so they sort by start time.
pub const FILE_PREFIX: &str = "phil-";
/// The extension AdvantageScope and WPILib's tools know.
pub const FILE_EXTENSION: &str = "wpilog";

fn sanitize(label: &str) -> String {
    let s: String = label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "rec".into() } else { s }
}

impl FileSink {
    pub fn new(options: FileOptions) -> Self {
        Self {
            options,
            open: None,
            label: String::new(),
            part: 0,
            stats: SinkStats::default(),
            last_error: None,
        }
    }

    pub fn stats(&self) -> SinkStats {
        self.stats
    }

    /// The newest error, once (for the log).
    pub fn take_error(&mut self) -> Option<String> {
        self.last_error.take()
    }

    pub fn is_recording(&self) -> bool {
        self.open.is_some()
    }

    /// The file being written.
    pub fn current_path(&self) -> Option<&Path> {
        self.open.as_ref().map(|o| o.path.as_path())
    }

    /// Starts a new recording (closing the current one) named after `label`.
    pub fn start(&mut self, label: &str, t_us: u64) {
        self.stop(t_us);
        self.label = sanitize(label);
        self.part = 0;
        self.open_file();
    }

    /// Flushes and closes the current file, if any.
    pub fn stop(&mut self, _t_us: u64) {
        self.flush();
        if let Some(o) = self.open.take()
            && let Err(e) = o.file.sync_all()
        {
            self.error(format!("cannot sync {}: {e}", o.path.display()));
        }
    }

    fn error(&mut self, msg: String) {
        self.stats.write_errors += 1;
        self.last_error = Some(msg);
    }

    fn open_file(&mut self) {
        let unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let part = match self.part {
            0 => String::new(),
            n => format!(".{n}"),
        };
        let dir = &self.options.directory;
        // Two recordings of one label within a second must not overwrite each other.
        let mut path = dir.join(format!(
            "{FILE_PREFIX}{unix_s}-{}{part}.{FILE_EXTENSION}",
            self.label
        ));
        for n in 2.. {
            if !path.exists() {
                break;
            }
            path = dir.join(format!(
                "{FILE_PREFIX}{unix_s}-{}{part}-{n}.{FILE_EXTENSION}",
                self.label
            ));
        }
        let file = std::fs::create_dir_all(dir).and_then(|_| {
            OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .open(&path)
        });
        match file {
            Ok(file) => {
                self.stats.files_started += 1;
                self.open = Some(Open {
                    file,
                    path,
                    stored: 0,
                    writer: RecordingWriter::new(&self.options.extra_header),
                    config_pending: true,
                });
                self.rotate_out();
            }
            Err(e) => self.error(format!("cannot create {}: {e}", path.display())),
        }
    }

    /// Removes the oldest recording files beyond `files_kept` (never the open one).
    fn rotate_out(&mut self) {
        let Ok(dir) = std::fs::read_dir(&self.options.directory) else {
            return;
        };
        let current = self.current_path().map(Path::to_path_buf);
        let mut files: Vec<(std::time::SystemTime, PathBuf)> = dir
            .flatten()
            .filter_map(|e| {
                let name = e.file_name();
                let name = name.to_str()?;
                let ours =
                    name.starts_with(FILE_PREFIX) && name.ends_with(&format!(".{FILE_EXTENSION}"));
                let modified = e.metadata().ok()?.modified().ok()?;
                ours.then(|| (modified, e.path()))
            })
            .collect();
        files.sort();
        let excess = files.len().saturating_sub(self.options.files_kept.max(1));
        for (_, p) in files
            .into_iter()
            .filter(|(_, p)| Some(p) != current.as_ref())
            .take(excess)
        {
            if std::fs::remove_file(&p).is_ok() {
                self.stats.files_rotated_out += 1;
            }
        }
    }

    /// Adds a record to the open file's buffer (nothing when not recording). A file that would
    /// pass `max_file_bytes` is flushed and closed, and the next part started.
    pub fn write(&mut self, t_us: u64, data: &Data) {
        let Some(o) = self.open.as_mut() else { return };
        if o.config_pending {
            o.config_pending = false;
            o.writer
                .write(t_us, &Data::Config(self.options.config_toml.clone()));
        }
        o.writer.write(t_us, data);
        let size = o.stored + o.writer.bytes().len() as u64;
        if size >= self.options.max_file_bytes {
            self.flush();
            self.stop(t_us);
            self.part += 1;
            self.open_file();
        }
    }

    /// Writes the buffered records to the file and asks the kernel to store them
    /// (`fdatasync`). A failed write is counted, its records are dropped and the file is cut
    /// back to what was stored before, so it stays readable.
    pub fn flush(&mut self) {
        let Some(o) = self.open.as_mut() else { return };
        let bytes = o.writer.bytes();
        if bytes.is_empty() {
            return;
        }
        let result = o.file.write_all(bytes).and_then(|_| o.file.sync_data());
        match result {
            Ok(()) => {
                o.stored += bytes.len() as u64;
                self.stats.bytes_written += bytes.len() as u64;
                o.writer.clear();
            }
            Err(e) => {
                self.stats.records_dropped += o.writer.buffered_records();
                let msg = format!("cannot write {}: {e}", o.path.display());
                // Cutting a file back needs no space; a partial record must not stay.
                let _ = o.file.set_len(o.stored);
                use std::io::Seek;
                let _ = o.file.seek(std::io::SeekFrom::Start(o.stored));
                if o.stored == 0 {
                    o.writer = RecordingWriter::new(&self.options.extra_header);
                } else {
                    o.writer.discard();
                }
                o.config_pending = true;
                self.error(msg);
            }
        }
    }
}

impl Drop for FileSink {
    fn drop(&mut self) {
        self.stop(0);
    }
}
