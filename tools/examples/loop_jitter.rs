use std::time::{Duration, Instant};
fn main() {
    let start = Instant::now();
    let mut last = start;
    let mut gaps = Vec::new();
    for k in 1..=3000u32 {
        let deadline = start + Duration::from_secs_f64(k as f64 * 0.01);
        if let Some(w) = deadline.checked_duration_since(Instant::now()) { std::thread::sleep(w); }
        let now = Instant::now();
        gaps.push((now - last).as_micros() as i64);
        last = now;
    }
    gaps.sort();
    let n = gaps.len();
    println!("min {} p1 {} p50 {} p99 {} max {}  <1ms: {}", gaps[0], gaps[n/100], gaps[n/2], gaps[n*99/100], gaps[n-1], gaps.iter().filter(|&&g| g < 1000).count());
}
