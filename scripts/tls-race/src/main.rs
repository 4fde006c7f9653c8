//! Two Zenoh peers in one process over one mutual-TLS link, each publishing large messages to
//! the other as fast as the link takes them, as eclipse-zenoh/zenoh#2557 reproduces the data
//! race in `zenoh-link-tls` (a read and a write of one rustls stream at once, from the link's
//! receive and send tasks). Each message carries its sequence number and a byte derived from
//! it; each subscriber checks both. Prints what was sent, received, missing and corrupt, and
//! exits 1 when anything was missing or corrupt (a crash is the race's other outcome).
//!
//! tls-race CERTS_DIR SECONDS SIZE_BYTES PORT

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;

fn config(
    certs: &Path,
    name: &str,
    listen: Option<String>,
    connect: Option<String>,
) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .unwrap_or_else(|e| panic!("config {k} = {v}: {e}"))
    };
    let file = |f: &str| format!("{:?}", certs.join(f).display().to_string());
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set(
        "listen/endpoints",
        format!("{:?}", listen.into_iter().collect::<Vec<_>>()),
    );
    set(
        "connect/endpoints",
        format!("{:?}", connect.into_iter().collect::<Vec<_>>()),
    );
    set("transport/link/tls/root_ca_certificate", file("ca.pem"));
    set(
        "transport/link/tls/listen_certificate",
        file(&format!("{name}.pem")),
    );
    set(
        "transport/link/tls/listen_private_key",
        file(&format!("{name}.key")),
    );
    set(
        "transport/link/tls/connect_certificate",
        file(&format!("{name}.pem")),
    );
    set(
        "transport/link/tls/connect_private_key",
        file(&format!("{name}.key")),
    );
    set("transport/link/tls/enable_mtls", "true".into());
    set("transport/link/tls/verify_name_on_connect", "false".into());
    c
}

#[derive(Default)]
struct Count {
    sent: AtomicU64,
    received: AtomicU64,
    missing: AtomicU64,
    corrupt: AtomicU64,
    last: AtomicU64,
}

fn main() {
    // Zenoh's own warnings and errors (a link closed, a transport lost) on stderr.
    zenoh::init_log_from_env_or("warn");
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 5 {
        eprintln!("usage: tls-race CERTS_DIR SECONDS SIZE_BYTES PORT");
        std::process::exit(2);
    }
    let certs = Path::new(&a[1]);
    let secs: u64 = a[2].parse().expect("SECONDS");
    let size: usize = a[3].parse::<usize>().expect("SIZE_BYTES").max(16);
    let port: u16 = a[4].parse().expect("PORT");
    let ep = format!("tls/127.0.0.1:{port}");
    let p1 = zenoh::open(config(certs, "p1", Some(ep.clone()), None))
        .wait()
        .expect("open p1");
    let p2 = zenoh::open(config(certs, "p2", None, Some(ep)))
        .wait()
        .expect("open p2");
    let start = Instant::now();
    while p2.info().peers_zid().wait().next().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the peers never connected"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // p1 writes k1 and reads k2; p2 the other way round.
    let counts = [Arc::new(Count::default()), Arc::new(Count::default())];
    let mut subs = Vec::new();
    for (session, key, c) in [(&p2, "race/k1", &counts[0]), (&p1, "race/k2", &counts[1])] {
        let c = c.clone();
        subs.push(
            session
                .declare_subscriber(key)
                .callback(move |s| {
                    let b = s.payload().to_bytes();
                    let seq = u64::from_le_bytes(b[..8].try_into().unwrap_or_default());
                    if b.len() != size || b[size - 1] != seq as u8 {
                        c.corrupt.fetch_add(1, Ordering::Relaxed);
                    }
                    let expected = c.received.fetch_add(1, Ordering::Relaxed);
                    let last = c.last.swap(seq, Ordering::Relaxed);
                    if expected > 0 && seq > last + 1 {
                        c.missing.fetch_add(seq - last - 1, Ordering::Relaxed);
                    }
                })
                .wait()
                .expect("declare subscriber"),
        );
    }
    std::thread::sleep(Duration::from_millis(500));
    let deadline = Instant::now() + Duration::from_secs(secs);
    let writers: Vec<_> = [
        (p1.clone(), "race/k1", counts[0].clone()),
        (p2.clone(), "race/k2", counts[1].clone()),
    ]
    .into_iter()
    .map(|(session, key, c)| {
        std::thread::spawn(move || {
            let p = session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .wait()
                .expect("declare publisher");
            let mut buf = vec![0u8; size];
            let mut seq = 0u64;
            while Instant::now() < deadline {
                buf[..8].copy_from_slice(&seq.to_le_bytes());
                buf[size - 1] = seq as u8;
                p.put(buf.clone()).wait().expect("put");
                seq += 1;
                c.sent.store(seq, Ordering::Relaxed);
            }
        })
    })
    .collect();
    let mut next_report = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(200));
        if Instant::now() >= next_report {
            next_report += Duration::from_secs(30);
            let gb: f64 = counts
                .iter()
                .map(|c| c.received.load(Ordering::Relaxed) as f64 * size as f64)
                .sum::<f64>()
                / 1e9;
            eprintln!(
                "tls-race: {:.0} s, {gb:.1} GB received in all",
                start.elapsed().as_secs_f64()
            );
        }
    }
    for w in writers {
        w.join().expect("a writer panicked");
    }
    std::thread::sleep(Duration::from_secs(3));
    let mut clean = true;
    for (name, c) in ["p1 -> p2", "p2 -> p1"].iter().zip(&counts) {
        let (sent, received) = (
            c.sent.load(Ordering::Relaxed),
            c.received.load(Ordering::Relaxed),
        );
        let (missing, corrupt) = (
            c.missing.load(Ordering::Relaxed),
            c.corrupt.load(Ordering::Relaxed),
        );
        println!(
            "{{\"direction\": \"{name}\", \"sent\": {sent}, \"received\": {received}, \"missing\": {missing}, \"corrupt\": {corrupt}, \"bytes\": {}}}",
            received as u128 * size as u128
        );
        clean &= sent == received && missing == 0 && corrupt == 0;
    }
    drop(subs);
    std::process::exit(if clean { 0 } else { 1 });
}
