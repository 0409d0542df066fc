//! Dead reckoning from the wheels and the gyro heading: the relative motion between any two
//! instants, which becomes the odometry constraints between frames and places each observation
//! relative to its frame.

use anyhow::{Result, bail};

use super::problem::{MapProblem, TrackSample};

/// Wheel rows further apart than this break the odometry: the robot may have moved unseen
/// (a restart, a dropped log), so the frames on either side are not linked by it.
pub const MAX_WHEEL_GAP_S: f64 = 0.5;

/// A planar pose (x, y, yaw) composed in the usual way.
pub type Pose2 = [f64; 3];

/// `a ⊕ b`: b expressed in a's frame, composed.
pub fn compose(a: &Pose2, b: &Pose2) -> Pose2 {
    let (s, c) = a[2].sin_cos();
    [
        a[0] + c * b[0] - s * b[1],
        a[1] + s * b[0] + c * b[1],
        a[2] + b[2],
    ]
}

/// `a⁻¹ ⊕ b`: b in a's frame.
pub fn between(a: &Pose2, b: &Pose2) -> Pose2 {
    let (s, c) = a[2].sin_cos();
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    [c * dx + s * dy, -s * dx + c * dy, b[2] - a[2]]
}

/// The dead-reckoned path at every wheel row, from (0, 0, 0) at the first.
#[derive(Clone, Debug)]
pub struct Odometry {
    t_s: Vec<f64>,
    poses: Vec<Pose2>,
    /// Cumulative path length (m) and absolute turned angle (rad) at each row.
    path_m: Vec<f64>,
    turn_rad: Vec<f64>,
    /// `segment[i]`: rows i and i+1 are linked (no gap).
    segment: Vec<usize>,
}

impl Odometry {
    /// Heading from the gyro where it has samples (unwrapped, linearly interpolated), else from
    /// the wheel difference; each step advances by the mean wheel travel along the mean heading.
    pub fn new(problem: &MapProblem) -> Result<Self> {
        if !problem.track.is_empty() {
            return Self::from_track(&problem.track);
        }
        let w = &problem.wheels;
        if w.len() < 2 {
            bail!("need at least 2 wheel samples, have {}", w.len());
        }
        for (i, r) in w.iter().enumerate() {
            if !(r.t_s.is_finite() && r.left_m.is_finite() && r.right_m.is_finite()) {
                bail!("wheel sample {i} has a non-finite value");
            }
            if i > 0 && r.t_s < w[i - 1].t_s {
                bail!("wheel samples are not sorted by time (sample {i})");
            }
        }
        let gyro: Vec<(f64, f64)> = {
            let mut out: Vec<(f64, f64)> = Vec::new();
            for h in &problem.heading {
                if !(h.t_s.is_finite() && h.yaw_rad.is_finite()) {
                    continue;
                }
                let y = match out.last() {
                    Some(&(t, prev)) if h.t_s >= t => prev + wrap(h.yaw_rad - prev),
                    Some(_) => bail!("heading samples are not sorted by time"),
                    None => h.yaw_rad,
                };
                out.push((h.t_s, y));
            }
            out
        };
        let use_gyro = gyro.len() >= 2;
        let track_ok = problem.track_width_m.is_finite() && problem.track_width_m > 0.0;
        if !use_gyro && !track_ok {
            bail!("no gyro heading and no valid track width: cannot dead-reckon the heading");
        }
        let heading_at = |k: usize| -> f64 {
            if use_gyro {
                interp(&gyro, w[k].t_s)
            } else {
                ((w[k].right_m - w[0].right_m) - (w[k].left_m - w[0].left_m))
                    / problem.track_width_m
            }
        };
        let h0 = heading_at(0);
        let mut poses = vec![[0.0, 0.0, 0.0]];
        let mut path_m = vec![0.0];
        let mut turn_rad = vec![0.0];
        let mut segment = vec![0];
        let mut prev_h = 0.0;
        for k in 1..w.len() {
            let h = heading_at(k) - h0;
            let ds = 0.5 * ((w[k].left_m - w[k - 1].left_m) + (w[k].right_m - w[k - 1].right_m));
            let mid = 0.5 * (h + prev_h);
            let p = poses[k - 1];
            poses.push([p[0] + ds * mid.cos(), p[1] + ds * mid.sin(), h]);
            path_m.push(path_m[k - 1] + ds.abs());
            turn_rad.push(turn_rad[k - 1] + (h - prev_h).abs());
            let gap = w[k].t_s - w[k - 1].t_s > MAX_WHEEL_GAP_S;
            segment.push(segment[k - 1] + usize::from(gap));
            prev_h = h;
        }
        Ok(Self {
            t_s: w.iter().map(|r| r.t_s).collect(),
            poses,
            path_m,
            turn_rad,
            segment,
        })
    }

