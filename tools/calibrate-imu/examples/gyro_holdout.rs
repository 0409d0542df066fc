//! Does a log determine the gyro's misalignment? Fits each half of a log's static poses with
//! every gyro model and scores the other half's rotations (the gravity direction the gyro
//! carries across each). A misalignment the log determines predicts the held-out half better;
//! one fitted to noise predicts it worse than none. (`phil-calibrate-imu` runs the same test on
//! four blocks and applies the winner.)
//!
//! `cargo run --release -p phil-calibrate-imu --example gyro_holdout -- LOG.csv`
use std::path::Path;

use nalgebra::Vector3;
use phil_calibrate_imu::gyro::{self, Model, Pose};
use phil_calibrate_imu::{Options, calibrate, csv};

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn main() -> anyhow::Result<()> {
    let path = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: gyro_holdout LOG.csv"))?;
    let samples = csv::read(Path::new(&path), None, None, csv::Timing::Sensor)?.samples;
    let cal = calibrate(&samples, &Options::default())?;
    let poses: Vec<Pose> = cal
        .intervals
        .iter()
        .map(|r| {
            let sum: Vector3<f64> = samples[r.clone()]
                .iter()
                .map(|s| Vector3::from(s.accel_g))
                .sum();
            Pose::new(
                r.clone(),
                cal.imu.accel.correct(&(sum / r.len() as f64)).normalize(),
            )
        })
        .collect();
    let n = poses.len();
    println!("{path}: {n} static poses");
    for (train, test) in [(0..n / 2 + 1, n / 2..n), (n / 2..n, 0..n / 2 + 1)] {
        println!("fitted on poses {train:?}, scored on {test:?}:");
        for model in Model::ALL {
            let (fit, _, _) = gyro::fit_model(&samples, &poses[train.clone()], model);
            let score = |ps: &[Pose]| rms(&gyro::transition_errors_deg(&fit, &samples, ps));
            println!(
                "  {:10} held out {:.3}°, own poses {:.3}°; misalignment {:+.4?}",
                model.name(),
                score(&poses[test.clone()]),
                score(&poses[train.clone()]),
                fit.misalignment
            );
        }
    }
    Ok(())
}
