//! Proves the per-cycle path allocates nothing: real loopback receive → parse → session step →
//! poll_transmit → send → poll_event, under a counting global allocator.
//!
//! The only test in this binary; allocations are counted per thread (a thread-local switch), so
//! the test harness's own threads cannot disturb the count.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::time::Duration;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, RECV_BUF_LEN, SocketOptions};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriState, MSR_LEN, MsrRepr};

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

struct Counting;

fn note() {
    // `try_with`: the allocator can run during thread teardown, after TLS is gone.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so `System`'s
// guarantees hold; the bookkeeping only touches const-initialised thread-locals (no allocation,
// no re-entrancy into the allocator).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as our caller's (non-zero-size layout guaranteed by the caller).
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: `ptr` was allocated by `System` through this allocator with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` through this allocator with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    ALLOCS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCS.with(Cell::get))
}

#[test]
fn cycle_path_allocates_nothing() {
    // Self-check: the counter does see an allocation.
    let (_, n) = counted(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1, "counting allocator must see a Vec");

    let localhost = SocketAddr::from((Ipv4Addr::LOCALHOST, 0));
    let fri = FriSocket::bind(
        localhost,
        &SocketOptions {
            read_timeout: Some(Duration::from_secs(2)),
            allow: vec![Ipv4Addr::LOCALHOST.into()],
            ..SocketOptions::default()
        },
    )
    .unwrap();
    let to = fri.local_addr().unwrap();
    let krc = UdpSocket::bind(localhost).unwrap();
    krc.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut session = Session::new(SessionConfig::default());

    let mut msr = MsrRepr::default();
    let mut msr_buf = [0u8; MSR_LEN];
    let mut rx = [0u8; RECV_BUF_LEN];
    let mut tx = [0u8; CMD_LEN];
    let mut back = [0u8; 1024];
    let mut events = 0u64;
    let mut replies = 0u64;

    let mut cycle = |i: u32| {
        // Controller side: vary the counter (gaps, duplicates) and the state (events).
        msr.send_seq = match i % 50 {
            10 => msr.send_seq.wrapping_add(3),
            20 => msr.send_seq,
            _ => msr.send_seq.wrapping_add(1),
        };
        msr.state = if (i / 100).is_multiple_of(2) {
            FriState::Mon
        } else {
            FriState::Cmd
        };
        msr.set_wrench([i as f32, 0.0, 0.0, 0.0, 0.0, 1.0]);
        msr.emit(&mut msr_buf);
        krc.send_to(&msr_buf, to).unwrap();

        // Remote side: the real cycle.
        let now = Duration::from_millis(u64::from(i));
        let (n, from) = fri.recv(&mut rx).unwrap().unwrap();
        let parsed = MsrRepr::parse(&rx[..n]).unwrap();
        let accepted = session.on_measurement(now, &parsed);
        if let Some(len) = session.poll_transmit(now, &mut tx) {
            fri.send_to(&tx[..len], from).unwrap();
            replies += 1;
            let (m, _) = krc.recv_from(&mut back).unwrap();
            let cmd = CmdRepr::parse(&back[..m]).unwrap();
            assert_eq!(cmd.refl_seq, parsed.send_seq);
        } else {
            assert!(!accepted.is_fresh());
        }
        while let Some(e) = session.poll_event() {
            let _ = std::hint::black_box(e);
            events += 1;
        }
        let _ = session.poll_timeout();
        session.on_timeout(now);
    };

    for i in 0..200 {
        cycle(i); // warm-up: lazy statics, socket paths
    }
    let ((), allocs) = counted(|| {
        for i in 200..2200 {
            cycle(i);
        }
    });
    assert_eq!(allocs, 0, "allocations in 2000 cycles");
    assert!(events > 40, "events were exercised ({events})");
    assert!(replies > 1900);
    assert!(session.counters().duplicates >= 40);
    assert!(session.counters().gaps >= 40);
}
