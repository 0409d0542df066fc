//! The few V4L2 structures and ioctls phil uses, declared by hand from `linux/videodev2.h`.
//!
//! Why by hand: the `v4l` crate's `v4l2-sys-mit` runs bindgen at build time, so building phil
//! (and cross-building it) needed libclang installed. Capture needs thirteen ioctls and seven
//! structs whose layout is a stable kernel ABI, so declaring them here on `libc` costs less than
//! any dependency. `linuxvideo` (pure Rust) was the alternative; it adds its own buffer and
//! error types around the same ioctls and has one maintainer, and we would still have to reach
//! under it for the buffer flags that say which clock and which instant a stamp is.
//!
//! Layout follows the C definitions field for field with `#[repr(C)]`; `timeval` and
//! `unsigned long` come from `libc`, so the sizes are right on 64-bit (aarch64, x86-64) and on
//! 32-bit ARM (the sizes are checked at compile time below, and the ioctl numbers, which encode
//! them, in the tests). Request numbers use the asm-generic `_IOC` encoding (x86, ARM, AArch64,
//! RISC-V), the architectures phil targets.

use std::io;
use std::os::fd::RawFd;

// --- constants (videodev2.h) ---
pub const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
pub const MEMORY_MMAP: u32 = 1;
pub const FIELD_NONE: u32 = 1;
pub const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
pub const CAP_STREAMING: u32 = 0x0400_0000;
pub const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
pub const CAP_TIMEPERFRAME: u32 = 0x1000;
pub const BUF_FLAG_ERROR: u32 = 0x0000_0040;
pub const BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
pub const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
pub const BUF_FLAG_TSTAMP_SRC_MASK: u32 = 0x0007_0000;
pub const BUF_FLAG_TSTAMP_SRC_SOE: u32 = 0x0001_0000;

