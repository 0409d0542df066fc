//! The relay's threads: one receiving from clients, one per client receiving from upstream, and
//! one scheduler that sends each datagram when its delay is up.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, bail};

use super::{Fate, Impairment, NetemConfig, SplitMix64};

/// How often blocked threads look at the stop flag.
const POLL: Duration = Duration::from_millis(50);
/// The scheduler spins for the last this-many µs before a datagram is due: a sleeping thread
/// wakes tens of µs late (more in a VM), which would blur the delay floor the clock-sync
/// estimators rely on. Costs up to this much CPU per datagram.
const SPIN_US: u64 = 100;
/// Larger than any UDP payload on an Ethernet path, so nothing is cut.
const BUF_BYTES: usize = 65_536;
const UP: usize = 0;
const DOWN: usize = 1;

/// The relay's CLOCK_MONOTONIC, µs (the same clock `phil_rio::monotonic_us` reads).
fn now_us() -> u64 {
    phil_rio::monotonic_us()
}

/// Counts for one direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DirectionStats {
    pub received: u64,
    pub dropped: u64,
    pub duplicated: u64,
    /// Held back so a later datagram overtook them.
    pub reordered: u64,
    /// Datagrams sent on (duplicates included).
    pub delivered: u64,
    pub send_errors: u64,
    /// Delivered with one byte flipped.
    pub corrupted: u64,
    /// Lost to a blackout (also counted in `dropped`).
    pub blacked_out: u64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NetemStats {
    /// Client → upstream.
    pub up: DirectionStats,
    /// Upstream → client.
    pub down: DirectionStats,
    pub clients: u64,
    /// Datagrams from clients beyond `max_clients`, dropped.
    pub clients_refused: u64,
}

#[derive(Default)]
struct Counters {
    received: AtomicU64,
    dropped: AtomicU64,
    duplicated: AtomicU64,
    reordered: AtomicU64,
    delivered: AtomicU64,
    send_errors: AtomicU64,
    corrupted: AtomicU64,
    blacked_out: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> DirectionStats {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        DirectionStats {
            received: g(&self.received),
            dropped: g(&self.dropped),
            duplicated: g(&self.duplicated),
            reordered: g(&self.reordered),
            delivered: g(&self.delivered),
            send_errors: g(&self.send_errors),
            corrupted: g(&self.corrupted),
            blacked_out: g(&self.blacked_out),
        }
    }
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// A datagram waiting for its time.
struct Scheduled {
    due_us: u64,
    /// Arrival order: ties in `due_us` go out in the order they came.
    seq: u64,
    dir: usize,
    hold_back: bool,
    bytes: Arc<[u8]>,
    client: SocketAddr,
    /// The client's upstream socket (up direction).
    via: Option<Arc<UdpSocket>>,
}

impl PartialEq for Scheduled {
    fn eq(&self, other: &Self) -> bool {
        (self.due_us, self.seq) == (other.due_us, other.seq)
    }
}
impl Eq for Scheduled {}
impl PartialOrd for Scheduled {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Scheduled {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.due_us, self.seq).cmp(&(other.due_us, other.seq))
    }
}

#[derive(Default)]
struct Queue {
    heap: BinaryHeap<Reverse<Scheduled>>,
    next_seq: u64,
    /// Per direction: datagrams due but held back, with the time they go out regardless.
    held: [Vec<(u64, Scheduled)>; 2],
}

struct Shared {
    config: NetemConfig,
    /// When the relay started ([`now_us`]): blackouts are timed from here.
    started_us: u64,
    stop: AtomicBool,
    queue: Mutex<Queue>,
    wake: Condvar,
    counters: [Counters; 2],
    clients: AtomicU64,
    clients_refused: AtomicU64,
    /// The down direction's stream, shared by the per-client receivers.
    down_rng: Mutex<SplitMix64>,
    listen: UdpSocket,
    /// Per-client receiver threads, joined at stop.
    workers: Mutex<Vec<JoinHandle<()>>>,
}

