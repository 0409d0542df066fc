//! `phil-latency`: round trip, jitter, loss, duplicates, reordering, clock offset and drift of
//! the robot network, measured with phil's own time-sync protocol. Run it from the roboRIO, a
//! laptop or the co-processor against a running gateway, or against `phil-latency --serve` on
//! the other machine.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;

use phil_net::latency::{self, DEFAULT_PROBE_BYTES, ProbeOptions, Responder, SimulatedClock};
use phil_wire::{TeamKey, frc};

#[derive(Parser, Debug)]
#[command(
    name = "phil-latency",
    about = "Measure the robot network with phil's time-sync protocol: RTT, jitter, loss, clock offset and drift",
    after_help = "Examples:\n  \
        phil-latency 10.12.34.11              probe the gateway on the co-processor (port 5808)\n  \
        phil-latency --team 1234              the same, address from the team number\n  \
        phil-latency --serve                  answer probes here (no service needed)\n  \
        phil-latency --count 3000 --rate 200 --json --csv probes.csv --plot link.png HOST\n\n\
        The offset is the responder's clock minus this host's CLOCK_MONOTONIC. Two-way timing \
        cannot see path asymmetry: a path slower one way by A makes the offset read A/2 off."
)]
struct Args {
    /// Gateway or `--serve` responder to probe: HOST[:PORT] (port 5808 if omitted). With
    /// --team N and no target: the team's co-processor, 10.TE.AM.11:5808.
    target: Option<String>,
    /// Probes to send.
    #[arg(long, default_value_t = 1000)]
    count: u32,
    /// Probes per second.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Request datagram size in bytes (96: a typical rio-client sensor batch). Padding is more
    /// time-sync requests; the responder answers each, so larger probes draw more small replies.
    #[arg(long, default_value_t = DEFAULT_PROBE_BYTES)]
    size: usize,
    /// Team number in the probe header. 0 passes a gateway with the default `team = 0`; a
    /// gateway configured with `team = N` silently drops anything but N.
    #[arg(long, default_value_t = 0)]
    team: u32,
    /// The gateway's team key (`team_key` in its config), if it has one: a keyed gateway drops
    /// probes without its MAC, and only replies whose MAC verifies count.
    #[arg(long, value_name = "PASSPHRASE")]
    team_key: Option<String>,
    /// Print one JSON object with every figure as the last line.
    #[arg(long)]
    json: bool,
    /// Write every probe (times on both clocks, RTT, offset) to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Draw the RTT histogram and the offset over time (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// After the last probe, wait this long for late replies (ms).
    #[arg(long, default_value_t = 1000)]
    timeout_ms: u64,
    /// The true offset, if known (e.g. both ends on one host): reports the error and the path
    /// asymmetry it implies.
    #[arg(long, allow_negative_numbers = true)]
    expect_offset_us: Option<f64>,
    /// No progress line.
    #[arg(long)]
    quiet: bool,
    /// Local address: where to send from (default 0.0.0.0:0), or with --serve where to listen
    /// (default 0.0.0.0:5808).
    #[arg(long)]
    bind: Option<String>,
    /// Answer probes instead of sending them, exactly as the gateway does; runs until Ctrl-C.
    #[arg(long)]
    serve: bool,
    /// --serve: pretend this clock runs fast by this many ppm (checks the drift fit).
    #[arg(long, requires = "serve", allow_negative_numbers = true)]
    simulate_drift_ppm: Option<f64>,
    /// --serve: step this clock by this many µs once (checks step detection) ...
    #[arg(long, requires = "serve", allow_negative_numbers = true)]
    simulate_step_us: Option<i64>,
    /// ... this many seconds after start (default 5).
    #[arg(long, requires = "simulate_step_us")]
    simulate_step_after_s: Option<f64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = if args.serve {
        serve(&args)
    } else {
        measure(&args)
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("phil-latency: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn team(args: &Args) -> Result<u16> {
    match args.team {
        0 => Ok(0),
        t => frc::check_team(t).map_err(|e| anyhow::anyhow!("--team: {e} (or 0 for any)")),
    }
}

/// HOST, HOST:PORT or [V6]:PORT; an IPv4 address preferred when a name has both.
fn resolve(target: &str) -> Result<SocketAddr> {
    let with_port = if target.parse::<SocketAddr>().is_ok() {
        target.to_string()
    } else if target.parse::<std::net::Ipv6Addr>().is_ok() {
        format!("[{target}]:{}", frc::DEFAULT_PORT)
    } else if target
        .rsplit_once(':')
        .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
    {
        target.to_string()
    } else {
        format!("{target}:{}", frc::DEFAULT_PORT)
    };
    let addrs: Vec<SocketAddr> = with_port
        .to_socket_addrs()
        .with_context(|| format!("cannot resolve {target:?} (expected HOST or HOST:PORT)"))?
        .collect();
    addrs
        .iter()
        .find(|a| a.is_ipv4())
        .or(addrs.first())
        .copied()
        .with_context(|| format!("{target:?} resolves to no address"))
}

fn measure(args: &Args) -> Result<ExitCode> {
    let team = team(args)?;
    let target = match (&args.target, team) {
        (Some(t), _) => resolve(t)?,
        (None, t) if t != 0 => SocketAddr::from((
            frc::team_ipv4(u32::from(t), frc::COPROC_HOST).map_err(|e| anyhow::anyhow!("{e}"))?,
            frc::DEFAULT_PORT,
        )),
        (None, _) => bail!("give the gateway's address (HOST[:PORT]), or --team N for 10.TE.AM.11"),
    };
    let bind = match &args.bind {
        Some(b) => b
            .parse()
            .with_context(|| format!("--bind {b:?} is not ADDR:PORT"))?,
        None if target.is_ipv6() => "[::]:0".parse()?,
        None => "0.0.0.0:0".parse()?,
    };
    if args.timeout_ms > 60_000 {
        bail!("--timeout-ms must be at most 60000");
    }
    if args.expect_offset_us.is_some_and(|v| !v.is_finite()) {
        bail!("--expect-offset-us must be a number");
    }
    let key = match args.team_key.as_deref() {
        Some(k) if k.chars().count() < TeamKey::MIN_PASSPHRASE_CHARS => bail!(
            "--team-key: at least {} characters (the gateway's team_key)",
            TeamKey::MIN_PASSPHRASE_CHARS
        ),
        Some(k) => Some(TeamKey::from_passphrase(k)),
        None => None,
    };
    let options = ProbeOptions {
        target,
        bind,
        count: args.count,
        rate_hz: args.rate,
        size_bytes: args.size,
        team,
        key,
        timeout_us: args.timeout_ms * 1000,
        progress: !args.quiet,
    };
    options.validate()?;
    let stop = latency::stop::install().context("cannot install the Ctrl-C handler")?;
    if !args.quiet {
        eprintln!(
            "phil-latency: {} probes at {} Hz to {target} ({:.1} s); Ctrl-C stops early",
            args.count,
            args.rate,
            f64::from(args.count) / args.rate
        );
    }
    let run = latency::run(&options, stop)?;
    let summary = latency::Summary::new(&run, args.expect_offset_us);
    print!("{}", summary.to_table());
    if let Some(path) = &args.csv {
        latency::report::write_csv(&run, &summary, path)?;
        println!("  per-probe CSV: {}", path.display());
    }
    if let Some(path) = &args.plot {
        latency::plot::plot(&run, &summary, path)?;
        println!("  plot: {}", path.display());
    }
    if args.json {
        println!("{}", summary.to_json());
    }
    if summary.answered == 0 {
        eprintln!(
            "{}",
            latency::prober::no_reply_hint(&options, run.refused > 0, &run.rejected)
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

fn serve(args: &Args) -> Result<ExitCode> {
    let team = team(args)?;
    let bind: SocketAddr = match &args.bind {
        Some(b) => b
            .parse()
            .with_context(|| format!("--bind {b:?} is not ADDR:PORT"))?,
        None => SocketAddr::from(([0, 0, 0, 0], frc::DEFAULT_PORT)),
    };
    let step_after_s = args.simulate_step_after_s.unwrap_or(5.0);
    if !(step_after_s.is_finite() && step_after_s >= 0.0) {
        bail!("--simulate-step-after-s must be 0 or more");
    }
    let drift = args.simulate_drift_ppm.unwrap_or(0.0);
    if !(drift.is_finite() && drift.abs() <= 10_000.0) {
        bail!("--simulate-drift-ppm must be within ±10000");
    }
    let clock = SimulatedClock {
        drift_ppm: drift,
        step_us: args.simulate_step_us.unwrap_or(0),
        step_after_us: args
            .simulate_step_us
            .map(|_| (step_after_s * 1e6).round() as u64),
    };
    let mut r = match Responder::bind(bind, team, clock) {
        Ok(r) => r,
        Err(e) if bind.port() == frc::DEFAULT_PORT => {
            return Err(e.context(format!(
                "port {} is taken: if phil-coproc runs here, probe it directly instead of \
                 serving, or serve on another port (--bind 0.0.0.0:5809)",
                frc::DEFAULT_PORT
            )));
        }
        Err(e) => return Err(e),
    };
    let stop = latency::stop::install().context("cannot install the Ctrl-C handler")?;
    println!(
        "phil-latency: serving on {} (team filter {}, session {:08x}{}); Ctrl-C stops",
        r.local_addr()?,
        if team == 0 {
            "any".into()
        } else {
            team.to_string()
        },
        r.session(),
        if clock.is_plain() {
            String::new()
        } else {
            format!(
                ", simulated clock: drift {:+} ppm, step {:+} µs after {step_after_s} s",
                clock.drift_ppm, clock.step_us
            )
        }
    );
    use std::io::Write;
    let _ = std::io::stdout().flush();
    r.run(stop);
    let s = r.stats();
    println!(
        "phil-latency: stopped after {} datagrams, {} replies, {} rejected, {} send errors",
        s.datagrams_in,
        s.replies,
        s.rejects.total(),
        s.send_errors
    );
    Ok(ExitCode::SUCCESS)
}
