use std::net::UdpSocket;
use std::time::{Duration, Instant};
use phil_tools::latency::process::{ShiftedService, ToolProcess, find_binary};
#[test]
fn diag() {
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let svc = ShiftedService::start(&find_binary("phil-coproc", "X").unwrap(), &format!("diag-{}", std::process::id()), 0, port, Some(1000)).unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let args: Vec<String> = ["--listen", "127.0.0.1:0", "--upstream", &svc.addr.to_string(), "--stats-every-s", "0", "--delay-ms", "2", "--jitter-ms", "1", "--loss", "0.05", "--seed", "11"].map(String::from).to_vec();
    let mut p = ToolProcess::spawn(&find_binary("phil-netem", "X").unwrap(), &args, None, false).unwrap();
    let via = p.wait_for_addr("relaying", Duration::from_secs(5)).unwrap();
    let clients: Vec<_> = (0..3).map(|_| phil_rio::Client::start(phil_rio::Config::for_team(9999).unwrap().with_coproc(via)).unwrap()).collect();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_secs(2));
        let mut line = format!("{:5.1}s", t0.elapsed().as_secs_f64());
        for c in &clients {
            let now = c.now_us();
            if let Some(e) = c.clock_estimate() {
                line += &format!("  err {:+7.1} drift {:+6.2} n {:3} unc {:5.0}", e.offset_at(now) - 1e9, e.drift_ppm, e.samples, e.uncertainty_us);
            }
        }
        eprintln!("{line}");
    }
}