    /// From a dead-reckoned path: re-expressed from (0, 0, 0) at its first sample, headings
    /// unwrapped, gaps longer than [`MAX_WHEEL_GAP_S`] splitting it as for wheels.
    fn from_track(track: &[TrackSample]) -> Result<Self> {
        if track.len() < 2 {
            bail!("need at least 2 track samples, have {}", track.len());
        }
        for (i, s) in track.iter().enumerate() {
            if !(s.t_s.is_finite() && s.pose.iter().all(|v| v.is_finite())) {
                bail!("track sample {i} has a non-finite value");
            }
            if i > 0 && s.t_s < track[i - 1].t_s {
                bail!("track samples are not sorted by time (sample {i})");
            }
        }
        let first = track[0].pose;
        let mut poses: Vec<Pose2> = Vec::with_capacity(track.len());
        let mut path_m = vec![0.0];
        let mut turn_rad = vec![0.0];
        let mut segment = vec![0];
        for (k, s) in track.iter().enumerate() {
            let mut p = between(&first, &s.pose);
            if let Some(prev) = poses.last() {
                p[2] = prev[2] + wrap(p[2] - prev[2]);
                let d = between(prev, &p);
                path_m.push(path_m[k - 1] + d[0].hypot(d[1]));
                turn_rad.push(turn_rad[k - 1] + d[2].abs());
                let gap = s.t_s - track[k - 1].t_s > MAX_WHEEL_GAP_S;
                segment.push(segment[k - 1] + usize::from(gap));
            } else {
                p[2] = 0.0;
            }
            poses.push(p);
        }
        Ok(Self {
            t_s: track.iter().map(|s| s.t_s).collect(),
            poses,
            path_m,
            turn_rad,
            segment,
        })
    }

    pub fn start_s(&self) -> f64 {
        self.t_s[0]
    }

    pub fn end_s(&self) -> f64 {
        *self.t_s.last().unwrap_or(&0.0)
    }

    /// Index of the row interval containing `t_s`, `None` outside the rows or inside a gap.
    fn locate(&self, t_s: f64) -> Option<(usize, f64)> {
        if !(t_s >= self.t_s[0] && t_s <= self.end_s()) {
            return None;
        }
        let i = self
            .t_s
            .partition_point(|&t| t <= t_s)
            .clamp(1, self.t_s.len() - 1);
        if self.segment[i] != self.segment[i - 1] {
            return None;
        }
        let span = self.t_s[i] - self.t_s[i - 1];
        let u = if span > 0.0 {
            (t_s - self.t_s[i - 1]) / span
        } else {
            0.0
        };
        Some((i, u))
    }

    /// The segment (stretch without gaps) `t_s` is in.
    pub fn segment(&self, t_s: f64) -> Option<usize> {
        self.locate(t_s).map(|(i, _)| self.segment[i])
    }

