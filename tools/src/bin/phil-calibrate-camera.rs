//! phil-calibrate-camera: camera calibration from a Kalibr aprilgrid board, with phil's own
//! AprilTag detector (no OpenCV): OpenCV YAML and PhotonVision JSON out.
//!
//! ```sh
//! phil-calibrate-camera board --tag-size 0.04 board.pdf
//! phil-calibrate-camera images --tag-size 0.04 shots/ --out front.yaml --out front.json --plot residuals.png
//! phil-calibrate-camera live --device /dev/video0 --tag-size 0.04 --out front.yaml
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use phil_coproc::camera::aprilgrid::AprilGrid;
use phil_coproc::camera::calib;
use phil_coproc::camera::source::files::{list_images, load_luma};
use phil_coproc::camera::source::v4l2::{PixelFormat, V4l2Settings};
use phil_tools::calibrate::collect::BoardDetector;
use phil_tools::calibrate::{DistortionModel, View, board, calibrate, live, output, report};

#[derive(Parser, Debug)]
#[command(
    name = "phil-calibrate-camera",
    about = "Calibrate a camera from views of a Kalibr aprilgrid (AprilTag 36h11) board"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Write the board to print: .pdf (vector, print at 100 %) or .png.
    Board {
        #[command(flatten)]
        grid: GridArgs,
        /// White margin around the pattern, m.
        #[arg(long, default_value_t = 0.01, value_name = "M")]
        margin: f64,
        /// Resolution of a PNG board.
        #[arg(long, default_value_t = 300.0)]
        dpi: f64,
        #[arg(value_name = "FILE")]
        out: PathBuf,
    },
    /// Calibrate from a folder of PNG / PGM images of the board.
    Images {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        fit: FitArgs,
        #[arg(required = true, value_name = "IMAGE_OR_DIR")]
        inputs: Vec<PathBuf>,
    },
    /// Calibrate from a live V4L2 camera: move the board around until the coverage is complete.
    Live {
        #[command(flatten)]
        grid: GridArgs,
        #[command(flatten)]
        fit: FitArgs,
        #[arg(long, default_value = "/dev/video0")]
        device: String,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// GREY, YUYV or MJPG (default: the first the camera offers).
        #[arg(long)]
        format: Option<String>,
        /// Views to collect.
        #[arg(long, default_value_t = 30)]
        views: usize,
        /// Give up collecting after this long, s.
        #[arg(long, default_value_t = 300.0)]
        max_seconds: f64,
        /// Folder the accepted frames are saved to (re-run with `images` on it).
        #[arg(long, value_name = "DIR")]
        save_dir: Option<PathBuf>,
    },
}

#[derive(Args, Debug)]
struct GridArgs {
    /// Side of a tag's black square, m (Kalibr's tagSize).
    #[arg(long, value_name = "M")]
    tag_size: f64,
    /// Gap between tags as a fraction of the tag size (Kalibr's tagSpacing).
    #[arg(long, default_value_t = 0.3)]
    spacing: f64,
    #[arg(long, default_value_t = 6)]
    cols: u32,
    #[arg(long, default_value_t = 6)]
    rows: u32,
    /// ID of the bottom-left tag.
    #[arg(long, default_value_t = 0)]
    first_id: u16,
}

impl GridArgs {
    fn grid(&self) -> Result<AprilGrid> {
        let g = AprilGrid {
            cols: self.cols,
            rows: self.rows,
            tag_size_m: self.tag_size,
            spacing_ratio: self.spacing,
            first_id: self.first_id,
        };
        g.validate()?;
        Ok(g)
    }
}

