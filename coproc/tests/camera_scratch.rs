mod camera_common;
use camera_common::*;
use phil_coproc::camera::detect::*;
use phil_coproc::camera::refine::refine_corners;
use phil_coproc::camera::render::scenario::aim;
use phil_coproc::camera::render::{Imaging, Renderer, Scene};
#[test]
fn scratch() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 1);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    let tag = field.tag(26).unwrap().field_from_tag;
    let pos = tag * nalgebra::Point3::new(1.5, 0.0, 0.0);
    let cam = aim(
        &model,
        &pos.coords,
        &tag.translation.vector,
        [330.0, 250.0],
        0.0,
    );
    for blur in [0.0, 0.5, 1.0] {
        let imaging = Imaging {
            blur_sigma_px: blur,
            read_noise_dn: 0.0,
            shot_noise_dn: 0.0,
            supersample: 6,
            vignetting: 0.0,
            ..Default::default()
        };
        let r = renderer.render(&scene, &cam, &imaging);
        let truth = r.truth.iter().find(|t| t.id == 26 && t.in_view).unwrap();
        println!(
            "row 250 x 300..312: {:?}",
            (300..312)
                .map(|x| r.luma[250 * 640 + x])
                .collect::<Vec<_>>()
        );
        println!(
            "col 330 y 218..230: {:?}",
            (218..230)
                .map(|y| r.luma[y * 640 + 330])
                .collect::<Vec<_>>()
        );
        let mut det = Detector::new(&DetectorConfig {
            subpixel_refine: false,
            ..Default::default()
        })
        .unwrap();
        let found = det.detect(r.width, r.height, &r.luma).unwrap();
        let d = found.iter().find(|d| d.id == 26).unwrap();
        println!(
            "blur {blur} truth {:?}\nraw   {:?}",
            truth.corners_px, d.corners_px
        );
        let mut c = d.corners_px;
        let ok = refine_corners(&r.luma, r.width, r.height, &mut c, None);
        println!("refined {ok} {:?}", c);
        let mut c = d.corners_px;
        let ok = refine_corners(&r.luma, r.width, r.height, &mut c, Some(&model));
        println!("refined lens {ok} {:?}", c);
    }
}
