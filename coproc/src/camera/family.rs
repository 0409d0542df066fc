//! The AprilTag 36h11 bit patterns, straight from the reference C library's family table, so the
//! synthetic renderer draws exactly the codes the detector decodes.

use anyhow::{Result, bail};

/// Cells across a 36h11 tag image: a 1-cell white quiet zone, a 1-cell black border and the 6×6
/// data bits.
pub const TOTAL_CELLS: usize = 10;
/// Cells across the black square (what "tag size" measures).
pub const BORDER_CELLS: usize = 8;
/// Codes in the family.
pub const NCODES: u16 = 587;

/// One tag's cells, row-major from the top-left as printed: `true` = white.
pub type Pattern = [[bool; TOTAL_CELLS]; TOTAL_CELLS];

/// The rendered cells of 36h11 tag `id`.
pub fn pattern(id: u16) -> Result<Pattern> {
    if id >= NCODES {
        bail!("AprilTag 36h11 has IDs 0..={}, not {id}", NCODES - 1);
    }
    // SAFETY: tag36h11_create returns an owned, fully initialised family (or null on allocation
    // failure); apriltag_to_image is given a valid family and an index below ncodes (checked
    // above, its assert would abort otherwise) and returns an owned total_width² image, which we
    // read within width/height/stride and then free; the family is freed after.
    unsafe {
        let fam = apriltag_sys::tag36h11_create();
        if fam.is_null() {
            bail!("cannot create the AprilTag 36h11 family (out of memory)");
        }
        if (*fam).total_width as usize != TOTAL_CELLS || id as u32 >= (*fam).ncodes {
            apriltag_sys::tag36h11_destroy(fam);
            bail!("unexpected AprilTag 36h11 family layout");
        }
        let im = apriltag_sys::apriltag_to_image(fam, id as u32);
        if im.is_null() {
            apriltag_sys::tag36h11_destroy(fam);
            bail!("cannot render AprilTag 36h11 id {id} (out of memory)");
        }
        let mut out = [[false; TOTAL_CELLS]; TOTAL_CELLS];
        let stride = (*im).stride as usize;
        for (r, row) in out.iter_mut().enumerate() {
            for (c, cell) in row.iter_mut().enumerate() {
                *cell = *(*im).buf.add(r * stride + c) > 127;
            }
        }
        apriltag_sys::image_u8_destroy(im);
        apriltag_sys::tag36h11_destroy(fam);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)] // rows and columns of the same index, both needed
    fn patterns_have_the_36h11_frame() {
        for id in [0u16, 1, 7, 586] {
            let p = pattern(id).unwrap();
            for i in 0..TOTAL_CELLS {
                // White quiet zone outside, black border inside it.
                assert!(p[0][i] && p[9][i] && p[i][0] && p[i][9], "id {id}");
                if (1..9).contains(&i) {
                    assert!(!p[1][i] && !p[8][i] && !p[i][1] && !p[i][8], "id {id}");
                }
            }
        }
        assert_ne!(pattern(1).unwrap(), pattern(2).unwrap());
        assert!(pattern(587).is_err());
    }
}
