mod camera_common;
use camera_common::*;
use phil_coproc::camera::detect::*;
use phil_coproc::camera::render::{Renderer, rng::Rng, scenario::*};
#[test]
fn scratch() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 7);
    for (ss, noise, blur, lens_on, sharp) in [(3u32, true, true, false, 0.25), (3, true, true, true, 0.25), (6, true, true, true, 0.25), (3, false, true, true, 0.25), (6, false, true, true, 0.25), (6, false, false, true, 0.25), (6,true,true,true,0.0)] {
        let mut rng = Rng::new(2026);
        let mut frames = vec![];
        for _ in 0..150 {
            let mut v = random_view(&field, &model, TAG_SIZE_M, &ViewRanges::default(), &mut rng).unwrap();
            v.imaging.supersample = ss;
            if !noise { v.imaging.read_noise_dn = 0.0; v.imaging.shot_noise_dn = 0.0; }
            if !blur { v.imaging.blur_sigma_px = 0.0; }
            let r = renderer.render(&v.scene, &v.field_from_optical, &v.imaging);
            frames.push((v, r));
        }
        let truth: Vec<_> = frames.iter().map(|(_, r)| r.truth.clone()).collect();
        for refine in [false, true] {
            let cfg = DetectorConfig { subpixel_refine: refine, decode_sharpening: sharp, ..Default::default() };
            let mut det = Detector::new(&cfg).unwrap();
            if lens_on { det.set_lens(Some(model)); }
            let ours: Vec<_> = frames.iter().map(|(_, r)| accept(&cfg, &field, &det.detect(r.width, r.height, &r.luma).unwrap())).collect();
            let a = score(&truth, &ours);
            let mut bins = [(0.0f64, 0usize); 4];
            for ((fi, id), rms) in &a.per_tag_rms { let t = truth[*fi].iter().find(|t| t.id == *id).unwrap(); let b = if t.min_side_px < 20.0 {0} else if t.min_side_px < 40.0 {1} else if t.min_side_px < 80.0 {2} else {3}; bins[b].0 += rms*rms; bins[b].1 += 1; }
            println!("   by side <20/<40/<80/>=80: {:?}", bins.iter().map(|(s, n)| format!("{:.3} ({n})", (s / *n.max(&1) as f64).sqrt())).collect::<Vec<_>>());
            println!("ss {ss} noise {noise} blur {blur} lens {lens_on} sharp {sharp} refine {refine}: found {} rms {:.4} off {:?}", a.found, a.corner_rms_px(), a.mean_offset_px);
        }
    }
}
