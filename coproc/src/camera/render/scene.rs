//! What the synthetic camera looks at: flat rectangular surfaces in the field, each showing a
//! tag pattern, a checkerboard or nothing but paint.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::camera::aprilgrid::AprilGrid;
use crate::camera::family::{self, BORDER_CELLS, Pattern, TOTAL_CELLS};
use crate::camera::field::FieldLayout;
use crate::camera::geometry::tag_from_plane;

/// What is painted on a surface, in its plane frame (x right, y up seen from the front).
#[derive(Clone, Debug, PartialEq)]
pub enum Content {
    /// A 10×10-cell tag image (36h11 layout) whose black square is `size_m` wide, centred.
    Cells {
        cells: Pattern,
        size_m: f64,
        black: f32,
        white: f32,
    },
    /// A square code of another family's layout: `n`×`n` cells row-major from the top-left
    /// (`true` = white), of which the outer ring is the quiet zone and the next the black border
    /// (tag16h5: n = 8, tag25h9: n = 9); the black square is `size_m` wide.
    OtherFamily {
        cells: Vec<bool>,
        n: usize,
        size_m: f64,
    },
    /// A checkerboard of `cell_m` squares (tag-like clutter without a code).
    Checker { cell_m: f64, dark: f32, light: f32 },
    /// Uniform paint.
    Plain,
}

/// One flat rectangle.
#[derive(Clone, Debug, PartialEq)]
pub struct Surface {
    /// Plane frame (x, y span the surface, +z out of its front) in field coordinates.
    pub field_from_plane: Isometry3<f64>,
    /// Half width (plane x) and half height (plane y), m.
    pub half_extent_m: [f64; 2],
    pub content: Content,
    /// Radiance of the surface outside its content (0..1, light included).
    pub panel: f32,
    /// Light falling on this surface relative to nominal.
    pub illumination: f32,
    /// A field tag whose truth (corners, visibility) the renderer reports.
    pub truth_id: Option<u16>,
}

impl Surface {
    /// A 36h11 tag on a white panel `panel_scale` × its size.
    pub fn tag(
        id: u16,
        field_from_tag: &Isometry3<f64>,
        size_m: f64,
        panel_scale: f64,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            field_from_plane: field_from_tag
                * Isometry3::from_parts(Translation3::identity(), tag_from_plane()),
            half_extent_m: [0.5 * size_m * panel_scale; 2],
            content: Content::Cells {
                cells: family::pattern(id)?,
                size_m,
                black: 0.06,
                white: 0.85,
            },
            panel: 0.85,
            illumination: 1.0,
            truth_id: None,
        })
    }

    /// The tag frame (for `Cells` content) relative to the plane frame.
    pub fn plane_from_tag(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::identity(), tag_from_plane().inverse())
    }

    /// Radiance at plane coordinates (lx, ly).
    pub fn radiance_at(&self, lx: f64, ly: f64) -> f32 {
        let value = match &self.content {
            Content::Cells {
                cells,
                size_m,
                black,
                white,
            } => {
                let cell = size_m / BORDER_CELLS as f64;
                let half = 0.5 * TOTAL_CELLS as f64;
                let col = (lx / cell + half).floor();
                let row = (half - ly / cell).floor();
                if (0.0..TOTAL_CELLS as f64).contains(&col)
                    && (0.0..TOTAL_CELLS as f64).contains(&row)
                {
                    if cells[row as usize][col as usize] {
                        *white
                    } else {
                        *black
                    }
                } else {
                    self.panel
                }
            }
            Content::OtherFamily { cells, n, size_m } => {
                let cell = size_m / (*n - 2) as f64;
                let half = 0.5 * *n as f64;
                let col = (lx / cell + half).floor();
                let row = (half - ly / cell).floor();
                if (0.0..*n as f64).contains(&col) && (0.0..*n as f64).contains(&row) {
                    if cells[row as usize * n + col as usize] {
                        0.85
                    } else {
                        0.06
                    }
                } else {
                    self.panel
                }
            }
            Content::Checker {
                cell_m,
                dark,
                light,
            } => {
                let k = (lx / cell_m).floor() as i64 + (ly / cell_m).floor() as i64;
                if k & 1 == 0 { *dark } else { *light }
            }
            Content::Plain => self.panel,
        };
        value * self.illumination
    }
}

/// Everything in view.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scene {
    pub surfaces: Vec<Surface>,
}

impl Scene {
    /// Every tag of a field layout, each on a white panel 1.6× its size, truth reported.
    pub fn field(layout: &FieldLayout, tag_size_m: f64) -> anyhow::Result<Self> {
        let mut surfaces = Vec::with_capacity(layout.tags.len());
        for t in &layout.tags {
            let mut s = Surface::tag(t.id, &t.field_from_tag, tag_size_m, 1.6)?;
            s.truth_id = Some(t.id);
            surfaces.push(s);
        }
        Ok(Self { surfaces })
    }
}

impl Scene {
    /// A printed aprilgrid board at `field_from_board` (board frame: see [`AprilGrid`]), every
    /// tag's truth reported under its ID: white tiles with the tags, the black squares in the
    /// gaps, and a white margin of one tag pitch around the pattern.
    pub fn aprilgrid(grid: &AprilGrid, field_from_board: &Isometry3<f64>) -> anyhow::Result<Self> {
        grid.validate()?;
        let at = |x: f64, y: f64, z: f64| {
            field_from_board
                * Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
        };
        let s = grid.tag_size_m;
        let pitch = grid.pitch_m();
        let ext = grid.extent_m();
        // Stacking by a fraction of a millimetre decides what is drawn on top (nearer wins).
        let lift = 2e-4;
        let mut surfaces = vec![Surface {
            field_from_plane: at(0.5 * ext[0], 0.5 * ext[1], -lift),
            half_extent_m: [0.5 * ext[0] + pitch, 0.5 * ext[1] + pitch],
            content: Content::Plain,
            panel: 0.85,
            illumination: 1.0,
            truth_id: None,
        }];
        for id in grid.ids() {
            let [x, y] = grid.tag_origin_m(id).expect("id from the grid");
            surfaces.push(Surface {
                field_from_plane: at(x + 0.5 * s, y + 0.5 * s, 0.0),
                half_extent_m: [0.5 * pitch; 2],
                content: Content::Cells {
                    cells: family::pattern(id)?,
                    size_m: s,
                    black: 0.06,
                    white: 0.85,
                },
                panel: 0.85,
                illumination: 1.0,
                truth_id: Some(id),
            });
        }
        let (squares, side) = grid.corner_squares_m();
        for [x, y] in squares {
            surfaces.push(Surface {
                field_from_plane: at(x, y, lift),
                half_extent_m: [0.5 * side; 2],
                content: Content::Plain,
                panel: 0.06,
                illumination: 1.0,
                truth_id: None,
            });
        }
        Ok(Self { surfaces })
    }
}
