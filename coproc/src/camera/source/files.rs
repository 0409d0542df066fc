//! Recorded frames: one image file, or every PNG / PGM (PNM) file of a directory in name order,
//! grayscale or colour (converted to luma), played at a set rate or as fast as they are asked for.
//!
//! Recorded files carry no co-processor time, so each frame is stamped with the moment it is
//! played (co-processor clock): replays behave like a live camera with zero exposure latency.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use phil_wire::Stamp;

use super::{FrameSource, SourceError};
use crate::camera::frame::{Frame, check_size};
use crate::runtime::clock::monotonic_us;

/// File name extensions read as frames.
pub const EXTENSIONS: [&str; 4] = ["png", "pgm", "ppm", "pnm"];

/// True when the path's extension is one we read.
pub fn is_image_path(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The image files `path` names: itself, or its directory's images sorted by name.
pub fn list_images(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("cannot list {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_path(p))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!(
                "{} has no image files ({})",
                path.display(),
                EXTENSIONS.join(", ")
            );
        }
        Ok(files)
    } else if path.is_file() {
        Ok(vec![path.to_path_buf()])
    } else {
        bail!("{} is neither a file nor a directory", path.display())
    }
}

/// Reads one image file as 8-bit luma (colour converted, 16-bit scaled down).
pub fn load_luma(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let img = image::open(path).with_context(|| format!("cannot read image {}", path.display()))?;
    let g = img.into_luma8();
    let (w, h) = g.dimensions();
    check_size(w, h).with_context(|| format!("image {}", path.display()))?;
    Ok((w, h, g.into_raw()))
}

/// Writes packed 8-bit luma as a binary PGM (what the tests and the peer comparison exchange).
pub fn write_pgm(path: &Path, width: u32, height: u32, luma: &[u8]) -> Result<()> {
    let mut out = format!("P5\n{width} {height}\n255\n").into_bytes();
    out.extend_from_slice(luma);
    std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

/// Plays image files as frames.
pub struct FilesSource {
    files: Vec<PathBuf>,
    next: usize,
    looping: bool,
    period: Option<Duration>,
    next_due: Instant,
    seq: u64,
    root: PathBuf,
}

impl FilesSource {
    /// `fps` 0 plays as fast as frames are asked for.
    pub fn open(path: &Path, fps: f64, looping: bool) -> Result<Self> {
        let files = list_images(path)?;
        Ok(Self {
            files,
            next: 0,
            looping,
            period: (fps > 0.0).then(|| Duration::from_secs_f64(1.0 / fps)),
            next_due: Instant::now(),
            seq: 0,
            root: path.to_path_buf(),
        })
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for FilesSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        if self.next >= self.files.len() {
            if !self.looping {
                return Err(SourceError::Finished);
            }
            self.next = 0;
        }
        if let Some(p) = self.period {
            let now = Instant::now();
            if now < self.next_due {
                std::thread::sleep(self.next_due - now);
            }
            self.next_due = self.next_due.max(now) + p;
        }
        let path = self.files[self.next].clone();
        self.next += 1;
        let exposure = Stamp::coproc(monotonic_us());
        let (w, h, luma) = load_luma(&path).map_err(|e| SourceError::BadFrame(format!("{e:#}")))?;
        let frame = Frame::new(w, h, luma, exposure, self.seq)
            .map_err(|e| SourceError::BadFrame(format!("{e:#}")))?;
        self.seq += 1;
        Ok(Some(frame))
    }

    fn describe(&self) -> String {
        format!(
            "{} image file(s) from {}{}",
            self.files.len(),
            self.root.display(),
            if self.looping { ", looping" } else { "" }
        )
    }
}
