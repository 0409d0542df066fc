//! `phil-netem`: a UDP relay that delays, jitters, drops, duplicates and reorders datagrams,
//! per direction and deterministically from a seed. Point a client at `--listen`; it forwards
//! to `--upstream` and relays the replies back. Kernel netem is not available everywhere (and
//! needs root and `tc`); this is for tests and for trying phil on a bad link at a desk.

use std::io::Write;
use std::net::{SocketAddr, ToSocketAddrs};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;

use phil_net::latency::stop;
use phil_net::netem::{Blackout, DirectionStats, Impairment, Netem, NetemConfig};

#[derive(Parser, Debug)]
#[command(
    name = "phil-netem",
    about = "UDP impairment relay: delay, jitter, asymmetric delay, loss, loss bursts, duplication, reordering, corruption",
    after_help = "Example (3 ms up, 1 ms down, ±1 ms jitter, 5 % loss):\n  \
        phil-netem --listen 127.0.0.1:6808 --upstream 127.0.0.1:5808 --delay-up-ms 3 \
        --delay-down-ms 1 --jitter-ms 1 --loss 0.05 --dup 0.01 --reorder 0.01 --seed 1\n\n\
        \"up\" is client → upstream, \"down\" upstream → client. Loss, dup and reorder apply to \
        each direction independently.\n\n\
        Loss bursts (the link dead in both directions for 2 s every 10 s, from 10 s on):\n  \
        phil-netem --listen 127.0.0.1:6808 --upstream 127.0.0.1:5808 --blackout-every-s 10 \
        --blackout-s 2"
)]
struct Args {
    /// Where clients send: ADDR:PORT (port 0 picks a free one; the address is printed).
    #[arg(long)]
    listen: String,
    /// The real service: HOST:PORT.
    #[arg(long)]
    upstream: String,
    /// One-way delay in both directions, ms.
    #[arg(long)]
    delay_ms: Option<f64>,
    /// Client → upstream delay, ms (overrides --delay-ms).
    #[arg(long)]
    delay_up_ms: Option<f64>,
    /// Upstream → client delay, ms (overrides --delay-ms).
    #[arg(long)]
    delay_down_ms: Option<f64>,
    /// Uniform jitter ± this, both directions, ms.
    #[arg(long)]
    jitter_ms: Option<f64>,
    #[arg(long)]
    jitter_up_ms: Option<f64>,
    #[arg(long)]
    jitter_down_ms: Option<f64>,
    /// Drop probability per datagram and direction (0.05 = 5 %).
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Duplicate probability.
    #[arg(long, default_value_t = 0.0)]
    dup: f64,
    /// Reorder probability: such a datagram is held until the next one has overtaken it.
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Probability of flipping one byte of a datagram (phil's CRC must catch it).
    #[arg(long, default_value_t = 0.0)]
    corrupt: f64,
    /// Loss bursts: the link goes dead in both directions every this many seconds (the first
    /// time this long after the relay starts), for --blackout-s.
    #[arg(long, requires = "blackout_s")]
    blackout_every_s: Option<f64>,
    /// How long each blackout lasts, s.
    #[arg(long, requires = "blackout_every_s")]
    blackout_s: Option<f64>,
    /// Seed of the impairment decisions: the same seed and traffic give the same impairments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Longest a reordered datagram waits for one to overtake it, ms.
    #[arg(long, default_value_t = 100.0)]
    reorder_hold_ms: f64,
    /// Print counts this often (s); 0: only when stopping.
    #[arg(long, default_value_t = 10.0)]
    stats_every_s: f64,
}

fn ms_to_us(name: &str, v: Option<f64>) -> Result<Option<u64>> {
    match v {
        None => Ok(None),
        Some(ms) if ms.is_finite() && ms >= 0.0 => Ok(Some((ms * 1000.0).round() as u64)),
        Some(ms) => bail!("--{name} must be 0 or more milliseconds, not {ms}"),
    }
}

fn addr(name: &str, s: &str) -> Result<SocketAddr> {
    s.to_socket_addrs()
        .with_context(|| format!("--{name} {s:?} is not HOST:PORT"))?
        .next()
        .with_context(|| format!("--{name} {s:?} resolves to no address"))
}

fn config(a: &Args) -> Result<NetemConfig> {
    let mut c = NetemConfig::new(addr("listen", &a.listen)?, addr("upstream", &a.upstream)?);
    let both_delay = ms_to_us("delay-ms", a.delay_ms)?.unwrap_or(0);
    let both_jitter = ms_to_us("jitter-ms", a.jitter_ms)?.unwrap_or(0);
    let dir = |delay: Option<u64>, jitter: Option<u64>| Impairment {
        delay_us: delay.unwrap_or(both_delay),
        jitter_us: jitter.unwrap_or(both_jitter),
        loss: a.loss,
        duplicate: a.dup,
        reorder: a.reorder,
        corrupt: a.corrupt,
    };
    c.up = dir(
        ms_to_us("delay-up-ms", a.delay_up_ms)?,
        ms_to_us("jitter-up-ms", a.jitter_up_ms)?,
    );
    c.down = dir(
        ms_to_us("delay-down-ms", a.delay_down_ms)?,
        ms_to_us("jitter-down-ms", a.jitter_down_ms)?,
    );
    c.seed = a.seed;
    if let (Some(every), Some(length)) = (a.blackout_every_s, a.blackout_s) {
        let us = |name: &str, s: f64| ms_to_us(name, Some(s * 1000.0)).map(|v| v.unwrap_or(0));
        c.blackout = Some(Blackout {
            every_us: us("blackout-every-s", every)?,
            length_us: us("blackout-s", length)?,
        });
    }
    c.reorder_hold_max_us = ms_to_us("reorder-hold-ms", Some(a.reorder_hold_ms))?.unwrap_or(0);
    if let Err(e) = c.validate() {
        bail!("{e}");
    }
    Ok(c)
}

fn describe(i: &Impairment) -> String {
    format!(
        "delay {:.3} ms ± {:.3} ms, loss {:.1} %, dup {:.1} %, reorder {:.1} %, corrupt {:.1} %",
        i.delay_us as f64 / 1e3,
        i.jitter_us as f64 / 1e3,
        100.0 * i.loss,
        100.0 * i.duplicate,
        100.0 * i.reorder,
        100.0 * i.corrupt
    )
}

/// "N what" pairs, comma-separated (tests parse them); "blacked out" is part of "dropped".
fn counts(d: &DirectionStats) -> String {
    format!(
        "{} in, {} dropped, {} blacked out, {} duplicated, {} reordered, {} corrupted, {} out, \
         {} send errors",
        d.received,
        d.dropped,
        d.blacked_out,
        d.duplicated,
        d.reordered,
        d.corrupted,
        d.delivered,
        d.send_errors
    )
}

fn run(a: &Args) -> Result<()> {
    if !(a.stats_every_s.is_finite() && a.stats_every_s >= 0.0) {
        bail!("--stats-every-s must be 0 or more");
    }
    let c = config(a)?;
    let stop_flag = stop::install().context("cannot install the Ctrl-C handler")?;
    let netem = Netem::start(c.clone())?;
    let blackout = c.blackout.map_or(String::new(), |b| {
        format!(
            "; blackout {:.1} s every {:.1} s",
            b.length_us as f64 * 1e-6,
            b.every_us as f64 * 1e-6
        )
    });
    println!(
        "phil-netem: relaying {} -> {} (seed {}; up: {}; down: {}{blackout})",
        netem.local_addr(),
        c.upstream,
        c.seed,
        describe(&c.up),
        describe(&c.down)
    );
    let _ = std::io::stdout().flush();
    let every = Duration::from_secs_f64(a.stats_every_s);
    let mut next = Instant::now() + every;
    while !stop_flag.load(std::sync::atomic::Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
        if !every.is_zero() && Instant::now() >= next {
            let s = netem.stats();
            eprintln!(
                "phil-netem: up: {}; down: {}; {} clients",
                counts(&s.up),
                counts(&s.down),
                s.clients
            );
            next += every;
        }
    }
    let s = netem.stop();
    println!(
        "phil-netem: stopped. up: {}; down: {}; {} clients ({} refused)",
        counts(&s.up),
        counts(&s.down),
        s.clients,
        s.clients_refused
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-netem: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
