//! Turns a [`Run`] into figures: the summary (human table or one JSON object), the per-probe
//! CSV, and the health verdicts the README explains.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use phil_rio::clock_sync::{DRIFT_MIN_SPAN_US, OffsetEstimate, ResetReason, SyncEvent, fit};
use serde_json::{Value, json};

use super::prober::{ClockReset, Run};
use phil_tools_common::stats::percentile;

/// A robot moving this fast turns a clock error into a position error (the example).
pub const ROBOT_SPEED_MPS: f64 = 4.0;

/// RTT distribution, µs (network round trip, the responder's hold excluded).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RttStats {
    pub min: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
}

/// The clock between the two hosts, from the fit over the run (since the last reset).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockSummary {
    /// The fitted model; `offset_us` is remote − local at `fit.t_local_us` (the last exchange).
    pub fit: OffsetEstimate,
    /// Drift needs at least [`DRIFT_MIN_SPAN_US`] of exchanges since the last reset.
    pub drift_fitted: bool,
    /// Local time span the fit covers.
    pub span_us: u64,
}

/// Everything reported about a run.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub target: String,
    pub team: u16,
    pub rate_hz: f64,
    pub size_bytes: usize,
    /// Request datagram size actually sent (the exact size is not always encodable: ≤ 2 less).
    pub request_bytes: u32,
    pub count: u32,
    pub sent: u32,
    pub answered: u32,
    pub lost: u32,
    pub loss_ratio: f64,
    /// Extra copies of replies (a duplicated request or reply).
    pub duplicates: u64,
    /// Replies that arrived after a reply to a later probe.
    pub reordered: u64,
    pub rtt: Option<RttStats>,
    /// Mean |RTT difference| between consecutive answered probes, µs (RFC 3550-style, unsmoothed).
    pub jitter_us: Option<f64>,
    pub clock: Option<ClockSummary>,
    pub new_sessions: u32,
    pub clock_steps: u32,
    pub resets: Vec<ClockReset>,
    /// The offset the user said is true (same-host tests, a known setup).
    pub expected_offset_us: Option<f64>,
    pub duration_s: f64,
    pub send_errors: u64,
    /// Times this host stalled past a send time (busy or descheduled: its own figures suffer).
    pub schedule_slips: u64,
    pub refused: u64,
    pub pad_replies: u64,
    pub foreign_replies: u64,
    pub rejected: u64,
    pub interrupted: bool,
    pub started_local_us: u64,
}