impl Shared {
    fn lock_queue(&self) -> MutexGuard<'_, Queue> {
        // A panicking thread cannot leave the queue half-updated in a way that matters here.
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Applies a fate to a datagram that just arrived.
    fn admit(
        &self,
        dir: usize,
        fate: Fate,
        bytes: &[u8],
        client: SocketAddr,
        via: Option<Arc<UdpSocket>>,
    ) {
        let c = &self.counters[dir];
        bump(&c.received);
        let now = now_us();
        let blacked_out = self
            .config
            .blackout
            .is_some_and(|b| b.covers(now.saturating_sub(self.started_us)));
        if blacked_out {
            bump(&c.blacked_out);
        }
        if fate.drop || blacked_out {
            bump(&c.dropped);
            return;
        }
        let due_us = now.saturating_add(fate.delay_us);
        let mut bytes = bytes.to_vec();
        if fate.corrupt(&mut bytes) {
            bump(&c.corrupted);
        }
        let bytes: Arc<[u8]> = Arc::from(bytes);
        let mut q = self.lock_queue();
        let copies = if fate.duplicate { 2 } else { 1 };
        if fate.duplicate {
            bump(&c.duplicated);
        }
        for copy in 0..copies {
            let seq = q.next_seq;
            q.next_seq += 1;
            q.heap.push(Reverse(Scheduled {
                due_us,
                seq,
                dir,
                // Only the original is held back; its copy goes on time.
                hold_back: fate.hold_back && copy == 0,
                bytes: Arc::clone(&bytes),
                client,
                via: via.clone(),
            }));
        }
        drop(q);
        self.wake.notify_one();
    }

    fn send(&self, s: &Scheduled) {
        let c = &self.counters[s.dir];
        let sent = match &s.via {
            Some(sock) => sock.send_to(&s.bytes, self.config.upstream),
            None => self.listen.send_to(&s.bytes, s.client),
        };
        match sent {
            Ok(_) => bump(&c.delivered),
            Err(_) => bump(&c.send_errors),
        }
    }
}

/// A running relay. Dropping it stops the threads.
pub struct Netem {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Netem {
    /// Binds the listening socket and starts relaying.
    pub fn start(config: NetemConfig) -> Result<Netem> {
        if let Err(e) = config.validate() {
            bail!("{e}");
        }
        let listen = UdpSocket::bind(config.listen)
            .with_context(|| format!("cannot bind UDP {}", config.listen))?;
        listen.set_read_timeout(Some(POLL))?;
        let local_addr = listen.local_addr()?;
        let shared = Arc::new(Shared {
            started_us: now_us(),
            down_rng: Mutex::new(SplitMix64::new(config.seed ^ 0xD0D0_D0D0_D0D0_D0D0)),
            config,
            stop: AtomicBool::new(false),
            queue: Mutex::new(Queue::default()),
            wake: Condvar::new(),
            counters: [Counters::default(), Counters::default()],
            clients: AtomicU64::new(0),
            clients_refused: AtomicU64::new(0),
            listen,
            workers: Mutex::new(Vec::new()),
        });
        let mut threads = Vec::new();
        let s = Arc::clone(&shared);
        threads.push(
            std::thread::Builder::new()
                .name("netem-send".into())
                .spawn(move || scheduler(&s))?,
        );
        let s = Arc::clone(&shared);
        let spawned = std::thread::Builder::new()
            .name("netem-listen".into())
            .spawn(move || from_clients(&s));
        match spawned {
            Ok(t) => threads.push(t),
            Err(e) => {
                let mut n = Netem {
                    shared,
                    local_addr,
                    threads,
                };
                n.shutdown();
                return Err(e.into());
            }
        }
        Ok(Netem {
            shared,
            local_addr,
            threads,
        })
    }

