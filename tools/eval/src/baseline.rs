//! The README's wheel + gyro-yaw dead reckoning, exactly as specified there: start at the true
//! pose at the first wheel row inside the truth span; heading = truth yaw then + (IMU yaw − its
//! value then), unwrapped and linearly interpolated to the wheel rows; each step advances by the
//! mean of the left/right increments along the mean of the two endpoint headings.

use super::convert::unwrap;
use super::dataset::Trial;

/// Linear interpolation in a sorted table, clamped at the ends.
pub fn interp(ts: &[f64], vs: &[f64], t: f64) -> Option<f64> {
    if ts.is_empty() {
        return None;
    }
    let i = ts.partition_point(|&x| x <= t);
    if i == 0 {
        return Some(vs[0]);
    }
    if i >= ts.len() {
        return Some(vs[ts.len() - 1]);
    }
    let (t0, t1) = (ts[i - 1], ts[i]);
    let u = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
    Some(vs[i - 1] + u * (vs[i] - vs[i - 1]))
}

/// IMU yaw (unwrapped) as a table, or `None` if the IMU has no yaw.
pub fn imu_yaw_table(trial: &Trial) -> Option<(Vec<f64>, Vec<f64>)> {
    let rows: Vec<(f64, f64)> = trial
        .imu
        .iter()
        .filter_map(|r| r.yaw_rad.map(|y| (r.t_s, y)))
        .collect();
    if rows.is_empty() {
        return None;
    }
    let ts = rows.iter().map(|r| r.0).collect();
    let ys = unwrap(rows.iter().map(|r| r.1));
    Some((ts, ys))
}

/// Dead-reckoned poses at wheel rows `start..`, and which heading source was used.
pub fn dead_reckoning(
    trial: &Trial,
    start: usize,
    start_pose: [f64; 3],
) -> (Vec<[f64; 3]>, &'static str) {
    let w = &trial.wheels;
    let yaw = imu_yaw_table(trial);
    let heading: Vec<f64> = match &yaw {
        Some((ts, ys)) => {
            let y0 = interp(ts, ys, w[start].t_s).unwrap_or(0.0);
            w[start..]
                .iter()
                .map(|r| start_pose[2] + interp(ts, ys, r.t_s).unwrap_or(y0) - y0)
                .collect()
        }
        None => {
            let b = trial.meta.track_width_m;
            w[start..]
                .iter()
                .map(|r| {
                    start_pose[2]
                        + ((r.right_m - w[start].right_m) - (r.left_m - w[start].left_m)) / b
                })
                .collect()
        }
    };
    let mut out = Vec::with_capacity(w.len() - start);
    let (mut x, mut y) = (start_pose[0], start_pose[1]);
    out.push([x, y, heading[0]]);
    for k in 1..heading.len() {
        let (a, b) = (&w[start + k - 1], &w[start + k]);
        let ds = 0.5 * ((b.left_m - a.left_m) + (b.right_m - a.right_m));
        let hm = 0.5 * (heading[k - 1] + heading[k]);
        x += ds * hm.cos();
        y += ds * hm.sin();
        out.push([x, y, heading[k]]);
    }
    (
        out,
        if yaw.is_some() {
            "wheels + IMU yaw"
        } else {
            "wheels only"
        },
    )
}
