//! The static detector of Tedaldi et al.: the norm of the accelerometer's per-axis variance over
//! a window centred on each sample, against a threshold `multiplier × ς_init`, where `ς_init`
//! is the same statistic over the initial still period.

use std::ops::Range;

use crate::Sample;

/// `‖(var_x, var_y, var_z)‖` (g²) of the accelerometer over `[i − half, i + half]` (clipped at
/// the ends), for every sample `i`.
pub fn window_variance(samples: &[Sample], half: usize) -> Vec<f64> {
    let n = samples.len();
    // Prefix sums of values and squares per axis: every window in O(1).
    let mut sum = vec![[0.0; 3]; n + 1];
    let mut sq = vec![[0.0; 3]; n + 1];
    for (i, s) in samples.iter().enumerate() {
        for k in 0..3 {
            sum[i + 1][k] = sum[i][k] + s.accel_g[k];
            sq[i + 1][k] = sq[i][k] + s.accel_g[k] * s.accel_g[k];
        }
    }
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
            let m = (b - a) as f64;
            let var: Vec<f64> = (0..3)
                .map(|k| {
                    let mean = (sum[b][k] - sum[a][k]) / m;
                    ((sq[b][k] - sq[a][k]) / m - mean * mean).max(0.0)
                })
                .collect();
            (var[0] * var[0] + var[1] * var[1] + var[2] * var[2]).sqrt()
        })
        .collect()
}

/// `ς` of a whole range of samples (the initial still period): the norm of its per-axis
/// accelerometer variance, g².
pub fn variance_norm(samples: &[Sample]) -> f64 {
    let n = samples.len().max(1) as f64;
    let var: Vec<f64> = (0..3)
        .map(|k| {
            let mean = samples.iter().map(|s| s.accel_g[k]).sum::<f64>() / n;
            samples
                .iter()
                .map(|s| (s.accel_g[k] - mean).powi(2))
                .sum::<f64>()
                / n
        })
        .collect();
    (var[0] * var[0] + var[1] * var[1] + var[2] * var[2]).sqrt()
}

/// Runs of at least `min_len` consecutive samples whose window variance is below `threshold`.
pub fn static_intervals(variance: &[f64], threshold: f64, min_len: usize) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, v) in variance
        .iter()
        .chain(std::iter::once(&f64::INFINITY))
        .enumerate()
    {
        match (start, *v < threshold) {
            (None, true) => start = Some(i),
            (Some(s), false) => {
                if i - s >= min_len {
                    out.push(s..i);
                }
                start = None;
            }
            _ => {}
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_still_runs() {
        // Still (tiny alternation), moving (large swings), still again.
        let samples: Vec<Sample> = (0..300)
            .map(|i| {
                let moving = (100..150).contains(&i);
                let wiggle = if moving { 0.5 } else { 0.001 } * if i % 2 == 0 { 1.0 } else { -1.0 };
                Sample {
                    t_s: i as f64 * 0.01,
                    accel_g: [wiggle, 0.0, 1.0],
                    gyro_rad_s: [0.0; 3],
                }
            })
            .collect();
        let var = window_variance(&samples, 5);
        let init = variance_norm(&samples[..90]);
        let runs = static_intervals(&var, 3.0 * init, 20);
        assert_eq!(runs, vec![0..95, 155..300]);
        assert!(static_intervals(&var, 3.0 * init, 200).is_empty());
    }
}
