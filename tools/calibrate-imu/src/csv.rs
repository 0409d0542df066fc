//! The navX CSV logs of the 2018 study (`shared/datasets/phil-imu/`), two formats told apart
//! by the header:
//!
//! - **A** `accl_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z,time`: accelerometer in g, gyro in
//!   deg/s; `time` is always 0, so rows are taken at the nominal 97.5 Hz (10.25 ms, the rate at
//!   which integrating the gyro reproduces the gravity-direction changes).
//! - **B** `accelx,accely,accelz,gyrox,gyroy,gyroz,time`: accelerometer in g, gyro ≈
//!   −0.400 × value in deg/s; `time` has 10 s resolution, so rows are taken at the nominal
//!   100 Hz.
//!
//! Leading all-zero rows (the logger's start) are dropped. Rows that repeat the previous one
//! exactly (the logger polled faster than the sensor updated, about one in three: the navX
//! updates at ≈ 66.7 Hz, so unique readings come 1, 2, 1, 2 … rows apart) are dropped too.
//! [`Timing`] says when each remaining reading was taken: by default on the sensor's own fixed
//! period ([`Timing::Sensor`]), since a reading's row time is late by up to one row, 10 ms of
//! jitter on a 15 ms period, which the gyro integration turns into rotation errors. (On the
//! two calibration logs the fitted gravity-direction error is 0.425° (A) and 0.539° (B) rms on
//! the sensor clock, 0.496° and 0.551° at row times; A's largest gyro misalignment 0.0118 vs
//! 0.0240 rad.)

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::Sample;

/// Which logging program wrote the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    A,
    B,
}

impl Format {
    /// The row rate the format is read at (its time column is useless).
    pub fn nominal_rate_hz(self) -> f64 {
        match self {
            Format::A => 97.5,
            Format::B => 100.0,
        }
    }

    /// Raw gyro value → rad/s.
    fn gyro_to_rad_s(self) -> f64 {
        match self {
            Format::A => 1f64.to_radians(),
            Format::B => (-0.400f64).to_radians(),
        }
    }

    fn of_header(header: &str) -> Option<Format> {
        let cols: Vec<&str> = header.trim().split(',').map(str::trim).collect();
        match cols.as_slice() {
            [
                "accl_x",
                "accel_y",
                "accel_z",
                "gyro_x",
                "gyro_y",
                "gyro_z",
                "time",
            ] => Some(Format::A),
            [
                "accelx",
                "accely",
                "accelz",
                "gyrox",
                "gyroy",
                "gyroz",
                "time",
            ] => Some(Format::B),
            _ => None,
        }
    }
}

/// When each unique reading was taken.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Timing {
    /// On the sensor's fixed update period, fitted to the rows the readings first appear in
    /// (split where updates were lost).
    #[default]
    Sensor,
    /// At the row it first appears in (`row index / rate`).
    Rows,
}

/// A log read from CSV.
#[derive(Clone, Debug)]
pub struct CsvLog {
    pub format: Format,
    pub rate_hz: f64,
    pub samples: Vec<Sample>,
    /// All-zero rows at the start, dropped.
    pub leading_zero_rows: usize,
    /// Rows identical to the one before, dropped.
    pub repeated_rows: usize,
    pub timing: Timing,
    /// The sensor's update period fitted under [`Timing::Sensor`], seconds.
    pub sensor_period_s: Option<f64>,
}

/// Reads a log; `format` overrides the header, `rate_hz` the format's nominal rate.
pub fn read(
    path: &Path,
    format: Option<Format>,
    rate_hz: Option<f64>,
    timing: Timing,
) -> Result<CsvLog> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&text, format, rate_hz, timing).with_context(|| format!("{}", path.display()))
}

/// Parses a log's text; see [`read`].
pub fn parse(
    text: &str,
    format: Option<Format>,
    rate_hz: Option<f64>,
    timing: Timing,
) -> Result<CsvLog> {
    let mut lines = text.lines().enumerate();
    let Some((_, header)) = lines.next() else {
        bail!("empty file");
    };
    let format = match (format, Format::of_header(header)) {
        (Some(f), _) | (None, Some(f)) => f,
        (None, None) => bail!(
            "line 1: unknown header {header:?} (format A: accl_x,accel_y,accel_z,gyro_x,gyro_y,\
             gyro_z,time; format B: accelx,accely,accelz,gyrox,gyroy,gyroz,time); pass --format"
        ),
    };
    let rate_hz = rate_hz.unwrap_or(format.nominal_rate_hz());
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("rate must be a positive number of Hz, not {rate_hz}");
    }
    let gyro_k = format.gyro_to_rad_s();
    let (mut samples, mut leading_zero_rows, mut repeated_rows) = (Vec::new(), 0, 0);
    let mut previous: Option<[f64; 6]> = None;
    let mut rows = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 7 {
            bail!("line {}: {} fields, expected 7", i + 1, fields.len());
        }
        let mut v = [0.0; 6];
        for (k, f) in fields[..6].iter().enumerate() {
            v[k] = f
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .with_context(|| {
                    format!("line {}: field {} ({f:?}) is not a number", i + 1, k + 1)
                })?;
        }
        if samples.is_empty() && v.iter().all(|x| *x == 0.0) {
            leading_zero_rows += 1;
            continue;
        }
        // Row index after the leading zeros: the row's time at the nominal rate.
        let row = samples.len() + repeated_rows;
        if previous == Some(v) {
            repeated_rows += 1;
            continue;
        }
        previous = Some(v);
        rows.push(row);
        samples.push(Sample {
            t_s: row as f64 / rate_hz,
            accel_g: [v[0], v[1], v[2]],
            gyro_rad_s: [v[3] * gyro_k, v[4] * gyro_k, v[5] * gyro_k],
        });
    }
    if samples.is_empty() {
        bail!("no samples");
    }
    let mut sensor_period_s = None;
    if timing == Timing::Sensor {
        let (times, period_s) = sensor_clock(&rows, rate_hz);
        for (s, t) in samples.iter_mut().zip(times) {
            s.t_s = t;
        }
        sensor_period_s = Some(period_s);
    }
    Ok(CsvLog {
        format,
        rate_hz,
        samples,
        leading_zero_rows,
        repeated_rows,
        timing,
        sensor_period_s,
    })
}

