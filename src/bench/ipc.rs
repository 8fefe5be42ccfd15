//! `goalrl bench ipc`: iceoryx2 latency and throughput between real processes, with the
//! same service settings the runtime uses (event-woken, no spinning).
//!
//! One-way latency of a message of n bytes is estimated from two round trips measured in the
//! same run: (n-byte ping + 8-byte pong) − ½·(8-byte ping + 8-byte pong). The receiver reads
//! every byte of what it gets (it "holds" it), as a learner would.

use anyhow::{Context, Result};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use serde_json::json;
use std::time::{Duration, Instant};

type Ipc = iceoryx2::service::ipc::Service;

struct Ends {
    ping: iceoryx2::port::publisher::Publisher<Ipc, [u8], ()>,
    pong: iceoryx2::port::subscriber::Subscriber<Ipc, [u8], ()>,
    wake_peer: iceoryx2::port::notifier::Notifier<Ipc>,
    woken: iceoryx2::port::listener::Listener<Ipc>,
}

type Bytes = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ()>;
type Event = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// ping (main → peers), pong (peers → main) and their wake-up events.
fn services(node: &Node<Ipc>, id: &str, peers: usize, create: bool) -> Result<(Bytes, Bytes, Event, Event)> {
    let n = |w: &str| -> Result<ServiceName> { Ok(format!("goalrl-bench/{id}/{w}").as_str().try_into()?) };
    let ps = |w: &str, pubs: usize, subs: usize| -> Result<_> {
        let b = node
            .service_builder(&n(w)?)
            .publish_subscribe::<[u8]>()
            .max_publishers(pubs)
            .max_subscribers(subs)
            .subscriber_max_buffer_size(8)
            .enable_safe_overflow(false);
        Ok(if create {
            b.create().map_err(|e| anyhow::anyhow!("{e:?}"))?
        } else {
            b.open().map_err(|e| anyhow::anyhow!("{e:?}"))?
        })
    };
    let ev = |w: &str| -> Result<_> {
        let b = node.service_builder(&n(w)?).event().max_notifiers(peers + 1).max_listeners(peers + 1);
        Ok(if create {
            b.create().map_err(|e| anyhow::anyhow!("{e:?}"))?
        } else {
            b.open().map_err(|e| anyhow::anyhow!("{e:?}"))?
        })
    };
    Ok((ps("ping", 1, peers)?, ps("pong", peers, 1)?, ev("to-peer")?, ev("to-main")?))
}

/// The peer process: answers every ping with an 8-byte pong after reading all of it.
pub fn peer(id: &str, peers: usize) -> Result<()> {
    let node = goalrl_protocol::ipc::node::<Ipc>("goalrl-bench-peer")?;
    let start = Instant::now();
    let (ping, pong, to_peer, to_main) = loop {
        match services(&node, id, peers, false) {
            Ok(s) => break s,
            Err(_) if start.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(10))
            }
            Err(e) => return Err(e),
        }
    };
    let sub = ping.subscriber_builder().buffer_size(8).create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let publ =
        pong.publisher_builder().initial_max_slice_len(8).create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let listener = to_peer.listener_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let notifier = to_main.notifier_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _ = notifier.notify();
    loop {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(200));
        while let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let p = s.payload();
            // Read every byte, as a consumer would.
            let sum = p.iter().fold(0u8, |a, &b| a.wrapping_add(b));
            let stop = p.len() == 1 && p[0] == 0xFF;
            drop(s);
            let mut out = publ.loan_slice(8).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            out.payload_mut()[0] = sum;
            out.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let _ = notifier.notify();
            if stop {
                return Ok(());
            }
        }
        let _ = publ.update_connections();
    }
}