impl Summary {
    pub fn new(run: &Run, expected_offset_us: Option<f64>) -> Summary {
        let answered: Vec<_> = run.probes.iter().filter(|p| p.reply.is_some()).collect();
        let mut rtts: Vec<f64> = answered.iter().filter_map(|p| p.rtt_us()).collect();
        let jitter_us = (rtts.len() >= 2).then(|| {
            rtts.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / (rtts.len() - 1) as f64
        });
        let rtt = (!rtts.is_empty()).then(|| {
            let mean = rtts.iter().sum::<f64>() / rtts.len() as f64;
            let mut p = |q| percentile(&mut rtts, q).unwrap_or(f64::NAN);
            RttStats {
                min: p(0.0),
                p50: p(50.0),
                p90: p(90.0),
                p99: p(99.0),
                max: p(100.0),
                mean,
            }
        });
        let sent = run.sent;
        let n_answered = answered.len() as u32;
        let lost = sent.saturating_sub(n_answered);
        let session = run.server_session.unwrap_or(0);
        let clock = fit(&run.segment, session).map(|f| {
            let lo = run.segment.iter().map(|e| e.t_mid_us).min().unwrap_or(0);
            let hi = run.segment.iter().map(|e| e.t_mid_us).max().unwrap_or(0);
            ClockSummary {
                fit: f,
                drift_fitted: run.segment.len() >= 3 && hi - lo >= DRIFT_MIN_SPAN_US,
                span_us: hi - lo,
            }
        });
        let mut sizes: Vec<u32> = run
            .probes
            .iter()
            .filter(|p| p.t1_local_us != 0)
            .map(|p| p.request_bytes)
            .collect();
        sizes.sort_unstable();
        Summary {
            target: run.options.target.to_string(),
            team: run.options.team,
            rate_hz: run.options.rate_hz,
            size_bytes: run.options.size_bytes,
            request_bytes: sizes.get(sizes.len() / 2).copied().unwrap_or(0),
            count: run.options.count,
            sent,
            answered: n_answered,
            lost,
            loss_ratio: if sent == 0 {
                0.0
            } else {
                f64::from(lost) / f64::from(sent)
            },
            duplicates: run
                .probes
                .iter()
                .map(|p| u64::from(p.copies.saturating_sub(1)))
                .sum(),
            reordered: run.probes.iter().filter(|p| p.reordered).count() as u64,
            rtt,
            jitter_us,
            clock,
            new_sessions: count_resets(&run.resets, ResetReason::NewSession),
            clock_steps: count_resets(&run.resets, ResetReason::ClockStep),
            resets: run.resets.clone(),
            expected_offset_us,
            duration_s: run.finished_local_us.saturating_sub(run.started_local_us) as f64 / 1e6,
            send_errors: run.send_errors,
            schedule_slips: run.schedule_slips,
            refused: run.refused,
            pad_replies: run.pad_replies,
            foreign_replies: run.foreign_replies,
            rejected: run.rejected.total(),
            interrupted: run.interrupted,
            started_local_us: run.started_local_us,
        }
    }

    /// Offset minus the expected one, µs (positive: the remote clock reads ahead of truth).
    pub fn offset_error_us(&self) -> Option<f64> {
        Some(self.clock?.fit.offset_us - self.expected_offset_us?)
    }

    /// Half the floor round trip: the most path asymmetry can hide in the offset, µs.
    pub fn asymmetry_bound_us(&self) -> Option<f64> {
        self.clock.map(|c| c.fit.uncertainty_us)
    }

    /// One JSON object (the `--json` last line).
    pub fn to_json(&self) -> Value {
        let r = self.rtt;
        let clock = self.clock;
        let error = self.offset_error_us();
        let mut o = json!({
            "tool": "phil-latency",
            "target": self.target,
            "team": self.team,
            "rate_hz": self.rate_hz,
            "size_bytes": self.size_bytes,
            "request_bytes": self.request_bytes,
            "count": self.count,
            "sent": self.sent,
            "samples": self.answered,
            "lost": self.lost,
            "loss_ratio": self.loss_ratio,
            "duplicates": self.duplicates,
            "reordered": self.reordered,
            "rtt_us": r.map(|r| json!({
                "min": r.min, "p50": r.p50, "p90": r.p90, "p99": r.p99, "max": r.max, "mean": r.mean,
            })),
            "jitter_us": self.jitter_us,
        });
        let clock_part = json!({
            "offset_us": clock.map(|c| c.fit.offset_us),
            "offset_at_local_us": clock.map(|c| c.fit.t_local_us),
            "offset_uncertainty_us": clock.map(|c| c.fit.uncertainty_us),
            "drift_ppm": clock.and_then(|c| c.drift_fitted.then_some(c.fit.drift_ppm)),
            "drift_fitted": clock.is_some_and(|c| c.drift_fitted),
            "fit_samples": clock.map(|c| c.fit.samples),
            "fit_span_s": clock.map(|c| c.span_us as f64 / 1e6),
            "best_rtt_us": clock.map(|c| c.fit.best_rtt_us),
            "server_session": clock.map(|c| format!("{:08x}", c.fit.server_session)),
            "expected_offset_us": self.expected_offset_us,
            "offset_error_us": error,
            "implied_asymmetry_us": error.map(|e| 2.0 * e),
            "new_sessions": self.new_sessions,
            "clock_steps": self.clock_steps,
        });
        let resets: Vec<Value> = self
            .resets
            .iter()
            .map(|r| {
                json!({
                    "exchange": r.exchange,
                    "t_s": r.t_local_us.saturating_sub(self.started_local_us) as f64 / 1e6,
                    "reason": reason_name(r.reason),
                    "synced_after_ms": r
                        .synced_local_us
                        .map(|s| s.saturating_sub(r.t_local_us) as f64 / 1e3),
                })
            })
            .collect();
        let verdicts: Vec<Value> = self
            .verdicts()
            .iter()
            .map(|v| json!({"metric": v.metric, "level": v.level.name(), "note": v.note}))
            .collect();
        let rest = json!({
            "resets": resets,
            "duration_s": self.duration_s,
            "send_errors": self.send_errors,
            "schedule_slips": self.schedule_slips,
            "port_unreachable": self.refused,
            "pad_replies": self.pad_replies,
            "foreign_replies": self.foreign_replies,
            "rejected_datagrams": self.rejected,
            "interrupted": self.interrupted,
            "verdicts": verdicts,
        });
        if let (Some(map), Value::Object(c), Value::Object(r)) =
            (o.as_object_mut(), clock_part, rest)
        {
            map.extend(c);
            map.extend(r);
        }
        o
    }