    /// Where clients should send.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    pub fn stats(&self) -> NetemStats {
        let s = &self.shared;
        NetemStats {
            up: s.counters[UP].snapshot(),
            down: s.counters[DOWN].snapshot(),
            clients: s.clients.load(Ordering::Relaxed),
            clients_refused: s.clients_refused.load(Ordering::Relaxed),
        }
    }

    /// Stops and joins every thread; datagrams still queued are discarded.
    pub fn stop(mut self) -> NetemStats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.wake.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let workers = std::mem::take(
            &mut *self
                .shared
                .workers
                .lock()
                .unwrap_or_else(|e| e.into_inner()),
        );
        for t in workers {
            let _ = t.join();
        }
    }
}

impl Drop for Netem {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Receives from clients; creates each new client's upstream socket and receiver.
fn from_clients(shared: &Arc<Shared>) {
    let mut rng = SplitMix64::new(shared.config.seed);
    let mut clients: HashMap<SocketAddr, Arc<UdpSocket>> = HashMap::new();
    let mut buf = vec![0u8; BUF_BYTES];
    while !shared.stop.load(Ordering::Acquire) {
        let (n, from) = match shared.listen.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if transient(&e) => continue,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        let via = match clients.get(&from) {
            Some(s) => Arc::clone(s),
            None if clients.len() >= shared.config.max_clients => {
                bump(&shared.clients_refused);
                continue;
            }
            None => match new_client(shared, from) {
                Ok(s) => {
                    clients.insert(from, Arc::clone(&s));
                    s
                }
                Err(_) => {
                    bump(&shared.counters[UP].send_errors);
                    continue;
                }
            },
        };
        let fate = Fate::draw(&shared.config.up, &mut rng);
        shared.admit(UP, fate, &buf[..n], from, Some(via));
    }
}

/// The upstream socket for a new client, and the thread that relays upstream's replies to it.
fn new_client(shared: &Arc<Shared>, client: SocketAddr) -> Result<Arc<UdpSocket>> {
    let any: IpAddr = match shared.config.upstream {
        SocketAddr::V4(_) => Ipv4Addr::UNSPECIFIED.into(),
        SocketAddr::V6(_) => Ipv6Addr::UNSPECIFIED.into(),
    };
    // Not connected: the service may answer from more than one port (phil's poses come from
    // the publish process, not the gateway), and everything that reaches this socket is for
    // this client.
    let sock = UdpSocket::bind(SocketAddr::new(any, 0))?;
    sock.set_read_timeout(Some(POLL))?;
    let sock = Arc::new(sock);
    let rx = Arc::clone(&sock);
    let s = Arc::clone(shared);
    let handle = std::thread::Builder::new()
        .name("netem-client".into())
        .spawn(move || from_upstream(&s, &rx, client))?;
    shared
        .workers
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push(handle);
    bump(&shared.clients);
    Ok(sock)
}

fn from_upstream(shared: &Shared, sock: &UdpSocket, client: SocketAddr) {
    let mut buf = vec![0u8; BUF_BYTES];
    let imp: Impairment = shared.config.down;
    while !shared.stop.load(Ordering::Acquire) {
        let n = match sock.recv_from(&mut buf) {
            Ok((n, _from)) => n,
            Err(e) if transient(&e) => continue,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        let fate = {
            let mut rng = shared.down_rng.lock().unwrap_or_else(|e| e.into_inner());
            Fate::draw(&imp, &mut rng)
        };
        shared.admit(DOWN, fate, &buf[..n], client, None);
    }
}

fn transient(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
    )
}

/// Sends each datagram when it is due; releases held-back ones behind the next datagram of
/// their direction.
fn scheduler(shared: &Shared) {
    // Sleep precision is the delay precision: ask the kernel not to coalesce our wake-ups
    // (default slack is 50 µs).
    // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    let hold_max = shared.config.reorder_hold_max_us;
    let mut out: Vec<Scheduled> = Vec::new();
    let mut q = shared.lock_queue();
    while !shared.stop.load(Ordering::Acquire) {
        let now = now_us();
        for dir in [UP, DOWN] {
            // Held too long with nothing to overtake them: they go now.
            let held = std::mem::take(&mut q.held[dir]);
            let (expired, keep): (Vec<_>, Vec<_>) =
                held.into_iter().partition(|(deadline, _)| *deadline <= now);
            q.held[dir] = keep;
            out.extend(expired.into_iter().map(|(_, s)| s));
        }
        while q.heap.peek().is_some_and(|Reverse(s)| s.due_us <= now) {
            let Some(Reverse(s)) = q.heap.pop() else {
                break;
            };
            if s.hold_back {
                bump(&shared.counters[s.dir].reordered);
                q.held[s.dir].push((now.saturating_add(hold_max), s));
            } else {
                let dir = s.dir;
                out.push(s);
                // Whatever was held in this direction now goes out behind it.
                let held = std::mem::take(&mut q.held[dir]);
                out.extend(held.into_iter().map(|(_, s)| s));
            }
        }
        if !out.is_empty() {
            drop(q);
            for s in out.drain(..) {
                shared.send(&s);
            }
            q = shared.lock_queue();
            continue;
        }
        let next = q
            .heap
            .peek()
            .map(|Reverse(s)| s.due_us)
            .into_iter()
            .chain(q.held.iter().flatten().map(|(d, _)| *d))
            .min();
        if let Some(t) = next
            && t.saturating_sub(now) <= SPIN_US
        {
            // Close to due: spin (unlocked, a few µs at a time) instead of sleeping, so the added
            // delay is what was asked for and not the timer's wake-up latency on top.
            drop(q);
            let until = now_us().saturating_add(2).min(t);
            while now_us() < until {
                std::hint::spin_loop();
            }
            q = shared.lock_queue();
            continue;
        }
        // Sleep until shortly before the next due time; the spin above does the rest.
        let wait = next.map_or(POLL, |t| {
            Duration::from_micros(t.saturating_sub(now).saturating_sub(SPIN_US)).min(POLL)
        });
        q = shared
            .wake
            .wait_timeout(q, wait)
            .unwrap_or_else(|e| e.into_inner())
            .0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// An echo server on loopback, answering each datagram with the same bytes.
    fn echo() -> (SocketAddr, Arc<AtomicBool>, JoinHandle<()>) {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let addr = s.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let st = Arc::clone(&stop);
        let t = std::thread::spawn(move || {
            let mut b = [0u8; 2048];
            while !st.load(Ordering::Relaxed) {
                if let Ok((n, from)) = s.recv_from(&mut b) {
                    let _ = s.send_to(&b[..n], from);
                }
            }
        });
        (addr, stop, t)
    }

    #[test]
    fn fixed_delays_per_direction_add_up_and_nothing_is_lost() {
        let (up, stop, t) = echo();
        let mut cfg = NetemConfig::new("127.0.0.1:0".parse().unwrap(), up);
        cfg.up.delay_us = 3000;
        cfg.down.delay_us = 1000;
        let n = Netem::start(cfg).unwrap();
        let c = UdpSocket::bind("127.0.0.1:0").unwrap();
        c.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        let mut rtts = Vec::new();
        let mut b = [0u8; 64];
        for i in 0..20u8 {
            let t0 = Instant::now();
            c.send_to(&[i; 10], n.local_addr()).unwrap();
            let got = c.recv(&mut b).unwrap();
            rtts.push(t0.elapsed().as_micros() as u64);
            assert_eq!(&b[..got], &[i; 10]);
        }
        let min = *rtts.iter().min().unwrap();
        assert!(min >= 4000, "{rtts:?}");
        let s = n.stop();
        assert_eq!(
            (s.up.received, s.up.delivered, s.down.delivered),
            (20, 20, 20)
        );
        assert_eq!(s.clients, 1);
        stop.store(true, Ordering::Relaxed);
        t.join().unwrap();
    }
}