    /// Dead-reckoned pose, path length and turned angle at `t_s`.
    pub fn at(&self, t_s: f64) -> Option<(Pose2, f64, f64)> {
        let (i, u) = self.locate(t_s)?;
        let (a, b) = (self.poses[i - 1], self.poses[i]);
        let l = |x: f64, y: f64| x + u * (y - x);
        Some((
            [l(a[0], b[0]), l(a[1], b[1]), l(a[2], b[2])],
            l(self.path_m[i - 1], self.path_m[i]),
            l(self.turn_rad[i - 1], self.turn_rad[i]),
        ))
    }

    /// Motion from `t0` to `t1` in the robot frame at `t0`, with the path length and turned
    /// angle between; `None` unless both are in one segment.
    pub fn delta(&self, t0: f64, t1: f64) -> Option<(Pose2, f64, f64)> {
        if self.segment(t0)? != self.segment(t1)? {
            return None;
        }
        let (a, pa, ta) = self.at(t0)?;
        let (b, pb, tb) = self.at(t1)?;
        Some((between(&a, &b), (pb - pa).abs(), (tb - ta).abs()))
    }
}

/// Angle wrapped to (−π, π].
pub fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

fn interp(table: &[(f64, f64)], t: f64) -> f64 {
    let i = table
        .partition_point(|&(tt, _)| tt <= t)
        .clamp(1, table.len() - 1);
    let (a, b) = (table[i - 1], table[i]);
    if b.0 > a.0 {
        let u = ((t - a.0) / (b.0 - a.0)).clamp(0.0, 1.0);
        a.1 + u * (b.1 - a.1)
    } else {
        a.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::{HeadingSample, WheelSample};

    #[test]
    fn a_quarter_circle_and_a_gap() {
        // Drive a quarter circle of radius 1 m at the centre line, gyro turning with it.
        let mut p = MapProblem {
            track_width_m: 0.5,
            ..Default::default()
        };
        let n = 100;
        for k in 0..=n {
            let a = std::f64::consts::FRAC_PI_2 * k as f64 / n as f64;
            p.wheels.push(WheelSample {
                t_s: k as f64 * 0.02,
                left_m: a * 0.75,
                right_m: a * 1.25,
            });
            p.heading.push(HeadingSample {
                t_s: k as f64 * 0.02,
                yaw_rad: wrap(3.0 + a),
            });
        }
        let o = Odometry::new(&p).unwrap();
        let (end, path, turn) = o.at(2.0).unwrap();
        assert!(
            (end[0] - 1.0).abs() < 1e-3 && (end[1] - 1.0).abs() < 1e-3,
            "{end:?}"
        );
        assert!((path - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!((turn - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let (d, _, _) = o.delta(1.0, 2.0).unwrap();
        assert!((d[2] - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
        // Without the gyro the wheel difference gives the same heading.
        p.heading.clear();
        let o2 = Odometry::new(&p).unwrap();
        assert!((o2.at(2.0).unwrap().0[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        // A one-second hole in the wheel log splits the odometry.
        for w in p.wheels.iter_mut().skip(60) {
            w.t_s += 1.0;
        }
        let o3 = Odometry::new(&p).unwrap();
        assert!(o3.delta(0.5, 2.5).is_none());
        assert!(o3.delta(0.5, 1.0).is_some());
        assert!(o3.at(1.5).is_none());

        // The same path as a dead-reckoned track (a swerve robot's recording), from another
        // origin: the same relative motion.
        let start = [2.0, -1.0, 3.0];
        p.track = o2
            .t_s
            .iter()
            .zip(&o2.poses)
            .map(|(&t_s, q)| TrackSample {
                t_s,
                pose: compose(&start, q),
            })
            .collect();
        let o4 = Odometry::new(&p).unwrap();
        let (d4, path4, turn4) = o4.delta(1.0, 2.0).unwrap();
        let (d2, path2, turn2) = o2.delta(1.0, 2.0).unwrap();
        for (a, b) in d4.iter().zip(&d2) {
            assert!((a - b).abs() < 1e-9, "{d4:?} vs {d2:?}");
        }
        assert!((path4 - path2).abs() < 1e-3 && (turn4 - turn2).abs() < 1e-9);
    }
}