/// The readings' times on the sensor's own clock, and its period. The sensor updates at a
/// fixed period and the logger polls it at its row rate, so a reading's row time is late by
/// up to one row. Within a run of readings no more than two rows apart (no update lost) the
/// k-th reading is at `a + k·P`: `P` is the least-squares slope pooled over every run, each
/// run's `a` from its own rows.
fn sensor_clock(rows: &[usize], rate_hz: f64) -> (Vec<f64>, f64) {
    let row_s = 1.0 / rate_hz;
    // Runs: split where a gap shows lost updates.
    let mut runs: Vec<std::ops::Range<usize>> = Vec::new();
    let mut start = 0;
    for i in 1..=rows.len() {
        if i == rows.len() || rows[i] - rows[i - 1] > 2 {
            runs.push(start..i);
            start = i;
        }
    }
    // Pooled least-squares slope of row time on reading index.
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for r in &runs {
        let n = r.len() as f64;
        let (mk, mt) = (
            (n - 1.0) / 2.0,
            rows[r.clone()].iter().sum::<usize>() as f64 * row_s / n,
        );
        for (k, &row) in rows[r.clone()].iter().enumerate() {
            let (dk, dt) = (k as f64 - mk, row as f64 * row_s - mt);
            sxy += dk * dt;
            sxx += dk * dk;
        }
    }
    let period_s = if sxx > 0.0 { sxy / sxx } else { row_s };
    let mut t = vec![0.0; rows.len()];
    for r in runs {
        let n = r.len() as f64;
        let a = rows[r.clone()]
            .iter()
            .enumerate()
            .map(|(k, &row)| row as f64 * row_s - k as f64 * period_s)
            .sum::<f64>()
            / n;
        for (k, i) in r.enumerate() {
            t[i] = a + k as f64 * period_s;
        }
    }
    (t, period_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_units_and_rows() {
        let a = "accl_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z,time\n0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n\
                 0.1,0,1,90,0,0,0\n0.1,0,1,90,0,0,0\n0.1,0,1,91,0,0,0\n";
        let log = parse(a, None, None, Timing::Rows).unwrap();
        assert_eq!(log.format, Format::A);
        assert_eq!((log.leading_zero_rows, log.repeated_rows), (2, 1));
        assert_eq!(log.samples.len(), 2);
        assert!((log.samples[0].gyro_rad_s[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // The repeat is dropped; the next reading keeps its own row time (third row).
        assert!(log.samples[0].t_s.abs() < 1e-12);
        assert!((log.samples[1].t_s - 2.0 / 97.5).abs() < 1e-12);
        let b = "accelx,accely,accelz,gyrox,gyroy,gyroz,time\n0,0,1,-250,0,0,6.6e+06\n";
        let log = parse(b, None, None, Timing::Rows).unwrap();
        assert_eq!(log.format, Format::B);
        // −0.400 × −250 = 100 deg/s.
        assert!((log.samples[0].gyro_rad_s[0] - 100f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let h = "accelx,accely,accelz,gyrox,gyroy,gyroz,time\n";
        let e = |t: &str| format!("{:#}", parse(t, None, None, Timing::Sensor).unwrap_err());
        assert!(e("").contains("empty"));
        assert!(e("a,b,c\n1,2,3\n").contains("unknown header"));
        assert!(e(&format!("{h}1,2,3\n")).contains("line 2: 3 fields"));
        assert!(e(&format!("{h}1,2,x,0,0,0,0\n")).contains("line 2: field 3"));
        assert!(e(&format!("{h}1,2,NaN,0,0,0,0\n")).contains("not a number"));
        assert!(e(h).contains("no samples"));
        // A forced format reads a header-less dump.
        assert!(parse("x\n0,0,1,0,0,0,0\n", Some(Format::B), None, Timing::Sensor).is_ok());
    }
}