fn connect(id: &str, peers: usize, max_len: usize) -> Result<(Node<Ipc>, Ends, Vec<std::process::Child>)> {
    let node = goalrl_protocol::ipc::node::<Ipc>("goalrl-bench")?;
    let (ping, pong, to_peer, to_main) = services(&node, id, peers, true)?;
    let ends = Ends {
        ping: ping
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?,
        pong: pong.subscriber_builder().buffer_size(8).create().map_err(|e| anyhow::anyhow!("{e:?}"))?,
        wake_peer: to_peer.notifier_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?,
        woken: to_main.listener_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?,
    };
    let exe = std::env::current_exe()?;
    let children = (0..peers)
        .map(|_| {
            std::process::Command::new(&exe)
                .args(["bench-peer", "--id", id, "--peers", &peers.to_string()])
                .spawn()
        })
        .collect::<std::io::Result<Vec<_>>>()
        .context("starting the bench peer")?;
    // Wait until every peer is connected to both services.
    let start = Instant::now();
    while ends.ping.update_connections().is_ok() && start.elapsed() < Duration::from_secs(10) {
        let mut ready = 0;
        let _ = ends.woken.timed_wait(|_| ready += 1, Duration::from_millis(100));
        if ready >= peers {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    Ok((node, ends, children))
}

/// One ping of `len` bytes answered by every peer; returns the round trip.
fn round_trip(e: &Ends, len: usize, peers: usize) -> Result<Duration> {
    let t0 = Instant::now();
    let mut s = e.ping.loan_slice(len).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    s.payload_mut()[0] = 1;
    s.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _ = e.wake_peer.notify();
    let mut got = 0;
    while got < peers {
        while let Some(_p) = e.pong.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            got += 1;
        }
        if got < peers {
            let _ = e.woken.timed_wait(|_| {}, Duration::from_millis(100));
        }
    }
    Ok(t0.elapsed())
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn case(name: &str, len: usize, peers: usize, rounds: usize) -> Result<serde_json::Value> {
    let id = format!("{}-{}", std::process::id(), name.replace('.', "-"));
    let (_node, e, mut children) = connect(&id, peers, len)?;
    for _ in 0..50 {
        round_trip(&e, len, peers)?;
        round_trip(&e, 8, peers)?;
    }
    let (mut full, mut tiny) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        full.push(round_trip(&e, len, peers)?.as_secs_f64() * 1e6);
        tiny.push(round_trip(&e, 8, peers)?.as_secs_f64() * 1e6);
    }
    let tiny_p50 = percentile(&mut tiny, 0.5);
    let (p50, p99) =
        (percentile(&mut full, 0.5) - tiny_p50 / 2.0, percentile(&mut full, 0.99) - tiny_p50 / 2.0);
    // Throughput: `n` messages back to back, each read in full; one pong per message.
    let n = rounds * 4;
    let t0 = Instant::now();
    let mut answered = 0;
    for _ in 0..n {
        let mut s = loop {
            match e.ping.loan_slice(len) {
                Ok(s) => break s,
                Err(_) => {
                    while e.pong.receive().map_err(|e| anyhow::anyhow!("{e:?}"))?.is_some() {
                        answered += 1;
                    }
                }
            }
        };
        s.payload_mut()[0] = 1;
        s.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let _ = e.wake_peer.notify();
        while e.pong.receive().map_err(|e| anyhow::anyhow!("{e:?}"))?.is_some() {
            answered += 1;
        }
    }
    while answered < n * peers {
        let _ = e.woken.timed_wait(|_| {}, Duration::from_millis(100));
        while e.pong.receive().map_err(|e| anyhow::anyhow!("{e:?}"))?.is_some() {
            answered += 1;
        }
    }
    let per_s = n as f64 / t0.elapsed().as_secs_f64();
    let mut s = e.ping.loan_slice(1).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    s.payload_mut()[0] = 0xFF;
    s.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _ = e.wake_peer.notify();
    for c in &mut children {
        let _ = c.wait();
    }
    Ok(json!({"bench": name, "bytes": len, "subscribers": peers, "p50_us": p50, "p99_us": p99,
        "round_trip_tiny_p50_us": tiny_p50, "per_s": per_s}))
}

pub fn run(scale: f64) -> Result<Vec<serde_json::Value>> {
    let rounds = ((2000.0 * scale) as usize).max(100);
    Ok(vec![
        case("ipc.fragment", 40 * 1024, 1, rounds)?,
        case("ipc.snapshot", 1200 * 1024, 2, (rounds / 4).max(50))?,
    ])
}