#[derive(Args, Debug)]
struct FitArgs {
    /// Distortion coefficients to fit: 5 (k1 k2 p1 p2 k3) or 8 (plus OpenCV's rational k4 k5 k6).
    #[arg(long, default_value_t = 5)]
    coefficients: u32,
    /// Calibration files to write: .yaml/.yml (OpenCV) or .json (PhotonVision); repeatable.
    #[arg(long, value_name = "FILE")]
    out: Vec<PathBuf>,
    /// Residual plot, .png or .svg.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// A calibration in use (OpenCV YAML or PhotonVision JSON) to check against the same views:
    /// its reprojection error beside the new fit's, and how far its parameters are from it.
    #[arg(long, value_name = "FILE")]
    check: Option<PathBuf>,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-calibrate-camera: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Board {
            grid,
            margin,
            dpi,
            out,
        } => {
            let g = grid.grid()?;
            board::write(&g, &out, margin, dpi)?;
            let p = board::page_m(&g, margin);
            println!(
                "wrote {}: {}x{} tags of {:.1} mm, page {:.1} x {:.1} mm; measure a printed tag and pass its size as --tag-size",
                out.display(),
                g.cols,
                g.rows,
                g.tag_size_m * 1e3,
                p[0] * 1e3,
                p[1] * 1e3
            );
            Ok(())
        }
        Cmd::Images { grid, fit, inputs } => {
            let g = grid.grid()?;
            let mut files = Vec::new();
            for a in &inputs {
                if a.is_dir() {
                    files.extend(list_images(a)?);
                } else {
                    files.push(a.clone());
                }
            }
            let mut det = BoardDetector::new(g)?;
            let mut views = Vec::new();
            let mut size: Option<(u32, u32)> = None;
            for f in &files {
                let (w, h, luma) = load_luma(f)?;
                match size {
                    None => size = Some((w, h)),
                    Some(s) if s != (w, h) => bail!(
                        "{} is {w}x{h}, the others {}x{}: calibrate one resolution at a time",
                        f.display(),
                        s.0,
                        s.1
                    ),
                    _ => {}
                }
                let name = f
                    .file_name()
                    .map_or_else(|| f.display().to_string(), |n| n.to_string_lossy().into());
                match det.view(&name, w, h, &luma)? {
                    Some(v) => views.push(v),
                    None => eprintln!(
                        "phil-calibrate-camera: {}: board not found (fewer than 4 tags)",
                        f.display()
                    ),
                }
            }
            let (w, h) = size.context("no images")?;
            finish(&views, w, h, &fit, &g)
        }
        Cmd::Live {
            grid,
            fit,
            device,
            width,
            height,
            fps,
            format,
            views,
            max_seconds,
            save_dir,
        } => {
            let g = grid.grid()?;
            let format: Option<PixelFormat> = match format {
                Some(f) => PixelFormat::parse(&f)?,
                None => None,
            };
            let settings = V4l2Settings {
                device,
                width_px: width,
                height_px: height,
                fps,
                format,
                exposure_us: None,
                gain: None,
            };
            let mut det = BoardDetector::new(g)?;
            let save = save_dir.unwrap_or_else(live::default_save_dir);
            let c = live::collect(
                &settings,
                &mut det,
                views,
                Duration::from_secs_f64(max_seconds.max(1.0)),
                Some(&save),
            )?;
            eprintln!("{} views saved in {}", c.views.len(), save.display());
            finish(&c.views, c.width_px, c.height_px, &fit, &g)
        }
    }
}

fn finish(views: &[View], w: u32, h: u32, fit: &FitArgs, g: &AprilGrid) -> Result<()> {
    let dm = match fit.coefficients {
        5 => DistortionModel::Five,
        8 => DistortionModel::Eight,
        n => bail!("--coefficients must be 5 or 8, not {n}"),
    };
    let cal = calibrate(views, w, h, dm)?;
    print!("{}", report::text(&cal));
    if let Some(p) = &fit.check {
        let old = calib::load(p)?.scaled_to(w, h)?;
        let (rms, per_view) = phil_tools::calibrate::fit::check(views, &old)?;
        print!(
            "{}",
            report::check_text(&cal, &old, rms, &per_view, &p.display().to_string())
        );
    }
    for out in &fit.out {
        output::write(&cal, g, out)?;
        // Read back with the loader the camera process uses, so a file phil writes is one it reads.
        let back = calib::load(out)?;
        check_same(&back, &cal.model, out)?;
        println!("wrote {}", out.display());
    }
    if let Some(p) = &fit.plot {
        report::plot(&cal, p)?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn check_same(
    a: &phil_coproc::camera::model::CameraModel,
    b: &phil_coproc::camera::model::CameraModel,
    p: &Path,
) -> Result<()> {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(1.0);
    if !(close(a.fx_px, b.fx_px)
        && close(a.fy_px, b.fy_px)
        && close(a.cx_px, b.cx_px)
        && close(a.cy_px, b.cy_px)
        && close(a.distortion.k1, b.distortion.k1))
    {
        bail!("{} does not read back as written", p.display());
    }
    Ok(())
}
