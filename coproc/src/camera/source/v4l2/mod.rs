//! V4L2 capture (USB UVC and CSI cameras), memory-mapped streaming, through the kernel's ioctls
//! declared in `sys` (no bindgen, no system libraries: see there for why).
//!
//! - GREY and YUYV frames are used directly (YUYV's luma bytes); MJPEG is decoded to luma.
//! - Each frame is stamped with the driver's buffer timestamp, which Linux takes on
//!   `CLOCK_MONOTONIC` (the co-processor clock): the start of exposure when the driver says so
//!   (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`), otherwise end of frame, from which the exposure time is
//!   subtracted. Only when the driver gives no monotonic stamp at all is the dequeue time used,
//!   less one frame interval, and counted.
//! - Format, frame rate, exposure and gain are set when configured; a camera that refuses the
//!   frame rate, exposure or gain still runs (logged).
//! - Nothing here panics on a device error: a vanished camera is an error the caller's
//!   [`Reopening`](super::Reopening) handles.

mod sys;

use std::fs::{File, OpenOptions};
use std::os::fd::{AsRawFd, RawFd};
use std::os::unix::fs::OpenOptionsExt;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use phil_wire::Stamp;

use super::{FrameSource, SourceError};
use crate::camera::frame::{Frame, luma_from_grey, luma_from_jpeg, luma_from_yuyv};
use crate::runtime::clock::monotonic_us;

