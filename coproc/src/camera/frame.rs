//! A grayscale frame with the time its exposure started, and conversions into one.
//!
//! Detection needs only luma, so every source hands over 8-bit luma: GREY as is, YUYV's Y bytes,
//! MJPEG decoded to its Y plane, colour files converted with BT.601 weights.

use anyhow::{Result, bail};
use phil_wire::Stamp;

/// One 8-bit grayscale image, rows packed (stride = width).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
    /// Start of exposure, co-processor clock.
    pub exposure: Stamp,
    /// Counts frames the source produced (gaps show frames dropped before detection).
    pub seq: u64,
}

/// Smallest frame the detector is given: below this no tag is decodable anyway, and the C
/// library's quad search assumes a few pixels of image.
pub const MIN_SIDE_PX: u32 = 16;
/// Largest accepted frame side, so a corrupt header cannot make us allocate gigabytes.
pub const MAX_SIDE_PX: u32 = 8192;

impl Frame {
    /// Wraps packed luma; errors if the size does not match or is out of range.
    pub fn new(width: u32, height: u32, data: Vec<u8>, exposure: Stamp, seq: u64) -> Result<Self> {
        check_size(width, height)?;
        if data.len() != width as usize * height as usize {
            bail!(
                "{width}x{height} frame needs {} bytes, got {}",
                width as usize * height as usize,
                data.len()
            );
        }
        Ok(Self {
            width,
            height,
            data,
            exposure,
            seq,
        })
    }

    pub fn pixel(&self, x: u32, y: u32) -> u8 {
        self.data[y as usize * self.width as usize + x as usize]
    }
}

/// Frame sizes the pipeline accepts.
pub fn check_size(width: u32, height: u32) -> Result<()> {
    if !(MIN_SIDE_PX..=MAX_SIDE_PX).contains(&width)
        || !(MIN_SIDE_PX..=MAX_SIDE_PX).contains(&height)
    {
        bail!(
            "frame size {width}x{height} is outside {MIN_SIDE_PX}..={MAX_SIDE_PX} pixels per side"
        );
    }
    Ok(())
}

/// Luma of packed YUYV (YUY2): every other byte. `stride` is bytes per row (≥ 2·width).
pub fn luma_from_yuyv(width: u32, height: u32, stride: usize, src: &[u8]) -> Result<Vec<u8>> {
    check_size(width, height)?;
    let (w, h) = (width as usize, height as usize);
    if stride < 2 * w || src.len() < stride * (h - 1) + 2 * w {
        bail!(
            "YUYV buffer of {} bytes is too small for {width}x{height}",
            src.len()
        );
    }
    let mut out = Vec::with_capacity(w * h);
    for row in 0..h {
        let line = &src[row * stride..row * stride + 2 * w];
        out.extend(line.iter().step_by(2));
    }
    Ok(out)
}

/// Packed 8-bit luma with a row stride (GREY), copied into a packed frame buffer.
pub fn luma_from_grey(width: u32, height: u32, stride: usize, src: &[u8]) -> Result<Vec<u8>> {
    check_size(width, height)?;
    let (w, h) = (width as usize, height as usize);
    if stride < w || src.len() < stride * (h - 1) + w {
        bail!(
            "GREY buffer of {} bytes is too small for {width}x{height}",
            src.len()
        );
    }
    if stride == w {
        return Ok(src[..w * h].to_vec());
    }
    let mut out = Vec::with_capacity(w * h);
    for row in 0..h {
        out.extend_from_slice(&src[row * stride..row * stride + w]);
    }
    Ok(out)
}

/// BT.601 luma of one 8-bit RGB pixel, in integer arithmetic.
pub fn luma_601(r: u8, g: u8, b: u8) -> u8 {
    ((77 * r as u32 + 150 * g as u32 + 29 * b as u32 + 128) >> 8) as u8
}

/// A JPEG (one MJPEG frame) decoded to its luma plane only: no colour conversion spent.
pub fn luma_from_jpeg(jpeg: &[u8]) -> Result<(u32, u32, Vec<u8>)> {
    use zune_jpeg::JpegDecoder;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::Luma)
        .set_max_width(MAX_SIDE_PX as usize)
        .set_max_height(MAX_SIDE_PX as usize);
    let mut dec = JpegDecoder::new_with_options(jpeg, options);
    let pixels = match dec.decode() {
        Ok(p) => p,
        Err(e) => bail!("corrupt MJPEG frame: {e:?}"),
    };
    let Some((w, h)) = dec.dimensions() else {
        bail!("MJPEG frame has no size");
    };
    let (w, h) = (w as u32, h as u32);
    check_size(w, h)?;
    if pixels.len() != w as usize * h as usize {
        bail!(
            "MJPEG frame decoded to {} bytes, expected {w}x{h}",
            pixels.len()
        );
    }
    Ok((w, h, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_keeps_the_y_bytes() {
        let w = 16;
        let h = 16;
        let mut src = vec![0u8; 2 * w * h + 8 * h];
        let stride = 2 * w + 8;
        for y in 0..h {
            for x in 0..w {
                src[y * stride + 2 * x] = (x + y) as u8;
                src[y * stride + 2 * x + 1] = 200;
            }
        }
        let l = luma_from_yuyv(w as u32, h as u32, stride, &src).unwrap();
        assert_eq!(l[3 * w + 5], 8);
        assert!(luma_from_yuyv(w as u32, h as u32, stride, &src[..100]).is_err());
    }

    #[test]
    fn sizes_are_checked() {
        assert!(Frame::new(640, 480, vec![0; 10], Stamp::coproc(0), 0).is_err());
        assert!(Frame::new(8, 8, vec![0; 64], Stamp::coproc(0), 0).is_err());
        assert!(Frame::new(16, 16, vec![0; 256], Stamp::coproc(0), 0).is_ok());
    }

    #[test]
    fn luma_weights() {
        assert_eq!(luma_601(255, 255, 255), 255);
        assert_eq!(luma_601(0, 0, 0), 0);
        assert_eq!(luma_601(255, 0, 0), 77);
    }

    #[test]
    fn garbage_jpeg_is_an_error() {
        assert!(luma_from_jpeg(&[0xff, 0xd8, 0x00, 0x01, 0x02]).is_err());
        assert!(luma_from_jpeg(&[]).is_err());
    }
}
