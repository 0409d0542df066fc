//! Frame sources: recorded files everywhere; a live V4L2 camera where this machine has one.

mod camera_common;

use std::path::Path;
use std::time::{Duration, Instant};

use camera_common::*;
use phil_coproc::camera::detect::{Detector, DetectorConfig};
use phil_coproc::camera::render::scenario::ViewRanges;
use phil_coproc::camera::source::files::{FilesSource, load_luma, write_pgm};
use phil_coproc::camera::source::v4l2::{V4l2Settings, V4l2Source, list_devices};
use phil_coproc::camera::source::{FrameSource, Reopening, SourceError};
use phil_coproc::clock::monotonic_us;

#[test]
fn files_in_name_order_grey_and_colour_png_and_pgm() {
    let dir = scratch("files");
    let frames = render_set(3, 5, &ViewRanges::default());
    // Grayscale PGM, grayscale PNG, colour PNG (the tag pattern in every channel).
    let (_, r0) = &frames[0];
    write_pgm(&dir.join("a_0.pgm"), r0.width, r0.height, &r0.luma).unwrap();
    let (_, r1) = &frames[1];
    image::GrayImage::from_raw(r1.width, r1.height, r1.luma.clone())
        .unwrap()
        .save(dir.join("b_1.png"))
        .unwrap();
    let (_, r2) = &frames[2];
    let rgb: Vec<u8> = r2.luma.iter().flat_map(|&v| [v, v, v]).collect();
    image::RgbImage::from_raw(r2.width, r2.height, rgb)
        .unwrap()
        .save(dir.join("c_2.png"))
        .unwrap();
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();

    let mut src = FilesSource::open(&dir, 0.0, false).unwrap();
    assert_eq!(src.len(), 3, "{}", src.describe());
    let mut det = Detector::new(&DetectorConfig::default()).unwrap();
    let before = monotonic_us();
    for (i, (_, r)) in frames.iter().enumerate() {
        let f = src.next_frame().unwrap().unwrap();
        assert_eq!(f.seq, i as u64);
        assert_eq!(f.data, r.luma, "frame {i} differs from what was written");
        assert!(
            f.exposure.t_us >= before,
            "stamped when played, on the co-processor clock"
        );
        let found = det.detect(f.width, f.height, &f.data).unwrap();
        let want: Vec<u16> = r
            .truth
            .iter()
            .filter(|t| eligible(t) && t.min_side_px > 30.0)
            .map(|t| t.id)
            .collect();
        for id in want {
            assert!(
                found.iter().any(|d| d.id == id),
                "frame {i}: tag {id} not found"
            );
        }
    }
    assert!(matches!(src.next_frame(), Err(SourceError::Finished)));

    // A single file; looping.
    let mut one = FilesSource::open(&dir.join("b_1.png"), 0.0, true).unwrap();
    for _ in 0..3 {
        assert_eq!(one.next_frame().unwrap().unwrap().data, r1.luma);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn paced_playback_keeps_the_rate() {
    let dir = scratch("paced");
    let (_, r) = &render_set(1, 9, &ViewRanges::default())[0];
    write_pgm(&dir.join("f.pgm"), r.width, r.height, &r.luma).unwrap();
    let mut src = FilesSource::open(&dir, 50.0, true).unwrap();
    let t0 = Instant::now();
    let mut stamps = Vec::new();
    for _ in 0..11 {
        stamps.push(src.next_frame().unwrap().unwrap().exposure.t_us);
    }
    let elapsed = t0.elapsed();
    assert!(
        elapsed >= Duration::from_millis(190) && elapsed < Duration::from_millis(600),
        "{elapsed:?}"
    );
    assert!(stamps.windows(2).all(|w| w[1] > w[0]));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn unreadable_files_are_counted_bad_frames_not_fatal() {
    let dir = scratch("bad");
    std::fs::write(dir.join("0_corrupt.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    std::fs::write(dir.join("1_tiny.pgm"), b"P5\n4 4\n255\n0123456789abcdef").unwrap();
    let (_, r) = &render_set(1, 3, &ViewRanges::default())[0];
    write_pgm(&dir.join("2_good.pgm"), r.width, r.height, &r.luma).unwrap();
    assert!(load_luma(&dir.join("0_corrupt.png")).is_err());
    let e = load_luma(&dir.join("1_tiny.pgm")).unwrap_err();
    assert!(format!("{e:#}").contains("4x4"), "{e:#}");

    let path = dir.clone();
    let mut src = Reopening::new(
        Box::new(move || {
            Ok(Box::new(FilesSource::open(&path, 0.0, false)?) as Box<dyn FrameSource>)
        }),
        Duration::from_millis(1),
        Duration::from_millis(1),
    );
    let mut good = 0;
    loop {
        match src.next_frame(|_| {}) {
            Ok(Some(_)) => good += 1,
            Ok(None) => {}
            Err(SourceError::Finished) => break,
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!((good, src.bad_frames), (1, 2));
    assert!(FilesSource::open(Path::new("/nonexistent/frames"), 0.0, false).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

/// Runs on a machine with a camera; elsewhere says why it did nothing.
#[test]
fn v4l2_camera_when_one_is_attached() {
    let devices = list_devices();
    let Some(dev) = devices.first() else {
        println!("skipped: no /dev/video* device on this machine, so no V4L2 capture to test");
        return;
    };
    let settings = V4l2Settings {
        device: dev.display().to_string(),
        width_px: 640,
        height_px: 480,
        fps: 30.0,
        format: None,
        exposure_us: None,
        gain: None,
    };
    let mut src = match V4l2Source::open(&settings) {
        Ok(s) => s,
        Err(e) => {
            // A metadata node or a camera without 640x480: not a failure of ours.
            println!("skipped: {} cannot stream 640x480 ({e:#})", dev.display());
            return;
        }
    };
    println!("testing {}", src.describe());
    let mut last = 0;
    let mut frames = 0;
    let deadline = Instant::now() + Duration::from_secs(5);
    while frames < 10 && Instant::now() < deadline {
        if let Ok(Some(f)) = src.next_frame() {
            let now = monotonic_us();
            // The driver's monotonic stamp: before now, and not from another epoch.
            assert!(
                f.exposure.t_us <= now && now - f.exposure.t_us < 1_000_000,
                "{} vs {now}",
                f.exposure.t_us
            );
            assert!(f.exposure.t_us > last);
            last = f.exposure.t_us;
            frames += 1;
        }
    }
    assert_eq!(frames, 10, "no frames from {}", dev.display());
}