// V4L2 control IDs (linux/v4l2-controls.h).
pub const CID_GAIN: u32 = 0x0098_0913;
pub const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
pub const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_EXPOSURE_MANUAL`.
pub const EXPOSURE_MANUAL: i32 = 1;

/// A four-character code (`v4l2_fourcc`).
pub const fn fourcc(code: &[u8; 4]) -> u32 {
    (code[0] as u32) | (code[1] as u32) << 8 | (code[2] as u32) << 16 | (code[3] as u32) << 24
}

/// A four-character code as text, for messages.
pub fn fourcc_str(code: u32) -> String {
    code.to_le_bytes()
        .iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect()
}

// --- structures ---

/// `struct v4l2_capability`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Capability {
    pub driver: [u8; 16],
    pub card: [u8; 32],
    pub bus_info: [u8; 32],
    pub version: u32,
    pub capabilities: u32,
    pub device_caps: u32,
    pub reserved: [u32; 3],
}

/// `struct v4l2_fmtdesc`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct FmtDesc {
    pub index: u32,
    pub type_: u32,
    pub flags: u32,
    pub description: [u8; 32],
    pub pixelformat: u32,
    pub mbus_code: u32,
    pub reserved: [u32; 3],
}

/// `struct v4l2_pix_format`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct PixFormat {
    pub width: u32,
    pub height: u32,
    pub pixelformat: u32,
    pub field: u32,
    pub bytesperline: u32,
    pub sizeimage: u32,
    pub colorspace: u32,
    pub priv_: u32,
    pub flags: u32,
    pub ycbcr_enc: u32,
    pub quantization: u32,
    pub xfer_func: u32,
}

/// The union in `struct v4l2_format`; `v4l2_window` in it holds pointers, hence the alignment.
#[repr(C)]
#[derive(Clone, Copy)]
pub union FormatUnion {
    pub pix: PixFormat,
    pub raw_data: [u8; 200],
    _align: [usize; 0],
}

/// `struct v4l2_format`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Format {
    pub type_: u32,
    pub fmt: FormatUnion,
}

/// `struct v4l2_requestbuffers`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct RequestBuffers {
    pub count: u32,
    pub type_: u32,
    pub memory: u32,
    pub capabilities: u32,
    pub flags: u8,
    pub reserved: [u8; 3],
}

/// `struct v4l2_timecode`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Timecode {
    pub type_: u32,
    pub flags: u32,
    pub frames: u8,
    pub seconds: u8,
    pub minutes: u8,
    pub hours: u8,
    pub userbits: [u8; 4],
}

/// The `m` union of `struct v4l2_buffer`.
#[repr(C)]
#[derive(Clone, Copy)]
pub union BufferM {
    pub offset: u32,
    pub userptr: libc::c_ulong,
    pub planes: *mut libc::c_void,
    pub fd: i32,
}

/// `struct v4l2_buffer`. `timestamp` is a `timeval`: its `time_t` is 32 bits on 32-bit ARM
/// glibc, 64 bits on 64-bit targets, and `libc` knows which.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Buffer {
    pub index: u32,
    pub type_: u32,
    pub bytesused: u32,
    pub flags: u32,
    pub field: u32,
    pub timestamp: libc::timeval,
    pub timecode: Timecode,
    pub sequence: u32,
    pub memory: u32,
    pub m: BufferM,
    pub length: u32,
    pub reserved2: u32,
    pub request_fd: i32,
}

/// `struct v4l2_fract`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct Fract {
    pub numerator: u32,
    pub denominator: u32,
}

/// `struct v4l2_captureparm`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct CaptureParm {
    pub capability: u32,
    pub capturemode: u32,
    pub timeperframe: Fract,
    pub extendedmode: u32,
    pub readbuffers: u32,
    pub reserved: [u32; 4],
}

/// The union in `struct v4l2_streamparm`.
#[repr(C)]
#[derive(Clone, Copy)]
pub union StreamParmUnion {
    pub capture: CaptureParm,
    pub raw_data: [u8; 200],
}

/// `struct v4l2_streamparm`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct StreamParm {
    pub type_: u32,
    pub parm: StreamParmUnion,
}

/// `struct v4l2_control`.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Control {
    pub id: u32,
    pub value: i32,
}

/// A zeroed V4L2 structure, which is what the kernel expects callers to start from.
pub fn zeroed<T: Copy>() -> T {
    // SAFETY: only used with the plain-data structs above, for which all-zero bytes are valid
    // (integers, byte arrays, unions of those and a raw pointer).
    unsafe { std::mem::zeroed() }
}

// The kernel ABI sizes; a mistake here would make every request number wrong.
const _: () = {
    use std::mem::size_of;
    assert!(size_of::<Capability>() == 104);
    assert!(size_of::<FmtDesc>() == 64);
    assert!(size_of::<PixFormat>() == 48);
    assert!(size_of::<RequestBuffers>() == 20);
    assert!(size_of::<StreamParm>() == 204);
    assert!(size_of::<Control>() == 8);
    #[cfg(target_pointer_width = "64")]
    assert!(size_of::<Format>() == 208 && size_of::<Buffer>() == 88);
    #[cfg(target_pointer_width = "32")]
    assert!(size_of::<Format>() == 204 && size_of::<Buffer>() == 68);
};

// --- request numbers (asm-generic/ioctl.h) ---
const IOC_WRITE: u32 = 1;
const IOC_READ: u32 = 2;

const fn ioc(dir: u32, nr: u32, size: usize) -> u32 {
    (dir << 30) | ((size as u32) << 16) | ((b'V' as u32) << 8) | nr
}
const fn ior<T>(nr: u32) -> u32 {
    ioc(IOC_READ, nr, std::mem::size_of::<T>())
}
const fn iow<T>(nr: u32) -> u32 {
    ioc(IOC_WRITE, nr, std::mem::size_of::<T>())
}
const fn iowr<T>(nr: u32) -> u32 {
    ioc(IOC_READ | IOC_WRITE, nr, std::mem::size_of::<T>())
}

pub const VIDIOC_QUERYCAP: u32 = ior::<Capability>(0);
pub const VIDIOC_ENUM_FMT: u32 = iowr::<FmtDesc>(2);
pub const VIDIOC_S_FMT: u32 = iowr::<Format>(5);
pub const VIDIOC_REQBUFS: u32 = iowr::<RequestBuffers>(8);
pub const VIDIOC_QUERYBUF: u32 = iowr::<Buffer>(9);
pub const VIDIOC_QBUF: u32 = iowr::<Buffer>(15);
pub const VIDIOC_DQBUF: u32 = iowr::<Buffer>(17);
pub const VIDIOC_STREAMON: u32 = iow::<libc::c_int>(18);
pub const VIDIOC_STREAMOFF: u32 = iow::<libc::c_int>(19);
pub const VIDIOC_G_PARM: u32 = iowr::<StreamParm>(21);
pub const VIDIOC_S_PARM: u32 = iowr::<StreamParm>(22);
pub const VIDIOC_S_CTRL: u32 = iowr::<Control>(28);

/// One ioctl on `fd` with `arg`, retried on EINTR.
pub fn ioctl<T>(fd: RawFd, request: u32, arg: &mut T) -> io::Result<()> {
    loop {
        // SAFETY: `arg` is the structure the request number was built from (its size is in
        // the number), and lives across the call.
        let r = unsafe { libc::ioctl(fd, request as _, arg as *mut T) };
        if r != -1 {
            return Ok(());
        }
        let e = io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EINTR) {
            return Err(e);
        }
    }
}

/// A NUL-padded byte array from the kernel as text.
pub fn c_str(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The request numbers `linux/videodev2.h` gives on 64-bit Linux (x86-64, AArch64).
    #[cfg(target_pointer_width = "64")]
    #[test]
    fn request_numbers_match_the_kernel_headers() {
        assert_eq!(VIDIOC_QUERYCAP, 0x8068_5600);
        assert_eq!(VIDIOC_ENUM_FMT, 0xc040_5602);
        assert_eq!(VIDIOC_S_FMT, 0xc0d0_5605);
        assert_eq!(VIDIOC_REQBUFS, 0xc014_5608);
        assert_eq!(VIDIOC_QUERYBUF, 0xc058_5609);
        assert_eq!(VIDIOC_QBUF, 0xc058_560f);
        assert_eq!(VIDIOC_DQBUF, 0xc058_5611);
        assert_eq!(VIDIOC_STREAMON, 0x4004_5612);
        assert_eq!(VIDIOC_STREAMOFF, 0x4004_5613);
        assert_eq!(VIDIOC_G_PARM, 0xc0cc_5615);
        assert_eq!(VIDIOC_S_PARM, 0xc0cc_5616);
        assert_eq!(VIDIOC_S_CTRL, 0xc008_561c);
    }

    #[test]
    fn fourcc_round_trips() {
        assert_eq!(fourcc(b"YUYV"), 0x5659_5559);
        assert_eq!(fourcc_str(fourcc(b"MJPG")), "MJPG");
        assert_eq!(c_str(b"uvcvideo\0\0\0"), "uvcvideo");
    }
}