/// No frame for this long means the camera is gone, whatever the driver says.
const STALL: Duration = Duration::from_secs(2);
/// How long one wait for a frame may block, so shutdown stays prompt.
const POLL: Duration = Duration::from_millis(200);
/// Capture buffers asked of the driver: one being filled, one being read, two queued.
const BUFFERS: u32 = 4;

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
    fn fourcc(self) -> u32 {
        sys::fourcc(match self {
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

/// One capture buffer the driver fills, mapped into this process.
struct Mapping {
    ptr: *mut libc::c_void,
    len: usize,
}

impl Mapping {
    fn bytes(&self) -> &[u8] {
        // SAFETY: `ptr` is a live MAP_SHARED mapping of `len` bytes (unmapped only in drop); the
        // driver does not write it while the buffer is dequeued, which is when this is called.
        unsafe { std::slice::from_raw_parts(self.ptr as *const u8, self.len) }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `map_buffers`, unmapped once.
        unsafe { libc::munmap(self.ptr, self.len) };
    }
}

/// An open, streaming V4L2 camera.
pub struct V4l2Source {
    // Declared before `device`: the mappings are unmapped before the descriptor closes.
    buffers: Vec<Mapping>,
    device: File,
    streaming: bool,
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

// SAFETY: the mappings are owned by this value alone and only read through `&self`/`&mut self`.
unsafe impl Send for V4l2Source {}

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

/// The pixel formats a device offers, as four-character codes.
fn offered_formats(fd: RawFd) -> Vec<u32> {
    let mut out = Vec::new();
    for index in 0..64 {
        let mut d: sys::FmtDesc = sys::zeroed();
        d.index = index;
        d.type_ = sys::BUF_TYPE_VIDEO_CAPTURE;
        if sys::ioctl(fd, sys::VIDIOC_ENUM_FMT, &mut d).is_err() {
            break; // EINVAL past the last one
        }
        out.push(d.pixelformat);
    }
    out
}

fn set_control(fd: RawFd, id: u32, value: i32) -> std::io::Result<()> {
    sys::ioctl(fd, sys::VIDIOC_S_CTRL, &mut sys::Control { id, value })
}

/// Asks for `fps` (when the driver can change it) and returns the frame interval in force, µs.
fn set_frame_rate(fd: RawFd, fps: f64, warnings: &mut Vec<String>) -> Option<u64> {
    let mut p: sys::StreamParm = sys::zeroed();
    p.type_ = sys::BUF_TYPE_VIDEO_CAPTURE;
    if sys::ioctl(fd, sys::VIDIOC_G_PARM, &mut p).is_err() {
        return None;
    }
    // SAFETY: `capture` is the member the kernel fills for a capture stream.
    let can_set = unsafe { p.parm.capture.capability } & sys::CAP_TIMEPERFRAME != 0;
    if fps > 0.0 {
        if can_set {
            p.parm.capture = sys::CaptureParm {
                timeperframe: sys::Fract {
                    numerator: 1,
                    denominator: fps.round().max(1.0) as u32,
                },
                ..sys::zeroed()
            };
            if let Err(e) = sys::ioctl(fd, sys::VIDIOC_S_PARM, &mut p) {
                warnings.push(format!("cannot set {fps} fps: {e}"));
            }
        } else {
            warnings.push(format!(
                "cannot set {fps} fps: the driver has a fixed frame rate"
            ));
        }
    }
    // SAFETY: as above; S_PARM writes back the interval the driver chose.
    let f = unsafe { p.parm.capture.timeperframe };
    (f.numerator > 0 && f.denominator > 0)
        .then(|| 1_000_000 * f.numerator as u64 / f.denominator as u64)
}

/// Requests, maps and queues the capture buffers.
fn map_buffers(fd: RawFd, device: &str) -> Result<Vec<Mapping>> {
    let mut req = sys::RequestBuffers {
        count: BUFFERS,
        type_: sys::BUF_TYPE_VIDEO_CAPTURE,
        memory: sys::MEMORY_MMAP,
        ..sys::zeroed()
    };
    sys::ioctl(fd, sys::VIDIOC_REQBUFS, &mut req)
        .with_context(|| format!("{device}: cannot allocate capture buffers"))?;
    if req.count == 0 {
        bail!("{device}: the driver gave no capture buffers");
    }
    let mut maps = Vec::with_capacity(req.count as usize);
    for index in 0..req.count {
        let mut b = capture_buffer(index);
        sys::ioctl(fd, sys::VIDIOC_QUERYBUF, &mut b)
            .with_context(|| format!("{device}: cannot query buffer {index}"))?;
        // SAFETY: the kernel told us this buffer's offset and length for this descriptor.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                b.length as usize,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd,
                b.m.offset as libc::off_t,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error())
                .with_context(|| format!("{device}: cannot map buffer {index}"));
        }
        maps.push(Mapping {
            ptr,
            len: b.length as usize,
        });
        sys::ioctl(fd, sys::VIDIOC_QBUF, &mut b)
            .with_context(|| format!("{device}: cannot queue buffer {index}"))?;
    }
    Ok(maps)
}

fn capture_buffer(index: u32) -> sys::Buffer {
    sys::Buffer {
        index,
        type_: sys::BUF_TYPE_VIDEO_CAPTURE,
        memory: sys::MEMORY_MMAP,
        ..sys::zeroed()
    }
}

/// The device's capabilities, if it is a streaming capture node.
fn query_capture_caps(fd: RawFd, device: &str) -> Result<sys::Capability> {
    let mut caps: sys::Capability = sys::zeroed();
    sys::ioctl(fd, sys::VIDIOC_QUERYCAP, &mut caps)
        .with_context(|| format!("{device}: not a V4L2 device"))?;
    let node_caps = if caps.capabilities & sys::CAP_DEVICE_CAPS != 0 {
        caps.device_caps
    } else {
        caps.capabilities
    };
    if node_caps & sys::CAP_VIDEO_CAPTURE == 0 || node_caps & sys::CAP_STREAMING == 0 {
        bail!(
            "{device}: not a streaming capture device ({}; a camera's second /dev/video node is \
             usually its metadata node)",
            sys::c_str(&caps.card)
        );
    }
    Ok(caps)
}

/// The first of GREY, YUYV, MJPG the device offers.
fn choose_format(fd: RawFd, device: &str) -> Result<PixelFormat> {
    let offered = offered_formats(fd);
    [PixelFormat::Grey, PixelFormat::Yuyv, PixelFormat::Mjpeg]
        .into_iter()
        .find(|f| offered.contains(&f.fourcc()))
        .with_context(|| {
            format!(
                "{device}: offers none of GREY, YUYV, MJPG (has {})",
                offered
                    .iter()
                    .map(|&f| sys::fourcc_str(f))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
}

/// Sets `wanted` at the configured size; an error unless the camera took exactly that.
fn set_format(fd: RawFd, s: &V4l2Settings, wanted: PixelFormat) -> Result<sys::PixFormat> {
    let mut fmt: sys::Format = sys::zeroed();
    fmt.type_ = sys::BUF_TYPE_VIDEO_CAPTURE;
    fmt.fmt.pix = sys::PixFormat {
        width: s.width_px,
        height: s.height_px,
        pixelformat: wanted.fourcc(),
        field: sys::FIELD_NONE,
        ..sys::zeroed()
    };
    sys::ioctl(fd, sys::VIDIOC_S_FMT, &mut fmt)
        .with_context(|| format!("{}: cannot set format", s.device))?;
    // SAFETY: `pix` is the member S_FMT fills for a capture stream.
    let pix = unsafe { fmt.fmt.pix };
    if pix.pixelformat != wanted.fourcc() {
        bail!(
            "{}: asked for {}, camera gave {}",
            s.device,
            sys::fourcc_str(wanted.fourcc()),
            sys::fourcc_str(pix.pixelformat)
        );
    }
    if pix.width != s.width_px || pix.height != s.height_px {
        bail!(
            "{}: asked for {}x{}, camera gave {}x{}; configure a size it supports",
            s.device,
            s.width_px,
            s.height_px,
            pix.width,
            pix.height
        );
    }
    Ok(pix)
}

/// Manual exposure and gain when configured; what the camera refuses becomes a warning.
fn set_exposure_and_gain(fd: RawFd, s: &V4l2Settings, warnings: &mut Vec<String>) {
    if let Some(us) = s.exposure_us {
        for (id, v, what) in [
            (
                sys::CID_EXPOSURE_AUTO,
                sys::EXPOSURE_MANUAL,
                "manual exposure",
            ),
            // V4L2_CID_EXPOSURE_ABSOLUTE is in units of 100 µs.
            (
                sys::CID_EXPOSURE_ABSOLUTE,
                (us / 100).max(1) as i32,
                "exposure time",
            ),
        ] {
            if let Err(e) = set_control(fd, id, v) {
                warnings.push(format!("cannot set {what}: {e}"));
            }
        }
    }
    if let Some(g) = s.gain {
        let g = g.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        if let Err(e) = set_control(fd, sys::CID_GAIN, g) {
            warnings.push(format!("cannot set gain: {e}"));
        }
    }
}

impl V4l2Source {
    /// Opens the device, sets format, frame rate and controls, maps the buffers and starts
    /// streaming.
    pub fn open(s: &V4l2Settings) -> Result<Self> {
        // Non-blocking: frames are waited for with poll, so a stalled camera can't hang us.
        let device = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NONBLOCK | libc::O_CLOEXEC)
            .open(&s.device)
            .with_context(|| format!("cannot open {}", s.device))?;
        let fd = device.as_raw_fd();
        let caps = query_capture_caps(fd, &s.device)?;
        let wanted = match s.format {
            Some(f) => f,
            None => choose_format(fd, &s.device)?,
        };
        let pix = set_format(fd, s, wanted)?;
        let mut warnings = Vec::new();
        let interval_us = set_frame_rate(fd, s.fps, &mut warnings)
            .unwrap_or_else(|| (1e6 / s.fps.max(1.0)) as u64);
        set_exposure_and_gain(fd, s, &mut warnings);
        let buffers = map_buffers(fd, &s.device)?;
        let mut source = Self {
            buffers,
            device,
            streaming: false,
            format: wanted,
            width: pix.width,
            height: pix.height,
            stride: pix.bytesperline as usize,
            frame_interval_us: interval_us,
            exposure_us: s.exposure_us,
            last_frame: Instant::now(),
            seq: 0,
            fallback_stamps: 0,
            warnings,
            describe: format!(
                "V4L2 {} ({}, {}x{} {} at {:.0} fps)",
                s.device,
                sys::c_str(&caps.card),
                pix.width,
                pix.height,
                sys::fourcc_str(pix.pixelformat),
                1e6 / interval_us.max(1) as f64
            ),
        };
        let mut kind = sys::BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
        sys::ioctl(fd, sys::VIDIOC_STREAMON, &mut kind)
            .with_context(|| format!("{}: cannot start streaming", s.device))?;
        source.streaming = true;
        Ok(source)
    }

    /// Exposure start on the co-processor clock from a buffer's stamp and flags.
    fn exposure_start_us(&mut self, flags: u32, sec: i64, usec: i64, dequeued_us: u64) -> u64 {
        exposure_start_us(
            flags,
            sec,
            usec,
            self.exposure_us
                .map(u64::from)
                .unwrap_or(self.frame_interval_us),
        )
        .unwrap_or_else(|| {
            self.fallback_stamps += 1;
            dequeued_us.saturating_sub(self.frame_interval_us)
        })
    }

    /// Waits up to [`POLL`] for a filled buffer; `None` when none came.
    fn dequeue(&mut self) -> Result<Option<sys::Buffer>, SourceError> {
        let fd = self.device.as_raw_fd();
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut pfd, 1, POLL.as_millis() as libc::c_int) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EINTR) {
                return Ok(None);
            }
            return Err(SourceError::Lost(format!("poll: {e}")));
        }
        if n == 0 {
            return Ok(None);
        }
        if pfd.revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0
            && pfd.revents & libc::POLLIN == 0
        {
            return Err(SourceError::Lost(
                "the device reported an error (unplugged?)".into(),
            ));
        }
        let mut b = capture_buffer(0);
        match sys::ioctl(fd, sys::VIDIOC_DQBUF, &mut b) {
            Ok(()) => Ok(Some(b)),
            Err(e) if e.raw_os_error() == Some(libc::EAGAIN) => Ok(None),
            Err(e) => Err(SourceError::Lost(format!("dequeue: {e}"))),
        }
    }

    /// Luma of a dequeued buffer's bytes.
    fn luma(&self, data: &[u8]) -> Result<Vec<u8>> {
        let (w, h) = (self.width, self.height);
        match self.format {
            PixelFormat::Grey => luma_from_grey(w, h, self.stride.max(w as usize), data),
            PixelFormat::Yuyv => luma_from_yuyv(w, h, self.stride.max(2 * w as usize), data),
            PixelFormat::Mjpeg => luma_from_jpeg(data).and_then(|(jw, jh, l)| {
                if (jw, jh) != (w, h) {
                    bail!("MJPEG frame is {jw}x{jh}, stream is {w}x{h}");
                }
                Ok(l)
            }),
        }
    }
}

/// The start of exposure from a V4L2 buffer stamp, or `None` when the stamp is not on
/// `CLOCK_MONOTONIC`. `end_to_start_us` is what to back off an end-of-frame stamp by.
fn exposure_start_us(flags: u32, sec: i64, usec: i64, end_to_start_us: u64) -> Option<u64> {
    if flags & sys::BUF_FLAG_TIMESTAMP_MASK != sys::BUF_FLAG_TIMESTAMP_MONOTONIC
        || sec < 0
        || usec < 0
        || (sec == 0 && usec == 0)
    {
        return None;
    }
    let t = sec as u64 * 1_000_000 + usec as u64;
    if flags & sys::BUF_FLAG_TSTAMP_SRC_MASK == sys::BUF_FLAG_TSTAMP_SRC_SOE {
        return Some(t);
    }
    Some(t.saturating_sub(end_to_start_us))
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let Some(mut b) = self.dequeue()? else {
            if self.last_frame.elapsed() > STALL {
                return Err(SourceError::Lost(format!(
                    "no frame for {} s",
                    STALL.as_secs()
                )));
            }
            return Ok(None);
        };
        let dequeued_us = monotonic_us();
        self.last_frame = Instant::now();
        let converted = match self.buffers.get(b.index as usize) {
            None => Err(SourceError::Lost(format!(
                "driver returned unknown buffer {}",
                b.index
            ))),
            Some(_) if b.flags & sys::BUF_FLAG_ERROR != 0 => Err(SourceError::BadFrame(
                "driver flagged the buffer as corrupt".into(),
            )),
            Some(map) => {
                let data = map.bytes();
                let used = (b.bytesused as usize).min(data.len());
                self.luma(&data[..used])
                    .map_err(|e| SourceError::BadFrame(format!("{e:#}")))
            }
        };
        // Hand the buffer back before anything else can fail: a lost buffer starves the stream.
        if (b.index as usize) < self.buffers.len() {
            let fd = self.device.as_raw_fd();
            if let Err(e) = sys::ioctl(fd, sys::VIDIOC_QBUF, &mut b) {
                return Err(SourceError::Lost(format!("re-queue: {e}")));
            }
        }
        let luma = converted?;
        // time_t is 32 bits on 32-bit ARM, 64 here.
        #[allow(clippy::useless_conversion)]
        let t = self.exposure_start_us(
            b.flags,
            i64::from(b.timestamp.tv_sec),
            i64::from(b.timestamp.tv_usec),
            dequeued_us,
        );
        let frame = Frame::new(self.width, self.height, luma, Stamp::coproc(t), self.seq)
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
        // Stop streaming before the mappings go; errors (an unplugged camera) change nothing.
        if self.streaming {
            let mut kind = sys::BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
            let _ = sys::ioctl(self.device.as_raw_fd(), sys::VIDIOC_STREAMOFF, &mut kind);
        }
        self.buffers.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(device: &str) -> V4l2Settings {
        V4l2Settings {
            device: device.into(),
            width_px: 640,
            height_px: 480,
            fps: 30.0,
            format: None,
            exposure_us: None,
            gain: None,
        }
    }

    #[test]
    fn missing_and_non_v4l2_devices_are_clear_errors() {
        let e = V4l2Source::open(&settings("/dev/video-none-here"))
            .err()
            .unwrap();
        assert!(
            format!("{e:#}").contains("cannot open /dev/video-none-here"),
            "{e:#}"
        );
        let e = V4l2Source::open(&settings("/dev/null")).err().unwrap();
        assert!(
            format!("{e:#}").contains("/dev/null: not a V4L2 device"),
            "{e:#}"
        );
    }

    #[test]
    fn stamps_are_exposure_start_on_the_monotonic_clock() {
        let mono = sys::BUF_FLAG_TIMESTAMP_MONOTONIC;
        // Start of exposure: as stamped.
        let soe = mono | sys::BUF_FLAG_TSTAMP_SRC_SOE;
        assert_eq!(exposure_start_us(soe, 12, 345, 9000), Some(12_000_345));
        // End of frame: backed off by the exposure.
        assert_eq!(exposure_start_us(mono, 12, 345, 9000), Some(11_991_345));
        // Not monotonic (unknown or copied stamps): no stamp to trust.
        assert_eq!(exposure_start_us(0, 12, 345, 9000), None);
        assert_eq!(exposure_start_us(0x4000, 12, 345, 9000), None);
        assert_eq!(exposure_start_us(mono, -1, 0, 9000), None);
    }

    #[test]
    fn pixel_formats_parse_and_map_to_fourcc() {
        assert_eq!(PixelFormat::parse("auto").unwrap(), None);
        assert_eq!(PixelFormat::parse("yuy2").unwrap(), Some(PixelFormat::Yuyv));
        assert_eq!(PixelFormat::Mjpeg.fourcc(), sys::fourcc(b"MJPG"));
        assert!(PixelFormat::parse("NV12").is_err());
    }
}
