//! Kalibr's "aprilgrid" calibration board: a grid of AprilTag 36h11 tags with small black squares
//! in the gaps between them, IDs row by row from the bottom-left. One definition for the board
//! generator, the renderer and the calibration fit.
//!
//! Board frame (as the renderer's plane frame): origin at the bottom-left corner of tag
//! `first_id`'s black square, x along a row, y up the columns, z out of the printed face, metres.

use anyhow::{Result, bail};
use nalgebra::Point3;

/// A board's layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AprilGrid {
    /// Tags per row (Kalibr's `tagCols`).
    pub cols: u32,
    /// Rows of tags (Kalibr's `tagRows`).
    pub rows: u32,
    /// Side of a tag's black square, m (Kalibr's `tagSize`).
    pub tag_size_m: f64,
    /// Gap between neighbouring tags as a fraction of `tag_size_m` (Kalibr's `tagSpacing`, 0.3).
    pub spacing_ratio: f64,
    /// ID of the bottom-left tag.
    pub first_id: u16,
}

/// Side of the gap squares as a share of the gap (see [`AprilGrid::corner_squares_m`]).
const CORNER_SQUARE_SHARE: f64 = 0.8;

/// Highest 36h11 ID.
const LAST_36H11_ID: u32 = 586;

impl AprilGrid {
    /// Kalibr's default board shape (6 × 6 tags, spacing 0.3) with tags of `tag_size_m`.
    pub fn kalibr(tag_size_m: f64) -> Self {
        Self {
            cols: 6,
            rows: 6,
            tag_size_m,
            spacing_ratio: 0.3,
            first_id: 0,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.cols < 2 || self.rows < 2 || self.cols > 50 || self.rows > 50 {
            bail!("an aprilgrid needs 2..=50 rows and columns");
        }
        if !(self.tag_size_m.is_finite() && self.tag_size_m > 0.0 && self.tag_size_m < 10.0) {
            bail!("tag size must be a positive number of metres");
        }
        // Below 0.25 the tags' white quiet zones (1/8 of the size each side) would overlap the
        // corner squares.
        if !(self.spacing_ratio.is_finite() && (0.25..=2.0).contains(&self.spacing_ratio)) {
            bail!("tag spacing must be 0.25..=2 times the tag size");
        }
        if self.first_id as u32 + self.cols * self.rows - 1 > LAST_36H11_ID {
            bail!("the board's IDs run past 36h11's last ID ({LAST_36H11_ID})");
        }
        Ok(())
    }

    /// Distance between the same corner of neighbouring tags, m.
    pub fn pitch_m(&self) -> f64 {
        self.tag_size_m * (1.0 + self.spacing_ratio)
    }

    /// Width and height of the pattern (outer tag edges), m.
    pub fn extent_m(&self) -> [f64; 2] {
        let gap = self.tag_size_m * self.spacing_ratio;
        [
            self.cols as f64 * self.pitch_m() - gap,
            self.rows as f64 * self.pitch_m() - gap,
        ]
    }

    pub fn tag_count(&self) -> u32 {
        self.cols * self.rows
    }

    pub fn contains(&self, id: u16) -> bool {
        (self.first_id as u32..self.first_id as u32 + self.tag_count()).contains(&(id as u32))
    }

    /// Every tag's ID.
    pub fn ids(&self) -> impl Iterator<Item = u16> + '_ {
        (0..self.tag_count()).map(|i| self.first_id + i as u16)
    }

    /// Bottom-left corner of tag `id`'s black square in the board frame.
    pub fn tag_origin_m(&self, id: u16) -> Option<[f64; 2]> {
        if !self.contains(id) {
            return None;
        }
        let i = (id - self.first_id) as u32;
        let (r, c) = (i / self.cols, i % self.cols);
        Some([c as f64 * self.pitch_m(), r as f64 * self.pitch_m()])
    }

    /// Tag `id`'s corners in the board frame, in phil's canonical order (bottom-left,
    /// bottom-right, top-right, top-left seen from the front), as the detector reports them.
    pub fn tag_corners_m(&self, id: u16) -> Option<[Point3<f64>; 4]> {
        let [x, y] = self.tag_origin_m(id)?;
        let s = self.tag_size_m;
        Some([
            Point3::new(x, y, 0.0),
            Point3::new(x + s, y, 0.0),
            Point3::new(x + s, y + s, 0.0),
            Point3::new(x, y + s, 0.0),
        ])
    }

    /// Centres of the black squares in the gaps (Kalibr draws one at every inner and outer
    /// crossing of the gaps), board frame, and their side, m.
    ///
    /// phil draws them at 80 % of Kalibr's size: Kalibr's touch the tags' corners, and where
    /// print or rounding joins them the AprilTag 3 quad search sees one dark blob and loses the
    /// tag (5 of 36 on a sharp 150 dpi print). Only the tags' corners are measured, and their
    /// layout is Kalibr's, so either board calibrates.
    pub fn corner_squares_m(&self) -> (Vec<[f64; 2]>, f64) {
        let gap = self.tag_size_m * self.spacing_ratio;
        let side = CORNER_SQUARE_SHARE * gap;
        let mut out = Vec::new();
        for r in 0..=self.rows {
            for c in 0..=self.cols {
                out.push([
                    c as f64 * self.pitch_m() - 0.5 * gap,
                    r as f64 * self.pitch_m() - 0.5 * gap,
                ]);
            }
        }
        (out, side)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_row_major_from_the_bottom_left() {
        let g = AprilGrid::kalibr(0.1);
        g.validate().unwrap();
        let c0 = g.tag_corners_m(0).unwrap();
        assert_eq!(c0[0], Point3::new(0.0, 0.0, 0.0));
        assert!((c0[2].x - 0.1).abs() < 1e-12 && (c0[2].y - 0.1).abs() < 1e-12);
        let c7 = g.tag_corners_m(7).unwrap();
        assert!((c7[0].x - 0.13).abs() < 1e-12 && (c7[0].y - 0.13).abs() < 1e-12);
        assert!(g.tag_corners_m(36).is_none());
        assert!((g.extent_m()[0] - (6.0 * 0.13 - 0.03)).abs() < 1e-12);
        assert_eq!(g.corner_squares_m().0.len(), 49);
        let bad = AprilGrid { first_id: 580, ..g };
        assert!(bad.validate().is_err());
        assert!(
            AprilGrid {
                spacing_ratio: 0.1,
                ..g
            }
            .validate()
            .is_err()
        );
    }
}
