//! A match recording replayed with its frames solved against two maps (`phil_tools::paired`),
//! beside its live poses, all scored against the recorded truth the same way:
//!
//! `cargo run --release -p phil-tools --example paired_replay -- REC.wpilog BUILT.json TRUE.json`
//!
//! (`phil-demo --practice-space` leaves all three in its scratch directory.)
use std::path::Path;

use phil_tools::paired::{Paired, Replayed};

fn line(name: &str, r: &Replayed) {
    let mut e = r.pos_err_m.clone();
    e.sort_by(f64::total_cmp);
    let at = |q: f64| {
        e.get(((e.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!(
        "{name:9} {:5} poses: RMSE {:.2} mm, p50 {:.2}, p95 {:.2}, max {:.2} mm; fixes {}, dropped {}, bit-identical to live {}",
        e.len(),
        1e3 * r.rmse_m(),
        1e3 * at(0.5),
        1e3 * at(0.95),
        1e3 * at(1.0),
        r.fixes,
        r.dropped,
        r.identical
    );
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let [rec, built, truth] = a.as_slice() else {
        anyhow::bail!("usage: paired_replay REC.wpilog BUILT.json TRUE.json");
    };
    let p = Paired::replay(Path::new(rec), Path::new(built), Path::new(truth))?;
    line("built map", &p.built);
    line("true map", &p.truth);
    line("live", &Paired::live(Path::new(rec))?);
    println!("ratio {:.3}", p.rmse_ratio());
    Ok(())
}