    /// The human report.
    pub fn to_table(&self) -> String {
        let mut s = String::new();
        let mut line = |l: String| {
            s.push_str(&l);
            s.push('\n');
        };
        line(format!(
            "phil-latency → {} (team {}), {} probes at {} Hz, {} B requests",
            self.target,
            if self.team == 0 {
                "any".to_string()
            } else {
                self.team.to_string()
            },
            self.sent,
            self.rate_hz,
            self.request_bytes
        ));
        line(String::new());
        line(format!(
            "  replies      {} of {} ({:.2} % lost), {} duplicates, {} reordered",
            self.answered,
            self.sent,
            100.0 * self.loss_ratio,
            self.duplicates,
            self.reordered
        ));
        match self.rtt {
            Some(r) => {
                line("  round trip   min       p50       p90       p99       max      (µs)".into());
                line(format!(
                    "               {:<9.0} {:<9.0} {:<9.0} {:<9.0} {:<9.0}",
                    r.min, r.p50, r.p90, r.p99, r.max
                ));
                line(format!(
                    "  jitter       {:.0} µs (mean change between consecutive round trips)",
                    self.jitter_us.unwrap_or(0.0)
                ));
            }
            None => line("  round trip   no replies".into()),
        }
        for l in self.clock_lines() {
            line(l);
        }
        if let Some(l) = self.resets_line() {
            line(l);
        }
        let extra = [
            (self.send_errors, "send errors"),
            (
                self.schedule_slips,
                "stalls of this host past a send time (its own load shows in the tail)",
            ),
            (self.refused, "\"port unreachable\" reports"),
            (self.foreign_replies, "replies to probes of another run"),
            (self.rejected, "invalid datagrams"),
        ];
        let extra: Vec<String> = extra
            .iter()
            .filter(|(n, _)| *n > 0)
            .map(|(n, what)| format!("{n} {what}"))
            .collect();
        if !extra.is_empty() {
            line(format!("  also         {}", extra.join(", ")));
        }
        if self.interrupted {
            line("  (interrupted: figures cover the probes sent before Ctrl-C)".into());
        }
        line(String::new());
        for v in self.verdicts() {
            line(format!("  [{}] {}: {}", v.level.name(), v.metric, v.note));
        }
        s
    }

