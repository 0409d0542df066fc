//! Writing a plot to a file: PNG or SVG chosen by the file's extension, text in the embedded
//! DejaVu font so no system fonts are needed. Every tool's `--plot FILE` goes through here.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Something that can draw itself on any plotters backend.
pub trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Draws `figure` into `path` (`.png` or `.svg`) at `size` pixels.
pub fn write(figure: &impl Figure, path: &Path, size: (u32, u32)) -> Result<()> {
    register_font();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "png" => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            figure.draw(&root)?;
            root.present().map_err(|e| anyhow!("{e}"))?;
        }
        "svg" => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            figure.draw(&root)?;
            root.present().map_err(|e| anyhow!("{e}"))?;
        }
        _ => bail!("{}: plot file must end in .png or .svg", path.display()),
    }
    Ok(())
}
