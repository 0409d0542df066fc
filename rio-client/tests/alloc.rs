//! Proves `feed` (and the other robot-loop calls) allocate nothing after `start`, and that the
//! I/O threads allocate nothing in steady state, with and without a co-processor.
//!
//! One test function only: the counting allocator is process-wide.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use common::*;
use phil_rio::{Client, FeedOutcome, ImuReading, Pose2d};

struct Counting;

static ALL_THREADS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static THIS_THREAD: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    ALL_THREADS.fetch_add(1, Ordering::Relaxed);
    let _ = THIS_THREAD.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn this_thread() -> u64 {
    THIS_THREAD.with(|c| c.get())
}

/// Runs the robot-loop calls `n` times, pausing now and then so the sender goes through all
/// its wait modes (poll, predicted sleep, idle sleep → unpark). Returns (this thread, all).
fn robot_loop(client: &Client, n: usize) -> (u64, u64) {
    let imu = ImuReading {
        yaw_rad: Some(0.5),
        rate_rad_s: Some([0.0, 0.0, 0.1]),
        accel_m_s2: Some([0.0, 0.0, 9.81]),
        temperature_c: Some(30.0),
    };
    let nan = ImuReading {
        yaw_rad: Some(f64::NAN),
        ..ImuReading::default()
    };
    let (local0, all0) = (this_thread(), ALL_THREADS.load(Ordering::Relaxed));
    for i in 0..n {
        let out = client.feed(None, Some(&imu), Some(&drive(i as f64)));
        assert!(!matches!(out, FeedOutcome::Rejected(_)));
        if i % 500 == 0 {
            assert!(matches!(
                client.feed(Some(client.now_us()), Some(&nan), None),
                FeedOutcome::Rejected(_)
            ));
            client.set_pose(Pose2d::new(1.0, 2.0, 0.0), None);
            std::hint::black_box(client.status());
        }
        std::hint::black_box(client.latest_pose());
        match i % 1000 {
            0 => std::thread::sleep(Duration::from_millis(250)), // idle: sender deep-sleeps
            1..=50 => std::thread::sleep(Duration::from_millis(2)), // a periodic loop
            _ => {}
        }
    }
    (
        this_thread() - local0,
        ALL_THREADS.load(Ordering::Relaxed) - all0,
    )
}

#[test]
fn feed_allocates_nothing() {
    // The counter works.
    let before = this_thread();
    std::hint::black_box(vec![1u8; 10]);
    assert_eq!(this_thread(), before + 1);

    // Without a co-processor.
    let client = Client::start(config(dead_port())).unwrap();
    robot_loop(&client, 100); // warm-up: first-use lazies in std, thread-locals
    let (local, all) = robot_loop(&client, 10_000);
    assert_eq!(
        local, 0,
        "robot-loop calls allocated {local} times (no co-processor)"
    );
    assert_eq!(
        all, 0,
        "some thread allocated {all} times (no co-processor)"
    );
    drop(client);

    // With one that answers sync and echoes poses.
    let resp = Responder::start(Options::default());
    let client = Client::start(config(resp.addr)).unwrap();
    assert!(wait_until(Duration::from_secs(2), || client
        .status()
        .clock_synced));
    robot_loop(&client, 100);
    let (local, all) = robot_loop(&client, 10_000);
    assert_eq!(
        local, 0,
        "robot-loop calls allocated {local} times (with co-processor)"
    );
    assert_eq!(
        all, 0,
        "some thread allocated {all} times (with co-processor)"
    );
    let st = client.status();
    assert!(st.poses_received > 1000 && st.connected, "{st:?}");
}