    /// The clock offset, drift, asymmetry and expected-offset lines of [`Summary::to_table`].
    fn clock_lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut line = |l: String| out.push(l);
        if let Some(c) = self.clock {
            line(format!(
                "  clock offset {:+.1} µs ± {:.1} µs  (responder − this host, at the last exchange, {} exchanges over {:.1} s)",
                c.fit.offset_us,
                c.fit.uncertainty_us,
                c.fit.samples,
                c.span_us as f64 / 1e6
            ));
            if c.drift_fitted {
                line(format!(
                    "  drift        {:+.2} ppm  (responder's clock gains {:.1} µs per second on ours)",
                    c.fit.drift_ppm, c.fit.drift_ppm
                ));
            } else {
                line(format!(
                    "  drift        not fitted: needs {:.0} s of exchanges, had {:.1} s",
                    DRIFT_MIN_SPAN_US as f64 / 1e6,
                    c.span_us as f64 / 1e6
                ));
            }
            line(format!(
                "  asymmetry    two-way timing cannot see which direction is slower: if the path \
                 to the responder is slower than the path back by A, the offset reads A/2 high. \
                 Here that error is at most ±{:.1} µs (half the fastest round trip).",
                c.fit.uncertainty_us
            ));
            if let (Some(e), Some(x)) = (self.offset_error_us(), self.expected_offset_us) {
                let (slow, fast) = if e >= 0.0 {
                    ("to the responder", "back")
                } else {
                    ("back", "to the responder")
                };
                line(format!(
                    "  vs expected  offset error {e:+.1} µs against --expect-offset-us {x}: what a \
                     path {slow} slower than the path {fast} by {:.1} µs produces (half the \
                     asymmetry, the physical limit of any two-way method){}",
                    2.0 * e.abs(),
                    if e.abs() < 1.0 {
                        "; here: none visible"
                    } else {
                        ""
                    }
                ));
            }
        } else {
            line("  clock offset unknown (no usable exchange)".into());
        }
        out
    }

    /// The resets line of [`Summary::to_table`], if the responder restarted or its clock stepped.
    fn resets_line(&self) -> Option<String> {
        if self.new_sessions + self.clock_steps == 0 {
            return None;
        }
        let detail: Vec<String> = self
            .resets
            .iter()
            .map(|r| {
                format!(
                    "{} at {:.2} s{}",
                    reason_name(r.reason).replace('_', " "),
                    r.t_local_us.saturating_sub(self.started_local_us) as f64 / 1e6,
                    r.synced_local_us
                        .map_or(", never re-synced".into(), |s| format!(
                            ", synced again {:.0} ms later",
                            s.saturating_sub(r.t_local_us) as f64 / 1e3
                        ))
                )
            })
            .collect();
        Some(format!(
            "  resets       {} responder restarts, {} clock steps: {}; the figures above are \
                 from after the last one",
            self.new_sessions,
            self.clock_steps,
            detail.join("; ")
        ))
    }

    /// Plain-language health checks against the thresholds the README gives.
    pub fn verdicts(&self) -> Vec<Verdict> {
        let mut out = Vec::new();
        let level = |v: f64, ok: f64, warn: f64| {
            if v <= ok {
                Level::Ok
            } else if v <= warn {
                Level::Warn
            } else {
                Level::Bad
            }
        };
        out.push(Verdict {
            metric: "loss",
            level: level(self.loss_ratio, 0.005, 0.02),
            note: format!(
                "{:.2} % (healthy ≤ 0.5 %; lost probes mean lost sensor batches too)",
                100.0 * self.loss_ratio
            ),
        });
        if let Some(r) = self.rtt {
            out.push(Verdict {
                metric: "rtt p99",
                level: level(r.p99, 2_000.0, 10_000.0),
                note: format!(
                    "{:.2} ms (healthy ≤ 2 ms on a wired robot network; ≤ 10 ms is usable)",
                    r.p99 / 1e3
                ),
            });
        }
        if let Some(c) = self.clock {
            let mm = c.fit.uncertainty_us * 1e-6 * ROBOT_SPEED_MPS * 1e3;
            out.push(Verdict {
                metric: "offset uncertainty",
                level: level(c.fit.uncertainty_us, 1_000.0, 5_000.0),
                note: format!(
                    "±{:.0} µs = ±{mm:.1} mm of camera-fix placement at {ROBOT_SPEED_MPS} m/s \
                     (healthy ≤ 1 ms)",
                    c.fit.uncertainty_us
                ),
            });
            if c.drift_fitted {
                out.push(Verdict {
                    metric: "drift",
                    level: level(c.fit.drift_ppm.abs(), 100.0, 300.0),
                    note: format!(
                        "{:+.1} ppm (crystals: within ±100 ppm; more suggests a clock being slewed)",
                        c.fit.drift_ppm
                    ),
                });
            }
        }
        if self.clock_steps > 0 {
            out.push(Verdict {
                metric: "clock steps",
                level: Level::Bad,
                note: format!(
                    "{} (a monotonic clock should never step: something is using the wrong clock)",
                    self.clock_steps
                ),
            });
        }
        out
    }
}

