//! Board views from images: phil's own 36h11 detector finds the aprilgrid's tags, and each
//! tag's four corners pair with their board positions.

use anyhow::Result;
use phil_coproc::camera::aprilgrid::AprilGrid;
use phil_coproc::camera::detect::{Detector, DetectorConfig, Rejections, TagFilter};

use super::fit::View;

/// Fewest board tags an image needs to count as a view.
pub const MIN_TAGS_PER_VIEW: usize = 4;

/// Finds the board in images.
pub struct BoardDetector {
    grid: AprilGrid,
    detector: Detector,
    filter: TagFilter,
}

impl BoardDetector {
    pub fn new(grid: AprilGrid) -> Result<Self> {
        grid.validate()?;
        // Unknown lens: corners are refined in raw pixels (short tag edges are nearly straight
        // even through a distorting lens).
        let config = DetectorConfig::default();
        Ok(Self {
            filter: TagFilter::new(&config, grid.ids()),
            detector: Detector::new(&config)?,
            grid,
        })
    }

    pub fn grid(&self) -> &AprilGrid {
        &self.grid
    }

    /// The board's corners seen in one grayscale image; `None` with fewer than
    /// [`MIN_TAGS_PER_VIEW`] board tags.
    pub fn view(
        &mut self,
        name: &str,
        width: u32,
        height: u32,
        luma: &[u8],
    ) -> Result<Option<View>> {
        let raw = self.detector.detect(width, height, luma)?;
        let mut rejected = Rejections::default();
        let tags = self.filter.apply(&raw, &mut rejected);
        if tags.len() < MIN_TAGS_PER_VIEW {
            return Ok(None);
        }
        let mut view = View {
            name: name.to_string(),
            board_m: Vec::with_capacity(4 * tags.len()),
            image_px: Vec::with_capacity(4 * tags.len()),
        };
        for t in &tags {
            let Some(board) = self.grid.tag_corners_m(t.id) else {
                continue;
            };
            view.board_m.extend(board);
            view.image_px.extend(t.corners_px);
        }
        Ok(Some(view))
    }
}
