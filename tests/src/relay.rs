//! A lossy radio for the MAVLink tests: a UDP relay on loopback that drops,
//! duplicates, delays and reorders datagrams in both directions at set
//! rates, as a telemetry radio does.
//!
//! Vehicle `i` sends to `127.0.0.1:front_base + i` (the SITL's
//! `--base-port`); the relay forwards to `127.0.0.1:back_base + i` (the
//! bridge's `--base-port`) from a socket of its own, so the bridge answers
//! the relay, which forwards back to the vehicle's address. Each datagram
//! is dropped with probability `drop`, else delivered after a delay drawn
//! uniformly from `[0, max_delay]` (so that datagrams overtake each other),
//! and a delivered one is sent twice with probability `duplicate`. The
//! draws come from a seeded ChaCha generator. The relay runs on one thread
//! for at most its lifetime and stops by itself.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BinaryHeap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the relay mangles traffic (each direction alike).
#[derive(Clone, Copy, Debug)]
pub struct Lossy {
    /// Probability that a datagram is dropped.
    pub drop: f64,
    /// Probability that a delivered datagram is delivered twice.
    pub duplicate: f64,
    /// Longest delay of a datagram (wall time); delays are uniform in
    /// `[0, max_delay]`, so datagrams are reordered.
    pub max_delay: Duration,
    /// Seed of the draws.
    pub seed: u64,
}

impl Lossy {
    /// `drop` loss with 5 % duplicates and up to 4 ms of delay.
    pub fn loss(drop: f64, seed: u64) -> Self {
        Lossy {
            drop,
            duplicate: 0.05,
            max_delay: Duration::from_millis(4),
            seed,
        }
    }
}

/// What the relay did, counted over both directions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Datagrams received.
    pub received: u64,
    /// Dropped.
    pub dropped: u64,
    /// Sent twice.
    pub duplicated: u64,
    /// Delivered after one sent later (overtaken).
    pub reordered: u64,
    /// Delivered (duplicates counted twice).
    pub delivered: u64,
}

/// A running relay; [`Relay::stop`] ends it and returns its counts.
pub struct Relay {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<RelayStats>>,
}

/// One datagram on its way.
#[derive(PartialEq, Eq)]
struct InFlight {
    due: Instant,
    /// Arrival order, to count overtakes.
    seq: u64,
    /// Vehicle index.
    link: usize,
    /// Toward the bridge (`true`) or the vehicle.
    to_back: bool,
    bytes: Vec<u8>,
}

impl Ord for InFlight {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // BinaryHeap is a max-heap: the earliest due first.
        other.due.cmp(&self.due).then(other.seq.cmp(&self.seq))
    }
}

impl PartialOrd for InFlight {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Relay {
    /// Relays `n` vehicles from `front_base + i` to `back_base + i` with
    /// `lossy`, for at most `lifetime`.
    pub fn start(
        front_base: u16,
        back_base: u16,
        n: usize,
        lossy: Lossy,
        lifetime: Duration,
    ) -> std::io::Result<Relay> {
        let mut links = Vec::with_capacity(n);
        for i in 0..n as u16 {
            let front = UdpSocket::bind(("127.0.0.1", front_base + i))?;
            let back = UdpSocket::bind("127.0.0.1:0")?;
            front.set_nonblocking(true)?;
            back.set_nonblocking(true)?;
            let target: SocketAddr = ([127, 0, 0, 1], back_base + i).into();
            links.push((front, back, target, None::<SocketAddr>));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut rng = ChaCha8Rng::seed_from_u64(lossy.seed);
            let mut stats = RelayStats::default();
            let mut queue: BinaryHeap<InFlight> = BinaryHeap::new();
            let mut buf = [0u8; 2048];
            let (mut seq, mut last_delivered) = (0u64, vec![[0u64; 2]; links.len()]);
            let end = Instant::now() + lifetime;
            while !flag.load(Ordering::SeqCst) && Instant::now() < end {
                let now = Instant::now();
                for (k, (front, back, _, vehicle)) in links.iter_mut().enumerate() {
                    for to_back in [true, false] {
                        let sock = if to_back { &*front } else { &*back };
                        while let Ok((len, from)) = sock.recv_from(&mut buf) {
                            if to_back {
                                *vehicle = Some(from);
                            }
                            stats.received += 1;
                            if rng.gen_bool(lossy.drop) {
                                stats.dropped += 1;
                                continue;
                            }
                            let copies = if rng.gen_bool(lossy.duplicate) {
                                stats.duplicated += 1;
                                2
                            } else {
                                1
                            };
                            for _ in 0..copies {
                                let delay = lossy.max_delay.mul_f64(rng.gen::<f64>());
                                seq += 1;
                                queue.push(InFlight {
                                    due: now + delay,
                                    seq,
                                    link: k,
                                    to_back,
                                    bytes: buf[..len].to_vec(),
                                });
                            }
                        }
                    }
                }
                while queue.peek().is_some_and(|f| f.due <= now) {
                    let f = queue.pop().expect("peeked");
                    let (front, back, target, vehicle) = &links[f.link];
                    let dir = usize::from(f.to_back);
                    if f.seq < last_delivered[f.link][dir] {
                        stats.reordered += 1;
                    }
                    last_delivered[f.link][dir] = last_delivered[f.link][dir].max(f.seq);
                    let sent = if f.to_back {
                        back.send_to(&f.bytes, target).is_ok()
                    } else {
                        vehicle.is_some_and(|v| front.send_to(&f.bytes, v).is_ok())
                    };
                    stats.delivered += u64::from(sent);
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            stats
        });
        Ok(Relay {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the relay and returns what it did.
    pub fn stop(mut self) -> RelayStats {
        self.stop.store(true, Ordering::SeqCst);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
