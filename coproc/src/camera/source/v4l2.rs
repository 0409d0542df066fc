//! V4L2 capture (USB UVC and CSI cameras) through the `v4l` crate, memory-mapped buffers.
//!
//! - GREY and YUYV frames are used directly (YUYV's luma bytes); MJPEG is decoded to luma.
//! - Each frame is stamped with the driver's buffer timestamp, which Linux takes on
//!   `CLOCK_MONOTONIC` (the co-processor clock): the start of exposure when the driver says so
//!   (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`), otherwise end of frame, from which the exposure time is
//!   subtracted. Only when the driver gives no monotonic stamp at all is the dequeue time used,
//!   less one frame interval, and counted.
//! - Exposure and gain are set when configured; a camera that refuses them still runs (logged).

use std::io;
use std::mem::ManuallyDrop;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use phil_wire::Stamp;
use v4l::buffer::{Flags, Type};
use v4l::control::{Control, Value};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

use super::{FrameSource, SourceError};
use crate::camera::frame::{Frame, luma_from_grey, luma_from_jpeg, luma_from_yuyv};
use crate::clock::monotonic_us;

// V4L2 control IDs (linux/v4l2-controls.h).
const CID_GAIN: u32 = 0x0098_0913;
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_EXPOSURE_MANUAL`.
const EXPOSURE_MANUAL: i64 = 1;
/// No frame for this long means the camera is gone, whatever the driver says.
const STALL: Duration = Duration::from_secs(2);
/// How long one dequeue may block, so shutdown stays prompt.
const POLL: Duration = Duration::from_millis(200);

/// Which pixel format to ask the camera for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    Grey,
    Yuyv,
    Mjpeg,
}

impl PixelFormat {
    pub fn parse(s: &str) -> Result<Option<PixelFormat>> {
        Ok(match s.to_ascii_uppercase().as_str() {
            "AUTO" | "" => None,
            "GREY" | "GRAY" | "Y8" => Some(PixelFormat::Grey),
            "YUYV" | "YUY2" => Some(PixelFormat::Yuyv),
            "MJPG" | "MJPEG" => Some(PixelFormat::Mjpeg),
            other => bail!("pixel format {other:?} is not one of auto, GREY, YUYV, MJPG"),
        })
    }
    fn fourcc(self) -> FourCC {
        FourCC::new(match self {
            PixelFormat::Grey => b"GREY",
            PixelFormat::Yuyv => b"YUYV",
            PixelFormat::Mjpeg => b"MJPG",
        })
    }
}

/// What to open.
#[derive(Clone, Debug, PartialEq)]
pub struct V4l2Settings {
    pub device: String,
    pub width_px: u32,
    pub height_px: u32,
    pub fps: f64,
    /// `None`: the first of GREY, YUYV, MJPG the camera offers (cheapest to use first).
    pub format: Option<PixelFormat>,
    pub exposure_us: Option<u32>,
    pub gain: Option<i64>,
}

/// An open, streaming V4L2 camera.
pub struct V4l2Source {
    // Dropped by hand, before `device` (its buffers belong to the device's file descriptor).
    stream: ManuallyDrop<Stream<'static>>,
    _device: Device,
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    frame_interval_us: u64,
    exposure_us: Option<u32>,
    last_frame: Instant,
    seq: u64,
    /// Frames stamped from the dequeue time because the driver gave no monotonic stamp.
    pub fallback_stamps: u64,
    /// Warnings from opening (controls the camera refused), for the caller to log once.
    pub warnings: Vec<String>,
    describe: String,
}

/// The video devices this machine has (`/dev/video*`), sorted.
pub fn list_devices() -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir("/dev")
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("video"))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

impl V4l2Source {
    pub fn open(s: &V4l2Settings) -> Result<Self> {
        let dev =
            Device::with_path(&s.device).with_context(|| format!("cannot open {}", s.device))?;
        let caps = dev
            .query_caps()
            .with_context(|| format!("{}: not a V4L2 device", s.device))?;
        let wanted = match s.format {
            Some(f) => f,
            None => {
                let offered: Vec<FourCC> = dev
                    .enum_formats()
                    .with_context(|| format!("{}: cannot list formats", s.device))?
                    .iter()
                    .map(|d| d.fourcc)
                    .collect();
                [PixelFormat::Grey, PixelFormat::Yuyv, PixelFormat::Mjpeg]
                    .into_iter()
                    .find(|f| offered.contains(&f.fourcc()))
                    .with_context(|| {
                        format!(
                            "{}: offers none of GREY, YUYV, MJPG (has {})",
                            s.device,
                            offered
                                .iter()
                                .map(|f| f.to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        )
                    })?
            }
        };
        let fmt = dev
            .set_format(&Format::new(s.width_px, s.height_px, wanted.fourcc()))
            .with_context(|| format!("{}: cannot set format", s.device))?;
        if fmt.fourcc != wanted.fourcc() {
            bail!(
                "{}: asked for {}, camera gave {}",
                s.device,
                wanted.fourcc(),
                fmt.fourcc
            );
        }
        if fmt.width != s.width_px || fmt.height != s.height_px {
            bail!(
                "{}: asked for {}x{}, camera gave {}x{}; configure a size it supports",
                s.device,
                s.width_px,
                s.height_px,
                fmt.width,
                fmt.height
            );
        }
        let mut warnings = Vec::new();
        if s.fps > 0.0 {
            let params = v4l::video::capture::Parameters::with_fps(s.fps.round().max(1.0) as u32);
            if let Err(e) = dev.set_params(&params) {
                warnings.push(format!("cannot set {} fps: {e}", s.fps));
            }
        }
        if let Some(us) = s.exposure_us {
            for (id, v, what) in [
                (CID_EXPOSURE_AUTO, EXPOSURE_MANUAL, "manual exposure"),
                (
                    CID_EXPOSURE_ABSOLUTE,
                    (us as i64 / 100).max(1),
                    "exposure time",
                ),
            ] {
                if let Err(e) = dev.set_control(Control {
                    id,
                    value: Value::Integer(v),
                }) {
                    warnings.push(format!("cannot set {what}: {e}"));
                }
            }
        }
        if let Some(g) = s.gain
            && let Err(e) = dev.set_control(Control {
                id: CID_GAIN,
                value: Value::Integer(g),
            })
        {
            warnings.push(format!("cannot set gain: {e}"));
        }
        let interval_us = dev
            .params()
            .ok()
            .filter(|p| p.interval.numerator > 0 && p.interval.denominator > 0)
            .map(|p| 1_000_000 * p.interval.numerator as u64 / p.interval.denominator as u64)
            .unwrap_or_else(|| (1e6 / s.fps.max(1.0)) as u64);
        let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, 4)
            .with_context(|| format!("{}: cannot map capture buffers", s.device))?;
        stream.set_timeout(POLL);
        let describe = format!(
            "V4L2 {} ({}, {}x{} {} at {:.0} fps)",
            s.device,
            caps.card,
            fmt.width,
            fmt.height,
            fmt.fourcc,
            1e6 / interval_us.max(1) as f64
        );
        Ok(Self {
            stream: ManuallyDrop::new(stream),
            _device: dev,
            format: wanted,
            width: fmt.width,
            height: fmt.height,
            stride: fmt.stride as usize,
            frame_interval_us: interval_us,
            exposure_us: s.exposure_us,
            last_frame: Instant::now(),
            seq: 0,
            fallback_stamps: 0,
            warnings,
            describe,
        })
    }

    /// Exposure start on the co-processor clock from a buffer's stamp and flags.
    fn exposure_start_us(&mut self, flags: Flags, sec: i64, usec: i64, dequeued_us: u64) -> u64 {
        let kind = flags & Flags::TIMESTAMP_MASK;
        if kind == Flags::TIMESTAMP_MONOTONIC && sec >= 0 && usec >= 0 {
            let t = sec as u64 * 1_000_000 + usec as u64;
            if (flags & Flags::TSTAMP_SRC_MASK) == Flags::TSTAMP_SRC_SOE {
                return t;
            }
            // End of frame: back off by the exposure (or, unknown, one frame interval).
            let exposure = self
                .exposure_us
                .map(u64::from)
                .unwrap_or(self.frame_interval_us);
            return t.saturating_sub(exposure);
        }
        self.fallback_stamps += 1;
        dequeued_us.saturating_sub(self.frame_interval_us)
    }
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let (buf, meta) = match CaptureStream::next(&mut *self.stream) {
            Ok(x) => x,
            Err(e)
                if e.kind() == io::ErrorKind::TimedOut
                    || e.kind() == io::ErrorKind::Interrupted =>
            {
                if self.last_frame.elapsed() > STALL {
                    return Err(SourceError::Lost(format!(
                        "no frame for {} s",
                        STALL.as_secs()
                    )));
                }
                return Ok(None);
            }
            Err(e) => return Err(SourceError::Lost(e.to_string())),
        };
        let dequeued_us = monotonic_us();
        self.last_frame = Instant::now();
        let meta = *meta;
        if meta.flags.contains(Flags::ERROR) {
            return Err(SourceError::BadFrame(
                "driver flagged the buffer as corrupt".into(),
            ));
        }
        let used = (meta.bytesused as usize).min(buf.len());
        let data = &buf[..used];
        let (w, h) = (self.width, self.height);
        let luma = match self.format {
            PixelFormat::Grey => luma_from_grey(w, h, self.stride.max(w as usize), data),
            PixelFormat::Yuyv => luma_from_yuyv(w, h, self.stride.max(2 * w as usize), data),
            PixelFormat::Mjpeg => luma_from_jpeg(data).and_then(|(jw, jh, l)| {
                if (jw, jh) != (w, h) {
                    bail!("MJPEG frame is {jw}x{jh}, stream is {w}x{h}");
                }
                Ok(l)
            }),
        }
        .map_err(|e| SourceError::BadFrame(format!("{e:#}")))?;
        // time_t is 32 bits on 32-bit Raspberry Pi OS, 64 here.
        #[allow(clippy::useless_conversion)]
        let t = self.exposure_start_us(
            meta.flags,
            i64::from(meta.timestamp.sec),
            i64::from(meta.timestamp.usec),
            dequeued_us,
        );
        let frame = Frame::new(w, h, luma, Stamp::coproc(t), self.seq)
            .map_err(|e| SourceError::BadFrame(format!("{e:#}")))?;
        self.seq += 1;
        Ok(Some(frame))
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        // The stream's own drop panics on any STREAMOFF error but ENODEV. Stop it here first:
        // then its drop finds it stopped; if stopping fails otherwise, leak it (its buffer
        // mappings) rather than panic.
        use v4l::io::traits::Stream as _;
        match self.stream.stop() {
            Err(e) if e.raw_os_error() != Some(libc::ENODEV) => {}
            // SAFETY: dropped exactly once, here; the field is never used again.
            _ => unsafe { ManuallyDrop::drop(&mut self.stream) },
        }
    }
}
