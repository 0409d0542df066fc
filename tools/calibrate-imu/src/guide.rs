//! The guided mode: what to tell a team, and a progress line over samples as they arrive
//! (from a log or, live, from the service's IMU topic).

use std::collections::VecDeque;

use nalgebra::Vector3;

use crate::Sample;
use crate::calibrate::Options;

/// Orientations the paper recommends.
pub const TARGET_ORIENTATIONS: usize = 36;

/// The instructions, for the given options.
pub fn instructions(opts: &Options) -> String {
    format!(
        "IMU calibration (Tedaldi, Pretto & Menegatti 2014) — no equipment needed.\n\
         1. Put the robot (or the IMU board) down and do not touch it for {init:.0} s: this still \
         period measures the sensor's noise and sets the static detector.\n\
         2. Then, {n} to 50 times: pick the robot up, turn it to a new orientation (tip it on a \
         side, on its nose, upside down, and everything in between: the more different the \
         directions of gravity, the better), put it down and hold it perfectly still for 3–5 s.\n\
         3. Rotate smoothly, in about 1–2 s; never hold still for less than {min:.0} s between \
         rotations.\n\
         4. Stop when the progress line shows at least {n} orientations.\n",
        init = opts.init_s,
        n = TARGET_ORIENTATIONS,
        min = opts.min_interval_s.max(2.0),
    )
}

/// Tracks a recording as it arrives and says how far it is.
#[derive(Clone, Debug)]
pub struct Progress {
    opts: Options,
    window: VecDeque<Vector3<f64>>,
    window_len: usize,
    t0: Option<f64>,
    t_last: f64,
    init: Vec<Vector3<f64>>,
    threshold: Option<f64>,
    still_since: Option<f64>,
    /// Static stretches of at least `min_interval_s` so far.
    pub orientations: usize,
    counted_current: bool,
    /// Orientations that are enough.
    target: usize,
}

impl Progress {
    /// `rate_hz`: the samples' expected rate (sizes the detector window).
    pub fn new(opts: Options, rate_hz: f64) -> Self {
        let window_len = ((opts.window_s * rate_hz).round() as usize).max(3);
        Self {
            opts,
            window: VecDeque::with_capacity(window_len),
            window_len,
            t0: None,
            t_last: 0.0,
            init: Vec::new(),
            threshold: None,
            still_since: None,
            orientations: 0,
            counted_current: false,
            target: TARGET_ORIENTATIONS,
        }
    }

    /// Enough after `target` orientations instead of [`TARGET_ORIENTATIONS`].
    pub fn with_target(mut self, target: usize) -> Self {
        self.target = target.max(1);
        self
    }

    fn variance(values: impl Iterator<Item = Vector3<f64>> + Clone) -> f64 {
        let n = values.clone().count().max(1) as f64;
        let mean = values.clone().sum::<Vector3<f64>>() / n;
        let var = values
            .map(|v| (v - mean).component_mul(&(v - mean)))
            .sum::<Vector3<f64>>()
            / n;
        var.norm()
    }

    /// Takes one sample.
    pub fn push(&mut self, s: &Sample) {
        let t0 = *self.t0.get_or_insert(s.t_s);
        self.t_last = s.t_s;
        let a = Vector3::from(s.accel_g);
        if self.window.len() == self.window_len {
            self.window.pop_front();
        }
        self.window.push_back(a);
        if s.t_s - t0 < self.opts.init_s {
            self.init.push(a);
            return;
        }
        let threshold = *self.threshold.get_or_insert_with(|| {
            // The middle of the search range: a live line needs one threshold.
            5.0 * Self::variance(self.init.iter().copied())
        });
        let still = Self::variance(self.window.iter().copied()) < threshold;
        match (still, self.still_since) {
            (true, None) => {
                self.still_since = Some(s.t_s);
                self.counted_current = false;
            }
            (true, Some(since)) => {
                if !self.counted_current && s.t_s - since >= self.opts.min_interval_s.max(2.0) {
                    self.orientations += 1;
                    self.counted_current = true;
                }
            }
            (false, _) => self.still_since = None,
        }
    }

    /// Whether enough orientations were held.
    pub fn done(&self) -> bool {
        self.orientations >= self.target
    }

    /// One line saying where the recording is.
    pub fn line(&self) -> String {
        let elapsed = self.t0.map(|t0| self.t_last - t0).unwrap_or(0.0);
        if elapsed < self.opts.init_s {
            return format!(
                "still period: {elapsed:4.1} / {:.0} s — do not touch the robot",
                self.opts.init_s
            );
        }
        let now = match self.still_since {
            Some(since) => format!("holding still {:.1} s", self.t_last - since),
            None => "moving".into(),
        };
        format!(
            "orientations held: {:2} / {}{} — {now}",
            self.orientations,
            self.target,
            if self.done() {
                " (enough: stop the recording)"
            } else {
                ""
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{Spec, generate};

    #[test]
    fn counts_the_orientations_of_a_synthetic_session() {
        let spec = Spec {
            orientations: 8,
            ..Spec::default()
        };
        let (samples, _) = generate(&spec);
        let mut p = Progress::new(Options::default(), spec.rate_hz);
        p.push(&samples[0]);
        assert!(p.line().starts_with("still period"));
        for s in &samples {
            p.push(s);
        }
        assert_eq!(p.orientations, 8, "{}", p.line());
        assert!(!p.done());
        assert!(p.line().contains("holding still"));
        let p = p.with_target(8);
        assert!(
            p.done() && p.line().contains("8 / 8 (enough"),
            "{}",
            p.line()
        );
    }
}
