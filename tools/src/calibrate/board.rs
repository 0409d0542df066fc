//! The printable aprilgrid: PNG at a chosen resolution or a vector PDF at true size.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_coproc::camera::aprilgrid::AprilGrid;
use phil_coproc::camera::family::{self, TOTAL_CELLS};

/// Filled axis-aligned squares making the board, board frame (m, y up): tags' cells and the
/// corner squares. The page is the pattern plus `margin_m` of white all round.
fn black_squares(grid: &AprilGrid) -> Result<Vec<[f64; 3]>> {
    let mut out = Vec::new();
    let cell = grid.tag_size_m / (TOTAL_CELLS - 2) as f64;
    for id in grid.ids() {
        let [x0, y0] = grid.tag_origin_m(id).expect("id from the grid");
        let cells = family::pattern(id)?;
        // Pattern rows run from the top of the tag image, including the white quiet-zone ring.
        for (r, row) in cells.iter().enumerate() {
            for (c, white) in row.iter().enumerate() {
                if !white {
                    let x = x0 + (c as f64 - 1.0) * cell;
                    let y = y0 + (TOTAL_CELLS as f64 - 2.0 - r as f64) * cell;
                    out.push([x, y, cell]);
                }
            }
        }
    }
    let (centres, side) = grid.corner_squares_m();
    for [x, y] in centres {
        out.push([x - 0.5 * side, y - 0.5 * side, side]);
    }
    Ok(out)
}

/// Page size of the board with its margin, m.
pub fn page_m(grid: &AprilGrid, margin_m: f64) -> [f64; 2] {
    let e = grid.extent_m();
    let gap = grid.tag_size_m * grid.spacing_ratio;
    [e[0] + 2.0 * (margin_m + gap), e[1] + 2.0 * (margin_m + gap)]
}

/// Writes the board: `.pdf` (vector, 1:1 scale: print at 100 %) or `.png` (`dpi` dots per inch).
pub fn write(grid: &AprilGrid, path: &Path, margin_m: f64, dpi: f64) -> Result<()> {
    grid.validate()?;
    if !(margin_m.is_finite() && margin_m >= 0.0) {
        bail!("--margin must be a non-negative number of metres");
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let squares = black_squares(grid)?;
    let page = page_m(grid, margin_m);
    // Pattern origin (board (0, 0)) on the page, from its bottom-left.
    let off = margin_m + grid.tag_size_m * grid.spacing_ratio;
    match ext.as_deref() {
        Some("pdf") => write_pdf(path, &squares, page, off),
        Some("png") => {
            if !(dpi.is_finite() && (30.0..=2400.0).contains(&dpi)) {
                bail!("--dpi must be 30..=2400");
            }
            write_png(path, &squares, page, off, dpi)
        }
        _ => bail!(
            "{}: the board file must end in .pdf or .png",
            path.display()
        ),
    }
}

fn write_pdf(path: &Path, squares: &[[f64; 3]], page: [f64; 2], off: f64) -> Result<()> {
    const PT_PER_M: f64 = 72.0 / 0.0254;
    let mut content = String::from("0 g\n");
    for [x, y, s] in squares {
        content.push_str(&format!(
            "{:.3} {:.3} {:.3} {:.3} re f\n",
            (x + off) * PT_PER_M,
            (y + off) * PT_PER_M,
            s * PT_PER_M,
            s * PT_PER_M
        ));
    }
    let (w, h) = (page[0] * PT_PER_M, page[1] * PT_PER_M);
    let objects = [
        "<< /Type /Catalog /Pages 2 0 R >>".to_string(),
        "<< /Type /Pages /Kids [3 0 R] /Count 1 >>".to_string(),
        format!(
            "<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w:.3} {h:.3}] /Contents 4 0 R /Resources << >> >>"
        ),
        format!(
            "<< /Length {} >>\nstream\n{content}endstream",
            content.len()
        ),
    ];
    let mut out: Vec<u8> = b"%PDF-1.4\n".to_vec();
    let mut offsets = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        offsets.push(out.len());
        out.extend(format!("{} 0 obj\n{o}\nendobj\n", i + 1).as_bytes());
    }
    let xref = out.len();
    out.extend(format!("xref\n0 {}\n0000000000 65535 f \n", objects.len() + 1).as_bytes());
    for o in offsets {
        out.extend(format!("{o:010} 00000 n \n").as_bytes());
    }
    out.extend(
        format!(
            "trailer\n<< /Size {} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n",
            objects.len() + 1
        )
        .as_bytes(),
    );
    let mut f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(&out)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn write_png(path: &Path, squares: &[[f64; 3]], page: [f64; 2], off: f64, dpi: f64) -> Result<()> {
    let px_per_m = dpi / 0.0254;
    let (w, h) = (
        (page[0] * px_per_m).round() as u32,
        (page[1] * px_per_m).round() as u32,
    );
    if w as u64 * h as u64 > 400_000_000 {
        bail!("{w}x{h} px is too large; lower --dpi");
    }
    let mut img = image::GrayImage::from_pixel(w, h, image::Luma([255]));
    for [x, y, s] in squares {
        // Page y runs down in the image.
        let x0 = ((x + off) * px_per_m).round() as i64;
        let x1 = ((x + off + s) * px_per_m).round() as i64;
        let y1 = h as i64 - ((y + off) * px_per_m).round() as i64;
        let y0 = h as i64 - ((y + off + s) * px_per_m).round() as i64;
        for yy in y0.max(0)..y1.min(h as i64) {
            for xx in x0.max(0)..x1.min(w as i64) {
                img.put_pixel(xx as u32, yy as u32, image::Luma([0]));
            }
        }
    }
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}
