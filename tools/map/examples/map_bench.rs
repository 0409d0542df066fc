//! Benchmarks (figures, not asserts): phil-map's time and peak memory on the recorded trial 0
//! (when ../shared is there) and on a 150 s synthetic match with 40 tags.
//!
//! `cargo run --release -p phil-map --example map_bench`

use std::time::Instant;

use phil_map::practice::{PracticeConfig, PracticeSpace};
use phil_map::{Gauge, MapOptions, build_map, dataset, output};

fn peak_rss_mb() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc_rusage = unsafe { std::mem::zeroed() };
    unsafe { getrusage(0, &mut u) };
    u.ru_maxrss as f64 / 1024.0
}

#[repr(C)]
struct libc_rusage {
    ru_utime: [i64; 2],
    ru_stime: [i64; 2],
    ru_maxrss: i64,
    _rest: [i64; 13],
}

unsafe extern "C" {
    fn getrusage(who: i32, usage: *mut libc_rusage) -> i32;
}

fn main() {
    let trial = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/datasets/phil/turtlebot_3_17_trial0");
    if trial.is_dir() {
        let t = Instant::now();
        let tp = dataset::load(&trial).expect("trial 0 loads");
        let (t_s, pose) = dataset::start_pose(&tp.trial).expect("start");
        let mut o = MapOptions::new(Gauge::Start { t_s, pose });
        o.cameras = Some(vec![2]);
        let r = build_map(&tp.problem, &o).expect("map");
        println!(
            "trial 0 (camera 2; {} observations of both cameras loaded): {} tags in {:.2} s (solver {:.2} s), peak RSS {:.0} MB",
            tp.problem.observations.len(),
            r.tags.len(),
            t.elapsed().as_secs_f64(),
            r.seconds,
            peak_rss_mb()
        );
    } else {
        println!("trial 0: {} not found, skipped", trial.display());
    }
    let cfg = PracticeConfig {
        seed: 7,
        wall_tags: 30,
        cart_tags: 10,
        duration_s: 150.0,
        ..Default::default()
    };
    let t = Instant::now();
    let space = PracticeSpace::generate(&cfg);
    let gen_s = t.elapsed().as_secs_f64();
    let (t_s, pose) = space.start();
    let r = build_map(&space.problem, &MapOptions::new(Gauge::Start { t_s, pose })).expect("map");
    let c = output::compare(&r.tags, &space.tags);
    let s = output::Comparison::summary(&c.per_tag);
    println!(
        "synthetic 150 s match, 40 tags ({} observations, {} frames): {} tags in {:.2} s \
         (generation {:.2} s), peak RSS {:.0} MB; median error {:.1} mm, {:.2}°",
        space.problem.observations.len(),
        r.trajectory.len(),
        r.tags.len(),
        r.seconds,
        gen_s,
        peak_rss_mb(),
        s["median_m"].as_f64().unwrap_or(f64::NAN) * 1000.0,
        s["median_deg"].as_f64().unwrap_or(f64::NAN)
    );
}