fn count_resets(resets: &[ClockReset], reason: ResetReason) -> u32 {
    resets.iter().filter(|r| r.reason == reason).count() as u32
}

fn reason_name(r: ResetReason) -> &'static str {
    match r {
        ResetReason::NewSession => "new_session",
        ResetReason::ClockStep => "clock_step",
    }
}

/// How a figure compares to the README's healthy range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Ok,
    Warn,
    Bad,
}

impl Level {
    pub fn name(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Warn => "warn",
            Level::Bad => "bad",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub metric: &'static str,
    pub level: Level,
    pub note: String,
}

/// Writes every probe, one row each (lost probes have empty reply columns).
pub fn write_csv(run: &Run, summary: &Summary, path: &Path) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let fit = summary.clock.map(|c| c.fit);
    writeln!(
        w,
        "exchange,t1_local_us,request_bytes,t2_remote_us,t3_remote_us,t4_local_us,rtt_us,\
         offset_us,offset_minus_fit_us,copies,reordered,server_session,sync,online_offset_us,\
         online_uncertainty_us"
    )?;
    for p in &run.probes {
        let opt = |v: Option<String>| v.unwrap_or_default();
        let r = p.reply;
        let residual = match (p.offset_us(), fit, r) {
            (Some(o), Some(f), Some(r)) if r.server_session == f.server_session => {
                let t_mid = p.t1_local_us / 2 + r.t4_local_us / 2;
                Some(format!("{:.1}", o - f.offset_at(t_mid)))
            }
            _ => None,
        };
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            p.exchange,
            p.t1_local_us,
            p.request_bytes,
            opt(r.map(|r| r.t2_remote_us.to_string())),
            opt(r.map(|r| r.t3_remote_us.to_string())),
            opt(r.map(|r| r.t4_local_us.to_string())),
            opt(p.rtt_us().map(|v| format!("{v:.0}"))),
            opt(p.offset_us().map(|v| format!("{v:.1}"))),
            opt(residual),
            p.copies,
            u8::from(p.reordered),
            opt(r.map(|r| format!("{:08x}", r.server_session))),
            opt(p.sync.map(sync_name)),
            opt(p.online_offset_us.map(|o| format!("{:.1}", o.0))),
            opt(p.online_offset_us.map(|o| format!("{:.1}", o.1))),
        )?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn sync_name(e: SyncEvent) -> String {
    use phil_rio::clock_sync::SyncReject;
    match e {
        SyncEvent::Accepted => "accepted".into(),
        SyncEvent::Reset { reason } => format!("reset_{}", reason_name(reason)),
        SyncEvent::Rejected(r) => match r {
            SyncReject::TimeReversed => "rejected_time_reversed",
            SyncReject::RttTooLarge => "rejected_rtt_too_large",
            SyncReject::Inconsistent => "rejected_inconsistent",
            SyncReject::StaleSession => "rejected_stale_session",
        }
        .into(),
    }
}
